#include "core/augment/source.h"

#include <cctype>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"
#include "core/common/status_macros.h"
#include "core/data/hdf5_writer.h"

namespace flare::augment {

std::string TaskIdFromEnvName(const std::string& env_name) {
  std::string out;
  for (size_t i = 0; i < env_name.size(); ++i) {
    const char c = env_name[i];
    if (std::isupper(static_cast<unsigned char>(c))) {
      if (!out.empty() && out.back() != '_') out += '_';
      out += static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
    } else {
      out += c;
    }
  }
  return out;
}

std::string EnvNameFromTaskId(const std::string& task_id) {
  std::string out;
  bool up = true;
  for (char c : task_id) {
    if (c == '_') {
      up = true;
      continue;
    }
    out += up ? static_cast<char>(std::toupper(static_cast<unsigned char>(c))) : c;
    up = false;
  }
  // The variant suffix keeps its underscore: "StackThreeD1" -> "StackThree_D1".
  if (out.size() >= 2 && (out.compare(out.size() - 2, 2, "D0") == 0 || out.compare(out.size() - 2, 2, "D1") == 0)) {
    out.insert(out.size() - 2, "_");
  }
  return out;
}

int FirstRisingEdge(const std::vector<int>& signal) {
  for (size_t t = 1; t < signal.size(); ++t) {
    if (signal[t - 1] == 0 && signal[t] != 0) return static_cast<int>(t);
  }
  return -1;
}

absl::StatusOr<SourceDemo> MakeSourceDemo(const sim::TaskSpec& spec, const data::EpisodeRecord& r,
                                          const std::string& name, int index, const std::string& where) {
  const size_t N = r.actions.size();
  if (r.target_pose_W.empty()) {
    return absl::InvalidArgumentError(absl::StrCat(
        where, " has no datagen_info (target_pose, gripper_action, object_poses, subtask_term_signals): "
               "not a MimicGen source; record one with `flare demos` or MimicGen's prepare_src_dataset"));
  }
  if (N < 2 || r.target_pose_W.size() != N || r.gripper_action.size() != N) {
    return absl::InvalidArgumentError(absl::StrCat(where, ": datagen_info has ", r.target_pose_W.size(),
                                                   " target poses and ", r.gripper_action.size(),
                                                   " gripper actions for ", N, " steps (need >= 2, equal)"));
  }
  SourceDemo d;
  d.name = name;
  d.index = index;
  d.target_pose_W = r.target_pose_W;
  d.gripper_action = r.gripper_action;
  d.eef_pose_W = r.eef_pose_W.size() == N ? r.eef_pose_W : r.target_pose_W;
  std::vector<std::string> objects, signals;
  for (const auto& [k, v] : r.object_poses_W) objects.push_back(k);
  for (const auto& [k, v] : r.subtask_term_signals) signals.push_back(k);
  for (size_t i = 0; i < spec.subtasks.size(); ++i) {
    const sim::Subtask& st = spec.subtasks[i];
    auto it = r.object_poses_W.find(st.object);
    if (it == r.object_poses_W.end()) {
      return absl::InvalidArgumentError(absl::StrCat(where, ": datagen_info/object_poses lacks '", st.object,
                                                     "', the reference object of subtask ", i, " of task ", spec.id,
                                                     " (it has: ", absl::StrJoin(objects, ", "), ")"));
    }
    d.subtask_object_pose_W.push_back(it->second);
    if (i + 1 == spec.subtasks.size()) break;  // the last subtask ends with the demo
    auto sit = r.subtask_term_signals.find(st.term_signal);
    if (sit == r.subtask_term_signals.end()) {
      return absl::InvalidArgumentError(absl::StrCat(where, ": datagen_info/subtask_term_signals lacks '",
                                                     st.term_signal, "', which ends subtask ", i, " of task ", spec.id,
                                                     " (it has: ", signals.empty() ? "none" : absl::StrJoin(signals, ", "),
                                                     ")"));
    }
    const int b = FirstRisingEdge(sit->second);
    if (b < 0) {
      return absl::InvalidArgumentError(absl::StrCat(where, ": subtask signal '", st.term_signal,
                                                     "' never goes from 0 to 1, so subtask ", i,
                                                     " cannot be segmented"));
    }
    if (!d.boundaries.empty() && b <= d.boundaries.back()) {
      return absl::InvalidArgumentError(absl::StrCat(where, ": subtask signal '", st.term_signal, "' first rises at step ",
                                                     b, ", not after the previous subtask's boundary at step ",
                                                     d.boundaries.back()));
    }
    if (b >= static_cast<int>(N) - 1) {
      return absl::InvalidArgumentError(absl::StrCat(where, ": subtask signal '", st.term_signal,
                                                     "' rises at the demo's last step ", b,
                                                     ", leaving nothing for the next subtask"));
    }
    d.boundaries.push_back(b);
  }
  return d;
}

absl::StatusOr<SourceSet> LoadSource(const std::string& path, const std::string& task_id,
                                     const std::string& config_dir) {
  ASSIGN_OR_RETURN(auto reader, data::DatasetReader::Open(path));
  if (reader->NumDemos() == 0) {
    return absl::InvalidArgumentError(absl::StrCat("source ", path, " holds no demos"));
  }
  // The source's own task: FLARE's task_id attribute, else MimicGen's env_name.
  const std::string env_name = reader->EnvArgs().env_name;
  const std::string src_task = !reader->TaskId().empty() ? reader->TaskId() : TaskIdFromEnvName(env_name);
  if (!task_id.empty() && task_id != src_task) {
    return absl::InvalidArgumentError(absl::StrCat("task mismatch: source ", path, " was recorded on task '", src_task,
                                                   "' (env_name '", env_name, "'), but the target task is '", task_id,
                                                   "'"));
  }
  const std::string id = task_id.empty() ? src_task : task_id;
  auto spec = sim::LoadTaskSpec(config_dir, id);
  if (!spec.ok()) {
    return absl::Status(spec.status().code(), absl::StrCat("source ", path, " (env_name '", env_name,
                                                           "'): ", spec.status().message()));
  }
  // A reset skill's demos carry the skill and its failure assets in env_kwargs: generation then
  // runs in the skill's own environment (failure scenes, the skill's success condition).
  if (!reader->EnvArgs().env_kwargs_json.empty()) {
    auto reset_spec = sim::ApplyEnvKwargs(*spec, reader->EnvArgs().env_kwargs_json, absl::StrCat("source ", path));
    if (!reset_spec.ok()) return reset_spec.status();
    spec = *std::move(reset_spec);
  }
  if (spec->subtasks.empty()) {
    return absl::InvalidArgumentError(absl::StrCat("task ", id, " defines no subtasks"));
  }
  SourceSet set;
  set.spec = *spec;
  set.path = path;
  set.env_name = env_name.empty() ? EnvNameFromTaskId(id) : env_name;
  set.env_kwargs_json = reader->EnvArgs().env_kwargs_json.empty() ? "{}" : reader->EnvArgs().env_kwargs_json;
  const auto& names = reader->DemoNames();
  for (size_t i = 0; i < names.size(); ++i) {
    const std::string where = absl::StrCat("source ", path, " ", names[i]);
    ASSIGN_OR_RETURN(bool has_dg, reader->HasDatagenInfo(names[i]));
    if (!has_dg) {
      return absl::InvalidArgumentError(absl::StrCat(
          where, " has no datagen_info: not a MimicGen source; record one with `flare demos` or MimicGen's "
                 "prepare_src_dataset"));
    }
    ASSIGN_OR_RETURN(data::EpisodeRecord rec, reader->ReadDemo(names[i]));
    ASSIGN_OR_RETURN(SourceDemo d, MakeSourceDemo(set.spec, rec, names[i], static_cast<int>(i), where));
    set.demos.push_back(std::move(d));
  }
  return set;
}

}  // namespace flare::augment
