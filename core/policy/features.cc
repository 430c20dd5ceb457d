#include "core/policy/features.h"

#include <cctype>
#include <cmath>

#include "Eigen/Geometry"
#include "absl/strings/str_cat.h"
#include "core/policy/rgb_obs.h"
#include "core/sim/still.h"
#include "nlohmann/json.hpp"

namespace flare::policy {
namespace {
using json = nlohmann::json;
}  // namespace

double HeadingOfQuatXyzw(const double* q) {
  const double x = q[0], y = q[1], z = q[2], w = q[3];
  // The world-frame heading of the body's x axis: atan2(R10, R00).
  return std::atan2(2 * (x * y + w * z), 1 - 2 * (y * y + z * z));
}

std::array<double, 3> BodyAxisOfQuatXyzw(const double* q, int axis) {
  const Eigen::Vector3d a = Eigen::Quaterniond(q[3], q[0], q[1], q[2]).normalized().toRotationMatrix().col(axis);
  return {a.x(), a.y(), a.z()};
}

std::vector<std::string> ModelConfig::LoraTargets() {
  return {"trunk.fc0", "trunk.fc1", "head.fc0", "head.out"};
}

absl::Status ParseLowDimFeatureOptions(const nlohmann::json& j, const std::string& source, ModelConfig* c) {
  auto bad = [&](const std::string& what) { return absl::InvalidArgumentError(absl::StrCat(source, ": ", what)); };
  if (j.contains("near_field_m")) {
    if (!j["near_field_m"].is_number() || !(j["near_field_m"].get<double>() >= 0) || j["near_field_m"].get<double>() > 1) {
      return bad(absl::StrCat("near_field_m must be a number in [0, 1] metres (got ", j["near_field_m"].dump(), ")"));
    }
    c->near_field_m = j["near_field_m"].get<double>();
  }
  if (j.contains("object_axes")) {
    if (!j["object_axes"].is_boolean()) return bad(absl::StrCat("object_axes must be true or false (got ", j["object_axes"].dump(), ")"));
    c->object_axes = j["object_axes"].get<bool>();
  }
  if (j.contains("still_cap_steps")) {
    const json& v = j["still_cap_steps"];
    if (!v.is_number_integer() || v.get<int64_t>() < 0 || v.get<int64_t>() > 1000) {
      return bad(absl::StrCat("still_cap_steps must be an integer in [0, 1000] control steps (got ", v.dump(), ")"));
    }
    c->still_cap_steps = v.get<int>();
  }
  return absl::OkStatus();
}

absl::StatusOr<ModelConfig> ParseModelConfig(const std::string& json_text, const std::string& source) {
  auto bad = [&](const std::string& what) { return absl::InvalidArgumentError(absl::StrCat(source, ": ", what)); };
  json j;
  try {
    j = json::parse(json_text);
  } catch (const json::exception& e) {
    return bad(absl::StrCat("not valid JSON: ", e.what()));
  }
  if (!j.is_object()) return bad("not a JSON object");
  ModelConfig c;
  auto get_int = [&](const char* key, int lo, int hi, int* out) -> absl::Status {
    if (!j.contains(key) || !j[key].is_number_integer() || j[key].get<int64_t>() < lo || j[key].get<int64_t>() > hi) {
      return bad(absl::StrCat(key, " must be an integer in [", lo, ", ", hi, "] (got ",
                              j.contains(key) ? j[key].dump() : "nothing", ")"));
    }
    *out = j[key].get<int>();
    return absl::OkStatus();
  };
  if (!j.contains("obs_mode") || (j["obs_mode"] != "low_dim" && j["obs_mode"] != "rgb")) {
    return bad("obs_mode must be \"low_dim\" or \"rgb\"");
  }
  c.obs_mode = j["obs_mode"].get<std::string>();
  if (auto s = ParseRgbConfig(json_text, source, &c); !s.ok()) return s;
  if (!j.contains("head") || (j["head"] != "regression" && j["head"] != "flow")) {
    return bad("head must be \"regression\" or \"flow\"");
  }
  c.head = j["head"].get<std::string>();
  for (auto [key, lo, hi, out] : std::vector<std::tuple<const char*, int, int, int*>>{
           {"max_objects", c.obs_mode == "rgb" ? 0 : 1, c.obs_mode == "rgb" ? 0 : 16, &c.max_objects},  // rgb: 0
           {"hidden", 8, 4096, &c.hidden}, {"lang_dim", 8, 1024, &c.lang_dim},
           {"lang_heads", 1, 64, &c.lang_heads}, {"lang_layers", 1, 8, &c.lang_layers},
           {"vocab_size", 4, 1 << 20, &c.vocab_size}, {"max_tokens", 2, 256, &c.max_tokens},
           {"chunk", 1, 128, &c.chunk}, {"action_dim", 7, 7, &c.action_dim}}) {
    if (auto s = get_int(key, lo, hi, out); !s.ok()) return s;
  }
  if (c.head == "flow") {
    if (auto s = get_int("flow_steps", 1, 1000, &c.flow_steps); !s.ok()) return s;
  }
  if (auto s = ParseLowDimFeatureOptions(j, source, &c); !s.ok()) return s;
  if (c.obs_mode == "rgb" && c.near_field_m > 0) return bad("near_field_m needs object poses (obs_mode low_dim)");
  if (c.obs_mode == "rgb" && c.object_axes) return bad("object_axes needs object poses (obs_mode low_dim)");
  if (c.obs_mode == "rgb" && c.still_cap_steps > 0) return bad("still_cap_steps is a low_dim feature (obs_mode low_dim)");
  if (c.lang_dim % c.lang_heads != 0) return bad("lang_dim must be a multiple of lang_heads");
  if (!j.contains("normalization") || !j["normalization"].is_object()) return bad("missing normalization");
  const json& n = j["normalization"];
  auto vec = [&](const char* key, size_t size, bool positive, std::vector<float>* out) -> absl::Status {
    if (!n.contains(key) || !n[key].is_array() || n[key].size() != size) {
      return bad(absl::StrCat("normalization.", key, " must be a list of ", size, " numbers"));
    }
    for (const json& v : n[key]) {
      if (!v.is_number() || !std::isfinite(v.get<double>()) || (positive && v.get<double>() <= 0)) {
        return bad(absl::StrCat("normalization.", key, " holds ", v.dump(), positive ? " (must be > 0)" : ""));
      }
      out->push_back(v.get<float>());
    }
    return absl::OkStatus();
  };
  const size_t f = c.FeatureDim(), a = c.action_dim;
  if (auto s = vec("obs_mean", f, false, &c.norm.obs_mean); !s.ok()) return s;
  if (auto s = vec("obs_std", f, true, &c.norm.obs_std); !s.ok()) return s;
  if (auto s = vec("act_mean", a, false, &c.norm.act_mean); !s.ok()) return s;
  if (auto s = vec("act_std", a, true, &c.norm.act_std); !s.ok()) return s;
  return c;
}

std::string ModelConfigToJson(const ModelConfig& c) {
  json j = {{"format", "flare-vla"},      {"obs_mode", c.obs_mode},     {"max_objects", c.max_objects},
            {"hidden", c.hidden},         {"lang_dim", c.lang_dim},     {"lang_heads", c.lang_heads},
            {"lang_layers", c.lang_layers}, {"vocab_size", c.vocab_size}, {"max_tokens", c.max_tokens},
            {"chunk", c.chunk},           {"action_dim", c.action_dim}, {"head", c.head},
            {"lora_targets", ModelConfig::LoraTargets()},
            {"normalization",
             {{"obs_mean", c.norm.obs_mean}, {"obs_std", c.norm.obs_std},
              {"act_mean", c.norm.act_mean}, {"act_std", c.norm.act_std}}}};
  if (c.near_field_m > 0) j["near_field_m"] = c.near_field_m;
  if (c.object_axes) j["object_axes"] = true;
  if (c.still_cap_steps > 0) j["still_cap_steps"] = c.still_cap_steps;
  if (c.head == "flow") j["flow_steps"] = c.flow_steps;
  if (c.obs_mode == "rgb") {
    j["cameras"] = c.cameras;
    j["image_size"] = c.image_size;
  }
  return j.dump(1) + "\n";
}

absl::StatusOr<std::vector<float>> LowDimFeatures(const std::map<std::string, std::vector<double>>& low_dim,
                                                  int max_objects, double near_field_m, bool object_axes,
                                                  int still_cap_steps) {
  auto get = [&](const char* key, size_t size) -> absl::StatusOr<const std::vector<double>*> {
    auto it = low_dim.find(key);
    if (it == low_dim.end()) return absl::InvalidArgumentError(absl::StrCat("observation lacks low_dim key '", key, "'"));
    if (size && it->second.size() != size) {
      return absl::InvalidArgumentError(absl::StrCat("observation key '", key, "' has ", it->second.size(),
                                                     " values, expected ", size));
    }
    for (double v : it->second) {
      if (!std::isfinite(v)) return absl::InvalidArgumentError(absl::StrCat("observation key '", key, "' holds a non-finite value"));
    }
    return &it->second;
  };
  auto pos = get("robot0_eef_pos", 3);
  if (!pos.ok()) return pos.status();
  auto quat = get("robot0_eef_quat", 4);
  if (!quat.ok()) return quat.status();
  auto grip = get("robot0_gripper_qpos", 2);
  if (!grip.ok()) return grip.status();
  auto obj = get("object", 0);
  if (!obj.ok()) return obj.status();
  const auto& o = **obj;
  if (o.size() % 7 != 0) {
    return absl::InvalidArgumentError(absl::StrCat("observation key 'object' has ", o.size(),
                                                   " values, not a multiple of 7 (position + quaternion per object)"));
  }
  const int n_obj = static_cast<int>(o.size() / 7);
  if (n_obj > max_objects) {
    return absl::InvalidArgumentError(absl::StrCat("observation key 'object' holds ", n_obj,
                                                   " objects; the model has ", max_objects, " slots"));
  }
  std::vector<float> f;
  const int per_object = ModelConfig::PerObjectFeatures(near_field_m);
  f.reserve(ModelConfig::LowDimFeatureDim(max_objects, near_field_m, object_axes, still_cap_steps));
  for (double v : **pos) f.push_back(static_cast<float>(v));
  for (double v : **quat) f.push_back(static_cast<float>(v));
  for (double v : **grip) f.push_back(static_cast<float>(v));
  // Headings as Fourier features of orders 1, 2 and 4: a grasp or a placement depends on the yaw
  // between the gripper and the object modulo the object's symmetry (180 or 90 degrees), which a
  // small network does not recover from raw quaternions.
  auto fourier = [&f](double yaw_rad) {
    for (int k : {1, 2, 4}) {
      f.push_back(static_cast<float>(std::sin(k * yaw_rad)));
      f.push_back(static_cast<float>(std::cos(k * yaw_rad)));
    }
  };
  const double eef_yaw_rad = HeadingOfQuatXyzw((**quat).data());
  fourier(eef_yaw_rad);
  for (int i = 0; i < max_objects; ++i) {
    if (i < n_obj) {
      const double* p = o.data() + 7 * i;
      for (int k = 0; k < 7; ++k) f.push_back(static_cast<float>(p[k]));
      for (int k = 0; k < 3; ++k) f.push_back(static_cast<float>(p[k] - (**pos)[k]));
      fourier(HeadingOfQuatXyzw(p + 3) - eef_yaw_rad);
      if (near_field_m > 0) {
        for (int k = 0; k < 3; ++k) f.push_back(static_cast<float>(std::tanh((p[k] - (**pos)[k]) / near_field_m)));
      }
    } else {
      f.insert(f.end(), per_object, 0.0f);
    }
  }
  if (object_axes) {
    const double* g = (**quat).data();
    for (int axis : {0, 2}) {
      const std::array<double, 3> a = BodyAxisOfQuatXyzw(g, axis);
      for (int k = 0; k < 3; ++k) f.push_back(static_cast<float>(a[k]));
    }
    for (int i = 0; i < max_objects; ++i) {
      if (i >= n_obj) {
        f.insert(f.end(), ModelConfig::kObjectAxisFeatures, 0.0f);
        continue;
      }
      const auto [x, y, z] = BodyAxisOfQuatXyzw(o.data() + 7 * i + 3, 2);
      for (double v : {x * x, y * y, z * z, x * y, x * z, y * z}) {
        f.push_back(static_cast<float>(v));
      }
    }
  }
  if (still_cap_steps > 0) {
    auto still = get(sim::kStillStepsKey, 1);
    if (!still.ok()) return still.status();
    const double n = (**still)[0];
    if (n < 0) return absl::InvalidArgumentError(absl::StrCat("observation key '", sim::kStillStepsKey, "' is negative (", n, ")"));
    f.push_back(static_cast<float>(std::min<double>(n, still_cap_steps) / still_cap_steps));
  }
  return f;
}

std::vector<int> StillStepsOfTrajectory(const std::vector<std::array<double, 3>>& p) {
  std::vector<int> n(p.size(), 0);
  for (size_t t = 1; t < p.size(); ++t) {
    // The same arithmetic as the simulator's (an Eigen norm of the step's displacement).
    const Eigen::Vector3d step_m = Eigen::Vector3d(p[t].data()) - Eigen::Vector3d(p[t - 1].data());
    n[t] = sim::NextStillSteps(n[t - 1], step_m.norm());
  }
  return n;
}

std::vector<int64_t> Tokenize(const std::string& instruction, int vocab_size, int max_tokens) {
  std::vector<int64_t> tokens = {1};
  std::string word;
  auto flush = [&] {
    if (word.empty()) return;
    uint32_t h = 2166136261u;
    for (unsigned char c : word) h = (h ^ c) * 16777619u;
    tokens.push_back(2 + static_cast<int64_t>(h % static_cast<uint32_t>(vocab_size - 2)));
    word.clear();
  };
  for (char c : instruction) {
    if (std::isalnum(static_cast<unsigned char>(c))) {
      word.push_back(static_cast<char>(std::tolower(static_cast<unsigned char>(c))));
    } else {
      flush();
    }
  }
  flush();
  tokens.resize(max_tokens, 0);
  return tokens;
}

}  // namespace flare::policy
