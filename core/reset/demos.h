// Reset pipeline stage 5: demonstrations of one reset skill by its scripted expert, each starting
// from a new failure scene (stage 4), written in the robomimic/MimicGen HDF5 layout with
// datagen_info, so `flare augment` takes the file as a source (stage 6). The skill and its
// failure assets travel in env_args.env_kwargs (sim::EnvKwargsJson): augmentation then runs in the
// same failure scenes and keeps only attempts that meet the skill's success condition.
#pragma once

#include <cstdint>
#include <functional>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "core/data/episode.h"
#include "core/sim/env.h"
#include "core/sim/task_spec.h"

namespace flare::reset {

// Collects one episode step by step: the observation and datagen_info before each action, then
// the action and its result.
class EpisodeRecorder {
 public:
  explicit EpisodeRecorder(const sim::Env& env, bool images = false);
  void Before(const sim::Env& env);
  void After(const sim::Action& action, const sim::StepResult& result);
  // Adds the final observation and returns the record.
  data::EpisodeRecord Finish(const sim::Env& env, bool success);
  int steps() const { return static_cast<int>(rec_.actions.size()); }

 private:
  data::EpisodeRecord rec_;
  bool images_;
};

struct DemoStats {
  int attempts = 0;
  int successes = 0;      // the skill's condition met
  int written = 0;        // successes kept as demos
  int unsegmented = 0;    // successes without every subtask's termination signal rising (say the
                          // cube was knocked flat before any grasp): not usable by augmentation
  int64_t steps = 0;  // control steps over all attempts
  double wall_s = 0;
  std::vector<uint64_t> failed_seeds;
};

struct DemoOptions {
  int num_demos = 20;     // stop after this many demos written (0: run exactly max_attempts)
  int max_attempts = 0;   // 0: 3 * num_demos + 10
  uint64_t seed = 0;      // attempt k uses scene seed seed + k
  std::string out_path;   // empty: measure only
  // Called after every attempt with the counts so far (a progress display); may be empty.
  std::function<void(const DemoStats&)> on_attempt;
  bool overwrite = false;
  bool images = false;
  // Non-empty: attempt k starts from start_states[k % size] (a mined failure's exact simulator
  // state, FailureStates in mining.h) instead of a new failure scene, first settled with the arm
  // held (sim::SettleWithArmHeld, not recorded): the states the skill meets in the closed loop.
  std::vector<std::vector<double>> start_states;
};


// Runs the skill's expert on failure scenes. `reset_spec` must be a reset skill's environment
// (sim::MakeResetTaskSpec) with assets. Errors: INVALID_ARGUMENT for a task spec without a reset
// skill or bad counts, or a start state of the wrong size; UNIMPLEMENTED for a skill without an
// expert; the writer's errors (ALREADY_EXISTS, NOT_FOUND); RESOURCE_EXHAUSTED when fewer than
// num_demos were written (no file).
absl::StatusOr<DemoStats> RecordResetDemos(const sim::TaskSpec& reset_spec, const DemoOptions& options);

}  // namespace flare::reset
