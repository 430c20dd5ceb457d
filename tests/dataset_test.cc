// DatasetWriter / DatasetReader round trips and failure modes, and the mp4 VideoWriter.
#include <hdf5.h>
#include <unistd.h>

#include <cstdio>
#include <filesystem>
#include <fstream>
#include <string>
#include <vector>

#include <opencv2/videoio.hpp>

#include "absl/status/status.h"
#include "absl/strings/str_cat.h"
#include "core/data/hdf5_writer.h"
#include "core/data/video_writer.h"
#include "gmock/gmock.h"
#include "gtest/gtest.h"
#include "tests/tools/sample_episode.h"
#include "tests/test_images.h"

namespace flare::data {
namespace {

namespace fs = std::filesystem;
using ::testing::ElementsAre;
using ::testing::HasSubstr;
using testing::MakeSampleEpisode;

// A fresh directory per test, removed afterwards.
class DatasetTest : public ::testing::Test {
 protected:
  void SetUp() override {
    const auto* info = ::testing::UnitTest::GetInstance()->current_test_info();
    dir_ = fs::temp_directory_path() / absl::StrCat("flare_dataset_test_", ::getpid(), "_", info->name());
    fs::remove_all(dir_);
    fs::create_directories(dir_);
  }
  void TearDown() override { fs::remove_all(dir_); }
  std::string Path(const std::string& name) const { return (dir_ / name).string(); }

  static DatasetWriterOptions Options() {
    DatasetWriterOptions opts;
    opts.env_name = "Coffee_D0";
    opts.task_id = "coffee_d0";
    opts.env_kwargs_json = R"({"robots": ["Panda"], "control_freq": 20})";
    return opts;
  }

  // Writes `records` to `path` and finalizes.
  static void WriteDataset(const std::string& path, const std::vector<EpisodeRecord>& records,
                           DatasetWriterOptions opts = Options()) {
    auto writer = DatasetWriter::Create(path, opts);
    ASSERT_TRUE(writer.ok()) << writer.status();
    for (const EpisodeRecord& r : records) ASSERT_TRUE((*writer)->AppendDemo(r).ok());
    ASSERT_TRUE((*writer)->Finalize().ok());
  }

  fs::path dir_;
};

void ExpectPosesEqual(const std::vector<Pose>& actual, const std::vector<Pose>& expected, const std::string& what) {
  ASSERT_EQ(actual.size(), expected.size()) << what;
  for (size_t t = 0; t < actual.size(); ++t) {
    EXPECT_EQ(actual[t].p, expected[t].p) << what << "[" << t << "]";
    // Through a rotation matrix and back: equal up to rounding.
    EXPECT_TRUE(actual[t].q.coeffs().isApprox(expected[t].q.coeffs(), 1e-12))
        << what << "[" << t << "]: " << actual[t].q.coeffs().transpose() << " vs "
        << expected[t].q.coeffs().transpose();
  }
}

void ExpectRecordsEqual(const EpisodeRecord& actual, const EpisodeRecord& expected) {
  EXPECT_EQ(actual.model_xml, expected.model_xml);
  EXPECT_EQ(actual.success, expected.success);
  EXPECT_EQ(actual.actions, expected.actions);
  EXPECT_EQ(actual.states, expected.states);
  EXPECT_EQ(actual.rewards, expected.rewards);
  EXPECT_EQ(actual.dones, expected.dones);
  ASSERT_EQ(actual.observations.size(), expected.observations.size());
  for (size_t t = 0; t < actual.observations.size(); ++t) {
    const sim::Observation& a = actual.observations[t];
    const sim::Observation& e = expected.observations[t];
    EXPECT_EQ(a.step, e.step) << t;
    EXPECT_DOUBLE_EQ(a.time_s, e.time_s) << t;
    EXPECT_EQ(a.low_dim, e.low_dim) << "observations[" << t << "]";
    ASSERT_EQ(a.images.size(), e.images.size()) << t;
    for (const auto& [key, image] : e.images) {
      ASSERT_EQ(a.images.count(key), 1u) << key;
      EXPECT_EQ(a.images.at(key).width_px, image.width_px);
      EXPECT_EQ(a.images.at(key).height_px, image.height_px);
      EXPECT_TRUE(a.images.at(key).rgb == image.rgb) << "observations[" << t << "].images[" << key << "]";
    }
  }
  ExpectPosesEqual(actual.eef_pose_W, expected.eef_pose_W, "eef_pose_W");
  ExpectPosesEqual(actual.target_pose_W, expected.target_pose_W, "target_pose_W");
  EXPECT_EQ(actual.gripper_action, expected.gripper_action);
  ASSERT_EQ(actual.object_poses_W.size(), expected.object_poses_W.size());
  for (const auto& [obj, poses] : expected.object_poses_W) {
    ASSERT_EQ(actual.object_poses_W.count(obj), 1u) << obj;
    ExpectPosesEqual(actual.object_poses_W.at(obj), poses, "object_poses_W[" + obj + "]");
  }
  EXPECT_EQ(actual.subtask_term_signals, expected.subtask_term_signals);
  EXPECT_EQ(actual.segment_kind, expected.segment_kind);
  EXPECT_EQ(actual.train_mask, expected.train_mask);
  EXPECT_EQ(actual.src_demo_inds, expected.src_demo_inds);
  EXPECT_EQ(actual.src_demo_labels, expected.src_demo_labels);
}

TEST_F(DatasetTest, RoundTripsThreeDemosExactly) {
  const std::string path = Path("demos.hdf5");
  std::vector<EpisodeRecord> records = {MakeSampleEpisode(7, 1), MakeSampleEpisode(12, 2), MakeSampleEpisode(5, 3)};
  records[1].success = false;
  records[2].src_demo_inds.clear();
  records[2].src_demo_labels.clear();
  DatasetWriterOptions opts = Options();
  opts.image_chunk_frames = 4;  // exercises partial last chunks on write and read
  WriteDataset(path, records, opts);

  auto reader = DatasetReader::Open(path);
  ASSERT_TRUE(reader.ok()) << reader.status();
  EXPECT_EQ((*reader)->NumDemos(), 3);
  EXPECT_THAT((*reader)->DemoNames(), ElementsAre("demo_0", "demo_1", "demo_2"));
  EXPECT_EQ((*reader)->TotalSamples(), 7 + 12 + 5);
  EXPECT_EQ((*reader)->EnvArgs().env_name, "Coffee_D0");
  EXPECT_EQ((*reader)->EnvArgs().type, 1);
  EXPECT_EQ((*reader)->EnvArgs().env_kwargs_json, R"({"control_freq":20,"robots":["Panda"]})");
  EXPECT_EQ((*reader)->TaskId(), "coffee_d0");
  for (int i = 0; i < 3; ++i) {
    SCOPED_TRACE(i);
    const std::string name = "demo_" + std::to_string(i);
    auto has_datagen = (*reader)->HasDatagenInfo(name);
    ASSERT_TRUE(has_datagen.ok());
    EXPECT_TRUE(*has_datagen);
    auto record = (*reader)->ReadDemo(name);
    ASSERT_TRUE(record.ok()) << record.status();
    ExpectRecordsEqual(*record, records[i]);
  }
  auto train = (*reader)->Mask("train");
  ASSERT_TRUE(train.ok()) << train.status();
  EXPECT_THAT(*train, ElementsAre("demo_0", "demo_1", "demo_2"));
  auto valid = (*reader)->Mask("valid");
  ASSERT_TRUE(valid.ok()) << valid.status();
  EXPECT_TRUE(valid->empty());
  EXPECT_EQ((*reader)->ReadDemo("demo_3").status().code(), absl::StatusCode::kNotFound);
  EXPECT_EQ((*reader)->Mask("test").status().code(), absl::StatusCode::kNotFound);
}

TEST_F(DatasetTest, SortsDemosNumericallyAndSplitsEveryTenthToValid) {
  const std::string path = Path("many.hdf5");
  DatasetWriterOptions opts = Options();
  opts.store_images = false;
  std::vector<EpisodeRecord> records;
  for (int i = 0; i < 12; ++i) records.push_back(MakeSampleEpisode(2, 10 + i));
  WriteDataset(path, records, opts);

  auto reader = DatasetReader::Open(path);
  ASSERT_TRUE(reader.ok()) << reader.status();
  std::vector<std::string> expected;
  for (int i = 0; i < 12; ++i) expected.push_back("demo_" + std::to_string(i));
  EXPECT_EQ((*reader)->DemoNames(), expected);
  auto valid = (*reader)->Mask("valid");
  ASSERT_TRUE(valid.ok());
  EXPECT_THAT(*valid, ElementsAre("demo_9"));
  auto train = (*reader)->Mask("train");
  ASSERT_TRUE(train.ok());
  EXPECT_EQ(train->size(), 11u);
  // Without images stored, none come back.
  auto record = (*reader)->ReadDemo("demo_10");
  ASSERT_TRUE(record.ok()) << record.status();
  EXPECT_TRUE(record->observations[0].images.empty());
  EXPECT_EQ(record->observations[0].low_dim, records[10].observations[0].low_dim);
}

TEST_F(DatasetTest, EmptyLabelsAreWrittenAsTaskAndTrain) {
  const std::string path = Path("labels.hdf5");
  EpisodeRecord r = MakeSampleEpisode(4, 5);
  r.segment_kind.clear();
  r.train_mask.clear();
  WriteDataset(path, {r});
  auto reader = DatasetReader::Open(path);
  ASSERT_TRUE(reader.ok()) << reader.status();
  auto record = (*reader)->ReadDemo("demo_0");
  ASSERT_TRUE(record.ok()) << record.status();
  EXPECT_EQ(record->segment_kind, std::vector<int>(4, 0));
  EXPECT_EQ(record->train_mask, std::vector<int>(4, 1));
}

TEST_F(DatasetTest, DemoWithoutDatagenInfoHasNone) {
  const std::string path = Path("plain.hdf5");
  EpisodeRecord r = MakeSampleEpisode(3, 6);
  r.eef_pose_W.clear();
  r.target_pose_W.clear();
  r.gripper_action.clear();
  r.object_poses_W.clear();
  r.subtask_term_signals.clear();
  WriteDataset(path, {r});
  auto reader = DatasetReader::Open(path);
  ASSERT_TRUE(reader.ok()) << reader.status();
  auto has = (*reader)->HasDatagenInfo("demo_0");
  ASSERT_TRUE(has.ok());
  EXPECT_FALSE(*has);
  EXPECT_EQ((*reader)->HasDatagenInfo("demo_7").status().code(), absl::StatusCode::kNotFound);
  auto record = (*reader)->ReadDemo("demo_0");
  ASSERT_TRUE(record.ok()) << record.status();
  ExpectRecordsEqual(*record, r);
}

TEST_F(DatasetTest, RefusesExistingPathWithoutOverwrite) {
  const std::string path = Path("exists.hdf5");
  WriteDataset(path, {MakeSampleEpisode(3, 1)});
  auto refused = DatasetWriter::Create(path, Options());
  ASSERT_EQ(refused.status().code(), absl::StatusCode::kAlreadyExists);
  EXPECT_THAT(refused.status().message(), HasSubstr(path));

  // With overwrite the old file stays intact until Finalize replaces it.
  DatasetWriterOptions opts = Options();
  opts.overwrite = true;
  auto writer = DatasetWriter::Create(path, opts);
  ASSERT_TRUE(writer.ok()) << writer.status();
  ASSERT_TRUE((*writer)->AppendDemo(MakeSampleEpisode(4, 2)).ok());
  ASSERT_TRUE((*writer)->AppendDemo(MakeSampleEpisode(4, 3)).ok());
  {
    auto old_reader = DatasetReader::Open(path);
    ASSERT_TRUE(old_reader.ok()) << old_reader.status();
    EXPECT_EQ((*old_reader)->NumDemos(), 1);
  }
  ASSERT_TRUE((*writer)->Finalize().ok());
  auto reader = DatasetReader::Open(path);
  ASSERT_TRUE(reader.ok()) << reader.status();
  EXPECT_EQ((*reader)->NumDemos(), 2);
  EXPECT_FALSE(fs::exists((*writer)->temp_path()));
}

TEST_F(DatasetTest, DestroyingWithoutFinalizeLeavesNoFile) {
  const std::string path = Path("abandoned.hdf5");
  std::string temp_path;
  {
    auto writer = DatasetWriter::Create(path, Options());
    ASSERT_TRUE(writer.ok()) << writer.status();
    temp_path = (*writer)->temp_path();
    EXPECT_EQ(temp_path, path + ".tmp-" + std::to_string(::getpid()));
    ASSERT_TRUE((*writer)->AppendDemo(MakeSampleEpisode(3, 1)).ok());
    EXPECT_TRUE(fs::exists(temp_path));
    EXPECT_FALSE(fs::exists(path));
  }
  EXPECT_FALSE(fs::exists(path));
  EXPECT_FALSE(fs::exists(temp_path));
  EXPECT_TRUE(fs::is_empty(dir_));
}

TEST_F(DatasetTest, FinalizeTwiceAndAppendAfterFinalizeFailPrecondition) {
  auto writer = DatasetWriter::Create(Path("twice.hdf5"), Options());
  ASSERT_TRUE(writer.ok());
  ASSERT_TRUE((*writer)->AppendDemo(MakeSampleEpisode(2, 1)).ok());
  ASSERT_TRUE((*writer)->Finalize().ok());
  EXPECT_EQ((*writer)->Finalize().code(), absl::StatusCode::kFailedPrecondition);
  EXPECT_EQ((*writer)->AppendDemo(MakeSampleEpisode(2, 1)).code(), absl::StatusCode::kFailedPrecondition);
}

TEST_F(DatasetTest, CreateRejectsMissingDirectoryAndBadKwargs) {
  auto missing_dir = DatasetWriter::Create(Path("no/such/dir/x.hdf5"), Options());
  EXPECT_EQ(missing_dir.status().code(), absl::StatusCode::kNotFound);
  EXPECT_THAT(missing_dir.status().message(), HasSubstr("no/such/dir"));
  DatasetWriterOptions opts = Options();
  opts.env_kwargs_json = "[1, 2";
  auto bad_json = DatasetWriter::Create(Path("x.hdf5"), opts);
  EXPECT_EQ(bad_json.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(bad_json.status().message(), HasSubstr("env_kwargs_json"));
}

TEST_F(DatasetTest, MismatchedLengthsAreInvalidArgumentNamingTheField) {
  const std::string path = Path("bad.hdf5");
  auto writer = DatasetWriter::Create(path, Options());
  ASSERT_TRUE(writer.ok());

  EpisodeRecord short_rewards = MakeSampleEpisode(6, 1);
  short_rewards.rewards.pop_back();
  absl::Status status = (*writer)->AppendDemo(short_rewards);
  EXPECT_EQ(status.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(status.message(), HasSubstr("rewards has 5 entries, expected 6"));

  EpisodeRecord missing_obs = MakeSampleEpisode(6, 1);
  missing_obs.observations.pop_back();
  status = (*writer)->AppendDemo(missing_obs);
  EXPECT_EQ(status.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(status.message(), HasSubstr("observations has 6 entries, expected N + 1 = 7"));

  EpisodeRecord wrong_dim = MakeSampleEpisode(6, 1);
  wrong_dim.observations[3].low_dim["robot0_eef_pos"].pop_back();
  status = (*writer)->AppendDemo(wrong_dim);
  EXPECT_EQ(status.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(status.message(), HasSubstr("observations[3].low_dim['robot0_eef_pos'] has 2 values, expected 3"));

  EpisodeRecord wrong_image = MakeSampleEpisode(6, 1);
  wrong_image.observations[2].images["agentview_image"].rgb.resize(10);
  status = (*writer)->AppendDemo(wrong_image);
  EXPECT_EQ(status.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(status.message(), HasSubstr("observations[2].images['agentview_image'].rgb has 10 bytes"));

  EpisodeRecord short_object = MakeSampleEpisode(6, 1);
  short_object.object_poses_W["mug"].pop_back();
  status = (*writer)->AppendDemo(short_object);
  EXPECT_EQ(status.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(status.message(), HasSubstr("object_poses_W['mug'] has 5 entries"));

  EpisodeRecord ragged_states = MakeSampleEpisode(6, 1);
  ragged_states.states[4].push_back(0.0);
  status = (*writer)->AppendDemo(ragged_states);
  EXPECT_EQ(status.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(status.message(), HasSubstr("states[4] has 20 values, expected 19"));

  EpisodeRecord bad_kind = MakeSampleEpisode(6, 1);
  bad_kind.segment_kind[1] = 7;
  status = (*writer)->AppendDemo(bad_kind);
  EXPECT_EQ(status.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(status.message(), HasSubstr("segment_kind[1] = 7"));

  // Validation failures write nothing, so the writer stays usable.
  ASSERT_TRUE((*writer)->AppendDemo(MakeSampleEpisode(6, 1)).ok());
  ASSERT_TRUE((*writer)->Finalize().ok());
  auto reader = DatasetReader::Open(path);
  ASSERT_TRUE(reader.ok()) << reader.status();
  EXPECT_THAT((*reader)->DemoNames(), ElementsAre("demo_0"));
}

TEST_F(DatasetTest, OpeningMissingFileIsNotFound) {
  auto reader = DatasetReader::Open(Path("nope.hdf5"));
  EXPECT_EQ(reader.status().code(), absl::StatusCode::kNotFound);
  EXPECT_THAT(reader.status().message(), HasSubstr("nope.hdf5"));
}

TEST_F(DatasetTest, OpeningNonHdf5FileIsInvalidArgument) {
  const std::string path = Path("text.hdf5");
  std::ofstream(path) << "this is not an HDF5 file\n";
  auto reader = DatasetReader::Open(path);
  EXPECT_EQ(reader.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(reader.status().message(), HasSubstr("is not an HDF5 file"));
}

TEST_F(DatasetTest, OpeningTruncatedFileIsDataLoss) {
  const std::string path = Path("full.hdf5");
  WriteDataset(path, {MakeSampleEpisode(8, 1), MakeSampleEpisode(8, 2)});
  const std::string truncated = Path("truncated.hdf5");
  fs::copy_file(path, truncated);
  fs::resize_file(truncated, fs::file_size(path) / 2);
  auto reader = DatasetReader::Open(truncated);
  EXPECT_EQ(reader.status().code(), absl::StatusCode::kDataLoss);
  EXPECT_THAT(reader.status().message(), HasSubstr("truncated"));
  EXPECT_THAT(reader.status().message(), HasSubstr(truncated));
}

TEST_F(DatasetTest, OpeningFileWithoutDataGroupIsInvalidArgument) {
  const std::string path = Path("empty.hdf5");
  const hid_t file = H5Fcreate(path.c_str(), H5F_ACC_TRUNC, H5P_DEFAULT, H5P_DEFAULT);
  ASSERT_GE(file, 0);
  H5Fclose(file);
  auto reader = DatasetReader::Open(path);
  EXPECT_EQ(reader.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(reader.status().message(), HasSubstr("no 'data' group"));
}

TEST_F(DatasetTest, OpeningFileWithMissingDatasetNamesIt) {
  const std::string path = Path("missing.hdf5");
  WriteDataset(path, {MakeSampleEpisode(4, 1), MakeSampleEpisode(4, 2)});
  const hid_t file = H5Fopen(path.c_str(), H5F_ACC_RDWR, H5P_DEFAULT);
  ASSERT_GE(file, 0);
  ASSERT_GE(H5Ldelete(file, "data/demo_1/actions", H5P_DEFAULT), 0);
  ASSERT_GE(H5Ldelete(file, "data/demo_0/next_obs/object", H5P_DEFAULT), 0);
  H5Fclose(file);
  auto reader = DatasetReader::Open(path);
  EXPECT_EQ(reader.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(reader.status().message(), HasSubstr("data/demo_0/next_obs/object is missing"));
}

// ---- video ------------------------------------------------------------------------------------

using ::flare::testing::SolidImage;

TEST_F(DatasetTest, VideoWriterProducesReadableMp4) {
  const std::string path = Path("rollout.mp4");
  auto writer = VideoWriter::Create(path, 64, 48, 20.0);
  ASSERT_TRUE(writer.ok()) << writer.status();
  EXPECT_EQ((*writer)->fourcc(), "avc1");  // H.264 works with Debian's OpenCV 4.6 + FFmpeg
  for (int i = 0; i < 12; ++i) {
    const sim::Image frame = SolidImage(64, 48, static_cast<uint8_t>(20 * i), 100, 200);
    ASSERT_TRUE((*writer)->AddFrame(frame, {"step " + std::to_string(i), "retry"}).ok());
  }
  EXPECT_EQ((*writer)->AddFrame(SolidImage(32, 48, 0, 0, 0)).code(), absl::StatusCode::kInvalidArgument);
  EXPECT_FALSE(fs::exists(path));  // only the temp file until Close
  ASSERT_TRUE((*writer)->Close().ok());
  EXPECT_EQ((*writer)->Close().code(), absl::StatusCode::kFailedPrecondition);
  ASSERT_TRUE(fs::exists(path));
  EXPECT_GT(fs::file_size(path), 0u);

  cv::VideoCapture capture(path, cv::CAP_FFMPEG);
  ASSERT_TRUE(capture.isOpened());
  EXPECT_EQ(capture.get(cv::CAP_PROP_FRAME_WIDTH), 64);
  EXPECT_EQ(capture.get(cv::CAP_PROP_FRAME_HEIGHT), 48);
  int frames = 0;
  cv::Mat frame;
  while (capture.read(frame)) ++frames;
  EXPECT_EQ(frames, 12);
  // The directory holds only the finished video.
  EXPECT_EQ(std::distance(fs::directory_iterator(dir_), fs::directory_iterator{}), 1);
}

TEST_F(DatasetTest, VideoWriterWithoutCloseLeavesNoFile) {
  const std::string path = Path("abandoned.mp4");
  {
    auto writer = VideoWriter::Create(path, 32, 32, 10.0);
    ASSERT_TRUE(writer.ok()) << writer.status();
    ASSERT_TRUE((*writer)->AddFrame(SolidImage(32, 32, 1, 2, 3)).ok());
  }
  EXPECT_TRUE(fs::is_empty(dir_));
  EXPECT_EQ(VideoWriter::Create(Path("x.avi"), 32, 32, 10.0).status().code(), absl::StatusCode::kInvalidArgument);
}

TEST(TileSideBySideTest, PlacesImagesLeftAndRightAndPadsTheShorter) {
  const sim::Image left = SolidImage(4, 3, 255, 0, 0);
  const sim::Image right = SolidImage(2, 2, 0, 0, 255);
  auto tiled = TileSideBySide(left, right);
  ASSERT_TRUE(tiled.ok()) << tiled.status();
  EXPECT_EQ(tiled->width_px, 6);
  EXPECT_EQ(tiled->height_px, 3);
  auto pixel = [&](int x, int y) {
    const uint8_t* p = tiled->rgb.data() + (y * tiled->width_px + x) * 3;
    return std::vector<int>{p[0], p[1], p[2]};
  };
  EXPECT_EQ(pixel(0, 0), (std::vector<int>{255, 0, 0}));
  EXPECT_EQ(pixel(3, 2), (std::vector<int>{255, 0, 0}));
  EXPECT_EQ(pixel(4, 0), (std::vector<int>{0, 0, 255}));
  EXPECT_EQ(pixel(5, 1), (std::vector<int>{0, 0, 255}));
  EXPECT_EQ(pixel(5, 2), (std::vector<int>{0, 0, 0}));  // padding under the shorter image
  sim::Image broken = right;
  broken.rgb.pop_back();
  EXPECT_EQ(TileSideBySide(left, broken).status().code(), absl::StatusCode::kInvalidArgument);
}

}  // namespace
}  // namespace flare::data
