#include "core/arbiter/oracle.h"

#include <algorithm>
#include <chrono>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/strings/str_join.h"
#include "core/sim/model_builder.h"
#include "core/sim/task_logic.h"

namespace flare::arbiter {
namespace {

double NowMs() {
  return std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now().time_since_epoch()).count();
}

void AddUnique(std::vector<std::string>* list, const std::string& item) {
  if (std::find(list->begin(), list->end(), item) == list->end()) list->push_back(item);
}

}  // namespace

PrivilegedSnapshot SnapshotOf(const sim::Env& env) {
  PrivilegedSnapshot p;
  p.ood_predicates = env.OodPredicates();
  p.subtask_signals = env.SubtaskSignals();
  for (const std::string& o : env.ObjectNames()) {
    if (env.IsGrasping(o)) p.grasped_objects.push_back(o);
  }
  p.moving_objects = env.LooseMovingObjects();
  p.success = env.Success();
  p.eef_pose_W = env.EefPose_W();
  return p;
}

absl::StatusOr<OracleTask> OracleTask::Create(const sim::TaskSpec& spec, const PromptConfig& config) {
  OracleTask t;
  t.task_id_ = spec.id;
  t.facts_ = config.predicates;
  for (const std::string& object : config.reset_order) {
    for (const sim::ResetSkill& skill : spec.reset_skills) {
      if (skill.object != object) continue;
      for (const std::string& p : skill.ood_predicates) {
        auto it = config.predicates.find(p);
        if (it == config.predicates.end()) {
          return absl::InvalidArgumentError(absl::StrCat(config.source_path, ": predicate \"", p, "\" of ", spec.id,
                                                         " has no entry under \"predicates\""));
        }
        if (it->second.task_recovers) {
          return absl::InvalidArgumentError(absl::StrCat(config.source_path, ": predicate \"", p, "\" of ", spec.id,
                                                         " has \"recovery\": \"retry\" and is listed by the ",
                                                         object, " reset skill"));
        }
        const auto& group = it->second.error_group;
        if (std::find(group.begin(), group.end(), object) == group.end()) {
          return absl::InvalidArgumentError(absl::StrCat(config.source_path, ": predicates.", p,
                                                         ".error_group lacks \"", object, "\", the object it resets"));
        }
      }
      t.skills_.push_back({object, skill.ood_predicates, skill.hand_home_tol_m});
      if (skill.hand_home_tol_m > 0) {
        absl::StatusOr<Pose> home = sim::RobotHomeEefPose_W();
        if (!home.ok()) return home.status();
        t.home_eef_W_ = *home;
      }
    }
  }
  for (const sim::ResetSkill& skill : spec.reset_skills) {
    if (std::none_of(t.skills_.begin(), t.skills_.end(), [&](const Skill& s) { return s.object == skill.object; })) {
      return absl::InvalidArgumentError(absl::StrCat(config.source_path, ": reset_order lacks \"", skill.object, "\""));
    }
  }
  t.options_ = MonitorOptions(config, ContextFromSpec(spec), "");
  return t;
}

OracleTask::Decision OracleTask::Decide(const std::map<std::string, bool>& predicates) const {
  Decision d;
  for (const Skill& skill : skills_) {
    for (const std::string& p : skill.predicates) {
      auto it = predicates.find(p);
      if (it == predicates.end() || !it->second) continue;
      if (d.scene_valid) {
        d.scene_valid = false;
        d.reset_object = skill.object;
      }
      if (d.reset_object != skill.object) continue;
      d.true_predicates.push_back(p);
      auto f = facts_.find(p);
      if (f != facts_.end()) {
        for (const auto& o : f->second.error_group) AddUnique(&d.error_group, o);
      }
    }
  }
  if (!d.scene_valid) return d;
  // A broken scene that no skill covers (a break the task's policy recovers from is no break here).
  for (const auto& [name, value] : predicates) {
    auto f = facts_.find(name);
    if (value && (f == facts_.end() || !f->second.task_recovers)) {
      d.out_of_scope = true;
      d.true_predicates.push_back(name);
    }
  }
  return d;
}

Verdict OracleTask::VerdictFromPredicates(const std::map<std::string, bool>& predicates, int step,
                                          const std::string& active_reset_skill,
                                          const std::vector<std::string>& grasped_objects,
                                          const std::optional<Pose>& eef_pose_W) const {
  const double start = NowMs();
  const Decision d = Decide(predicates);
  Verdict v;
  v.step = step;
  v.backend = kOracleBackend;
  v.from_privileged_state = true;
  v.confidence = 1.0;
  auto reset = [&](const std::string& object, std::string rationale) {
    v.reset_skill = object;
    for (const auto& o : options_) {
      if (o.reset_skill == object) v.option = o.letter;
    }
    v.rationale = std::move(rationale);
  };
  auto valid = [&](std::string rationale) {
    v.option = "A";
    v.scene_valid = true;
    v.rationale = std::move(rationale);
  };
  // During a reset: is it one of this task's skills, and do its own predicates still hold?
  const bool known_skill = std::any_of(skills_.begin(), skills_.end(),
                                       [&](const Skill& skill) { return skill.object == active_reset_skill; });
  const bool own_holds =
      !active_reset_skill.empty() && std::any_of(skills_.begin(), skills_.end(), [&](const Skill& skill) {
        return skill.object == active_reset_skill &&
               std::any_of(skill.predicates.begin(), skill.predicates.end(), [&](const std::string& p) {
                 auto it = predicates.find(p);
                 return it != predicates.end() && it->second;
               });
      });
  if (!active_reset_skill.empty() &&
      std::find(grasped_objects.begin(), grasped_objects.end(), active_reset_skill) != grasped_objects.end()) {
    // While the hand holds the object being reset, the reset goes on whatever the predicates say.
    reset(active_reset_skill,
          absl::StrCat("oracle (privileged state): the hand still holds ", active_reset_skill, "; its reset goes on"));
  } else if (!active_reset_skill.empty() && !d.scene_valid && d.reset_object != active_reset_skill && known_skill &&
             !own_holds) {
    // A reset is done when its own skill's predicates no longer hold, whatever else does: the lid
    // opened over a pod still jammed in the holder hands back to the task, which may retry the pod
    // (or the monitor start the next reset from task mode).
    valid(absl::StrCat("oracle (privileged state): the ", active_reset_skill, " reset is done (",
                       absl::StrJoin(d.true_predicates, ", "), " still holds, for the task to retry)"));
  } else if (d.out_of_scope) {
    v.undecided = true;
    v.unrecoverable = true;
    v.rationale = absl::StrCat("oracle (privileged state): ", absl::StrJoin(d.true_predicates, ", "),
                               " holds and no reset skill covers it");
  } else if (d.scene_valid) {
    valid(active_reset_skill.empty() ? "oracle (privileged state): no OOD predicate holds"
                                     : absl::StrCat("oracle (privileged state): no OOD predicate holds; the ",
                                                    active_reset_skill, " reset is done"));
  } else {
    reset(d.reset_object, absl::StrCat("oracle (privileged state): ", absl::StrJoin(d.true_predicates, ", "),
                                       " -> reset ", d.reset_object));
  }
  // A reset done by the scene is not handed back before the hand is home, for skills that must go
  // home (ResetSkill::hand_home_tol_m).
  const auto active = std::find_if(skills_.begin(), skills_.end(),
                                   [&](const Skill& skill) { return skill.object == active_reset_skill; });
  if (v.scene_valid && active != skills_.end() && active->hand_home_tol_m > 0 && eef_pose_W.has_value()) {
    if (!sim::HandAtHome(*eef_pose_W, home_eef_W_, active->hand_home_tol_m)) {
      v.scene_valid = false;
      v.option.clear();
      reset(active_reset_skill,
            absl::StrFormat("oracle (privileged state): the %s is restored but the hand is %.3f m from home "
                            "(%.3f m allowed); its reset goes on",
                            active_reset_skill, (eef_pose_W->p - home_eef_W_.p).norm(), active->hand_home_tol_m));
    }
  }
  v.latency_ms = NowMs() - start;
  return v;
}

Verdict OracleTask::VerdictFromEnv(const sim::Env& env, const std::string& active_reset_skill) const {
  const double start = NowMs();
  std::vector<std::string> grasped;
  for (const std::string& o : env.ObjectNames()) {
    if (env.IsGrasping(o)) grasped.push_back(o);
  }
  Verdict v = VerdictFromPredicates(env.OodPredicates(), env.step_count(), active_reset_skill, grasped, env.EefPose_W());
  v.latency_ms = NowMs() - start;
  return v;
}

absl::StatusOr<FailureAnalysis> OracleTask::Analyze(const std::vector<Frame>& frames) const {
  const double start = NowMs();
  std::vector<const Frame*> known;
  for (const Frame& f : frames) {
    if (f.privileged.has_value()) known.push_back(&f);
  }
  if (known.empty()) {
    return absl::InvalidArgumentError(absl::StrCat("the oracle needs privileged state, and none of the ", frames.size(),
                                                   " frames carries it"));
  }
  FailureAnalysis a;
  a.backend = kOracleBackend;
  a.from_privileged_state = true;
  a.confidence = 1.0;
  // A frame is unsettled when no skill is called for while a loose object still moves.
  auto unsettled = [&](const Frame* f) {
    return !f->privileged->moving_objects.empty() && Decide(f->privileged->ood_predicates).scene_valid;
  };
  size_t end = known.size() - 1;
  while (end > 0 && unsettled(known[end])) --end;
  if (unsettled(known[end])) end = known.size() - 1;  // none settles: the last frame
  const Decision last = Decide(known[end]->privileged->ood_predicates);
  if (last.out_of_scope) {
    a.recovery_strategy = RecoveryStrategy::kUndecided;
    a.undecided_reason = absl::StrCat("oracle (privileged state): ", absl::StrJoin(last.true_predicates, ", "),
                                      " holds and no reset skill covers it");
    a.failure_reason = absl::StrJoin(last.true_predicates, ", ");
  } else if (!last.scene_valid) {
    a.recovery_strategy = RecoveryStrategy::kReset;
    a.reset_object = last.reset_object;
    a.error_group = last.error_group;
    std::vector<std::string> reasons;
    for (const auto& p : last.true_predicates) {
      auto f = facts_.find(p);
      reasons.push_back(f == facts_.end() ? p : f->second.reason);
    }
    a.failure_reason = absl::StrJoin(reasons, "; ");
    // Walk back while the chosen skill is still the one called for, or its object, loose, still moves.
    size_t first = end;
    while (first > 0) {
      const Frame& f = *known[first - 1];
      const Decision d = Decide(f.privileged->ood_predicates);
      const std::vector<std::string>& moving = f.privileged->moving_objects;
      const bool object_moving = std::find(moving.begin(), moving.end(), last.reset_object) != moving.end();
      if (d.scene_valid ? !object_moving : d.reset_object != last.reset_object) break;
      --first;
    }
    a.failure_timestep = known[first]->step;
    a.failure_description = absl::StrCat("oracle (privileged state): ", absl::StrJoin(last.true_predicates, ", "),
                                         " holds from step ", a.failure_timestep, " to step ", known[end]->step,
                                         end + 1 == known.size() ? " (the end)" : " (the last settled frame)",
                                         "; reset ", a.reset_object);
  } else {
    a.recovery_strategy = RecoveryStrategy::kRetry;
    a.failure_reason = "no OOD predicate holds at the end";
    for (size_t i = 1; i < known.size(); ++i) {
      for (const auto& [signal, value] : known[i - 1]->privileged->subtask_signals) {
        auto it = known[i]->privileged->subtask_signals.find(signal);
        if (value == 1 && it != known[i]->privileged->subtask_signals.end() && it->second == 0) {
          a.failure_timestep = known[i]->step;
          a.failure_reason = absl::StrCat("subtask signal ", signal, " fell to 0; the scene is valid");
        }
      }
    }
    a.failure_description = absl::StrCat("oracle (privileged state): the scene is valid at step ", known.back()->step,
                                         "; the policy can retry");
  }
  a.latency_ms = NowMs() - start;
  return a;
}

absl::StatusOr<FailureAnalysis> OracleTask::AnalyzeStates(sim::Env& env, uint64_t seed, const std::vector<int>& steps,
                                                         const std::vector<std::vector<double>>& states) const {
  if (steps.size() != states.size() || states.empty()) {
    return absl::InvalidArgumentError(absl::StrCat("state trajectory has ", states.size(), " states and ", steps.size(),
                                                   " steps; both must be equal and non-zero"));
  }
  if (env.spec().id != task_id_) {
    return absl::InvalidArgumentError(absl::StrCat("the env runs ", env.spec().id, ", not ", task_id_));
  }
  if (auto st = env.Reset(seed); !st.ok()) return st;
  std::vector<Frame> frames;
  for (size_t i = 0; i < states.size(); ++i) {
    if (auto st = env.SetState(states[i]); !st.ok()) {
      return absl::InvalidArgumentError(absl::StrCat("state ", i, " (step ", steps[i], "): ", st.message()));
    }
    Frame f;
    f.step = steps[i];
    f.time_s = env.time_s();
    f.privileged = SnapshotOf(env);
    frames.push_back(std::move(f));
  }
  return Analyze(frames);
}

}  // namespace flare::arbiter
