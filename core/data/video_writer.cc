#include "core/data/video_writer.h"

#include <sys/stat.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <cstdio>
#include <cstring>

#include <opencv2/core.hpp>
#include <opencv2/imgproc.hpp>
#include <opencv2/videoio.hpp>

#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"

namespace flare::data {
namespace {

constexpr int kMaxSide_px = 8192;

absl::Status CheckImage(const sim::Image& image, const char* name) {
  if (image.width_px <= 0 || image.height_px <= 0) {
    return absl::InvalidArgumentError(
        absl::StrCat(name, " is ", image.width_px, "x", image.height_px, " px, expected a non-empty image"));
  }
  const size_t bytes = static_cast<size_t>(image.width_px) * image.height_px * 3;
  if (image.rgb.size() != bytes) {
    return absl::InvalidArgumentError(absl::StrCat(name, ".rgb has ", image.rgb.size(), " bytes, expected ", bytes,
                                                   " (", image.width_px, "x", image.height_px, "x3)"));
  }
  return absl::OkStatus();
}

std::string ParentDirectory(const std::string& path) {
  const size_t slash = path.find_last_of('/');
  if (slash == std::string::npos) return ".";
  if (slash == 0) return "/";
  return path.substr(0, slash);
}

bool IsDirectory(const std::string& path) {
  struct stat st;
  return ::stat(path.c_str(), &st) == 0 && S_ISDIR(st.st_mode);
}

}  // namespace

struct VideoWriter::Impl {
  std::string path;
  std::string temp_path;
  std::string fourcc;
  int width_px = 0;
  int height_px = 0;
  int num_frames = 0;
  bool closed = false;
  cv::VideoWriter writer;
  cv::Mat bgr;  // reused conversion buffer

  ~Impl() {
    if (closed) return;
    try {
      writer.release();
    } catch (const cv::Exception&) {
      // Nothing to report from a destructor; the temp file is removed below either way.
    }
    std::remove(temp_path.c_str());
  }
};

VideoWriter::VideoWriter(std::unique_ptr<Impl> impl) : impl_(std::move(impl)) {}
VideoWriter::~VideoWriter() = default;

absl::StatusOr<std::unique_ptr<VideoWriter>> VideoWriter::Create(const std::string& path, int width_px, int height_px,
                                                                 double fps) {
  if (!absl::EndsWith(path, ".mp4")) {
    return absl::InvalidArgumentError(absl::StrCat("video path '", path, "' does not end in .mp4"));
  }
  if (width_px < 1 || width_px > kMaxSide_px || height_px < 1 || height_px > kMaxSide_px) {
    return absl::InvalidArgumentError(
        absl::StrCat("video size ", width_px, "x", height_px, " px is outside 1..", kMaxSide_px));
  }
  if (!(fps > 0 && fps <= 240)) return absl::InvalidArgumentError(absl::StrCat("video fps = ", fps, " is not in (0, 240]"));
  const std::string dir = ParentDirectory(path);
  if (!IsDirectory(dir)) {
    return absl::NotFoundError(absl::StrCat("directory ", dir, " for video ", path, " does not exist"));
  }

  auto impl = std::make_unique<Impl>();
  impl->path = path;
  // Keep the .mp4 suffix on the temp name: FFmpeg chooses the container from it.
  impl->temp_path = absl::StrCat(path, ".tmp-", ::getpid(), ".mp4");
  impl->width_px = width_px;
  impl->height_px = height_px;
  try {
    // H.264 first: it plays in browsers and common players; mp4v only as the fallback.
    for (const char* fourcc : {"avc1", "mp4v"}) {
      const int code = cv::VideoWriter::fourcc(fourcc[0], fourcc[1], fourcc[2], fourcc[3]);
      if (impl->writer.open(impl->temp_path, cv::CAP_FFMPEG, code, fps, cv::Size(width_px, height_px), true)) {
        impl->fourcc = fourcc;
        break;
      }
    }
  } catch (const cv::Exception& e) {
    return absl::InternalError(absl::StrCat("OpenCV cannot open video ", impl->temp_path, ": ", e.what()));
  }
  if (impl->fourcc.empty()) {
    return absl::InternalError(absl::StrCat("no avc1 or mp4v encoder could open ", impl->temp_path,
                                            " (OpenCV built without FFmpeg?)"));
  }
  return std::unique_ptr<VideoWriter>(new VideoWriter(std::move(impl)));
}

absl::Status VideoWriter::AddFrame(const sim::Image& frame, const std::vector<std::string>& overlay_lines) {
  Impl& s = *impl_;
  if (s.closed) return absl::FailedPreconditionError(absl::StrCat("video ", s.path, " is already closed"));
  if (auto status = CheckImage(frame, "frame"); !status.ok()) return status;
  if (frame.width_px != s.width_px || frame.height_px != s.height_px) {
    return absl::InvalidArgumentError(absl::StrCat("frame is ", frame.width_px, "x", frame.height_px,
                                                   " px, the video is ", s.width_px, "x", s.height_px));
  }
  try {
    // OpenCV wants BGR; the wrapper does not copy, cvtColor does once.
    const cv::Mat rgb(frame.height_px, frame.width_px, CV_8UC3, const_cast<uint8_t*>(frame.rgb.data()));
    cv::cvtColor(rgb, s.bgr, cv::COLOR_RGB2BGR);
    // Text scaled to the frame so it stays readable on 84 px and 512 px images alike.
    const double scale = std::max(0.3, s.height_px / 480.0);
    const int thickness = std::max(1, static_cast<int>(scale * 1.5));
    const int line_height_px = static_cast<int>(22 * scale) + 2;
    for (size_t i = 0; i < overlay_lines.size(); ++i) {
      const cv::Point origin(4, static_cast<int>((i + 1) * line_height_px));
      cv::putText(s.bgr, overlay_lines[i], origin, cv::FONT_HERSHEY_SIMPLEX, 0.6 * scale, cv::Scalar(0, 0, 0),
                  thickness + 2, cv::LINE_AA);
      cv::putText(s.bgr, overlay_lines[i], origin, cv::FONT_HERSHEY_SIMPLEX, 0.6 * scale, cv::Scalar(255, 255, 255),
                  thickness, cv::LINE_AA);
    }
    s.writer.write(s.bgr);
  } catch (const cv::Exception& e) {
    return absl::InternalError(absl::StrCat("OpenCV failed on frame ", s.num_frames, " of ", s.path, ": ", e.what()));
  }
  ++s.num_frames;
  return absl::OkStatus();
}

absl::Status VideoWriter::Close() {
  Impl& s = *impl_;
  if (s.closed) return absl::FailedPreconditionError(absl::StrCat("video ", s.path, " is already closed"));
  if (s.num_frames == 0) return absl::FailedPreconditionError(absl::StrCat("video ", s.path, " has no frames"));
  try {
    s.writer.release();
  } catch (const cv::Exception& e) {
    return absl::InternalError(absl::StrCat("OpenCV cannot finish ", s.temp_path, ": ", e.what()));
  }
  if (std::rename(s.temp_path.c_str(), s.path.c_str()) != 0) {
    return absl::InternalError(absl::StrCat("cannot rename ", s.temp_path, " to ", s.path, ": ", std::strerror(errno)));
  }
  s.closed = true;
  return absl::OkStatus();
}

int VideoWriter::num_frames() const { return impl_->num_frames; }
const std::string& VideoWriter::fourcc() const { return impl_->fourcc; }

absl::StatusOr<sim::Image> TileSideBySide(const sim::Image& left, const sim::Image& right) {
  if (auto status = CheckImage(left, "left"); !status.ok()) return status;
  if (auto status = CheckImage(right, "right"); !status.ok()) return status;
  sim::Image out;
  out.width_px = left.width_px + right.width_px;
  out.height_px = std::max(left.height_px, right.height_px);
  out.rgb.assign(static_cast<size_t>(out.width_px) * out.height_px * 3, 0);
  // Copy row by row; rows past an image's height stay black.
  const size_t out_row = static_cast<size_t>(out.width_px) * 3;
  const size_t left_row = static_cast<size_t>(left.width_px) * 3, right_row = static_cast<size_t>(right.width_px) * 3;
  for (int y = 0; y < left.height_px; ++y) {
    std::memcpy(out.rgb.data() + y * out_row, left.rgb.data() + y * left_row, left_row);
  }
  for (int y = 0; y < right.height_px; ++y) {
    std::memcpy(out.rgb.data() + y * out_row + left_row, right.rgb.data() + y * right_row, right_row);
  }
  return out;
}

}  // namespace flare::data
