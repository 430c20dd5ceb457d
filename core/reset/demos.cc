#include "core/reset/demos.h"

#include <cctype>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "core/augment/source.h"
#include "core/common/clock.h"
#include "core/common/status_macros.h"
#include "core/data/hdf5_writer.h"
#include "core/sim/expert.h"

namespace flare::reset {

EpisodeRecorder::EpisodeRecorder(const sim::Env& env, bool images) : images_(images) { rec_.model_xml = env.model_xml(); }

void EpisodeRecorder::Before(const sim::Env& env) {
  rec_.observations.push_back(env.Observe(images_));
  rec_.states.push_back(env.GetFlatState());
  rec_.eef_pose_W.push_back(env.EefPose_W());
  for (const auto& name : env.ObjectNames()) rec_.object_poses_W[name].push_back(env.ObjectPose_W(name));
  for (const auto& [sig, v] : env.SubtaskSignals()) rec_.subtask_term_signals[sig].push_back(v);
}

void EpisodeRecorder::After(const sim::Action& a, const sim::StepResult& r) {
  rec_.actions.push_back(a);
  rec_.target_pose_W.push_back(r.target_pose_W);
  rec_.gripper_action.push_back(a[6]);
  rec_.rewards.push_back(r.reward);
  rec_.dones.push_back(r.success ? 1 : 0);
  rec_.segment_kind.push_back(static_cast<int>(data::SegmentKind::kTask));
  rec_.train_mask.push_back(1);
}

data::EpisodeRecord EpisodeRecorder::Finish(const sim::Env& env, bool success) {
  rec_.observations.push_back(env.Observe(images_));
  if (!rec_.dones.empty()) rec_.dones.back() = 1;
  rec_.success = success;
  return std::move(rec_);
}

namespace {
// First t >= 1 with signal[t - 1] == 0 and signal[t] == 1, else -1 (augment's segmentation rule).
int FirstRise(const std::vector<int>& s) {
  for (size_t t = 1; t < s.size(); ++t)
    if (s[t - 1] == 0 && s[t] == 1) return static_cast<int>(t);
  return -1;
}
}  // namespace

absl::StatusOr<DemoStats> RecordResetDemos(const sim::TaskSpec& spec, const DemoOptions& o) {
  if (spec.reset_skill.empty()) {
    return absl::InvalidArgumentError(absl::StrCat("task ", spec.id, " is not a reset skill's environment"));
  }
  if (o.num_demos < 0 || (o.num_demos == 0 && o.max_attempts <= 0)) {
    return absl::InvalidArgumentError("give a number of demos (>= 1) or of attempts");
  }
  const int max_attempts = o.max_attempts > 0 ? o.max_attempts : 3 * o.num_demos + 10;
  ASSIGN_OR_RETURN(auto env, sim::Env::Create(spec));
  std::unique_ptr<data::DatasetWriter> writer;
  if (!o.out_path.empty()) {
    data::DatasetWriterOptions wo;
    wo.env_name = augment::EnvNameFromTaskId(spec.id);
    wo.task_id = spec.id;
    wo.env_kwargs_json = sim::EnvKwargsJson(spec);
    wo.overwrite = o.overwrite;
    wo.store_images = o.images;
    ASSIGN_OR_RETURN(writer, data::DatasetWriter::Create(o.out_path, wo));
  }
  DemoStats stats;
  const double t0 = NowS();
  while (stats.attempts < max_attempts && (o.num_demos == 0 || stats.written < o.num_demos)) {
    const uint64_t seed = o.seed + static_cast<uint64_t>(stats.attempts);
    ++stats.attempts;
    RETURN_IF_ERROR(env->Reset(seed));
    if (!o.start_states.empty()) {
      const size_t k = static_cast<size_t>(stats.attempts - 1) % o.start_states.size();
      if (auto st = env->SetFlatState(o.start_states[k]); !st.ok()) {
        return absl::InvalidArgumentError(absl::StrCat("start state ", k, ": ", st.message()));
      }
      RETURN_IF_ERROR(sim::SettleWithArmHeld(*env).status());
    }
    ASSIGN_OR_RETURN(auto expert, sim::ScriptedExpert::Create(spec, seed));
    EpisodeRecorder recorder(*env, o.images);
    bool success = false;
    for (int t = 0; t < spec.horizon_steps && !success; ++t) {
      recorder.Before(*env);
      const sim::Action a = expert->Act(*env);
      ASSIGN_OR_RETURN(sim::StepResult r, env->Step(a));
      recorder.After(a, r);
      success = r.success;
    }
    stats.steps += recorder.steps();
    if (!success) {
      stats.failed_seeds.push_back(seed);
      if (o.on_attempt) o.on_attempt(stats);
      continue;
    }
    ++stats.successes;
    data::EpisodeRecord rec = recorder.Finish(*env, true);
    bool segmented = true;
    for (size_t i = 0; i + 1 < spec.subtasks.size(); ++i) {
      const auto it = rec.subtask_term_signals.find(spec.subtasks[i].term_signal);
      segmented = segmented && it != rec.subtask_term_signals.end() && FirstRise(it->second) > 0;
    }
    if (!segmented) {
      ++stats.unsegmented;
      if (o.on_attempt) o.on_attempt(stats);
      continue;
    }
    ++stats.written;
    if (writer) RETURN_IF_ERROR(writer->AppendDemo(rec));
    if (o.on_attempt) o.on_attempt(stats);
  }
  stats.wall_s = NowS() - t0;
  if (o.num_demos > 0 && stats.written < o.num_demos) {
    return absl::ResourceExhaustedError(absl::StrFormat(
        "reset skill %s of %s: only %d of %d demos in %d attempts (%d successes, %d without a grasp); no output written",
        spec.reset_skill, spec.id, stats.written, o.num_demos, stats.attempts, stats.successes, stats.unsegmented));
  }
  if (writer) RETURN_IF_ERROR(writer->Finalize());
  return stats;
}

}  // namespace flare::reset
