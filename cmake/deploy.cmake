# Issue 8: deployment (docker compose, Prometheus, Grafana, Kubernetes) and the Python client.
# flare-health: the images' gRPC health probe (links gRPC and flare_security only).
add_executable(flare-health deploy/health/flare_health.cc)
target_link_libraries(flare-health PRIVATE flare_security)

# Python stubs for clients/python (flare_client), generated from proto/ at build time, never committed.
set(FLARE_PY_GEN ${CMAKE_BINARY_DIR}/python_gen)
set(FLARE_PY_PROTOS "")
foreach(p ${FLARE_PROTOS})
  list(APPEND FLARE_PY_PROTOS ${CMAKE_SOURCE_DIR}/proto/flare/v1/${p}.proto)
endforeach()
add_custom_command(
  OUTPUT ${FLARE_PY_GEN}/flare/v1/orchestrator_pb2_grpc.py
  COMMAND /usr/bin/python3 ${CMAKE_SOURCE_DIR}/clients/python/flare_client/generate.py --out ${FLARE_PY_GEN}
  DEPENDS ${FLARE_PY_PROTOS} ${CMAKE_SOURCE_DIR}/clients/python/flare_client/generate.py
  COMMENT "Python gRPC stubs for flare_client")
add_custom_target(flare_python_stubs ALL DEPENDS ${FLARE_PY_GEN}/flare/v1/orchestrator_pb2_grpc.py)

# Prometheus configuration and rules (Debian's promtool), alert logic unit-tested.
add_test(NAME deploy_promtool_config_test
  COMMAND promtool check config ${CMAKE_SOURCE_DIR}/deploy/prometheus/prometheus.yml
          ${CMAKE_SOURCE_DIR}/deploy/prometheus/prometheus-k8s.yml)
add_test(NAME deploy_promtool_rules_test
  COMMAND promtool check rules ${CMAKE_SOURCE_DIR}/deploy/prometheus/rules/recording.yml
          ${CMAKE_SOURCE_DIR}/deploy/prometheus/rules/alerts.yml)
add_test(NAME deploy_promtool_unit_test
  COMMAND promtool test rules ${CMAKE_SOURCE_DIR}/deploy/prometheus/tests/rules_test.yml)

# The compose file, the images, the local topology with a real Prometheus, the dashboard's queries,
# the k8s manifests, the Python client and its notebook: one pytest session (the farm starts once).
add_test(NAME deploy_py_test
  COMMAND /usr/bin/python3 -m pytest -q -p no:cacheprovider ${CMAKE_SOURCE_DIR}/tests/deploy
  WORKING_DIRECTORY ${CMAKE_BINARY_DIR})
set_tests_properties(deploy_py_test PROPERTIES TIMEOUT 600
  ENVIRONMENT "FLARE_BIN=${CMAKE_BINARY_DIR}/bin;FLARE_CLIENT_GEN_DIR=${FLARE_PY_GEN}")

# kubectl's own rendering of the Kustomize overlay, where kubectl is installed (it is not in the install
# script: the Python check in tests/deploy/test_deploy_k8s.py covers the manifests either way).
find_program(FLARE_KUBECTL kubectl)
if(FLARE_KUBECTL)
  add_test(NAME deploy_k8s_kustomize_test COMMAND ${FLARE_KUBECTL} kustomize ${CMAKE_SOURCE_DIR}/deploy/k8s)
else()
  message(STATUS "kubectl not found: deploy_k8s_kustomize_test not registered (the Python manifest check runs)")
endif()
