# Issue 7, the reset pipeline's driver stages: `flare mine` (stages 1-2: policy rollouts kept,
# failures analysed by the arbiter). Needs the reset library (cmake/reset.cmake).
if(TARGET flare_reset)
  list(APPEND FLARE_CLI_SOURCES cli/mine.cc cli/pipeline.cc)
  list(APPEND FLARE_CLI_LIBS flare_reset flare_policy flare_arbiter)
endif()

if(TARGET flare_reset)
  add_test(NAME mine_cli_test
    COMMAND ${CMAKE_COMMAND} -E env FLARE_BIN=${CMAKE_BINARY_DIR}/bin
            bash ${CMAKE_SOURCE_DIR}/tests/cli/mine_cli_test.sh ${CMAKE_BINARY_DIR}/mine_cli_test_out)
  set_tests_properties(mine_cli_test PROPERTIES TIMEOUT 600)
  # `flare pipeline`: every stage at toy sizes, skipping finished stages, --from, --until, bad options.
  add_test(NAME pipeline_cli_test
    COMMAND ${CMAKE_COMMAND} -E env FLARE_BIN=${CMAKE_BINARY_DIR}/bin
            bash ${CMAKE_SOURCE_DIR}/tests/cli/pipeline_cli_test.sh ${CMAKE_BINARY_DIR}/pipeline_cli_test_out)
  set_tests_properties(pipeline_cli_test PROPERTIES TIMEOUT 600)
endif()
