// What is sent to a model: keyframes sampled from an episode and JPEG-encoded images.
#pragma once

#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "core/arbiter/types.h"
#include "core/sim/types.h"

namespace flare::arbiter {

struct KeyframeOptions {
  int max_frames = 16;  // at most this many frames per request (the last frame is always kept)
  double fps = 2.0;     // of simulated time; 0 takes every frame before the max_frames cap
  int jpeg_quality = 85;  // 1..100
  std::vector<std::string> cameras = {"agentview_image"};  // images sent per frame, in this order
};
absl::Status ValidateKeyframeOptions(const KeyframeOptions& options);

// Indices into `frames` (ascending): frames at least 1/fps seconds apart (by time_s), thinned
// evenly to max_frames, first and last kept.
std::vector<int> SampleKeyframes(const std::vector<Frame>& frames, const KeyframeOptions& options);

// Baseline JPEG of an RGB image. INVALID_ARGUMENT for an empty image or a wrong buffer size.
absl::StatusOr<std::string> EncodeJpeg(const sim::Image& image, int quality);
// Decodes a JPEG to RGB. INVALID_ARGUMENT for bytes that are not a JPEG.
absl::StatusOr<sim::Image> DecodeJpeg(const std::string& jpeg);

// Decodes an mp4 (the bytes of the file) into frames: frame i gets step i * step_stride and
// time_s = step * control_period_s, with the image under `camera`. For backends that take frames
// (openai) when an episode arrives as a video only. INVALID_ARGUMENT for bytes that do not decode.
absl::StatusOr<std::vector<Frame>> DecodeMp4Frames(const std::string& mp4, const std::string& camera = "agentview_image",
                                                   int step_stride = 1);

// The JPEG of a frame image (its own bytes when already encoded).
absl::StatusOr<std::string> FrameJpeg(const FrameImage& image, int quality);

}  // namespace flare::arbiter
