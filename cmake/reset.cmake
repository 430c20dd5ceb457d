# Issue 7, reset pipeline stages 3-5: failure assets, failure scenes and reset experts live in
# flare_sim (core/sim); core/reset reads mined failures, stages synthetic ones and records reset
# demos; cli/reset.cc adds `flare reset-assets` and `flare reset-demos`.
target_sources(flare_sim PRIVATE
  core/sim/failure_asset.cc
  core/sim/failure_scene.cc
  core/sim/expert_reset.cc)

add_library(flare_reset STATIC
  core/reset/mining.cc
  core/reset/demos.cc)
target_link_libraries(flare_reset PUBLIC flare_sim flare_data flare_arbiter flare_augment nlohmann_json::nlohmann_json
  absl::strings absl::str_format)

list(APPEND FLARE_CLI_SOURCES cli/reset.cc)
list(APPEND FLARE_CLI_LIBS flare_reset)

flare_test(reset_test flare_reset)

# The CLI end to end: synthetic failures -> assets -> reset demos -> `flare augment` on them.
add_test(NAME reset_cli_test
  COMMAND ${CMAKE_COMMAND} -E env FLARE_BIN=${CMAKE_BINARY_DIR}/bin
          bash ${CMAKE_SOURCE_DIR}/tests/cli/reset_cli_test.sh ${CMAKE_BINARY_DIR}/reset_cli_test_out)
set_tests_properties(reset_cli_test PROPERTIES TIMEOUT 900)

# Developer tool: one reset expert episode, traced (see its header).
add_executable(flare_reset_probe tests/tools/reset_probe.cc)
target_link_libraries(flare_reset_probe PRIVATE flare_sim flare_reset)
