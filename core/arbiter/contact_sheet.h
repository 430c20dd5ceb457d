// A contact sheet: an episode's frames tiled in one image, each tile marked with its control step,
// so that a person can label a failure (strategy, object, the step it began) by looking at one
// PNG instead of scrubbing a video. Hand labels for `flare arbiter-eval` are made from these.
#pragma once

#include <string>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "core/arbiter/types.h"
#include "core/sim/types.h"

namespace flare::arbiter {

struct ContactSheetOptions {
  std::string camera = "agentview_image";
  int every = 1;     // every K-th frame that has the camera's image; the last frame is always kept
  int columns = 10;  // tiles per row
  int scale = 2;     // each tile is the image enlarged this many times (nearest pixel)
  int first_step = 0;   // frames before this control step are left out
  int last_step = -1;   // frames after it are left out; -1: to the end
};
absl::Status ValidateContactSheetOptions(const ContactSheetOptions& options);

// The sheet, in step order. INVALID_ARGUMENT when no frame in the range has the camera's image, or
// an image does not decode.
absl::StatusOr<sim::Image> ContactSheet(const Episode& episode, const ContactSheetOptions& options);

// `image` as a PNG at `path`, written to a temporary name and renamed.
absl::Status WritePng(const sim::Image& image, const std::string& path);

}  // namespace flare::arbiter
