# Issue 3: MimicGen-style generation with perturbation & bridging (core/augment, `flare augment`).
add_library(flare_augment STATIC
  core/augment/source.cc
  core/augment/generator.cc)
target_link_libraries(flare_augment PUBLIC flare_data flare_sim flare_common absl::str_format absl::strings)

list(APPEND FLARE_CLI_SOURCES cli/augment.cc)
list(APPEND FLARE_CLI_LIBS flare_augment)

# Developer tool: why do attempts fail (see its header).
add_executable(flare_augment_probe tests/tools/augment_probe.cc)
target_link_libraries(flare_augment_probe PRIVATE flare_augment)

flare_test(augment_test flare_augment)

# `flare augment` on a MimicGen-format source written by h5py alone; output layout checked with h5py.
add_test(NAME augment_h5py_test
  COMMAND /usr/bin/python3 -m pytest -q ${CMAKE_SOURCE_DIR}/tests/python/test_augment_h5py.py
  WORKING_DIRECTORY ${CMAKE_BINARY_DIR})
set_tests_properties(augment_h5py_test PROPERTIES ENVIRONMENT "FLARE_BIN=${CMAKE_BINARY_DIR}/bin" TIMEOUT 900)
