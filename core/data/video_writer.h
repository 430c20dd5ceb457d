// mp4 videos of rollouts (OpenCV's FFmpeg backend), written atomically like the datasets.
#pragma once

#include <memory>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "core/sim/types.h"

namespace flare::data {

// Writes RGB frames of one fixed size to `<path>.tmp-<pid>.mp4` and renames it to `path` on Close(),
// replacing any existing file there. Destroying the writer without Close() removes the temp file.
// Codec: H.264 ('avc1'), which Debian's OpenCV 4.6 + FFmpeg (libx264) writes and reads back here;
// MPEG-4 Part 2 ('mp4v') only if the H.264 encoder cannot be opened. OpenCV headers stay in the .cc.
class VideoWriter {
 public:
  // Requires `path` ending in ".mp4" (FFmpeg picks the container from the name), an existing parent
  // directory, width/height in [1, 8192] px and fps in (0, 240].
  // Errors: INVALID_ARGUMENT (bad path/size/fps), NOT_FOUND (parent directory missing),
  // INTERNAL (no encoder could be opened).
  static absl::StatusOr<std::unique_ptr<VideoWriter>> Create(const std::string& path, int width_px, int height_px,
                                                             double fps);
  ~VideoWriter();
  VideoWriter(const VideoWriter&) = delete;
  VideoWriter& operator=(const VideoWriter&) = delete;

  // Appends one frame of exactly width_px x height_px; `overlay_lines` are drawn top-left, one per
  // line, white on a dark outline. Errors: INVALID_ARGUMENT (wrong size or rgb length),
  // FAILED_PRECONDITION (after Close()), INTERNAL (OpenCV failure).
  absl::Status AddFrame(const sim::Image& frame, const std::vector<std::string>& overlay_lines = {});

  // Finishes the file and renames it to `path`. Errors: FAILED_PRECONDITION (called twice, or no
  // frames added), INTERNAL (OpenCV or rename failure).
  absl::Status Close();

  int num_frames() const;
  // "avc1" or "mp4v": the codec actually used.
  const std::string& fourcc() const;

 private:
  struct Impl;
  explicit VideoWriter(std::unique_ptr<Impl> impl);
  std::unique_ptr<Impl> impl_;
};

// `left` and `right` side by side (e.g. agentview | eye-in-hand). The shorter one is padded at the
// bottom with black, so no pixel is resampled. Errors: INVALID_ARGUMENT for an empty image or an
// rgb buffer that does not match its size.
absl::StatusOr<sim::Image> TileSideBySide(const sim::Image& left, const sim::Image& right);

}  // namespace flare::data
