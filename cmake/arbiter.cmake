# Arbiter (issue 5): the failure analyst and online monitor. core/arbiter holds no gRPC;
# services/arbiter is the thin flare-arbiter front end; cli/arbiter_eval.cc adds `flare arbiter-eval`.
find_package(CURL REQUIRED)
find_package(JPEG REQUIRED)
# Debian builds cpp-httplib as a shared library (the fake model servers of the tests use it).
pkg_check_modules(HTTPLIB REQUIRED IMPORTED_TARGET cpp-httplib)

add_library(flare_arbiter STATIC
  core/arbiter/parse.cc
  core/arbiter/prompts.cc
  core/arbiter/media.cc
  core/arbiter/decision.cc
  core/arbiter/http_client.cc
  core/arbiter/model_client.cc
  core/arbiter/oracle.cc
  core/arbiter/arbiter.cc
  core/arbiter/backends.cc
  core/arbiter/episode_io.cc
  core/arbiter/contact_sheet.cc)
target_link_libraries(flare_arbiter PUBLIC flare_sim CURL::libcurl JPEG::JPEG ${OpenCV_LIBS} nlohmann_json::nlohmann_json
  absl::strings absl::str_format absl::synchronization absl::time)

flare_test(arbiter_parse_test flare_arbiter)
flare_test(arbiter_oracle_test flare_arbiter)
flare_test(arbiter_backends_test flare_arbiter flare_data PkgConfig::HTTPLIB)
flare_test(arbiter_core_test flare_arbiter)
flare_test(arbiter_sheet_test flare_arbiter)
flare_test(arbiter_labels_test flare_arbiter)

add_library(flare_arbiter_service STATIC services/arbiter/arbiter_service.cc)
target_link_libraries(flare_arbiter_service PUBLIC flare_wire flare_arbiter flare_proto flare_metrics gRPC::grpc++_reflection)

add_executable(flare-arbiter services/arbiter/main.cc)
target_link_libraries(flare-arbiter PRIVATE flare_arbiter_service flare_server_flags absl::flags absl::flags_parse)

flare_test(arbiter_service_test flare_arbiter_service PkgConfig::HTTPLIB)

list(APPEND FLARE_CLI_SOURCES cli/arbiter_eval.cc cli/arbiter_flags.cc cli/label_sheet.cc)
list(APPEND FLARE_CLI_LIBS flare_arbiter)

# The CLI end to end: simulated failure episodes, then the oracle and the replay backend scored on them.
add_test(NAME arbiter_cli_test
  COMMAND ${CMAKE_COMMAND} -E env FLARE_BIN=${CMAKE_BINARY_DIR}/bin
          bash ${CMAKE_SOURCE_DIR}/tests/cli/arbiter_cli_test.sh ${CMAKE_BINARY_DIR}/arbiter_cli_test_out)

# Oracle verdict latency and HTTP client overhead (docs/benchmarks.md); not a test.
add_executable(flare_arbiter_bench tests/tools/arbiter_bench.cc)
target_link_libraries(flare_arbiter_bench PRIVATE flare_arbiter PkgConfig::HTTPLIB)

# The flare-arbiter binary from Python: health, reflection, codes, metrics, SIGTERM, no key printed.
add_test(NAME arbiter_server_py_test
  COMMAND /usr/bin/python3 -m pytest -q ${CMAKE_SOURCE_DIR}/tests/python/test_arbiter_server.py
  WORKING_DIRECTORY ${CMAKE_BINARY_DIR})
set_tests_properties(arbiter_server_py_test PROPERTIES ENVIRONMENT "FLARE_BIN=${CMAKE_BINARY_DIR}/bin")
