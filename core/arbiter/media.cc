#include "core/arbiter/media.h"

#include <jpeglib.h>

#include <csetjmp>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <memory>
#include <opencv2/imgproc.hpp>
#include <opencv2/videoio.hpp>
#include <unistd.h>

#include "absl/strings/str_cat.h"

namespace flare::arbiter {
namespace {

// libjpeg reports errors through a callback that must not return: jump back to the caller.
struct ErrorManager {
  jpeg_error_mgr base;
  std::jmp_buf jump;
  char message[JMSG_LENGTH_MAX];
};

void OnError(j_common_ptr info) {
  auto* err = reinterpret_cast<ErrorManager*>(info->err);
  (*info->err->format_message)(info, err->message);
  std::longjmp(err->jump, 1);
}

}  // namespace

absl::Status ValidateKeyframeOptions(const KeyframeOptions& o) {
  if (o.max_frames < 1 || o.max_frames > 256) {
    return absl::InvalidArgumentError(absl::StrCat("max_frames ", o.max_frames, " is outside [1, 256]"));
  }
  if (!(o.fps >= 0) || o.fps > 100) return absl::InvalidArgumentError(absl::StrCat("fps ", o.fps, " is outside [0, 100]"));
  if (o.jpeg_quality < 1 || o.jpeg_quality > 100) {
    return absl::InvalidArgumentError(absl::StrCat("jpeg_quality ", o.jpeg_quality, " is outside [1, 100]"));
  }
  if (o.cameras.empty()) return absl::InvalidArgumentError("no cameras to send");
  return absl::OkStatus();
}

std::vector<int> SampleKeyframes(const std::vector<Frame>& frames, const KeyframeOptions& o) {
  std::vector<int> picked;
  if (frames.empty()) return picked;
  const double spacing_s = o.fps > 0 ? 1.0 / o.fps : 0.0;
  const int last = static_cast<int>(frames.size()) - 1;
  picked.push_back(0);
  for (int i = 1; i < last; ++i) {
    if (frames[i].time_s - frames[picked.back()].time_s >= spacing_s - 1e-9) picked.push_back(i);
  }
  if (last > 0) picked.push_back(last);
  if (static_cast<int>(picked.size()) <= o.max_frames) return picked;
  if (o.max_frames == 1) return {last};
  // Thin evenly, keeping the first and the last.
  std::vector<int> thinned;
  const double stride = static_cast<double>(picked.size() - 1) / (o.max_frames - 1);
  for (int k = 0; k < o.max_frames; ++k) {
    const int idx = picked[static_cast<size_t>(k * stride + 0.5)];
    if (thinned.empty() || thinned.back() != idx) thinned.push_back(idx);
  }
  thinned.back() = last;
  return thinned;
}

absl::StatusOr<std::string> EncodeJpeg(const sim::Image& image, int quality) {
  if (image.width_px <= 0 || image.height_px <= 0) {
    return absl::InvalidArgumentError(absl::StrCat("image is ", image.width_px, "x", image.height_px, " pixels"));
  }
  if (image.rgb.size() != static_cast<size_t>(3) * image.width_px * image.height_px) {
    return absl::InvalidArgumentError(absl::StrCat("image buffer holds ", image.rgb.size(), " bytes, expected 3 x ",
                                                   image.width_px, " x ", image.height_px));
  }
  if (quality < 1 || quality > 100) return absl::InvalidArgumentError(absl::StrCat("jpeg quality ", quality));
  jpeg_compress_struct info;
  ErrorManager err;
  info.err = jpeg_std_error(&err.base);
  err.base.error_exit = OnError;
  unsigned char* buffer = nullptr;
  unsigned long size = 0;
  if (setjmp(err.jump)) {
    jpeg_destroy_compress(&info);
    std::free(buffer);
    return absl::InternalError(absl::StrCat("libjpeg: ", err.message));
  }
  jpeg_create_compress(&info);
  jpeg_mem_dest(&info, &buffer, &size);
  info.image_width = image.width_px;
  info.image_height = image.height_px;
  info.input_components = 3;
  info.in_color_space = JCS_RGB;
  jpeg_set_defaults(&info);
  jpeg_set_quality(&info, quality, TRUE);
  jpeg_start_compress(&info, TRUE);
  while (info.next_scanline < info.image_height) {
    JSAMPROW row = const_cast<JSAMPROW>(&image.rgb[static_cast<size_t>(info.next_scanline) * 3 * image.width_px]);
    jpeg_write_scanlines(&info, &row, 1);
  }
  jpeg_finish_compress(&info);
  jpeg_destroy_compress(&info);
  std::string out(reinterpret_cast<char*>(buffer), size);
  std::free(buffer);
  return out;
}

absl::StatusOr<sim::Image> DecodeJpeg(const std::string& jpeg) {
  if (jpeg.size() < 4 || static_cast<unsigned char>(jpeg[0]) != 0xFF || static_cast<unsigned char>(jpeg[1]) != 0xD8) {
    return absl::InvalidArgumentError("the bytes are not a JPEG (no FF D8 start marker)");
  }
  jpeg_decompress_struct info;
  ErrorManager err;
  info.err = jpeg_std_error(&err.base);
  err.base.error_exit = OnError;
  sim::Image image;
  if (setjmp(err.jump)) {
    jpeg_destroy_decompress(&info);
    return absl::InvalidArgumentError(absl::StrCat("JPEG does not decode: ", err.message));
  }
  jpeg_create_decompress(&info);
  jpeg_mem_src(&info, reinterpret_cast<const unsigned char*>(jpeg.data()), jpeg.size());
  jpeg_read_header(&info, TRUE);
  info.out_color_space = JCS_RGB;
  jpeg_start_decompress(&info);
  image.width_px = info.output_width;
  image.height_px = info.output_height;
  image.rgb.resize(static_cast<size_t>(3) * image.width_px * image.height_px);
  while (info.output_scanline < info.output_height) {
    JSAMPROW row = &image.rgb[static_cast<size_t>(info.output_scanline) * 3 * image.width_px];
    jpeg_read_scanlines(&info, &row, 1);
  }
  jpeg_finish_decompress(&info);
  jpeg_destroy_decompress(&info);
  return image;
}

absl::StatusOr<std::string> FrameJpeg(const FrameImage& image, int quality) {
  if (!image.jpeg.empty()) return image.jpeg;
  return EncodeJpeg(image.rgb, quality);
}

absl::StatusOr<std::vector<Frame>> DecodeMp4Frames(const std::string& mp4, const std::string& camera,
                                                   int step_stride) {
  if (mp4.empty()) return absl::InvalidArgumentError("the mp4 is empty");
  if (step_stride < 1) return absl::InvalidArgumentError("step_stride must be >= 1");
  // FFmpeg (through OpenCV) reads from a file: a private temporary one, removed on every way out.
  std::string path = (std::filesystem::temp_directory_path() / ("flare-arbiter-XXXXXX")).string();
  const int fd = mkstemp(path.data());
  if (fd < 0) return absl::InternalError("cannot create a temporary file for the mp4");
  close(fd);
  struct Remove {
    std::string p;
    ~Remove() { std::remove(p.c_str()); }
  } remove{path};
  {
    std::ofstream f(path, std::ios::binary | std::ios::trunc);
    f.write(mp4.data(), static_cast<std::streamsize>(mp4.size()));
    if (!f) return absl::InternalError("cannot write the mp4 to a temporary file");
  }
  cv::VideoCapture cap(path, cv::CAP_FFMPEG);
  if (!cap.isOpened()) return absl::InvalidArgumentError("the video does not decode as an mp4");
  std::vector<Frame> frames;
  cv::Mat bgr, rgb;
  while (cap.read(bgr)) {
    if (bgr.empty() || bgr.type() != CV_8UC3) continue;
    cv::cvtColor(bgr, rgb, cv::COLOR_BGR2RGB);
    Frame f;
    f.step = static_cast<int>(frames.size()) * step_stride;
    f.time_s = f.step * sim::kControlPeriod_s;
    FrameImage img;
    img.name = camera;
    img.rgb.width_px = rgb.cols;
    img.rgb.height_px = rgb.rows;
    img.rgb.rgb.assign(rgb.data, rgb.data + rgb.total() * 3);
    f.images.push_back(std::move(img));
    frames.push_back(std::move(f));
  }
  if (frames.empty()) return absl::InvalidArgumentError("the mp4 holds no decodable frames");
  return frames;
}

}  // namespace flare::arbiter
