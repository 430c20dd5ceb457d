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
  absl::status absl::statusor absl::str_format Threads::Threads ${OpenCV_LIBS})

flare_test(orchestrator_fsm_test flare_orchestrator)
flare_test(orchestrator_episode_test flare_orchestrator)
flare_test(orchestrator_farm_test flare_orchestrator)
