// What an episode needs from the three services, as plain C++ interfaces. The orchestrator's
// gRPC clients implement them (services/orchestrator), and so do the in-process versions used by
// `flare rollout`-style baselines and by tests with faulty fakes. No gRPC here.
#pragma once

#include <cstdint>
#include <map>
#include <optional>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "core/sim/types.h"

namespace flare::orch {

// What the monitor judges: the frame (images for an MLLM) and the privileged state (for the oracle).
struct MonitorFrame {
  int step = 0;
  std::map<std::string, sim::Image> images;  // camera name -> image; empty when not rendered
  std::map<std::string, bool> ood_predicates;  // e.g. "pod_toppled" (ground truth; the oracle's input)
  std::map<std::string, Pose> object_poses_W;
  std::vector<std::string> grasped_objects;  // held between both finger pads (the oracle's input too)
  std::optional<Pose> eef_pose_W;            // the grip site (the oracle's too: has the hand withdrawn?)
};

struct SimStepOut {
  sim::Observation observation;  // after the action
  bool success = false;
};

class SimLink {
 public:
  virtual ~SimLink() = default;
  // Starts the episode's scene; returns the first observation.
  virtual absl::StatusOr<sim::Observation> Reset(const std::string& task_id, uint64_t seed) = 0;
  virtual absl::StatusOr<SimStepOut> Step(const sim::Action& action) = 0;
  virtual absl::Status InjectFault(const sim::Fault& fault) = 0;
  // The current frame for the monitor; images only when `with_images`.
  virtual absl::StatusOr<MonitorFrame> Frame(bool with_images) = 0;
  // One camera image (for episode videos).
  virtual absl::StatusOr<sim::Image> Render(const std::string& camera, int width_px, int height_px) = 0;
  // Where it runs, for logs ("in-process", "localhost:50051").
  virtual std::string Name() const = 0;
};

struct PolicyQuery {
  std::string adapter_id;
  std::string instruction;
  sim::Observation observation;
  uint64_t seed = 0;
  bool reset_history = false;  // first query after a reset or an adapter swap
};

class PolicyLink {
 public:
  virtual ~PolicyLink() = default;
  // An action chunk (at least one action).
  virtual absl::StatusOr<std::vector<sim::Action>> Infer(const PolicyQuery& query) = 0;
  // The episode is over (closes per-episode streams).
  virtual void EndEpisode() {}
};

struct MonitorVerdict {
  enum class Kind { kContinue, kReset, kSceneValid, kUnrecoverable, kUndecided };
  Kind kind = Kind::kUndecided;
  std::string reset_object;  // with kReset
  double confidence = 0;
  std::string rationale;
  double latency_ms = 0;
  int frame_step = 0;  // the step of the frame it judged
};
const char* VerdictKindName(MonitorVerdict::Kind k);

struct MonitorQuery {
  std::string task_id;
  MonitorFrame frame;
  bool resetting = false;    // a reset skill is running: the question is whether the scene is valid
  std::string reset_object;  // with resetting
};

class MonitorLink {
 public:
  virtual ~MonitorLink() = default;
  // Blocking; the runner calls it from its own thread so control never waits on it.
  virtual absl::StatusOr<MonitorVerdict> Judge(const MonitorQuery& query) = 0;
  // Whether the monitor needs camera images (an MLLM) or only privileged state (the oracle).
  virtual bool NeedsImages() const = 0;
  virtual std::string BackendName() const = 0;
  // The episode is over: may be called from another thread while Judge blocks, and must make it
  // return (a remote monitor cancels its stream).
  virtual void EndEpisode() {}
};

}  // namespace flare::orch
