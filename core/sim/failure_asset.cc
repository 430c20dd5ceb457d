#include "core/sim/failure_asset.h"

#include <cmath>
#include <filesystem>
#include <fstream>
#include <set>
#include <sstream>

#include "absl/strings/str_cat.h"
#include "core/sim/model_builder.h"
#include "nlohmann/json.hpp"

namespace flare::sim {
namespace {

using nlohmann::json;

absl::Status FieldError(const std::string& source, const std::string& field, const std::string& what) {
  return absl::InvalidArgumentError(absl::StrCat(source, ": field '", field, "': ", what));
}

// Reads an array of `n` finite numbers.
absl::Status ReadNumbers(const json& j, const std::string& key, size_t n, const std::string& field,
                         const std::string& source, double* out) {
  if (!j.contains(key)) return FieldError(source, field, "missing");
  const json& v = j.at(key);
  if (!v.is_array() || v.size() != n) return FieldError(source, field, absl::StrCat("expected ", n, " numbers"));
  for (size_t i = 0; i < n; ++i) {
    if (!v[i].is_number() || !std::isfinite(v[i].get<double>())) {
      return FieldError(source, field, absl::StrCat("element ", i, " is not a finite number"));
    }
    out[i] = v[i].get<double>();
  }
  return absl::OkStatus();
}

// Reads a position (3 finite numbers under `p_key`) and a unit quaternion (4 under `q_key`,
// w x y z, norm within 1e-3 of 1) of the object `j`, whose field name is `field`.
absl::Status ReadPose(const json& j, const std::string& p_key, const std::string& q_key, const std::string& field,
                      const std::string& source, Pose* X) {
  const std::string prefix = field.empty() ? "" : field + ".";
  double p[3], q[4];
  if (auto s = ReadNumbers(j, p_key, 3, prefix + p_key, source, p); !s.ok()) return s;
  if (auto s = ReadNumbers(j, q_key, 4, prefix + q_key, source, q); !s.ok()) return s;
  const double norm = std::sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]);
  if (std::abs(norm - 1.0) > 1e-3) {
    return FieldError(source, prefix + q_key, absl::StrCat("must be a unit quaternion (norm ", norm, ")"));
  }
  X->p = Eigen::Vector3d(p[0], p[1], p[2]);
  X->q = QuatFromWxyz(q).normalized();
  return absl::OkStatus();
}

absl::StatusOr<std::string> RequiredString(const json& j, const std::string& key, const std::string& field,
                                           const std::string& source) {
  if (!j.contains(key)) return FieldError(source, field, "missing");
  if (!j.at(key).is_string() || j.at(key).get<std::string>().empty()) {
    return FieldError(source, field, "must be a non-empty string");
  }
  return j.at(key).get<std::string>();
}

}  // namespace

Pose GroupFrame_W(const Pose& X_W_anchor) {
  Eigen::Vector3d axis = X_W_anchor.q * Eigen::Vector3d::UnitX();
  if (std::hypot(axis.x(), axis.y()) < 0.1) axis = X_W_anchor.q * Eigen::Vector3d::UnitY();
  Pose X_WG;
  X_WG.p = Eigen::Vector3d(X_W_anchor.p.x(), X_W_anchor.p.y(), kTableTop_m);
  X_WG.q = QuatFromYaw(std::atan2(axis.y(), axis.x()));
  return X_WG;
}

std::string FailureAssetToJson(const FailureAsset& a) {
  json objects = json::array();
  for (const auto& o : a.objects) {
    const Eigen::Quaterniond q = o.X_GO.q.normalized();
    objects.push_back({{"name", o.name},
                       {"p_GO_m", {o.X_GO.p.x(), o.X_GO.p.y(), o.X_GO.p.z()}},
                       {"q_GO_wxyz", {q.w(), q.x(), q.y(), q.z()}}});
  }
  json j = {{"flare_failure_asset", 1}, {"task_id", a.task_id}, {"skill", a.skill},
            {"anchor", a.anchor},       {"objects", objects},     {"joints", a.joints_rad}};
  if (a.hand) {
    const Eigen::Quaterniond q = a.hand->X_GE.q.normalized();
    j["hand"] = {{"p_GE_m", {a.hand->X_GE.p.x(), a.hand->X_GE.p.y(), a.hand->X_GE.p.z()}},
                 {"q_GE_wxyz", {q.w(), q.x(), q.y(), q.z()}},
                 {"gripper_closed", a.hand->gripper_closed}};
  }
  if (a.X_WG_failure) {
    const Eigen::Quaterniond q = a.X_WG_failure->q.normalized();
    const Eigen::Vector3d& p = a.X_WG_failure->p;
    j["at_failure"] = {{"p_WG_m", {p.x(), p.y(), p.z()}}, {"q_WG_wxyz", {q.w(), q.x(), q.y(), q.z()}}};
  }
  json src = json::parse(a.source_json, nullptr, false);
  j["source"] = src.is_discarded() ? json::object() : src;
  return j.dump(1);
}

absl::StatusOr<FailureAsset> ParseFailureAsset(const std::string& text, const std::string& source) {
  const json j = json::parse(text, nullptr, false);
  if (j.is_discarded()) return absl::InvalidArgumentError(absl::StrCat(source, ": not valid JSON"));
  if (!j.is_object()) return absl::InvalidArgumentError(absl::StrCat(source, ": expected a JSON object"));
  if (!j.contains("flare_failure_asset") || !j["flare_failure_asset"].is_number_integer() ||
      j["flare_failure_asset"].get<int>() != 1) {
    return FieldError(source, "flare_failure_asset", "must be 1 (the format version)");
  }
  FailureAsset a;
  for (auto [key, out] : {std::pair<const char*, std::string*>{"task_id", &a.task_id}, {"skill", &a.skill},
                          {"anchor", &a.anchor}}) {
    auto s = RequiredString(j, key, key, source);
    if (!s.ok()) return s.status();
    *out = *s;
  }
  if (!j.contains("objects") || !j["objects"].is_array() || j["objects"].empty()) {
    return FieldError(source, "objects", "must be a non-empty list");
  }
  std::set<std::string> seen;
  for (size_t i = 0; i < j["objects"].size(); ++i) {
    const json& o = j["objects"][i];
    const std::string field = absl::StrCat("objects[", i, "]");
    if (!o.is_object()) return FieldError(source, field, "must be an object");
    auto name = RequiredString(o, "name", field + ".name", source);
    if (!name.ok()) return name.status();
    if (!seen.insert(*name).second) return FieldError(source, field + ".name", absl::StrCat("duplicate member '", *name, "'"));
    FailureAssetObject m;
    m.name = *name;
    if (auto s = ReadPose(o, "p_GO_m", "q_GO_wxyz", field, source, &m.X_GO); !s.ok()) return s;
    const Eigen::Vector3d& p = m.X_GO.p;
    if (std::abs(p.x()) > 1.0 || std::abs(p.y()) > 1.0 || p.z() < -0.1 || p.z() > 1.0) {
      return FieldError(source, field + ".p_GO_m", "lies more than 1 m from the anchor or below the table");
    }
    a.objects.push_back(m);
  }
  if (a.objects[0].name != a.anchor) {
    return FieldError(source, "objects[0].name", absl::StrCat("must be the anchor '", a.anchor, "', got '",
                                                              a.objects[0].name, "'"));
  }
  if (j.contains("joints")) {
    if (!j["joints"].is_object()) return FieldError(source, "joints", "must map joint names to radians");
    for (const auto& [name, v] : j["joints"].items()) {
      if (!v.is_number() || !std::isfinite(v.get<double>())) {
        return FieldError(source, "joints." + name, "must be a finite number (radians)");
      }
      a.joints_rad[name] = v.get<double>();
    }
  }
  if (j.contains("hand")) {
    const json& h = j["hand"];
    if (!h.is_object()) return FieldError(source, "hand", "must be an object");
    FailureAssetHand hand;
    if (auto s = ReadPose(h, "p_GE_m", "q_GE_wxyz", "hand", source, &hand.X_GE); !s.ok()) return s;
    if (hand.X_GE.p.norm() > 1.0) return FieldError(source, "hand.p_GE_m", "lies more than 1 m from the group frame");
    if (!h.contains("gripper_closed") || !h["gripper_closed"].is_boolean()) {
      return FieldError(source, "hand.gripper_closed", "must be true or false");
    }
    hand.gripper_closed = h["gripper_closed"].get<bool>();
    a.hand = hand;
  }
  if (j.contains("at_failure")) {
    const json& w = j["at_failure"];
    if (!w.is_object()) return FieldError(source, "at_failure", "must be an object");
    Pose X_WG;
    if (auto s = ReadPose(w, "p_WG_m", "q_WG_wxyz", "at_failure", source, &X_WG); !s.ok()) return s;
    if (std::abs(X_WG.p.x()) > 1.0 || std::abs(X_WG.p.y()) > 1.0 || std::abs(X_WG.p.z() - kTableTop_m) > 0.01) {
      return FieldError(source, "at_failure.p_WG_m",
                        absl::StrCat("must lie on the table top (z ", kTableTop_m, " m, |x| and |y| at most 1 m)"));
    }
    a.X_WG_failure = X_WG;
  }
  if (j.contains("source")) {
    if (!j["source"].is_object()) return FieldError(source, "source", "must be an object");
    a.source_json = j["source"].dump();
  }
  return a;
}

absl::StatusOr<FailureAsset> ReadFailureAssetFile(const std::string& path) {
  std::ifstream in(path);
  if (!in) return absl::NotFoundError(absl::StrCat(path, ": cannot be opened"));
  std::stringstream ss;
  ss << in.rdbuf();
  return ParseFailureAsset(ss.str(), path);
}

absl::StatusOr<std::vector<FailureAsset>> ReadFailureAssetDir(const std::string& dir, const std::string& task_id,
                                                              const std::string& skill) {
  std::error_code ec;
  std::vector<std::string> files;
  for (const auto& e : std::filesystem::directory_iterator(dir, ec)) {
    if (e.path().extension() == ".json") files.push_back(e.path().string());
  }
  if (ec) return absl::NotFoundError(absl::StrCat("asset directory '", dir, "': ", ec.message()));
  std::sort(files.begin(), files.end());
  std::vector<FailureAsset> out;
  for (const auto& f : files) {
    auto a = ReadFailureAssetFile(f);
    if (!a.ok()) return a.status();
    if ((!task_id.empty() && a->task_id != task_id) || (!skill.empty() && a->skill != skill)) continue;
    out.push_back(*std::move(a));
  }
  return out;
}

}  // namespace flare::sim
