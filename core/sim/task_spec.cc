#include <cmath>
#include "core/sim/task_spec.h"

#include <algorithm>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <sstream>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"
#include "core/common/paths.h"
#include "nlohmann/json.hpp"

namespace flare::sim {
namespace {

using nlohmann::json;

absl::Status FieldError(const std::string& source, const std::string& field, const std::string& what) {
  return absl::InvalidArgumentError(absl::StrCat(source, ": field '", field, "': ", what));
}

absl::StatusOr<TaskKind> ParseKind(const std::string& s, const std::string& source) {
  if (s == "stack") return TaskKind::kStack;
  if (s == "stack_three") return TaskKind::kStackThree;
  if (s == "coffee") return TaskKind::kCoffee;
  if (s == "threading") return TaskKind::kThreading;
  if (s == "three_piece_assembly") return TaskKind::kThreePieceAssembly;
  return FieldError(source, "kind", absl::StrCat("unknown kind '", s,
                                                 "' (expected stack, stack_three, coffee, threading, "
                                                 "three_piece_assembly)"));
}

// Reads a [min, max] pair; a single number means a fixed value.
absl::Status ReadRange(const json& j, const std::string& key, const std::string& field, const std::string& source,
                       double* lo, double* hi) {
  if (!j.contains(key)) return FieldError(source, field + "." + key, "missing");
  const json& v = j.at(key);
  if (v.is_number()) {
    *lo = *hi = v.get<double>();
    return absl::OkStatus();
  }
  if (!v.is_array() || v.size() != 2 || !v[0].is_number() || !v[1].is_number()) {
    return FieldError(source, field + "." + key, "expected a number or [min, max]");
  }
  *lo = v[0].get<double>();
  *hi = v[1].get<double>();
  if (*lo > *hi) return FieldError(source, field + "." + key, absl::StrCat("min ", *lo, " > max ", *hi));
  return absl::OkStatus();
}

}  // namespace

const char* TaskKindName(TaskKind kind) {
  switch (kind) {
    case TaskKind::kStack: return "stack";
    case TaskKind::kStackThree: return "stack_three";
    case TaskKind::kCoffee: return "coffee";
    case TaskKind::kThreading: return "threading";
    case TaskKind::kThreePieceAssembly: return "three_piece_assembly";
  }
  return "unknown";
}

absl::StatusOr<TaskSpec> ParseTaskSpec(const std::string& json_text, const std::string& source) {
  json j = json::parse(json_text, nullptr, /*allow_exceptions=*/false);
  if (j.is_discarded()) return absl::InvalidArgumentError(absl::StrCat(source, ": not valid JSON"));
  if (!j.is_object()) return absl::InvalidArgumentError(absl::StrCat(source, ": expected a JSON object"));
  TaskSpec spec;
  spec.source_path = source;
  try {
    for (const char* required : {"id", "kind", "instruction", "placement", "subtasks"}) {
      if (!j.contains(required)) return FieldError(source, required, "missing");
    }
    spec.id = j.at("id").get<std::string>();
    if (spec.id.empty()) return FieldError(source, "id", "empty");
    auto kind = ParseKind(j.at("kind").get<std::string>(), source);
    if (!kind.ok()) return kind.status();
    spec.kind = *kind;
    spec.instruction = j.at("instruction").get<std::string>();
    spec.horizon_steps = j.value("horizon_steps", 500);
    if (spec.horizon_steps < 1 || spec.horizon_steps > 100000) {
      return FieldError(source, "horizon_steps", absl::StrCat("must be in [1, 100000], got ", spec.horizon_steps));
    }
    if (j.contains("expert_settle_before_release")) {
      if (!j["expert_settle_before_release"].is_boolean()) {
        return FieldError(source, "expert_settle_before_release", "must be true or false");
      }
      spec.expert_settle_before_release = j["expert_settle_before_release"].get<bool>();
    }
    for (const json& p : j.at("placement")) {
      PlacementRange r;
      if (!p.contains("object")) return FieldError(source, "placement[].object", "missing");
      r.object = p.at("object").get<std::string>();
      const std::string field = "placement[" + r.object + "]";
      if (auto s = ReadRange(p, "x_m", field, source, &r.x_min_m, &r.x_max_m); !s.ok()) return s;
      if (auto s = ReadRange(p, "y_m", field, source, &r.y_min_m, &r.y_max_m); !s.ok()) return s;
      if (auto s = ReadRange(p, "yaw_rad", field, source, &r.yaw_min_rad, &r.yaw_max_rad); !s.ok()) return s;
      if (std::abs(r.x_min_m) > 0.4 || std::abs(r.x_max_m) > 0.4 || std::abs(r.y_min_m) > 0.4 ||
          std::abs(r.y_max_m) > 0.4) {
        return FieldError(source, field, "x/y must lie on the 0.8 x 0.8 m table (|v| <= 0.4)");
      }
      spec.placement.push_back(r);
    }
    for (const json& s : j.at("subtasks")) {
      Subtask st;
      st.object = s.at("object").get<std::string>();
      st.term_signal = s.value("term_signal", std::string());
      if (s.contains("yaw_symmetry_rad")) {
        const json& y = s.at("yaw_symmetry_rad");
        if (!y.is_number() || y.get<double>() < 0 || y.get<double>() > 2 * M_PI) {
          return FieldError(source, absl::StrCat("subtasks[", spec.subtasks.size(), "].yaw_symmetry_rad"),
                            "must be a number of radians in [0, 2 pi]");
        }
        st.yaw_symmetry_rad = y.get<double>();
      }
      spec.subtasks.push_back(st);
    }
    if (spec.subtasks.empty()) return FieldError(source, "subtasks", "at least one subtask is required");
    for (size_t i = 0; i + 1 < spec.subtasks.size(); ++i) {
      if (spec.subtasks[i].term_signal.empty()) {
        return FieldError(source, absl::StrCat("subtasks[", i, "].term_signal"),
                          "only the last subtask may omit its termination signal");
      }
    }
    if (j.contains("subtask_offset_range")) {
      double lo, hi;
      if (auto s = ReadRange(j, "subtask_offset_range", "", source, &lo, &hi); !s.ok()) return s;
      spec.subtask_offset_min = static_cast<int>(lo);
      spec.subtask_offset_max = static_cast<int>(hi);
    }
    spec.source_selection = j.value("source_selection", std::string("random"));
    if (spec.source_selection != "random" && spec.source_selection != "nearest") {
      return FieldError(source, "source_selection", "expected 'random' or 'nearest', got '" + spec.source_selection + "'");
    }
    spec.nearest_k = j.value("nearest_k", 3);
    if (j.contains("reset_skills")) {
      for (const json& r : j.at("reset_skills")) {
        ResetSkill skill;
        skill.object = r.at("object").get<std::string>();
        skill.instruction = r.at("instruction").get<std::string>();
        for (const json& p : r.value("ood_predicates", json::array())) skill.ood_predicates.push_back(p.get<std::string>());
        const std::string field = "reset_skills[" + skill.object + "]";
        for (const json& g : r.value("error_group", json::array())) skill.error_group.push_back(g.get<std::string>());
        if (skill.error_group.empty()) skill.error_group.push_back(skill.object);
        for (const json& s : r.value("subtasks", json::array())) {
          skill.subtasks.push_back({s.at("object").get<std::string>(), s.value("term_signal", std::string())});
        }
        if (skill.subtasks.empty()) {
          skill.subtasks = {{skill.error_group[0], "grasp"}, {skill.error_group[0], ""}};
        }
        for (size_t i = 0; i + 1 < skill.subtasks.size(); ++i) {
          if (skill.subtasks[i].term_signal.empty()) {
            return FieldError(source, absl::StrCat(field, ".subtasks[", i, "].term_signal"),
                              "only the last subtask may omit its termination signal");
          }
        }
        skill.horizon_steps = r.value("horizon_steps", 300);
        if (skill.horizon_steps < 1 || skill.horizon_steps > 100000) {
          return FieldError(source, field + ".horizon_steps", "must be in [1, 100000]");
        }
        skill.hand_start_prob = r.value("hand_start_prob", 0.0);
        if (!(skill.hand_start_prob >= 0 && skill.hand_start_prob <= 1)) {
          return FieldError(source, field + ".hand_start_prob", "must be in [0, 1]");
        }
        skill.hand_home_tol_m = r.value("hand_home_tol_m", 0.0);
        if (!(skill.hand_home_tol_m >= 0 && skill.hand_home_tol_m <= 0.2)) {
          return FieldError(source, field + ".hand_home_tol_m", "must be in [0, 0.2] (metres from the home grip site)");
        }
        skill.group_placement = r.value("group_placement", std::string("random"));
        if (skill.group_placement != "random" && skill.group_placement != "task_range") {
          return FieldError(source, field + ".group_placement",
                            "expected 'random' or 'task_range', got '" + skill.group_placement + "'");
        }
        if (skill.group_placement == "task_range" &&
            std::none_of(spec.placement.begin(), spec.placement.end(),
                         [&](const PlacementRange& p) { return p.object == skill.error_group[0]; })) {
          return FieldError(source, field + ".group_placement",
                            "'task_range' needs a placement range for the anchor '" + skill.error_group[0] + "'");
        }
        spec.reset_skills.push_back(skill);
      }
    }
    spec.agentview_distance_scale = j.value("agentview_distance_scale", 1.0);
  } catch (const json::exception& e) {
    return absl::InvalidArgumentError(absl::StrCat(source, ": wrong type in task file: ", e.what()));
  }
  return spec;
}

const ResetSkill* FindResetSkill(const TaskSpec& spec, const std::string& skill) {
  for (const auto& s : spec.reset_skills)
    if (s.object == skill) return &s;
  return nullptr;
}

absl::StatusOr<TaskSpec> MakeResetTaskSpec(const TaskSpec& task, const std::string& skill,
                                           std::vector<FailureAsset> assets) {
  const ResetSkill* rs = FindResetSkill(task, skill);
  if (rs == nullptr) {
    std::vector<std::string> names;
    for (const auto& s : task.reset_skills) names.push_back(s.object);
    return absl::NotFoundError(absl::StrCat("task ", task.id, " has no reset skill '", skill, "' (it has: ",
                                            names.empty() ? "none" : absl::StrJoin(names, ", "), ")"));
  }
  for (size_t i = 0; i < assets.size(); ++i) {
    if (assets[i].task_id != task.id || assets[i].skill != skill) {
      return absl::InvalidArgumentError(absl::StrCat("failure asset ", i, " is for task ", assets[i].task_id,
                                                     ", skill ", assets[i].skill, "; expected ", task.id, ", ", skill));
    }
  }
  TaskSpec out = task;
  out.reset_skill = skill;
  out.instruction = rs->instruction;
  out.subtasks = rs->subtasks;
  out.horizon_steps = rs->horizon_steps;
  out.source_selection = "random";
  out.failure_assets = std::move(assets);
  return out;
}

absl::StatusOr<TaskSpec> ApplyEnvKwargs(const TaskSpec& task, const std::string& env_kwargs_json,
                                        const std::string& where) {
  const json j = json::parse(env_kwargs_json, nullptr, false);
  if (j.is_discarded() || !j.is_object()) return absl::InvalidArgumentError(absl::StrCat(where, ": env_kwargs is not a JSON object"));
  if (!j.contains("reset_skill")) return task;
  if (!j["reset_skill"].is_string()) return FieldError(where, "env_kwargs.reset_skill", "must be a string");
  std::vector<FailureAsset> assets;
  if (j.contains("failure_assets")) {
    if (!j["failure_assets"].is_array()) return FieldError(where, "env_kwargs.failure_assets", "must be a list");
    for (size_t i = 0; i < j["failure_assets"].size(); ++i) {
      auto a = ParseFailureAsset(j["failure_assets"][i].dump(), absl::StrCat(where, ": env_kwargs.failure_assets[", i, "]"));
      if (!a.ok()) return a.status();
      assets.push_back(*std::move(a));
    }
  }
  return MakeResetTaskSpec(task, j["reset_skill"].get<std::string>(), std::move(assets));
}

std::string EnvKwargsJson(const TaskSpec& spec) {
  json j = {{"task_id", spec.id}, {"control_freq", 20}, {"horizon", spec.horizon_steps}, {"controller", "OSC_POSE"}};
  if (!spec.reset_skill.empty()) {
    j["reset_skill"] = spec.reset_skill;
    json assets = json::array();
    for (const auto& a : spec.failure_assets) assets.push_back(json::parse(FailureAssetToJson(a)));
    j["failure_assets"] = assets;
  }
  return j.dump();
}

std::string DefaultTaskConfigDir() {
  if (const char* env = std::getenv("FLARE_CONFIG_DIR"); env != nullptr && *env != '\0') return env;
  return ProjectRoot() + "/configs/tasks";
}

absl::StatusOr<TaskSpec> LoadTaskSpec(const std::string& config_dir, const std::string& task_id) {
  const std::string path = config_dir + "/" + task_id + ".json";
  std::ifstream in(path);
  if (!in) {
    auto ids = ListTaskIds(config_dir);
    std::string known = ids.ok() ? absl::StrJoin(*ids, ", ") : std::string("(none)");
    return absl::NotFoundError(absl::StrCat("unknown task '", task_id, "' (known: ", known, ")"));
  }
  std::stringstream ss;
  ss << in.rdbuf();
  auto spec = ParseTaskSpec(ss.str(), path);
  if (!spec.ok()) return spec.status();
  if (spec->id != task_id) {
    return absl::InvalidArgumentError(absl::StrCat(path, ": field 'id' is '", spec->id, "', expected '", task_id, "'"));
  }
  return spec;
}

absl::StatusOr<std::vector<std::string>> ListTaskIds(const std::string& config_dir) {
  std::error_code ec;
  std::vector<std::string> ids;
  for (const auto& entry : std::filesystem::directory_iterator(config_dir, ec)) {
    if (entry.path().extension() == ".json") ids.push_back(entry.path().stem().string());
  }
  if (ec) return absl::NotFoundError(absl::StrCat("task config directory '", config_dir, "': ", ec.message()));
  std::sort(ids.begin(), ids.end());
  return ids;
}

}  // namespace flare::sim
