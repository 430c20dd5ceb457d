cmake_minimum_required(VERSION 3.22)
project(flare LANGUAGES C CXX)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_POSITION_INDEPENDENT_CODE ON)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE RelWithDebInfo)
endif()
set(CMAKE_CXX_FLAGS_RELWITHDEBINFO "-O2 -g1")
set(CMAKE_RUNTIME_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/bin)

find_program(CCACHE_PROGRAM ccache)
if(CCACHE_PROGRAM)
  # Paths under the checkout are hashed relative to it, so a fresh clone elsewhere (CI) hits the cache.
  set(FLARE_CCACHE ${CMAKE_COMMAND} -E env CCACHE_BASEDIR=${CMAKE_SOURCE_DIR} CCACHE_NOHASHDIR=1 ${CCACHE_PROGRAM})
  set(CMAKE_CXX_COMPILER_LAUNCHER ${FLARE_CCACHE})
  set(CMAKE_C_COMPILER_LAUNCHER ${FLARE_CCACHE})
endif()

find_package(Threads REQUIRED)
find_package(absl REQUIRED)
find_package(Eigen3 REQUIRED NO_MODULE)
find_package(mujoco REQUIRED)
find_package(nlohmann_json REQUIRED)
find_package(PkgConfig REQUIRED)
# Headless GL: OSMesa on CPU machines (default), EGL where a GPU exists (-DFLARE_GL=egl).
set(FLARE_GL osmesa CACHE STRING "GL context for offscreen rendering: osmesa or egl")
if(FLARE_GL STREQUAL "egl")
  pkg_check_modules(FLARE_GL_LIB REQUIRED IMPORTED_TARGET egl)
else()
  pkg_check_modules(FLARE_GL_LIB REQUIRED IMPORTED_TARGET osmesa)
endif()
pkg_check_modules(HDF5 REQUIRED IMPORTED_TARGET hdf5-serial)
pkg_check_modules(PROTOBUF REQUIRED IMPORTED_TARGET protobuf)
find_package(Protobuf REQUIRED)  # defines protobuf::libprotobuf, which gRPC's targets link to
find_package(gRPC REQUIRED)
find_package(prometheus-cpp REQUIRED)
find_package(OpenCV REQUIRED COMPONENTS core imgproc videoio imgcodecs)
find_package(GTest REQUIRED)

include_directories(${CMAKE_SOURCE_DIR} ${CMAKE_BINARY_DIR}/gen)

# ---- proto: generated C++ for the wire contract --------------------------------------------
set(FLARE_PROTOS common sim policy arbiter orchestrator)
set(PROTO_SRCS "")
foreach(p ${FLARE_PROTOS})
  set(src ${CMAKE_SOURCE_DIR}/proto/flare/v1/${p}.proto)
  set(out ${CMAKE_BINARY_DIR}/gen/flare/v1)
  add_custom_command(
    OUTPUT ${out}/${p}.pb.cc ${out}/${p}.pb.h ${out}/${p}.grpc.pb.cc ${out}/${p}.grpc.pb.h
    COMMAND ${CMAKE_COMMAND} -E make_directory ${CMAKE_BINARY_DIR}/gen
    COMMAND protoc -I ${CMAKE_SOURCE_DIR}/proto --cpp_out=${CMAKE_BINARY_DIR}/gen
            --grpc_out=${CMAKE_BINARY_DIR}/gen --plugin=protoc-gen-grpc=/usr/bin/grpc_cpp_plugin ${src}
    DEPENDS ${src})
  list(APPEND PROTO_SRCS ${out}/${p}.pb.cc ${out}/${p}.grpc.pb.cc)
endforeach()
add_library(flare_proto STATIC ${PROTO_SRCS})
target_link_libraries(flare_proto PUBLIC gRPC::grpc++ PkgConfig::PROTOBUF)

# ---- core libraries (no gRPC) ------------------------------------------------------------
add_library(flare_common STATIC core/common/pose.cc core/common/stats.cc core/common/paths.cc core/common/file_io.cc
  core/common/json_lines.cc)
set_source_files_properties(core/common/paths.cc PROPERTIES COMPILE_DEFINITIONS FLARE_SOURCE_DIR="${CMAKE_SOURCE_DIR}")
target_link_libraries(flare_common PUBLIC Eigen3::Eigen absl::status absl::statusor absl::strings nlohmann_json::nlohmann_json)

add_library(flare_sim STATIC
  core/sim/task_spec.cc
  core/sim/model_builder.cc
  core/sim/osc.cc
  core/sim/task_logic.cc
  core/sim/renderer.cc
  core/sim/env.cc
  core/sim/expert.cc
  core/sim/expert_stack.cc
  core/sim/expert_coffee.cc
  core/sim/expert_threading.cc
  core/sim/expert_assembly.cc
  core/sim/stall_kick.cc)
if(FLARE_GL STREQUAL "egl")
  set_source_files_properties(core/sim/renderer.cc PROPERTIES COMPILE_DEFINITIONS FLARE_GL_EGL)
endif()
target_link_libraries(flare_sim PUBLIC flare_common mujoco::mujoco PkgConfig::FLARE_GL_LIB nlohmann_json::nlohmann_json
  absl::str_format absl::random_random)

add_library(flare_data STATIC
  core/data/hdf5_writer.cc
  core/data/video_writer.cc)
target_link_libraries(flare_data PUBLIC flare_sim PkgConfig::HDF5 ${OpenCV_LIBS} nlohmann_json::nlohmann_json)

# ---- services (thin gRPC front ends) -------------------------------------------------------
add_library(flare_metrics STATIC services/common/metrics.cc)
target_link_libraries(flare_metrics PUBLIC prometheus-cpp::pull prometheus-cpp::core absl::status absl::statusor absl::strings)

# The core <-> wire mappings every service shares (statuses, fault kinds).
add_library(flare_wire STATIC services/common/status_map.cc services/common/fault_proto.cc services/common/pose_proto.cc)
target_link_libraries(flare_wire PUBLIC flare_proto flare_common absl::status absl::statusor absl::strings)

add_library(flare_sim_service STATIC services/sim/sim_service.cc)
target_link_libraries(flare_sim_service PUBLIC flare_wire flare_sim flare_proto flare_metrics gRPC::grpc++_reflection
  absl::synchronization absl::random_random absl::str_format absl::cleanup)

add_executable(flare-sim services/sim/main.cc)
target_link_libraries(flare-sim PRIVATE flare_sim_service flare_server_flags absl::flags absl::flags_parse)

enable_testing()
include(GoogleTest)
function(flare_test name)
  add_executable(${name} tests/${name}.cc)
  target_link_libraries(${name} PRIVATE ${ARGN} GTest::gtest_main GTest::gmock)
  gtest_discover_tests(${name} DISCOVERY_TIMEOUT 60 PROPERTIES TIMEOUT 900)
endfunction()

# ---- later subsystems: one cmake/<name>.cmake each, which may append to FLARE_CLI_SOURCES/LIBS --
set(FLARE_CLI_SOURCES cli/main.cc cli/demos.cc cli/bench.cc cli/bench_grpc.cc)
set(FLARE_CLI_LIBS flare_sim flare_data flare_sim_service)
foreach(m security augment policy arbiter orchestrator deploy reset pipeline)
  if(EXISTS ${CMAKE_SOURCE_DIR}/cmake/${m}.cmake)
    include(${CMAKE_SOURCE_DIR}/cmake/${m}.cmake)
  endif()
endforeach()

# ---- CLI ---------------------------------------------------------------------------------
add_executable(flare ${FLARE_CLI_SOURCES})
target_link_libraries(flare PRIVATE ${FLARE_CLI_LIBS})
# Developer tool for tuning the scripted experts (see its header).
add_executable(flare_expert_probe tests/tools/expert_probe.cc)
target_link_libraries(flare_expert_probe PRIVATE flare_sim)

# ---- tests -------------------------------------------------------------------------------
flare_test(pose_test flare_common)
flare_test(json_lines_test flare_common)
flare_test(task_spec_test flare_sim)
flare_test(env_test flare_sim)
flare_test(task_logic_test flare_sim)
flare_test(expert_test flare_sim)
flare_test(dataset_test flare_data)
# Writes a synthetic 2-demo dataset for dataset_h5py_test (found through FLARE_BIN).
add_executable(flare_write_sample_dataset tests/tools/write_sample_dataset.cc)
target_link_libraries(flare_write_sample_dataset PRIVATE flare_data)
flare_test(sim_service_test flare_sim_service)
flare_test(metrics_test flare_metrics)
flare_test(status_map_test flare_sim_service)
add_test(NAME dataset_h5py_test
  COMMAND /usr/bin/python3 -m pytest -q ${CMAKE_SOURCE_DIR}/tests/python/test_dataset_h5py.py
  WORKING_DIRECTORY ${CMAKE_BINARY_DIR})
set_tests_properties(dataset_h5py_test PROPERTIES ENVIRONMENT "FLARE_BIN=${CMAKE_BINARY_DIR}/bin")

# The CLI end to end: record real expert demos (and a video), then check them with h5py.
add_test(NAME flare_demos_cli_test
  COMMAND ${CMAKE_COMMAND} -E env FLARE_BIN=${CMAKE_BINARY_DIR}/bin
          bash ${CMAKE_SOURCE_DIR}/tests/cli/demos_cli_test.sh ${CMAKE_BINARY_DIR}/cli_test_out)
add_test(NAME sim_server_py_test
  COMMAND /usr/bin/python3 -m pytest -q ${CMAKE_SOURCE_DIR}/tests/python/test_sim_server.py
  WORKING_DIRECTORY ${CMAKE_BINARY_DIR})
set_tests_properties(sim_server_py_test PROPERTIES ENVIRONMENT "FLARE_BIN=${CMAKE_BINARY_DIR}/bin")
