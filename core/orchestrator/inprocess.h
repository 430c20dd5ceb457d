// In-process links: the simulator core behind SimLink with no gRPC, for the in-process baseline
// the orchestrator's overhead is measured against, and for tests.
#pragma once

#include <memory>
#include <string>

#include "core/orchestrator/links.h"
#include "core/sim/env.h"

namespace flare::orch {

class InProcessSim : public SimLink {
 public:
  // Environments are built per task on first use, from `config_dir`. `image_px`: the monitor's
  // frames. `observation_image_px` > 0: every observation also carries the cameras at that size
  // (what an rgb policy reads); 0: observations are low_dim only.
  explicit InProcessSim(std::string config_dir, int image_px = 84, int observation_image_px = 0);
  ~InProcessSim() override;

  absl::StatusOr<sim::Observation> Reset(const std::string& task_id, uint64_t seed) override;
  absl::StatusOr<SimStepOut> Step(const sim::Action& action) override;
  absl::Status InjectFault(const sim::Fault& fault) override;
  absl::StatusOr<MonitorFrame> Frame(bool with_images) override;
  absl::StatusOr<sim::Image> Render(const std::string& camera, int width_px, int height_px) override;
  std::string Name() const override { return "in-process"; }

  // The environment of the current episode (null before the first Reset).
  sim::Env* env() { return env_.get(); }

 private:
  std::string config_dir_;
  int image_px_;
  int observation_image_px_;
  std::string task_id_;
  std::unique_ptr<sim::Env> env_;
};

// Fills a MonitorFrame from an environment (predicates, poses; images when asked).
absl::StatusOr<MonitorFrame> FrameFromEnv(const sim::Env& env, bool with_images, int image_px);

}  // namespace flare::orch
