#include "core/orchestrator/inprocess.h"

#include "absl/strings/str_cat.h"

namespace flare::orch {

InProcessSim::InProcessSim(std::string config_dir, int image_px, int observation_image_px)
    : config_dir_(std::move(config_dir)), image_px_(image_px), observation_image_px_(observation_image_px) {}
InProcessSim::~InProcessSim() = default;

absl::StatusOr<sim::Observation> InProcessSim::Reset(const std::string& task_id, uint64_t seed) {
  if (env_ == nullptr || task_id != task_id_) {
    absl::StatusOr<sim::TaskSpec> spec = sim::LoadTaskSpec(config_dir_, task_id);
    if (!spec.ok()) return spec.status();
    sim::EnvOptions opts;
    opts.image_width_px = opts.image_height_px = observation_image_px_ > 0 ? observation_image_px_ : image_px_;
    absl::StatusOr<std::unique_ptr<sim::Env>> env = sim::Env::Create(*spec, opts);
    if (!env.ok()) return env.status();
    env_ = std::move(*env);
    task_id_ = task_id;
  }
  if (absl::Status s = env_->Reset(seed); !s.ok()) return s;
  return env_->Observe(observation_image_px_ > 0);
}

absl::StatusOr<SimStepOut> InProcessSim::Step(const sim::Action& action) {
  if (env_ == nullptr) return absl::FailedPreconditionError("Step before Reset");
  absl::StatusOr<sim::StepResult> r = env_->Step(action);
  if (!r.ok()) return r.status();
  SimStepOut out;
  out.observation = env_->Observe(observation_image_px_ > 0);
  out.success = r->success;
  return out;
}

absl::Status InProcessSim::InjectFault(const sim::Fault& fault) {
  if (env_ == nullptr) return absl::FailedPreconditionError("InjectFault before Reset");
  return env_->InjectFault(fault);
}

absl::StatusOr<MonitorFrame> FrameFromEnv(const sim::Env& env, bool with_images, int image_px) {
  MonitorFrame f;
  f.step = env.step_count();
  f.ood_predicates = env.OodPredicates();
  f.eef_pose_W = env.EefPose_W();
  for (const std::string& o : env.ObjectNames()) {
    f.object_poses_W[o] = env.ObjectPose_W(o);
    if (env.IsGrasping(o)) f.grasped_objects.push_back(o);
  }
  if (with_images) {
    for (const char* cam : {"agentview", "robot0_eye_in_hand"}) {
      absl::StatusOr<sim::Image> img = env.Render(cam, image_px, image_px);
      if (!img.ok()) return img.status();
      f.images[cam] = std::move(*img);
    }
  }
  return f;
}

absl::StatusOr<MonitorFrame> InProcessSim::Frame(bool with_images) {
  if (env_ == nullptr) return absl::FailedPreconditionError("Frame before Reset");
  return FrameFromEnv(*env_, with_images, image_px_);
}

absl::StatusOr<sim::Image> InProcessSim::Render(const std::string& camera, int width_px, int height_px) {
  if (env_ == nullptr) return absl::FailedPreconditionError("Render before Reset");
  return env_->Render(camera, width_px, height_px);
}

}  // namespace flare::orch
