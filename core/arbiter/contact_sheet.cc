#include "core/arbiter/contact_sheet.h"

#include <algorithm>
#include <vector>

#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "absl/strings/str_cat.h"
#include "core/arbiter/media.h"
#include "core/common/file_io.h"

namespace flare::arbiter {

absl::Status ValidateContactSheetOptions(const ContactSheetOptions& o) {
  if (o.camera.empty()) return absl::InvalidArgumentError("contact sheet: camera is empty");
  if (o.every < 1) return absl::InvalidArgumentError(absl::StrCat("contact sheet: every must be >= 1, got ", o.every));
  if (o.columns < 1 || o.columns > 64) {
    return absl::InvalidArgumentError(absl::StrCat("contact sheet: columns must be in [1, 64], got ", o.columns));
  }
  if (o.scale < 1 || o.scale > 8) {
    return absl::InvalidArgumentError(absl::StrCat("contact sheet: scale must be in [1, 8], got ", o.scale));
  }
  if (o.last_step >= 0 && o.last_step < o.first_step) {
    return absl::InvalidArgumentError(
        absl::StrCat("contact sheet: last_step ", o.last_step, " is before first_step ", o.first_step));
  }
  return absl::OkStatus();
}

absl::StatusOr<sim::Image> ContactSheet(const Episode& episode, const ContactSheetOptions& o) {
  if (auto s = ValidateContactSheetOptions(o); !s.ok()) return s;
  // The frames in range that carry the camera, then every K-th of them with the last kept.
  std::vector<std::pair<int, const FrameImage*>> with_image;
  for (const Frame& f : episode.frames) {
    if (f.step < o.first_step || (o.last_step >= 0 && f.step > o.last_step)) continue;
    for (const FrameImage& im : f.images) {
      if (im.name == o.camera) with_image.push_back({f.step, &im});
    }
  }
  if (with_image.empty()) {
    return absl::InvalidArgumentError(absl::StrCat("contact sheet: no frame of episode '", episode.episode_id,
                                                   "' in steps [", o.first_step, ", ",
                                                   o.last_step < 0 ? std::string("end") : std::to_string(o.last_step),
                                                   "] has a '", o.camera, "' image"));
  }
  std::vector<std::pair<int, const FrameImage*>> picked;
  for (size_t i = 0; i < with_image.size(); i += o.every) picked.push_back(with_image[i]);
  if (picked.back().first != with_image.back().first) picked.push_back(with_image.back());

  std::vector<cv::Mat> tiles;
  int tile_w = 0, tile_h = 0;
  for (const auto& [step, im] : picked) {
    sim::Image rgb = im->rgb;
    if (rgb.rgb.empty()) {
      auto decoded = DecodeJpeg(im->jpeg);
      if (!decoded.ok()) {
        return absl::InvalidArgumentError(absl::StrCat("contact sheet: step ", step, ": ", decoded.status().message()));
      }
      rgb = std::move(*decoded);
    }
    if (rgb.width_px <= 0 || rgb.height_px <= 0 ||
        rgb.rgb.size() != static_cast<size_t>(3) * rgb.width_px * rgb.height_px) {
      return absl::InvalidArgumentError(absl::StrCat("contact sheet: step ", step, ": the image is ", rgb.width_px, " x ",
                                                     rgb.height_px, " with ", rgb.rgb.size(), " bytes"));
    }
    cv::Mat src(rgb.height_px, rgb.width_px, CV_8UC3, rgb.rgb.data());
    cv::Mat big;
    cv::resize(src, big, {}, o.scale, o.scale, cv::INTER_NEAREST);
    if (tile_w == 0) {
      tile_w = big.cols;
      tile_h = big.rows;
    } else if (big.cols != tile_w || big.rows != tile_h) {
      cv::resize(big, big, {tile_w, tile_h}, 0, 0, cv::INTER_NEAREST);
    }
    // The step in the top-left corner, white on a dark band (the image is RGB here).
    const std::string text = std::to_string(step);
    int baseline = 0;
    const double font = 0.4;
    const cv::Size size = cv::getTextSize(text, cv::FONT_HERSHEY_SIMPLEX, font, 1, &baseline);
    cv::rectangle(big, {0, 0}, {size.width + 4, size.height + baseline + 3}, cv::Scalar(0, 0, 0), cv::FILLED);
    cv::putText(big, text, {2, size.height + 2}, cv::FONT_HERSHEY_SIMPLEX, font, cv::Scalar(255, 255, 255), 1,
                cv::LINE_AA);
    tiles.push_back(std::move(big));  // resize gave it its own pixels
  }
  const int cols = std::min<int>(o.columns, static_cast<int>(tiles.size()));
  const int rows = (static_cast<int>(tiles.size()) + cols - 1) / cols;
  const int gap = 2;
  cv::Mat sheet(rows * (tile_h + gap) - gap, cols * (tile_w + gap) - gap, CV_8UC3, cv::Scalar(255, 255, 255));
  for (size_t i = 0; i < tiles.size(); ++i) {
    const int r = static_cast<int>(i) / cols, c = static_cast<int>(i) % cols;
    tiles[i].copyTo(sheet(cv::Rect(c * (tile_w + gap), r * (tile_h + gap), tile_w, tile_h)));
  }
  sim::Image out;
  out.width_px = sheet.cols;
  out.height_px = sheet.rows;
  out.rgb.assign(sheet.data, sheet.data + sheet.total() * 3);
  return out;
}

absl::Status WritePng(const sim::Image& image, const std::string& path) {
  if (image.width_px <= 0 || image.height_px <= 0 ||
      image.rgb.size() != static_cast<size_t>(3) * image.width_px * image.height_px) {
    return absl::InvalidArgumentError(absl::StrCat("PNG: the image is ", image.width_px, " x ", image.height_px,
                                                   " with ", image.rgb.size(), " bytes"));
  }
  cv::Mat rgb(image.height_px, image.width_px, CV_8UC3, const_cast<uint8_t*>(image.rgb.data()));
  cv::Mat bgr;
  cv::cvtColor(rgb, bgr, cv::COLOR_RGB2BGR);
  std::vector<uint8_t> png;
  if (!cv::imencode(".png", bgr, png)) return absl::InternalError(absl::StrCat("PNG: encoding for ", path, " failed"));
  return WriteFileAtomically(path, std::string(png.begin(), png.end()));
}

}  // namespace flare::arbiter
