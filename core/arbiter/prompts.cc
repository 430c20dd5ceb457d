#include "core/arbiter/prompts.h"

#include <algorithm>
#include <cstdlib>
#include <fstream>
#include <set>
#include <sstream>

#include <nlohmann/json.hpp>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"
#include "core/common/paths.h"

namespace flare::arbiter {
namespace {

using nlohmann::json;

absl::Status FieldError(const std::string& source, const std::string& field, const std::string& what) {
  return absl::InvalidArgumentError(absl::StrCat(source, ": field \"", field, "\" ", what));
}

absl::StatusOr<std::string> GetString(const json& j, const std::string& key, const std::string& source,
                                      const std::string& path) {
  if (!j.contains(key)) return FieldError(source, path + key, "is missing");
  if (!j[key].is_string() || j[key].get<std::string>().empty()) {
    return FieldError(source, path + key, absl::StrCat("must be a non-empty string, got ", j[key].dump()));
  }
  return j[key].get<std::string>();
}

absl::StatusOr<std::vector<std::string>> GetStrings(const json& j, const std::string& key, const std::string& source,
                                                    const std::string& path, bool allow_empty) {
  if (!j.contains(key)) return FieldError(source, path + key, "is missing");
  if (!j[key].is_array()) return FieldError(source, path + key, "must be a list of strings");
  std::vector<std::string> out;
  for (const auto& v : j[key]) {
    if (!v.is_string() || v.get<std::string>().empty()) {
      return FieldError(source, path + key, absl::StrCat("holds ", v.dump(), ", not a non-empty string"));
    }
    out.push_back(v.get<std::string>());
  }
  if (out.empty() && !allow_empty) return FieldError(source, path + key, "is empty");
  return out;
}

// Every {{name}} in `text` must be a known variable.
absl::Status CheckVariables(const std::string& text, const std::string& source, const std::string& field) {
  const auto& known = PromptVariables();
  size_t p = 0;
  while ((p = text.find("{{", p)) != std::string::npos) {
    const size_t e = text.find("}}", p);
    if (e == std::string::npos) return FieldError(source, field, "has an unclosed \"{{\"");
    const std::string name = text.substr(p + 2, e - p - 2);
    if (std::find(known.begin(), known.end(), name) == known.end()) {
      return FieldError(source, field, absl::StrCat("uses the unknown variable {{", name, "}} (known: ",
                                                    absl::StrJoin(known, ", "), ")"));
    }
    p = e + 2;
  }
  return absl::OkStatus();
}

std::string ReadFile(const std::string& path, bool* ok) {
  std::ifstream in(path, std::ios::binary);
  *ok = static_cast<bool>(in);
  std::stringstream ss;
  ss << in.rdbuf();
  return ss.str();
}

std::string Bullets(const std::vector<std::string>& items) {
  std::string out;
  for (size_t i = 0; i < items.size(); ++i) absl::StrAppend(&out, i + 1, ". ", items[i], "\n");
  return out;
}

std::vector<std::string> ResettableObjects(const TaskContext& task) {
  std::vector<std::string> out;
  for (const auto& skill : task.reset_skills) out.push_back(skill.object);
  return out;
}

std::map<std::string, std::string> CommonVars(const PromptConfig& config, const TaskContext& task) {
  std::vector<std::string> scene;
  for (const auto& [name, description] : config.object_descriptions) {
    scene.push_back(absl::StrCat("- ", name, ": ", description));
  }
  const std::vector<std::string> resettable = ResettableObjects(task);
  return {{"instruction", task.instruction},
          {"task_id", task.task_id},
          {"scene_objects", absl::StrJoin(scene, "\n")},
          {"resettable_objects", resettable.empty() ? "(none)" : absl::StrJoin(resettable, ", ")},
          {"reset_order", config.reset_order.empty() ? "(none)" : absl::StrJoin(config.reset_order, ", then ")}};
}

}  // namespace

std::vector<std::string> PromptConfig::KnownObjects() const {
  std::vector<std::string> out;
  for (const auto& [name, description] : object_descriptions) out.push_back(name);
  return out;
}

const std::vector<std::string>& PromptVariables() {
  static const std::vector<std::string> kVars = {"instruction", "task_id",   "scene_objects", "resettable_objects",
                                                 "reset_order", "num_frames", "frame_steps", "num_steps",
                                                 "max_step",    "fps",        "letters",     "active_reset_skill"};
  return kVars;
}

absl::StatusOr<std::string> RenderTemplate(const std::string& text, const std::map<std::string, std::string>& vars) {
  std::string out;
  size_t p = 0;
  while (true) {
    const size_t s = text.find("{{", p);
    if (s == std::string::npos) break;
    const size_t e = text.find("}}", s);
    if (e == std::string::npos) return absl::InvalidArgumentError("template has an unclosed \"{{\"");
    const std::string name = text.substr(s + 2, e - s - 2);
    auto it = vars.find(name);
    if (it == vars.end()) return absl::InvalidArgumentError(absl::StrCat("template variable {{", name, "}} has no value"));
    out.append(text, p, s - p);
    out.append(it->second);
    p = e + 2;
  }
  out.append(text, p, std::string::npos);
  return out;
}

absl::StatusOr<PromptConfig> ParsePromptConfig(const std::string& json_text, const std::string& source) {
  const json j = json::parse(json_text, nullptr, false);
  if (j.is_discarded() || !j.is_object()) {
    return absl::InvalidArgumentError(absl::StrCat(source, ": not a JSON object"));
  }
  static const std::set<std::string> kTop = {"task_kind", "task_ids", "objects", "reset_order",
                                             "predicates", "analysis", "monitor", "comment"};
  for (const auto& [key, value] : j.items()) {
    if (!kTop.count(key)) return FieldError(source, key, "is not a known field");
  }
  PromptConfig c;
  c.source_path = source;
  auto kind = GetString(j, "task_kind", source, "");
  if (!kind.ok()) return kind.status();
  c.task_kind = *kind;
  if (j.contains("task_ids")) {
    auto ids = GetStrings(j, "task_ids", source, "", true);
    if (!ids.ok()) return ids.status();
    c.task_ids = *ids;
  }
  if (!j.contains("objects") || !j["objects"].is_object() || j["objects"].empty()) {
    return FieldError(source, "objects", "must map each object name to its description");
  }
  for (const auto& [name, d] : j["objects"].items()) {
    if (!d.is_string() || d.get<std::string>().empty()) {
      return FieldError(source, "objects." + name, "must be a non-empty description");
    }
    c.object_descriptions[name] = d.get<std::string>();
  }
  auto order = GetStrings(j, "reset_order", source, "", true);
  if (!order.ok()) return order.status();
  c.reset_order = *order;
  for (const auto& o : c.reset_order) {
    if (!c.object_descriptions.count(o)) {
      return FieldError(source, "reset_order", absl::StrCat("names \"", o, "\", which is not in \"objects\""));
    }
  }
  if (j.contains("predicates")) {
    if (!j["predicates"].is_object()) return FieldError(source, "predicates", "must be an object");
    for (const auto& [name, p] : j["predicates"].items()) {
      const std::string path = "predicates." + name + ".";
      if (!p.is_object()) return FieldError(source, "predicates." + name, "must be an object");
      PredicateFacts facts;
      auto reason = GetString(p, "reason", source, path);
      if (!reason.ok()) return reason.status();
      facts.reason = *reason;
      auto group = GetStrings(p, "error_group", source, path, false);
      if (!group.ok()) return group.status();
      for (const auto& o : *group) {
        if (!c.object_descriptions.count(o)) {
          return FieldError(source, path + "error_group", absl::StrCat("names \"", o, "\", which is not in \"objects\""));
        }
      }
      facts.error_group = *group;
      if (p.contains("recovery")) {
        if (!p["recovery"].is_string() || (p["recovery"] != "retry" && p["recovery"] != "reset")) {
          return FieldError(source, path + "recovery", "must be \"retry\" or \"reset\"");
        }
        facts.task_recovers = p["recovery"] == "retry";
      }
      c.predicates[name] = facts;
    }
  }
  // Analysis template.
  if (!j.contains("analysis") || !j["analysis"].is_object()) return FieldError(source, "analysis", "is missing");
  const json& a = j["analysis"];
  struct Field {
    const json* j;
    const char* key;
    std::string* out;
    const char* path;
  };
  const json& m = j.contains("monitor") ? j["monitor"] : json::object();
  if (!j.contains("monitor") || !m.is_object()) return FieldError(source, "monitor", "is missing");
  for (const Field& f : {Field{&a, "background", &c.background, "analysis."},
                         Field{&a, "objects", &c.objects_section, "analysis."},
                         Field{&a, "error_group", &c.error_group_section, "analysis."},
                         Field{&a, "blocking_rule", &c.blocking_rule, "analysis."},
                         Field{&a, "output", &c.output_section, "analysis."},
                         Field{&m, "background", &c.monitor_background, "monitor."},
                         Field{&m, "valid_option", &c.valid_option, "monitor."},
                         Field{&m, "reset_done_option", &c.reset_done_option, "monitor."},
                         Field{&m, "answer_sentence", &c.answer_sentence, "monitor."}}) {
    auto s = GetString(*f.j, f.key, source, f.path);
    if (!s.ok()) return s.status();
    if (auto st = CheckVariables(*s, source, std::string(f.path) + f.key); !st.ok()) return st;
    *f.out = *s;
  }
  if (c.answer_sentence.find("{{letters}}") == std::string::npos) {
    return FieldError(source, "monitor.answer_sentence", "must contain {{letters}}");
  }
  auto tasks = GetStrings(a, "tasks", source, "analysis.", false);
  if (!tasks.ok()) return tasks.status();
  c.analysis_tasks = *tasks;
  auto steps = GetStrings(m, "steps", source, "monitor.", false);
  if (!steps.ok()) return steps.status();
  c.monitor_steps = *steps;
  for (const auto& t : c.analysis_tasks) {
    if (auto st = CheckVariables(t, source, "analysis.tasks"); !st.ok()) return st;
  }
  if (m.contains("reset_options")) {
    if (!m["reset_options"].is_object()) return FieldError(source, "monitor.reset_options", "must be an object");
    for (const auto& [object, text] : m["reset_options"].items()) {
      if (!text.is_string() || text.get<std::string>().empty()) {
        return FieldError(source, "monitor.reset_options." + object, "must be a non-empty string");
      }
      if (std::find(c.reset_order.begin(), c.reset_order.end(), object) == c.reset_order.end()) {
        return FieldError(source, "monitor.reset_options." + object, "is not in reset_order");
      }
      c.reset_options[object] = text.get<std::string>();
    }
  }
  for (const auto& o : c.reset_order) {
    if (!c.reset_options.count(o)) return FieldError(source, "monitor.reset_options", absl::StrCat("lacks \"", o, "\""));
  }
  return c;
}

std::string DefaultPromptDir() {
  if (const char* dir = std::getenv("FLARE_PROMPT_DIR"); dir != nullptr && *dir != '\0') return dir;
  return flare::ProjectRoot() + "/configs/prompts";
}

absl::StatusOr<PromptConfig> LoadPromptConfig(const std::string& dir, const sim::TaskSpec& spec) {
  bool ok = false;
  std::string path = absl::StrCat(dir, "/", spec.id, ".json");
  std::string text = ReadFile(path, &ok);
  if (!ok) {
    path = absl::StrCat(dir, "/", sim::TaskKindName(spec.kind), ".json");
    text = ReadFile(path, &ok);
  }
  if (!ok) {
    return absl::NotFoundError(absl::StrCat("no prompt config for task ", spec.id, ": neither ", dir, "/", spec.id,
                                            ".json nor ", path, " exists"));
  }
  absl::StatusOr<PromptConfig> config = ParsePromptConfig(text, path);
  if (!config.ok()) return config.status();
  if (config->task_kind != sim::TaskKindName(spec.kind)) {
    return FieldError(path, "task_kind", absl::StrCat("is \"", config->task_kind, "\" but task ", spec.id, " is \"",
                                                      sim::TaskKindName(spec.kind), "\""));
  }
  // Every reset skill of the task needs a place in reset_order and facts for its predicates.
  for (const auto& skill : spec.reset_skills) {
    if (std::find(config->reset_order.begin(), config->reset_order.end(), skill.object) == config->reset_order.end()) {
      return FieldError(path, "reset_order", absl::StrCat("lacks \"", skill.object, "\", a reset skill of ", spec.id));
    }
    for (const auto& p : skill.ood_predicates) {
      if (!config->predicates.count(p)) {
        return FieldError(path, "predicates", absl::StrCat("lacks \"", p, "\", a predicate of ", spec.id));
      }
    }
  }
  return config;
}

TaskContext ContextFromSpec(const sim::TaskSpec& spec) {
  TaskContext t;
  t.task_id = spec.id;
  t.instruction = spec.instruction;
  for (const auto& s : spec.reset_skills) t.reset_skills.push_back({s.object, s.instruction, s.ood_predicates});
  return t;
}

absl::StatusOr<std::string> RenderAnalysisPrompt(const PromptConfig& config, const TaskContext& task,
                                                 const AnalysisPromptInputs& inputs) {
  std::map<std::string, std::string> vars = CommonVars(config, task);
  vars["num_frames"] = absl::StrCat(inputs.num_frames);
  vars["frame_steps"] = inputs.frame_steps.empty()
                            ? absl::StrCat("0 to ", std::max(0, inputs.num_steps - 1), " (a video)")
                            : absl::StrJoin(inputs.frame_steps, ", ");
  vars["num_steps"] = absl::StrCat(inputs.num_steps);
  vars["max_step"] = absl::StrCat(std::max(0, inputs.num_steps - 1));
  vars["fps"] = inputs.fps > 0 ? absl::StrCat(inputs.fps) : "unknown";
  vars["letters"] = "";
  vars["active_reset_skill"] = "";
  std::string text;
  for (const std::string* section : {&config.background, &config.objects_section, &config.error_group_section,
                                     &config.blocking_rule}) {
    absl::StatusOr<std::string> s = RenderTemplate(*section, vars);
    if (!s.ok()) return s.status();
    absl::StrAppend(&text, *s, "\n\n");
  }
  std::vector<std::string> tasks;
  for (const auto& t : config.analysis_tasks) {
    absl::StatusOr<std::string> s = RenderTemplate(t, vars);
    if (!s.ok()) return s.status();
    tasks.push_back(*s);
  }
  absl::StrAppend(&text, Bullets(tasks), "\n");
  absl::StatusOr<std::string> out = RenderTemplate(config.output_section, vars);
  if (!out.ok()) return out.status();
  absl::StrAppend(&text, *out);
  return text;
}

std::vector<MonitorOption> MonitorOptions(const PromptConfig& config, const TaskContext& task,
                                          const std::string& active_reset_skill) {
  std::vector<MonitorOption> options;
  options.push_back({"A", active_reset_skill.empty() ? config.valid_option : config.reset_done_option, ""});
  char letter = 'B';
  for (const auto& object : config.reset_order) {
    const bool in_task = std::any_of(task.reset_skills.begin(), task.reset_skills.end(),
                                     [&](const ResetSkillInfo& s) { return s.object == object; });
    if (!in_task) continue;
    auto it = config.reset_options.find(object);
    options.push_back({std::string(1, letter++), it->second, object});
  }
  return options;
}

absl::StatusOr<std::string> RenderMonitorPrompt(const PromptConfig& config, const MonitorWindow& window,
                                                const std::vector<MonitorOption>& options) {
  std::map<std::string, std::string> vars = CommonVars(config, window.task);
  std::vector<std::string> letters, steps;
  for (const auto& o : options) letters.push_back(o.letter);
  for (const auto& f : window.frames) steps.push_back(absl::StrCat(f.step));
  vars["letters"] = absl::StrJoin(letters, ", ");
  vars["num_frames"] = absl::StrCat(window.frames.size());
  vars["frame_steps"] = absl::StrJoin(steps, ", ");
  vars["num_steps"] = "";
  vars["max_step"] = "";
  vars["fps"] = "";
  vars["active_reset_skill"] = window.active_reset_skill.empty() ? "none" : window.active_reset_skill;
  std::string text;
  absl::StatusOr<std::string> bg = RenderTemplate(config.monitor_background, vars);
  if (!bg.ok()) return bg.status();
  absl::StrAppend(&text, *bg, "\n\n");
  std::vector<std::string> rendered_steps;
  for (const auto& s : config.monitor_steps) {
    absl::StatusOr<std::string> r = RenderTemplate(s, vars);
    if (!r.ok()) return r.status();
    rendered_steps.push_back(*r);
  }
  absl::StrAppend(&text, Bullets(rendered_steps), "\n");
  for (const auto& o : options) absl::StrAppend(&text, o.letter, ". ", o.description, "\n");
  absl::StatusOr<std::string> answer = RenderTemplate(config.answer_sentence, vars);
  if (!answer.ok()) return answer.status();
  absl::StrAppend(&text, "\n", *answer);
  return text;
}

std::string AnalysisJsonSchema(const TaskContext& task, bool gemini_dialect) {
  json objects = json::array();
  for (const auto& s : task.reset_skills) objects.push_back(s.object);
  json schema;
  if (gemini_dialect) {
    // Gemini's responseSchema is an OpenAPI subset: upper-case types, "nullable" instead of null types.
    schema = {{"type", "OBJECT"},
              {"properties",
               {{"failure_reason", {{"type", "STRING"}}},
                {"recovery_strategy", {{"type", "STRING"}, {"enum", {"retry", "reset"}}}},
                {"reset_object", {{"type", "STRING"}, {"nullable", true}}},
                {"error_group", {{"type", "ARRAY"}, {"items", {{"type", "STRING"}}}}},
                {"failure_timestep", {{"type", "INTEGER"}}},
                {"failure_description", {{"type", "STRING"}}},
                {"confidence", {{"type", "NUMBER"}}}}},
              {"required", {"failure_reason", "recovery_strategy", "reset_object", "error_group", "failure_timestep",
                            "failure_description", "confidence"}}};
    if (!objects.empty()) schema["properties"]["reset_object"]["enum"] = objects;
  } else {
    json object_enum = objects;
    object_enum.push_back(nullptr);
    schema = {{"type", "object"},
              {"additionalProperties", false},
              {"properties",
               {{"failure_reason", {{"type", "string"}}},
                {"recovery_strategy", {{"type", "string"}, {"enum", {"retry", "reset"}}}},
                {"reset_object", {{"type", {"string", "null"}}, {"enum", object_enum}}},
                {"error_group", {{"type", "array"}, {"items", {{"type", "string"}}}}},
                {"failure_timestep", {{"type", "integer"}}},
                {"failure_description", {{"type", "string"}}},
                {"confidence", {{"type", "number"}, {"minimum", 0}, {"maximum", 1}}}}},
              {"required", {"failure_reason", "recovery_strategy", "reset_object", "error_group", "failure_timestep",
                            "failure_description", "confidence"}}};
  }
  return schema.dump();
}

}  // namespace flare::arbiter
