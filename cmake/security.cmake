# Issue 8, security at the edges: what every service's main shares (listening with TLS / mTLS and a
# bearer-token check, message size limit, health, reflection, /metrics, graceful shutdown) and the
# clients' side (channels with TLS and the token). See services/common/server.h and security.h.
find_package(OpenSSL REQUIRED)

add_library(flare_security STATIC services/common/security.cc)
target_link_libraries(flare_security PUBLIC gRPC::grpc++ OpenSSL::Crypto absl::status absl::statusor absl::strings)

add_library(flare_server STATIC services/common/server.cc)
target_link_libraries(flare_server PUBLIC flare_security flare_metrics gRPC::grpc++_reflection)

# The common flags; only for binaries that define --port/--metrics_port/--max_message_bytes with
# FLARE_SERVER_FLAGS (services/common/server_flags.h).
add_library(flare_server_flags STATIC services/common/server_flags.cc)
target_link_libraries(flare_server_flags PUBLIC flare_server absl::flags)

# Real gRPC on loopback: token, TLS, mTLS, start-up refusals (certificates made by openssl at test time).
flare_test(server_security_test flare_server flare_proto)

# flare-sim with a token, from the Python client: a wrong token raises flare_client.errors.Unauthenticated.
add_test(NAME security_py_test
  COMMAND /usr/bin/python3 -m pytest -q -p no:cacheprovider ${CMAKE_SOURCE_DIR}/tests/python/test_security.py
  WORKING_DIRECTORY ${CMAKE_BINARY_DIR})
set_tests_properties(security_py_test PROPERTIES
  ENVIRONMENT "FLARE_BIN=${CMAKE_BINARY_DIR}/bin;FLARE_CLIENT_GEN_DIR=${CMAKE_BINARY_DIR}/python_gen")
