// Contact sheets for hand labels (core/arbiter/contact_sheet.h).
#include "core/arbiter/contact_sheet.h"

#include <filesystem>

#include <gtest/gtest.h>
#include <opencv2/imgcodecs.hpp>

#include "core/arbiter/media.h"
#include "tests/test_images.h"

namespace flare::arbiter {
namespace {

using ::flare::testing::SolidImage;

// Frames at steps 0, 5, ..., 5 * (n - 1), each a 20 x 10 image whose red channel is its index.
Episode Steps(int n) {
  Episode e;
  e.episode_id = "sheet";
  for (int i = 0; i < n; ++i) {
    Frame f;
    f.step = 5 * i;
    f.images.push_back({"agentview_image", SolidImage(20, 10, static_cast<uint8_t>(i * 10), 0, 200), ""});
    e.frames.push_back(f);
  }
  return e;
}

// The red channel at the bottom-right pixel of tile k (clear of the step label).
int TileRed(const sim::Image& sheet, int k, int cols, int tile_w, int tile_h) {
  const int x = (k % cols) * (tile_w + 2) + tile_w - 1, y = (k / cols) * (tile_h + 2) + tile_h - 1;
  return sheet.rgb[3 * (static_cast<size_t>(y) * sheet.width_px + x)];
}

TEST(ContactSheetTest, TilesEveryKthFrameInStepOrderAndKeepsTheLast) {
  ContactSheetOptions o;
  o.every = 3;
  o.columns = 2;
  o.scale = 2;
  auto sheet = ContactSheet(Steps(8), o);  // frames 0, 3, 6, then the last one, 7
  ASSERT_TRUE(sheet.ok()) << sheet.status();
  EXPECT_EQ(sheet->width_px, 2 * 40 + 2);
  EXPECT_EQ(sheet->height_px, 2 * 20 + 2);
  EXPECT_EQ(TileRed(*sheet, 0, 2, 40, 20), 0);
  EXPECT_EQ(TileRed(*sheet, 1, 2, 40, 20), 30);
  EXPECT_EQ(TileRed(*sheet, 2, 2, 40, 20), 60);
  EXPECT_EQ(TileRed(*sheet, 3, 2, 40, 20), 70);
}

TEST(ContactSheetTest, KeepsOnlyTheStepRangeAndDecodesJpegFrames) {
  Episode e = Steps(10);
  for (Frame& f : e.frames) {
    auto jpeg = EncodeJpeg(f.images[0].rgb, 95);
    ASSERT_TRUE(jpeg.ok());
    f.images[0].jpeg = *jpeg;
    f.images[0].rgb = {};
  }
  ContactSheetOptions o;
  o.columns = 10;
  o.scale = 3;  // tiles large enough that the step label leaves their corner clear
  o.first_step = 10;
  o.last_step = 20;  // frames 2, 3, 4
  auto sheet = ContactSheet(e, o);
  ASSERT_TRUE(sheet.ok()) << sheet.status();
  EXPECT_EQ(sheet->width_px, 3 * 60 + 2 * 2);
  EXPECT_EQ(sheet->height_px, 30);
  EXPECT_NEAR(TileRed(*sheet, 0, 10, 60, 30), 20, 4);
  EXPECT_NEAR(TileRed(*sheet, 2, 10, 60, 30), 40, 4);
}

TEST(ContactSheetTest, AnEpisodeWithoutTheCameraInRangeIsRejectedByName) {
  ContactSheetOptions o;
  o.camera = "robot0_eye_in_hand_image";
  auto sheet = ContactSheet(Steps(3), o);
  EXPECT_EQ(sheet.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_NE(sheet.status().message().find("robot0_eye_in_hand_image"), std::string::npos) << sheet.status();
  o.camera = "agentview_image";
  o.first_step = 100;
  EXPECT_EQ(ContactSheet(Steps(3), o).status().code(), absl::StatusCode::kInvalidArgument);
}

TEST(ContactSheetTest, AFrameThatIsNotAJpegIsRejectedWithItsStep) {
  Episode e = Steps(2);
  e.frames[1].images[0].rgb = {};
  e.frames[1].images[0].jpeg = "not a jpeg";
  auto sheet = ContactSheet(e, {});
  EXPECT_EQ(sheet.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_NE(sheet.status().message().find("step 5"), std::string::npos) << sheet.status();
}

TEST(ContactSheetTest, OptionsOutOfRangeAreRejected) {
  for (auto bad : {+[](ContactSheetOptions& o) { o.every = 0; }, +[](ContactSheetOptions& o) { o.columns = 0; },
                   +[](ContactSheetOptions& o) { o.scale = 9; }, +[](ContactSheetOptions& o) { o.camera = ""; },
                   +[](ContactSheetOptions& o) {
                     o.first_step = 50;
                     o.last_step = 10;
                   }}) {
    ContactSheetOptions o;
    bad(o);
    EXPECT_EQ(ValidateContactSheetOptions(o).code(), absl::StatusCode::kInvalidArgument);
    EXPECT_EQ(ContactSheet(Steps(2), o).status().code(), absl::StatusCode::kInvalidArgument);
  }
}

TEST(ContactSheetTest, WritesAPngThatDecodesToTheSameImage) {
  const std::string path = (std::filesystem::temp_directory_path() / "flare_sheet_test.png").string();
  sim::Image im = SolidImage(7, 5, 10, 20, 30);
  im.rgb[0] = 250;  // one pixel apart, to catch a channel swap
  ASSERT_TRUE(WritePng(im, path).ok());
  cv::Mat bgr = cv::imread(path, cv::IMREAD_COLOR);
  ASSERT_EQ(bgr.cols, 7);
  ASSERT_EQ(bgr.rows, 5);
  EXPECT_EQ(bgr.at<cv::Vec3b>(0, 0)[2], 250);  // red
  EXPECT_EQ(bgr.at<cv::Vec3b>(0, 1)[0], 30);   // blue
  std::filesystem::remove(path);
  EXPECT_EQ(WritePng(sim::Image{}, path).code(), absl::StatusCode::kInvalidArgument);
}

}  // namespace
}  // namespace flare::arbiter
