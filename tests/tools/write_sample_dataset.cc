// Writes a synthetic robomimic/MimicGen dataset for tests/python/test_dataset_h5py.py.
// Usage: flare_write_sample_dataset OUT.hdf5 [NUM_DEMOS (default 2)]
// Demo i has 10 + 3 * i steps and seed 100 + i; the file must not exist yet.
#include <cstdio>
#include <cstdlib>
#include <string>

#include "core/data/hdf5_writer.h"
#include "tests/tools/sample_episode.h"

int main(int argc, char** argv) {
  if (argc < 2 || argc > 3) {
    std::fprintf(stderr, "usage: %s OUT.hdf5 [NUM_DEMOS]\n", argv[0]);
    return 2;
  }
  const std::string path = argv[1];
  const int num_demos = argc == 3 ? std::atoi(argv[2]) : 2;
  if (num_demos < 0) {
    std::fprintf(stderr, "NUM_DEMOS must be >= 0, got %s\n", argv[2]);
    return 2;
  }
  flare::data::DatasetWriterOptions opts;
  opts.env_name = "Coffee_D0";
  opts.task_id = "coffee_d0";
  opts.env_kwargs_json = R"({"robots": ["Panda"], "control_freq": 20, "camera_heights": 24, "camera_widths": 32})";
  auto writer = flare::data::DatasetWriter::Create(path, opts);
  if (!writer.ok()) {
    std::fprintf(stderr, "%s\n", writer.status().ToString().c_str());
    return 1;
  }
  for (int i = 0; i < num_demos; ++i) {
    const absl::Status status =
        (*writer)->AppendDemo(flare::data::testing::MakeSampleEpisode(10 + 3 * i, 100 + i));
    if (!status.ok()) {
      std::fprintf(stderr, "%s\n", status.ToString().c_str());
      return 1;
    }
  }
  const absl::Status status = (*writer)->Finalize();
  if (!status.ok()) {
    std::fprintf(stderr, "%s\n", status.ToString().c_str());
    return 1;
  }
  std::printf("wrote %s: %d demos, %lld samples\n", path.c_str(), num_demos,
              static_cast<long long>((*writer)->TotalSamples()));
  return 0;
}
