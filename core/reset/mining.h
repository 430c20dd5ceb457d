// Reset pipeline stage 3 over files: mined failures (an episode's recorded simulator states plus
// its failure analysis) in, semantic failure assets (JSON, core/sim/failure_asset.h) out; and a
// synthetic source of mined failures from fault injection, so the pipeline runs without a
// trained policy.
//
// Mined failures file (JSON lines, paths relative to the file):
//   {"episode_id": "...", "task_id": "coffee_d0", "dataset": "rollouts.hdf5", "demo": "demo_3",
//    "analysis": {...the arbiter's FailureAnalysis JSON: recovery_strategy, reset_object,
//                 error_group, failure_timestep, ...}, "fault": {...optional provenance...}}
// The dataset is a robomimic HDF5 file (core/data) whose demo holds the episode's states
// [time, qpos, qvel] per control step; the state at failure_timestep is restored exactly
// (Env::SetFlatState) before the asset is cut out.
#pragma once

#include <cstdint>
#include <map>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "core/arbiter/types.h"
#include "core/sim/env.h"
#include "core/sim/failure_asset.h"
#include "core/sim/task_spec.h"

namespace flare::reset {

struct MinedFailure {
  std::string episode_id;
  std::string task_id;
  std::string dataset_path;  // resolved against the mined file's directory
  std::string demo;
  arbiter::FailureAnalysis analysis;
  std::string fault_json = "{}";
};

// Reads a mined failures file. INVALID_ARGUMENT naming the file, line and field for a malformed
// line (the analysis is validated with the arbiter's own rules against `spec`'s reset skills).
absl::StatusOr<std::vector<MinedFailure>> ReadMinedFailures(const std::string& path, const sim::TaskSpec& spec);
absl::Status WriteMinedFailures(const std::string& path, const std::vector<MinedFailure>& failures);

// The bodies of a failure's error group in the env's current state: the skill's configured group
// first (its anchor leads), then any analysis group member that is a body of the task's model,
// then every object touching a member (transitively): a cube propped against the stack takes the
// stack with it, a pod lying alone on the table stays alone. Names that are not bodies (e.g.
// "coffee_machine_lid", the machine's hinged part) are covered by the configured group. When the
// first member rests off the table on a member it touches (a pod jammed on the coffee machine's
// holder), that support leads instead, so the group's placement follows the support.
std::vector<std::string> ErrorGroupBodies(const sim::TaskSpec& spec, const std::string& skill,
                                          const std::vector<std::string>& analysis_group, const sim::Env& env);

// The simulator states ([time, qpos, qvel]) at failure_timestep (the last step when it is -1) of
// every reset failure of `skill` in `failures` (every reset failure when `skill` is empty), in
// file order: for running a skill from the exact states it was mined for. NOT_FOUND / INVALID_ARGUMENT
// from the datasets, as ExtractAssets.
absl::StatusOr<std::vector<std::vector<double>>> FailureStates(const std::vector<MinedFailure>& failures,
                                                               const std::string& skill);

struct ExtractSummary {
  std::map<std::string, int> assets_per_skill;
  std::map<std::string, int> skipped;  // reason -> count (retry analyses, resting checks, ...)
  std::vector<std::string> files;
};

// Stage 3 for every reset analysis in `failures`: restore the state at failure_timestep exactly,
// let the scene come to rest (the arm holding still, gripper open, at most sim::kMaxSettleSteps
// control steps: a failure is often first seen while the object still tumbles), cut out the
// error group, write <out_dir>/<task>_<skill>_<episode_id>.json (temp file + rename).
// `skill_filter` (when non-empty) keeps one skill. Failures of a different task, retry analyses
// and states where the group is not resting (ExtractFailureAsset's FAILED_PRECONDITION) are
// counted in `skipped`; a missing dataset or demo, or a state of the wrong size, is an error.
absl::StatusOr<ExtractSummary> ExtractAssets(const sim::TaskSpec& spec, const std::vector<MinedFailure>& failures,
                                             const std::string& out_dir, const std::string& skill_filter = "");

struct SyntheticOptions {
  int episodes_per_skill = 10;
  uint64_t seed = 0;
  std::string skill_filter;  // empty: every reset skill of the task
};

// The synthetic source: expert rollouts of the task with a fault injected (per skill: a topple of
// its object before the grasp, or at the moment the task places it, see mining.cc), the arm held
// still afterwards as a stalled policy would. An episode whose final state shows the skill's OOD
// predicates becomes a mined failure with an analysis from privileged state (backend
// "synthetic_fault"); failure_timestep is the first step of the last run of steps in which the
// predicates held. Writes <out_dir>/rollouts.hdf5 and <out_dir>/failures.jsonl; returns the
// failures written. Skills of the task without a fault schedule are skipped.
absl::StatusOr<std::vector<MinedFailure>> MakeSyntheticFailures(const sim::TaskSpec& spec, const SyntheticOptions& opts,
                                                                const std::string& out_dir);

}  // namespace flare::reset
