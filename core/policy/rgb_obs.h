// rgb observation mode without libtorch: its configuration fields, the proprio feature vector and
// the camera images a request or a dataset step must carry. The CNN encoders are in vla_net.h.
//
//   policy_config.json  "obs_mode": "rgb", "max_objects": 0, "cameras": ["agentview_image", ...],
//                       "image_size": 84
//   features            ProprioFeatures (15): LowDimFeatures without object slots
//   images              per camera, image_size x image_size RGB (sim::Image, row-major, 3 bytes a pixel)
#pragma once

#include <cstdint>
#include <map>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "core/policy/features.h"
#include "core/sim/types.h"

namespace flare::policy {

// The cameras rgb mode uses by default (what `flare demos --images` and the simulator render).
std::vector<std::string> DefaultRgbCameras();

// Reads "cameras" and "image_size" into `config` when its obs_mode is "rgb" (and refuses them
// otherwise). INVALID_ARGUMENT naming the field: cameras not a non-empty list of distinct names,
// image_size outside [24, 512].
absl::Status ParseRgbConfig(const std::string& json_text, const std::string& source, ModelConfig* config);

// For a new rgb backbone: no cameras means DefaultRgbCameras(), max_objects becomes 0, and
// INVALID_ARGUMENT for an image_size outside [24, 512] or a camera named twice. Nothing in low_dim mode.
absl::Status PrepareRgbConfig(ModelConfig* config);

// robot0_eef_pos, robot0_eef_quat, robot0_gripper_qpos and the gripper heading (15 values): the
// first part of LowDimFeatures; "object" is not needed. INVALID_ARGUMENT naming the key.
absl::StatusOr<std::vector<float>> ProprioFeatures(const std::map<std::string, std::vector<double>>& low_dim);

// Appends every configured camera's pixels (image_size^2 * 3 bytes each, in config.cameras order).
// INVALID_ARGUMENT naming the camera: missing, another size, or a byte count that does not match.
absl::Status AppendCameraImages(const std::map<std::string, sim::Image>& images, const ModelConfig& config,
                                std::vector<uint8_t>* out);

}  // namespace flare::policy
