# Policy: safetensors and PEFT adapter I/O (no torch), the libtorch model, trainer and in-process
# runner, the flare-policy gRPC service, and the train / rollout CLI commands.

add_library(flare_policy_io STATIC core/policy/safetensors.cc core/policy/adapter.cc)
target_link_libraries(flare_policy_io PUBLIC flare_common absl::status absl::statusor absl::strings nlohmann_json::nlohmann_json)

flare_test(policy_safetensors_test flare_policy_io)
flare_test(policy_adapter_test flare_policy_io)
add_executable(flare_adapter_inspect tests/tools/adapter_inspect.cc)
target_link_libraries(flare_adapter_inspect PRIVATE flare_policy_io)
add_test(NAME policy_peft_py_test
  COMMAND /usr/bin/python3 -m pytest -q ${CMAKE_SOURCE_DIR}/tests/python/test_policy_peft.py
  WORKING_DIRECTORY ${CMAKE_BINARY_DIR})
set_tests_properties(policy_peft_py_test PROPERTIES ENVIRONMENT "FLARE_BIN=${CMAKE_BINARY_DIR}/bin")

# The libtorch part. Only vla_net.cc, policy.cc, trainer.cc and torchscript_model.cc include torch
# headers; the public headers (policy.h, trainer.h, runner.h, batcher.h, features.h) do not.
find_package(Torch REQUIRED)
add_library(flare_policy STATIC core/policy/features.cc core/policy/vla_net.cc core/policy/policy.cc
  core/policy/batcher.cc core/policy/trainer.cc core/policy/runner.cc core/policy/torchscript_model.cc
  core/policy/rgb_obs.cc)
target_link_libraries(flare_policy PUBLIC flare_policy_io flare_data flare_common ${TORCH_LIBRARIES}
  absl::synchronization absl::str_format)

list(APPEND FLARE_CLI_SOURCES cli/train.cc cli/rollout.cc)
list(APPEND FLARE_CLI_LIBS flare_policy)

flare_test(policy_features_test flare_policy)
flare_test(policy_lora_test flare_policy)
flare_test(policy_runtime_test flare_policy)
flare_test(policy_torchscript_test flare_policy)
flare_test(policy_rgb_test flare_policy)
flare_test(shipped_models_test flare_policy)

# flare-policy: the thin gRPC front end and its binary.
add_library(flare_policy_service STATIC services/policy/policy_service.cc)
target_link_libraries(flare_policy_service PUBLIC flare_wire flare_policy flare_proto flare_metrics gRPC::grpc++_reflection)
add_executable(flare-policy services/policy/main.cc)
target_link_libraries(flare-policy PRIVATE flare_policy_service flare_server_flags absl::flags absl::flags_parse)
flare_test(policy_service_test flare_policy_service)
add_executable(flare_policy_bench services/policy/policy_bench.cc)
target_link_libraries(flare_policy_bench PRIVATE flare_policy_service absl::flags absl::flags_parse)
# The benchmark runs on each shipped model set (a model whose observation the bench's sample request
# lacks fails it, rather than timing an error path); tiny sizes, the figures are not checked.
foreach(set vla_lowdim vla_lowdim_pod)
  add_test(NAME policy_bench_${set}_test
    COMMAND $<TARGET_FILE:flare_policy_bench> --model ${CMAKE_SOURCE_DIR}/models/${set} --requests 20 --seconds 0.2)
  set_tests_properties(policy_bench_${set}_test PROPERTIES PASS_REGULAR_EXPRESSION "throughput ratio 4 adapters / 1 adapter")
endforeach()
add_test(NAME policy_server_py_test
  COMMAND /usr/bin/python3 -m pytest -q ${CMAKE_SOURCE_DIR}/tests/python/test_policy_server.py
  WORKING_DIRECTORY ${CMAKE_BINARY_DIR})
set_tests_properties(policy_server_py_test PROPERTIES ENVIRONMENT "FLARE_BIN=${CMAKE_BINARY_DIR}/bin")
add_executable(flare_policy_probe tests/tools/policy_probe.cc)
target_link_libraries(flare_policy_probe PRIVATE flare_policy)
