#include "core/arbiter/episode_io.h"

#include <cstdio>
#include <filesystem>
#include <fstream>
#include <sstream>

#include <nlohmann/json.hpp>

#include "absl/strings/str_cat.h"
#include "absl/strings/strip.h"
#include "core/arbiter/media.h"
#include "core/common/json_lines.h"

namespace flare::arbiter {
namespace {

using nlohmann::json;
namespace fs = std::filesystem;

absl::StatusOr<std::string> ReadAll(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) return absl::NotFoundError(absl::StrCat(path, ": cannot be opened"));
  std::stringstream ss;
  ss << in.rdbuf();
  return ss.str();
}

absl::Status Bad(const std::string& where, const std::string& what) {
  return absl::InvalidArgumentError(absl::StrCat(where, ": ", what));
}

}  // namespace


absl::Status WriteEpisodeFile(const Episode& e, const std::string& path, int quality) {
  const fs::path p(path);
  const fs::path dir = p.parent_path().empty() ? fs::path(".") : p.parent_path();
  std::error_code ec;
  fs::create_directories(dir, ec);
  json frames = json::array();
  for (const Frame& f : e.frames) {
    json images = json::object();
    for (const FrameImage& im : f.images) {
      absl::StatusOr<std::string> jpeg = FrameJpeg(im, quality);
      if (!jpeg.ok()) return jpeg.status();
      const std::string name = absl::StrCat(p.stem().string(), "_", f.step, "_", im.name, ".jpg");
      if (auto st = WriteFileAtomically((dir / name).string(), *jpeg); !st.ok()) return st;
      images[im.name] = name;
    }
    json j = {{"step", f.step}, {"time_s", f.time_s}, {"images", images}};
    if (f.privileged.has_value()) {
      j["privileged"] = {{"ood_predicates", f.privileged->ood_predicates},
                         {"subtask_signals", f.privileged->subtask_signals},
                         {"moving_objects", f.privileged->moving_objects},
                         {"success", f.privileged->success}};
    }
    frames.push_back(j);
  }
  json doc = {{"episode_id", e.episode_id}, {"task_id", e.task.task_id}, {"num_steps", e.num_steps}, {"frames", frames}};
  return WriteFileAtomically(path, doc.dump());
}

absl::StatusOr<Episode> ReadEpisodeFile(const std::string& path) {
  absl::StatusOr<std::string> text = ReadAll(path);
  if (!text.ok()) return text.status();
  const json j = json::parse(*text, nullptr, false);
  if (j.is_discarded() || !j.is_object()) return Bad(path, "not a JSON object");
  Episode e;
  if (!j.contains("task_id") || !j["task_id"].is_string()) return Bad(path, "\"task_id\" must be a string");
  e.task.task_id = j["task_id"];
  if (j.contains("episode_id") && j["episode_id"].is_string()) e.episode_id = j["episode_id"];
  if (j.contains("num_steps") && j["num_steps"].is_number_integer()) e.num_steps = j["num_steps"];
  if (!j.contains("frames") || !j["frames"].is_array()) return Bad(path, "\"frames\" must be a list");
  const fs::path dir = fs::path(path).parent_path();
  for (size_t i = 0; i < j["frames"].size(); ++i) {
    const json& jf = j["frames"][i];
    const std::string where = absl::StrCat(path, ": frames[", i, "]");
    if (!jf.is_object() || !jf.contains("step") || !jf["step"].is_number_integer()) return Bad(where, "\"step\" must be an integer");
    Frame f;
    f.step = jf["step"];
    f.time_s = jf.value("time_s", f.step * 0.05);
    if (jf.contains("images")) {
      if (!jf["images"].is_object()) return Bad(where, "\"images\" must map camera names to JPEG files");
      for (const auto& [camera, file] : jf["images"].items()) {
        if (!file.is_string()) return Bad(where, absl::StrCat("images.", camera, " must be a file name"));
        absl::StatusOr<std::string> jpeg = ReadAll((dir / file.get<std::string>()).string());
        if (!jpeg.ok()) return jpeg.status();
        f.images.push_back({camera, {}, *std::move(jpeg)});
      }
    }
    if (jf.contains("privileged")) {
      const json& jp = jf["privileged"];
      PrivilegedSnapshot p;
      if (!jp.is_object()) return Bad(where, "\"privileged\" must be an object");
      try {
        if (jp.contains("ood_predicates")) p.ood_predicates = jp["ood_predicates"].get<std::map<std::string, bool>>();
        if (jp.contains("subtask_signals")) p.subtask_signals = jp["subtask_signals"].get<std::map<std::string, int>>();
        if (jp.contains("moving_objects")) p.moving_objects = jp["moving_objects"].get<std::vector<std::string>>();
        p.success = jp.value("success", false);
      } catch (const json::exception& ex) {
        return Bad(where, absl::StrCat("\"privileged\": ", ex.what()));
      }
      f.privileged = std::move(p);
    }
    e.frames.push_back(std::move(f));
  }
  return e;
}

absl::StatusOr<std::vector<Label>> ReadLabels(const std::string& path) {
  const fs::path dir = fs::path(path).parent_path();
  std::vector<Label> labels;
  const absl::Status read = ForEachJsonLine(path, [&](const json& j, const std::string& where) -> absl::Status {
    Label l;
    for (const char* key : {"episode_id", "task_id", "episode"}) {
      if (!j.contains(key) || !j[key].is_string()) return Bad(where, absl::StrCat("\"", key, "\" must be a string"));
    }
    l.episode_id = j["episode_id"];
    l.task_id = j["task_id"];
    l.episode_path = (dir / j["episode"].get<std::string>()).string();
    if (!j.contains("label") || !j["label"].is_object()) return Bad(where, "\"label\" must be an object");
    const json& lj = j["label"];
    const std::string s = lj.value("recovery_strategy", "");
    if (s == "retry") l.recovery_strategy = RecoveryStrategy::kRetry;
    else if (s == "reset") l.recovery_strategy = RecoveryStrategy::kReset;
    else if (s == "unrecoverable") l.unrecoverable = true;  // recovery_strategy stays kUnspecified
    else {
      return Bad(where, absl::StrCat("label.recovery_strategy is \"", s,
                                     "\"; it must be \"retry\", \"reset\" or \"unrecoverable\""));
    }
    if (lj.contains("reset_object") && lj["reset_object"].is_string()) l.reset_object = lj["reset_object"];
    if (l.recovery_strategy == RecoveryStrategy::kReset && l.reset_object.empty()) {
      return Bad(where, "label.reset_object is required with \"reset\"");
    }
    if (!lj.contains("failure_timestep") || !lj["failure_timestep"].is_number_integer()) {
      return Bad(where, "label.failure_timestep must be an integer (-1 when unknown)");
    }
    l.failure_timestep = lj["failure_timestep"];
    labels.push_back(std::move(l));
    return absl::OkStatus();
  });
  if (!read.ok()) return read;
  if (labels.empty()) return Bad(path, "no labels");
  return labels;
}

}  // namespace flare::arbiter
