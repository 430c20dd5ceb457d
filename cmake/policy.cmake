# Policy: safetensors and PEFT adapter I/O (no torch), the libtorch model, trainer and in-process
# runner, the flare-policy gRPC service, and the train / rollout CLI commands.

add_library(flare_policy_io STATIC core/policy/safetensors.cc core/policy/adapter.cc)
target_link_libraries(flare_policy_io PUBLIC absl::status absl::statusor absl::strings nlohmann_json::nlohmann_json)

flare_test(policy_safetensors_test flare_policy_io)
flare_test(policy_adapter_test flare_policy_io)
add_test(NAME policy_peft_py_test
  COMMAND /usr/bin/python3 -m pytest -q ${CMAKE_SOURCE_DIR}/tests/python/test_policy_peft.py
  WORKING_DIRECTORY ${CMAKE_BINARY_DIR})
set_tests_properties(policy_peft_py_test PROPERTIES ENVIRONMENT "FLARE_BIN=${CMAKE_BINARY_DIR}/bin")
add_executable(flare_adapter_inspect tests/tools/adapter_inspect.cc)
target_link_libraries(flare_adapter_inspect PRIVATE flare_policy_io)
