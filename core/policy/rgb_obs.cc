#include "core/policy/rgb_obs.h"

#include <set>

#include "absl/strings/str_cat.h"
#include "nlohmann/json.hpp"

namespace flare::policy {

std::vector<std::string> DefaultRgbCameras() { return {"agentview_image", "robot0_eye_in_hand_image"}; }

absl::Status ParseRgbConfig(const std::string& json_text, const std::string& source, ModelConfig* c) {
  auto bad = [&](const std::string& what) { return absl::InvalidArgumentError(absl::StrCat(source, ": ", what)); };
  nlohmann::json j;
  try {
    j = nlohmann::json::parse(json_text);
  } catch (const nlohmann::json::exception& e) {
    return bad(absl::StrCat("not valid JSON: ", e.what()));
  }
  if (!j.is_object()) return bad("not a JSON object");
  if (c->obs_mode != "rgb") {
    if (j.contains("cameras") || j.contains("image_size")) return bad("cameras and image_size are only for obs_mode \"rgb\"");
    return absl::OkStatus();
  }
  if (!j.contains("cameras") || !j["cameras"].is_array() || j["cameras"].empty()) {
    return bad("obs_mode \"rgb\" needs cameras: a non-empty list of image keys");
  }
  std::set<std::string> seen;
  c->cameras.clear();
  for (const auto& cam : j["cameras"]) {
    if (!cam.is_string() || cam.get<std::string>().empty()) return bad(absl::StrCat("cameras entry ", cam.dump(), " is not a name"));
    if (!seen.insert(cam.get<std::string>()).second) return bad(absl::StrCat("cameras names ", cam.dump(), " twice"));
    c->cameras.push_back(cam.get<std::string>());
  }
  if (!j.contains("image_size") || !j["image_size"].is_number_integer() || j["image_size"].get<int64_t>() < 24 ||
      j["image_size"].get<int64_t>() > 512) {
    return bad(absl::StrCat("image_size must be an integer in [24, 512] (got ",
                            j.contains("image_size") ? j["image_size"].dump() : "nothing", ")"));
  }
  c->image_size = j["image_size"].get<int>();
  return absl::OkStatus();
}

absl::Status PrepareRgbConfig(ModelConfig* c) {
  if (c->obs_mode != "rgb") return absl::OkStatus();
  if (c->cameras.empty()) c->cameras = DefaultRgbCameras();
  c->max_objects = 0;
  if (c->image_size < 24 || c->image_size > 512) {
    return absl::InvalidArgumentError(absl::StrCat("image_size must lie in [24, 512] (got ", c->image_size, ")"));
  }
  std::set<std::string> seen;
  for (const auto& cam : c->cameras) {
    if (cam.empty() || !seen.insert(cam).second) {
      return absl::InvalidArgumentError(absl::StrCat("camera '", cam, "' is empty or named twice"));
    }
  }
  return absl::OkStatus();
}

absl::StatusOr<std::vector<float>> ProprioFeatures(const std::map<std::string, std::vector<double>>& low_dim) {
  // LowDimFeatures with no object slots is exactly the proprio part; it still wants an "object" key.
  std::map<std::string, std::vector<double>> proprio;
  for (const char* k : {"robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos"}) {
    auto it = low_dim.find(k);
    if (it != low_dim.end()) proprio[k] = it->second;
  }
  proprio["object"] = {};
  return LowDimFeatures(proprio, 0);
}

absl::Status AppendCameraImages(const std::map<std::string, sim::Image>& images, const ModelConfig& c,
                                std::vector<uint8_t>* out) {
  const size_t bytes = static_cast<size_t>(c.image_size) * c.image_size * 3;
  for (const std::string& cam : c.cameras) {
    auto it = images.find(cam);
    if (it == images.end()) return absl::InvalidArgumentError(absl::StrCat("observation lacks camera image '", cam, "'"));
    const sim::Image& im = it->second;
    if (im.width_px != c.image_size || im.height_px != c.image_size) {
      return absl::InvalidArgumentError(absl::StrCat("camera image '", cam, "' is ", im.width_px, "x", im.height_px,
                                                     "; the model takes ", c.image_size, "x", c.image_size));
    }
    if (im.rgb.size() != bytes) {
      return absl::InvalidArgumentError(absl::StrCat("camera image '", cam, "' has ", im.rgb.size(), " bytes, expected ",
                                                     bytes, " (", c.image_size, "x", c.image_size, " RGB)"));
    }
    out->insert(out->end(), im.rgb.begin(), im.rgb.end());
  }
  return absl::OkStatus();
}

}  // namespace flare::policy
