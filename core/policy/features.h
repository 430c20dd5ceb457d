// What the policy sees, without libtorch: the model's configuration (policy_config.json), the
// low_dim feature vector built from an observation, the instruction tokeniser, and the observation
// and action normalisation that is stored with the model.
#pragma once

#include <array>
#include <cstdint>
#include <map>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "nlohmann/json_fwd.hpp"

namespace flare::policy {

inline constexpr char kModelConfigFile[] = "policy_config.json";
inline constexpr char kModelWeightsFile[] = "model.safetensors";

// Per-dimension affine normalisation: x_n = (x - mean) / std.
struct Normalizer {
  std::vector<float> obs_mean, obs_std;
  std::vector<float> act_mean, act_std;
};

struct ModelConfig {
  std::string obs_mode = "low_dim";  // "low_dim" (proprio + object poses) or "rgb" (cameras + proprio)
  int max_objects = 4;               // object slots (7-D pose each); unused slots are zero; 0 in rgb mode
  // rgb mode: the cameras (robomimic image keys), in the order their encoders run, and their square size.
  std::vector<std::string> cameras;
  int image_size = 84;
  int hidden = 256;                  // obs encoder, trunk and head width
  int lang_dim = 64;                 // instruction transformer width
  int lang_heads = 4;
  int lang_layers = 1;
  int vocab_size = 1024;             // hashed word vocabulary (0 = pad, 1 = unknown-free CLS slot)
  int max_tokens = 16;
  int chunk = 10;                    // K: actions predicted per inference
  int action_dim = 7;
  // The action head (docs/policy.md has the measured choice): "regression" (L1 on the chunk) or
  // "flow" (flow matching as in pi0: the trunk and head also take a noisy chunk and the flow time,
  // predict the velocity towards the data, and inference integrates flow_steps Euler steps from noise).
  std::string head = "regression";
  int flow_steps = 10;
  // When > 0, each object slot also carries tanh(relative position / near_field_m): millimetre
  // resolution where a grasp or an insertion needs it (docs/policy.md). 0 (configs without the key,
  // models trained before it existed) leaves the feature out.
  double near_field_m = 0;
  // When true, the feature vector ends with the gripper's x and z axes in the world frame (6) and,
  // per object slot, the outer product of the object's z axis with itself (its 6 distinct entries):
  // how far an object is tilted and which way, unchanged when the axis flips (a pod is alike end to
  // end) and continuous where a quaternion is not (docs/policy.md). False for models made before it.
  bool object_axes = false;
  // When > 0, the feature vector ends with min(n, still_cap_steps) / still_cap_steps, n the
  // observation's robot0_eef_still_steps (control steps the hand has held still): the expert holds
  // still for a few steps before it closes or lets go, and without the count every observation of
  // that pause looks alike (docs/policy.md). 0 for models made before it.
  int still_cap_steps = 0;
  Normalizer norm;

  // Inputs the flow head adds to trunk.fc0: the noisy chunk (K x 7) and the flow time's sinusoidal
  // embedding (kFlowTimeFeatures); 0 for regression.
  static constexpr int kFlowTimeFeatures = 32;
  int FlowInputDim() const { return head == "flow" ? chunk * action_dim + kFlowTimeFeatures : 0; }
  int FeatureDim() const { return LowDimFeatureDim(max_objects, near_field_m, object_axes, still_cap_steps); }
  // The low_dim feature vector's length (LowDimFeatures below).
  static int LowDimFeatureDim(int max_objects, double near_field_m, bool object_axes, int still_cap_steps = 0) {
    return 15 + PerObjectFeatures(near_field_m) * max_objects +
           (object_axes ? kGripperAxisFeatures + kObjectAxisFeatures * max_objects : 0) + (still_cap_steps > 0 ? 1 : 0);
  }
  static int PerObjectFeatures(double near_field_m) { return near_field_m > 0 ? 19 : 16; }
  static constexpr int kGripperAxisFeatures = 6;
  static constexpr int kObjectAxisFeatures = 6;
  // Linear layers LoRA adapts (the trunk and the action head), PEFT module paths.
  static std::vector<std::string> LoraTargets();
};

// Parses policy_config.json. INVALID_ARGUMENT naming the field for a missing or out-of-range value,
// or normalisation vectors whose sizes disagree with FeatureDim()/action_dim or hold std <= 0.
absl::StatusOr<ModelConfig> ParseModelConfig(const std::string& json_text, const std::string& source);
std::string ModelConfigToJson(const ModelConfig& config);
// Reads the optional near_field_m, object_axes and still_cap_steps (the low_dim layout's options) of a parsed
// config object into `config`: INVALID_ARGUMENT naming `source` and the field when one is out of
// range or of the wrong type. Shared by native and TorchScript model configs.
absl::Status ParseLowDimFeatureOptions(const nlohmann::json& config_json, const std::string& source, ModelConfig* config);

// The low_dim feature vector: robot0_eef_pos (3), robot0_eef_quat (4), robot0_gripper_qpos (2), the
// gripper's heading as sin/cos of 1x, 2x, 4x its yaw (6), then per object slot its position (3),
// quaternion (4), position relative to the end effector (3) and sin/cos of 1x, 2x, 4x its yaw
// relative to the gripper's (6), taken from `object` (7 values per object, as the simulator
// concatenates them); with near_field_m > 0, then tanh(position relative to the end effector /
// near_field_m) (3); with object_axes, after all slots, the gripper's x and z axes (world frame, 3
// each) and per slot the entries xx, yy, zz, xy, xz, yz of a a^T for the object's z axis a (world
// frame; zero in unused slots); with still_cap_steps > 0, last, the capped and scaled count of
// robot0_eef_still_steps (sim::kStillStepsKey; it must then be present, one value >= 0).
// INVALID_ARGUMENT naming the key: missing, wrong size, more objects than slots, or non-finite values.
absl::StatusOr<std::vector<float>> LowDimFeatures(const std::map<std::string, std::vector<double>>& low_dim,
                                                  int max_objects, double near_field_m = 0, bool object_axes = false,
                                                  int still_cap_steps = 0);
// robot0_eef_still_steps along a recorded trajectory, from its robot0_eef_pos alone (3 values per
// step), by the simulator's rule (sim::NextStillSteps): data recorded before the key existed
// gives the count the simulator would have reported.
std::vector<int> StillStepsOfTrajectory(const std::vector<std::array<double, 3>>& eef_pos_m);

// The world-frame yaw of a body's x axis, from a quaternion stored x, y, z, w (robomimic's order).
double HeadingOfQuatXyzw(const double* q_xyzw);
// A body's axis (0 x, 1 y, 2 z) in the world frame, from a quaternion stored x, y, z, w.
std::array<double, 3> BodyAxisOfQuatXyzw(const double* q_xyzw, int axis);

// Lower-cases, splits on anything that is not a letter or digit, and hashes each word (FNV-1a) into
// [2, vocab_size); token 1 is a leading summary token; the result is padded with 0 to max_tokens
// (longer instructions are cut).
std::vector<int64_t> Tokenize(const std::string& instruction, int vocab_size, int max_tokens);

}  // namespace flare::policy
