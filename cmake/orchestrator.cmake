# Issue 6: the recovery state machine, the closed-loop episode runner, the evaluation farm, results.
find_package(PkgConfig REQUIRED)
pkg_check_modules(SQLITE3 REQUIRED IMPORTED_TARGET sqlite3)

add_library(flare_orchestrator STATIC
  core/orchestrator/recovery_fsm.cc
  core/orchestrator/episode.cc
  core/orchestrator/inprocess.cc
  core/orchestrator/results_db.cc
  core/orchestrator/eval_farm.cc
  core/orchestrator/report.cc)
target_link_libraries(flare_orchestrator PUBLIC flare_sim flare_data PkgConfig::SQLITE3 nlohmann_json::nlohmann_json
  absl::status absl::statusor absl::str_format absl::cleanup Threads::Threads ${OpenCV_LIBS})

flare_test(orchestrator_fsm_test flare_orchestrator)
flare_test(orchestrator_episode_test flare_orchestrator)
flare_test(orchestrator_farm_test flare_orchestrator)
flare_test(orchestrator_grpc_links_test flare_orchestrator_grpc)

# In-process links over the policy runtime and the oracle (pulls libtorch in), and the gRPC side.
add_library(flare_orchestrator_local STATIC core/orchestrator/local_links.cc)
target_link_libraries(flare_orchestrator_local PUBLIC flare_orchestrator flare_policy flare_arbiter)

add_library(flare_orchestrator_grpc STATIC services/orchestrator/grpc_links.cc services/orchestrator/farm_setup.cc
  services/orchestrator/orch_metrics.cc services/orchestrator/orchestrator_service.cc)
target_link_libraries(flare_orchestrator_grpc PUBLIC flare_wire flare_orchestrator_local flare_proto flare_metrics flare_security gRPC::grpc++)

add_executable(flare-orchestrator services/orchestrator/main.cc)
target_link_libraries(flare-orchestrator PRIVATE flare_orchestrator_grpc flare_server_flags absl::flags
  absl::flags_parse)

list(APPEND FLARE_CLI_SOURCES cli/eval.cc)
list(APPEND FLARE_CLI_LIBS flare_orchestrator_grpc)

add_test(NAME orchestrator_e2e_py_test
  COMMAND /usr/bin/python3 -m pytest -q ${CMAKE_SOURCE_DIR}/tests/python/test_orchestrator_e2e.py
  WORKING_DIRECTORY ${CMAKE_BINARY_DIR})
set_tests_properties(orchestrator_e2e_py_test PROPERTIES ENVIRONMENT "FLARE_BIN=${CMAKE_BINARY_DIR}/bin" TIMEOUT 900)

# Developer tool: one closed-loop episode in-process, traced (see its header).
add_executable(flare_loop_probe tests/tools/loop_probe.cc)
target_link_libraries(flare_loop_probe PRIVATE flare_orchestrator_local)
add_executable(flare_handback_probe tests/tools/handback_probe.cc)
target_link_libraries(flare_handback_probe PRIVATE flare_orchestrator_local)
