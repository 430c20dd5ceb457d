// The oracle: the arbiter's answer from the simulator's privileged state and the task's OOD
// predicates (the paper's "Ours-Oracle" upper bound). Its results carry backend "oracle" and
// from_privileged_state = true: they are never an MLLM's results and must not be reported as such.
//
// Rule: the reset skills whose predicates hold are ranked by the prompt config's reset_order (the
// object to move first comes first, e.g. open the lid before fixing the pod under it); the first one
// is the reset object, and the error group is the union of its true predicates' groups. A predicate
// that holds but belongs to no reset skill (e.g. the pod fell off the table) is out of scope:
// undecided, with the predicate named. No predicate: the scene is valid (retry).
#pragma once

#include <map>
#include <optional>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "core/arbiter/prompts.h"
#include "core/arbiter/types.h"
#include "core/sim/env.h"
#include "core/sim/task_spec.h"

namespace flare::arbiter {

inline constexpr char kOracleBackend[] = "oracle";

// What the oracle needs of a frame, read from the env: the OOD predicates, subtask signals, the
// objects in the hand and those out of it still moving, success and the grip site.
PrivilegedSnapshot SnapshotOf(const sim::Env& env);

class OracleTask {
 public:
  // INVALID_ARGUMENT when a reset skill's predicate lacks facts or its error group lacks the skill's object.
  static absl::StatusOr<OracleTask> Create(const sim::TaskSpec& spec, const PromptConfig& config);

  struct Decision {
    bool scene_valid = true;
    bool out_of_scope = false;         // a predicate with no reset skill holds
    std::string reset_object;          // the skill to run, when !scene_valid
    std::vector<std::string> true_predicates;  // the chosen skill's (or the out-of-scope ones)
    std::vector<std::string> error_group;
  };
  Decision Decide(const std::map<std::string, bool>& ood_predicates) const;

  // A verdict for the current scene. During a reset (`active_reset_skill` set) the scene counts as
  // valid once that skill's own predicates no longer hold, even if another skill's still do, and
  // the hand has let go of the skill's object (`grasped_objects`): a toppled pod picked up is no
  // longer "toppled", but it is not yet standing either. For a skill with a hand_home_tol_m, a
  // reset the scene has finished goes on until the grip site (`eef_pose_W`, when known) is back
  // home (sim::HandAtHome): the task takes over from where its demos start.
  Verdict VerdictFromPredicates(const std::map<std::string, bool>& ood_predicates, int step,
                                const std::string& active_reset_skill = "",
                                const std::vector<std::string>& grasped_objects = {},
                                const std::optional<Pose>& eef_pose_W = std::nullopt) const;
  // Reads the predicates from the env (cheap enough for every control step; see docs/benchmarks.md).
  Verdict VerdictFromEnv(const sim::Env& env, const std::string& active_reset_skill = "") const;

  // Offline analysis of a recorded episode (frames carrying privileged snapshots, in step order).
  // A frame in which no skill is called for while an object out of the hand still moves
  // (`moving_objects`) is unsettled: the predicates that wait for rest may be about to hold. The
  // decision is taken at the last settled frame (the last frame when none is settled);
  // failure_timestep is the first step of the last uninterrupted run of frames in which the chosen
  // skill was called for or, unsettled, its object moved (a pod rolling after its fall, or rocking
  // on the holder's rim) (reset), or the last step at which a subtask signal fell from 1 to 0
  // (retry), else -1. INVALID_ARGUMENT when no frame carries privileged state.
  absl::StatusOr<FailureAnalysis> Analyze(const std::vector<Frame>& frames) const;

  // The same from a recorded state trajectory (Env::GetState layout, one per entry of `steps`):
  // the env is reset with the episode's `seed` (so predicates that compare with the initial scene,
  // such as tripod_moved, see the right one), then set to each state in turn. INVALID_ARGUMENT when
  // the sizes disagree or a state does not fit the env.
  absl::StatusOr<FailureAnalysis> AnalyzeStates(sim::Env& env, uint64_t seed, const std::vector<int>& steps,
                                                const std::vector<std::vector<double>>& states) const;

  const std::string& task_id() const { return task_id_; }
  const std::vector<MonitorOption>& options() const { return options_; }

 private:
  struct Skill {
    std::string object;
    std::vector<std::string> predicates;
    double hand_home_tol_m = 0;  // sim::ResetSkill::hand_home_tol_m
  };
  std::string task_id_;
  std::vector<Skill> skills_;  // in reset_order
  std::map<std::string, PredicateFacts> facts_;
  Pose home_eef_W_;  // the task's home grip site (sim::Env::HomeEefPose_W), for hand_home_tol_m
  std::vector<MonitorOption> options_;  // task-mode options, for the verdict's letter
};

}  // namespace flare::arbiter
