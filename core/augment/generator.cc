#include "core/augment/generator.h"
#include "core/common/clock.h"
#include "core/common/seed.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <condition_variable>
#include <map>
#include <mutex>
#include <numeric>
#include <thread>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "core/common/status_macros.h"
#include "core/data/hdf5_writer.h"
#include "core/sim/env.h"
#include "core/sim/expert.h"

namespace flare::augment {
namespace {

constexpr double kDegToRad = M_PI / 180.0;

using ::flare::NowS;

constexpr double kGripperOpen = -1.0;  // the gripper command that opens the fingers (as a drop fault holds it)

}  // namespace

absl::Status ValidateOptions(const AugmentOptions& o) {
  auto bad = [](const std::string& what) { return absl::InvalidArgumentError(what); };
  if (!std::isfinite(o.max_rot_deg) || o.max_rot_deg <= 0 || o.max_rot_deg > 180) {
    return bad(absl::StrCat("max rotation r = ", o.max_rot_deg, " degrees is outside (0, 180]"));
  }
  if (!std::isfinite(o.max_trans_m) || o.max_trans_m <= 0 || o.max_trans_m > 1.0) {
    return bad(absl::StrCat("max translation t = ", o.max_trans_m, " m is outside (0, 1]"));
  }
  if (!(o.perturb_probability >= 0 && o.perturb_probability <= 1)) {
    return bad(absl::StrCat("perturbation probability ", o.perturb_probability, " is outside [0, 1]"));
  }
  if (!(o.drop_probability >= 0 && o.drop_probability <= 1)) {
    return bad(absl::StrCat("drop probability ", o.drop_probability, " is outside [0, 1]"));
  }
  if (!(o.miss_probability >= 0 && o.miss_probability <= 1)) {
    return bad(absl::StrCat("miss probability ", o.miss_probability, " is outside [0, 1]"));
  }
  if (!(o.miss_min_m > 0 && o.miss_min_m <= o.miss_max_m && o.miss_max_m <= 0.3)) {
    return bad(absl::StrCat("miss distances ", o.miss_min_m, "..", o.miss_max_m, " m are not 0 < min <= max <= 0.3"));
  }
  if (!(o.push_probability >= 0 && o.push_probability <= 1)) {
    return bad(absl::StrCat("push probability ", o.push_probability, " is outside [0, 1]"));
  }
  if (!(o.push_min_m > 0 && o.push_min_m <= o.push_max_m && o.push_max_m <= 0.3)) {
    return bad(absl::StrCat("push distances ", o.push_min_m, "..", o.push_max_m, " m are not 0 < min <= max <= 0.3"));
  }
  if (o.miss_closed_steps < 1 || o.miss_open_steps < 1) {
    return bad(absl::StrCat("miss steps (closed ", o.miss_closed_steps, ", open ", o.miss_open_steps, ") must be >= 1"));
  }
  if (o.drop_open_steps < 1 || o.drop_closed_steps < 0) {
    return bad(absl::StrCat("drop steps (open ", o.drop_open_steps, ", closed ", o.drop_closed_steps,
                            ") must be >= 1 and >= 0"));
  }
  if (!std::isfinite(o.action_noise) || o.action_noise < 0 || o.action_noise > 1) {
    return bad(absl::StrCat("action noise ", o.action_noise, " is outside [0, 1]"));
  }
  if (o.interpolation_steps < 1) return bad(absl::StrCat("interpolation_steps ", o.interpolation_steps, " < 1"));
  if (!(o.path_step_m > 0) || !(o.path_step_rad > 0)) {
    return bad(absl::StrCat("path steps (", o.path_step_m, " m, ", o.path_step_rad, " rad) must be > 0"));
  }
  if (!(o.settle_pos_tol_m > 0) || !(o.settle_rot_tol_rad > 0) || o.settle_max_steps < 0 || o.tail_steps < 0 ||
      o.max_steps < 0) {
    return bad("settle tolerances must be > 0 and settle_max_steps, tail_steps, max_steps >= 0");
  }
  for (int i = 0; i < 3; ++i) {
    if (!(o.workspace.lo_W_m(i) < o.workspace.hi_W_m(i))) {
      return bad(absl::StrFormat("workspace box is empty along axis %d: [%g, %g]", i, o.workspace.lo_W_m(i),
                                 o.workspace.hi_W_m(i)));
    }
  }
  return absl::OkStatus();
}

uint64_t AttemptSeed(uint64_t seed, int64_t index) {
  return SplitMix64(SplitMix64(seed) ^ static_cast<uint64_t>(index) * 0xD1B54A32D192ED03ULL);
}

Pose SamplePerturbation(const Pose& X_WE, double max_rot_rad, double max_trans_m, const Workspace& ws,
                        std::mt19937_64& rng) {
  std::normal_distribution<double> n01(0.0, 1.0);
  std::uniform_real_distribution<double> u01(0.0, 1.0);
  auto unit = [&]() {
    Eigen::Vector3d v;
    do {
      v = Eigen::Vector3d(n01(rng), n01(rng), n01(rng));
    } while (v.norm() < 1e-9);
    return Eigen::Vector3d(v.normalized());
  };
  const Eigen::Vector3d dp = unit() * (max_trans_m * u01(rng));
  const Eigen::Vector3d w = unit() * (max_rot_rad * u01(rng));
  Pose P;
  // Clamp into the workspace extended to contain X_WE, so that every coordinate of the result lies
  // between X_WE's and the unclamped target's: the distance bound survives the clamp.
  const Eigen::Vector3d lo = ws.lo_W_m.cwiseMin(X_WE.p), hi = ws.hi_W_m.cwiseMax(X_WE.p);
  P.p = (X_WE.p + dp).cwiseMax(lo).cwiseMin(hi);
  P.q = (QuatFromRotationVector(w) * X_WE.q).normalized();
  return P;
}

std::vector<Pose> InterpolateSteps(const Pose& X_from, const Pose& X_to, int n) {
  std::vector<Pose> out;
  n = std::max(1, n);
  for (int k = 1; k <= n; ++k) out.push_back(k == n ? X_to : Interpolate(X_from, X_to, static_cast<double>(k) / n));
  return out;
}

std::vector<Pose> PathBetween(const Pose& X_from, const Pose& X_to, double step_m, double step_rad) {
  const double d = (X_to.p - X_from.p).norm();
  const double a = AngleBetween(X_from.q, X_to.q);
  const int n = std::max({1, static_cast<int>(std::ceil(d / step_m - 1e-9)), static_cast<int>(std::ceil(a / step_rad - 1e-9))});
  return InterpolateSteps(X_from, X_to, n);
}

std::vector<Pose> TransformSegment(const std::vector<Pose>& X_W_targets_src, const Pose& X_W_obj_src,
                                   const Pose& X_W_obj_now) {
  const Pose X_now_src = Compose(X_W_obj_now, Inverse(X_W_obj_src));
  std::vector<Pose> out;
  out.reserve(X_W_targets_src.size());
  for (const Pose& X : X_W_targets_src) out.push_back(Compose(X_now_src, X));
  return out;
}

Pose NearestSymmetricFrame(const Pose& X_W_obj, const Pose& X_W_ref, double period_rad) {
  if (!(period_rad > 0)) return X_W_obj;
  const int n = std::max(1, static_cast<int>(std::lround(2 * M_PI / period_rad)));
  Pose best = X_W_obj;
  double best_angle = AngleBetween(X_W_obj.q, X_W_ref.q);
  for (int k = 1; k < n; ++k) {
    Pose c = X_W_obj;
    c.q = (X_W_obj.q * Eigen::Quaterniond(Eigen::AngleAxisd(k * period_rad, Eigen::Vector3d::UnitZ()))).normalized();
    const double a = AngleBetween(c.q, X_W_ref.q);
    if (a < best_angle) {
      best_angle = a;
      best = c;
    }
  }
  return best;
}

Pose HeldObjectCorrection(const Pose& X_WE_src, const Pose& X_WO_src, const Pose& X_WE_now, const Pose& X_WO_now) {
  const Pose X_EO_src = Compose(Inverse(X_WE_src), X_WO_src);
  const Pose X_EO_now = Compose(Inverse(X_WE_now), X_WO_now);
  return Compose(X_EO_src, Inverse(X_EO_now));
}

double PoseDistance(const Pose& a, const Pose& b) { return (a.p - b.p).norm() + AngleBetween(a.q, b.q); }

// ---- Generator -------------------------------------------------------------------------------

Generator::Generator(const SourceSet& source, const AugmentOptions& options, std::unique_ptr<sim::Env> env)
    : source_(source), options_(options), env_(std::move(env)) {}
Generator::~Generator() = default;

absl::StatusOr<std::unique_ptr<Generator>> Generator::Create(const SourceSet& source, const AugmentOptions& options) {
  RETURN_IF_ERROR(ValidateOptions(options));
  if (source.demos.empty()) return absl::InvalidArgumentError(absl::StrCat("source ", source.path, " has no demos"));
  if (source.spec.subtasks.empty()) {
    return absl::InvalidArgumentError(absl::StrCat("task ", source.spec.id, " defines no subtasks"));
  }
  ASSIGN_OR_RETURN(auto env, sim::Env::Create(source.spec));
  return std::unique_ptr<Generator>(new Generator(source, options, std::move(env)));
}

absl::StatusOr<AttemptResult> Generator::Attempt(uint64_t seed, int64_t index) {
  const sim::TaskSpec& spec = source_.spec;
  const AugmentOptions& o = options_;
  sim::Env& env = *env_;
  std::mt19937_64 rng(AttemptSeed(seed, index));
  std::normal_distribution<double> noise(0.0, 1.0);
  AttemptResult res;
  res.index = index;
  data::EpisodeRecord& rec = res.record;
  if (auto s = env.Reset(rng()); !s.ok()) {
    res.failure = absl::StrCat("reset: ", s.message());
    return res;
  }
  rec.model_xml = env.model_xml();
  const int max_steps = o.max_steps > 0 ? o.max_steps : 3 * spec.horizon_steps;
  const int n_sub = static_cast<int>(spec.subtasks.size());

  // Boundary offsets, drawn once per attempt for every boundary.
  std::uniform_int_distribution<int> offset(spec.subtask_offset_min, spec.subtask_offset_max);
  std::vector<int> offsets(n_sub, 0);
  for (int i = 0; i + 1 < n_sub; ++i) offsets[i] = offset(rng);
  auto seg_start = [&](const SourceDemo& d, int i) {
    return i == 0 ? 0 : std::clamp(d.boundaries[i - 1] + offsets[i - 1], 0, d.num_steps() - 1);
  };
  auto seg_end = [&](const SourceDemo& d, int i) {
    const int e = i + 1 == n_sub ? d.num_steps() : std::clamp(d.boundaries[i] + offsets[i], 1, d.num_steps());
    return std::max(e, seg_start(d, i) + 1);
  };
  const int n_src = static_cast<int>(source_.demos.size());
  const bool nearest = spec.source_selection == "nearest";
  const int episode_demo = std::uniform_int_distribution<int>(0, n_src - 1)(rng);

  bool success = false;
  std::string failure;
  double last_gripper = source_.demos[episode_demo].gripper_action[0];
  // One control step toward X_WT: MimicGen's action rule plus noise on the pose dims.
  auto step = [&](const Pose& X_WT, double gripper, data::SegmentKind kind) -> bool {
    if (static_cast<int>(rec.actions.size()) >= max_steps) {
      failure = "too long";
      return false;
    }
    sim::Observation obs = env.Observe(o.images);
    rec.states.push_back(env.GetFlatState());
    rec.eef_pose_W.push_back(env.EefPose_W());
    for (const auto& name : env.ObjectNames()) rec.object_poses_W[name].push_back(env.ObjectPose_W(name));
    for (const auto& [sig, v] : env.SubtaskSignals()) rec.subtask_term_signals[sig].push_back(v);
    rec.observations.push_back(std::move(obs));
    const sim::Action a_clean = sim::ActionToward(env.EefPose_W(), X_WT, gripper);
    sim::Action a = a_clean;
    for (int i = 0; i < 6; ++i) a[i] = std::clamp(a[i] + o.action_noise * noise(rng), -1.0, 1.0);
    auto r = env.Step(a);
    if (!r.ok()) {
      failure = absl::StrCat("sim: ", r.status().message());
      rec.observations.pop_back();
      rec.states.pop_back();
      rec.eef_pose_W.pop_back();
      for (auto& [k, v] : rec.object_poses_W) v.pop_back();
      for (auto& [k, v] : rec.subtask_term_signals) v.pop_back();
      return false;
    }
    rec.actions.push_back(o.clean_action_labels ? a_clean : a);
    rec.target_pose_W.push_back(r->target_pose_W);
    rec.gripper_action.push_back(a[6]);
    rec.rewards.push_back(r->reward);
    rec.dones.push_back(r->success ? 1 : 0);
    rec.segment_kind.push_back(static_cast<int>(kind));
    rec.train_mask.push_back(kind == data::SegmentKind::kPerturbation ? 0 : 1);
    switch (kind) {
      case data::SegmentKind::kPerturbation: ++res.perturbation_steps; break;
      case data::SegmentKind::kBridging: ++res.bridging_steps; break;
      case data::SegmentKind::kTask: ++res.task_steps; break;
    }
    if (r->success) success = true;
    return true;
  };
  // Runs waypoints with one gripper command; false when the attempt stops (success or failure).
  auto run = [&](const std::vector<Pose>& path, double gripper, data::SegmentKind kind) -> bool {
    for (const Pose& X : path) {
      if (!step(X, gripper, kind) || success) return false;
    }
    return true;
  };

  Pose last_target = env.EefPose_W();
  bool going = true;
  bool dropped = false;     // the one drop of drop_probability has happened
  bool regrasping = false;  // this iteration does subtask i again after that drop or a miss
  bool missed = false;      // the one miss of miss_probability has happened
  for (int i = 0; i < n_sub && going; ++i) {
    const sim::Subtask& st = spec.subtasks[i];
    // The drop: let the previous subtask's object go, close the hand on nothing, and do that
    // subtask again (the loop's ++i after i -= 2 comes back to i - 1).
    if (o.drop_probability > 0 && !dropped && !missed && i > 0 && env.IsGrasping(spec.subtasks[i - 1].object) &&
        std::uniform_real_distribution<double>(0.0, 1.0)(rng) < o.drop_probability) {
      dropped = true;
      ++res.drops;
      // Carried first to a random pose (as d^A, so at least the workspace's floor above the
      // table), so the object falls and the hand closes on nothing.
      const Pose X_WE = env.EefPose_W();
      const Pose X_hold = SamplePerturbation(X_WE, o.max_rot_deg * kDegToRad, o.max_trans_m, o.workspace, rng);
      res.perturbations.push_back({X_WE, X_hold});
      const double closed = last_gripper;
      if (!run(PathBetween(X_WE, X_hold, o.path_step_m, o.path_step_rad), closed, data::SegmentKind::kPerturbation)) {
        going = false;
        break;
      }
      for (int k = 0; going && k < o.drop_open_steps + o.drop_closed_steps; ++k) {
        going = step(X_hold, k < o.drop_open_steps ? kGripperOpen : closed, data::SegmentKind::kPerturbation) && !success;
      }
      if (!going) break;
      last_gripper = kGripperOpen;
      last_target = X_hold;
      regrasping = true;
      i -= 2;
      continue;
    }
    const bool regrasp = regrasping;
    regrasping = false;
    // Whether this junction gets perturbation & bridging; the others get MimicGen's interpolation,
    // so the data also shows the plain transition from one subtask to the next. After a drop the
    // hand goes back to the object at the path speed (no new perturbation).
    const bool perturb_here = !regrasp && o.perturb &&
                              (o.perturb_probability >= 1.0 ||
                               std::uniform_real_distribution<double>(0.0, 1.0)(rng) < o.perturb_probability);
    const bool path_bridge = perturb_here || regrasp;
    // d^A: perturbation away from the current pose.
    if (perturb_here) {
      const Pose X_WE = env.EefPose_W();
      const Pose P = SamplePerturbation(X_WE, o.max_rot_deg * kDegToRad, o.max_trans_m, o.workspace, rng);
      res.perturbations.push_back({X_WE, P});
      if (!run(PathBetween(X_WE, P, o.path_step_m, o.path_step_rad), last_gripper, data::SegmentKind::kPerturbation)) {
        going = false;
        break;
      }
    }
    // Source selection against the reference object's pose now.
    const Pose X_W_obj_now = env.ObjectPose_W(st.object);
    int d_idx = episode_demo;
    if (nearest) {
      std::vector<std::pair<double, int>> dist;
      for (int k = 0; k < n_src; ++k) {
        const SourceDemo& d = source_.demos[k];
        const Pose& X_src = d.subtask_object_pose_W[i][seg_start(d, i)];
        dist.push_back({PoseDistance(X_src, NearestSymmetricFrame(X_W_obj_now, X_src, st.yaw_symmetry_rad)), k});
      }
      std::sort(dist.begin(), dist.end());
      const int k = std::clamp(spec.nearest_k, 1, n_src);
      d_idx = dist[std::uniform_int_distribution<int>(0, k - 1)(rng)].second;
    }
    const SourceDemo& d = source_.demos[d_idx];
    rec.src_demo_inds.push_back(d.index);
    rec.src_demo_labels.push_back(d.name);
    const int s = seg_start(d, i), e = seg_end(d, i);
    const std::vector<Pose> src(d.target_pose_W.begin() + s, d.target_pose_W.begin() + e);
    const Pose& X_W_obj_src = d.subtask_object_pose_W[i][s];
    std::vector<Pose> targets =
        TransformSegment(src, X_W_obj_src, NearestSymmetricFrame(X_W_obj_now, X_W_obj_src, st.yaw_symmetry_rad));
    // The previous subtask's object, when it is in the hand at this junction (else empty).
    const std::string held = i > 0 && env.IsGrasping(spec.subtasks[i - 1].object) ? spec.subtasks[i - 1].object : "";
    const bool track = o.held_object_tracking && !held.empty();
    const std::vector<Pose> uncorrected = track ? targets : std::vector<Pose>();
    if ((o.held_object_correction || o.held_object_tracking) && !held.empty()) {
      const Pose correction = HeldObjectCorrection(d.eef_pose_W[s], d.subtask_object_pose_W[i - 1][s],
                                                   env.EefPose_W(), env.ObjectPose_W(held));
      for (Pose& X : targets) X = Compose(X, correction);
      ++res.held_object_corrections;
    }
    // d^B: bridging to the segment's first target (MimicGen's fixed interpolation without perturbation).
    std::vector<Pose> bridge = path_bridge ? PathBetween(env.EefPose_W(), targets.front(), o.path_step_m, o.path_step_rad)
                                           : InterpolateSteps(last_target, targets.front(), o.interpolation_steps);
    if (path_bridge) {
      if (!run(bridge, last_gripper, data::SegmentKind::kBridging)) {
        going = false;
        break;
      }
      for (int k = 0; k < o.settle_max_steps; ++k) {
        const Pose X_WE = env.EefPose_W();
        if ((X_WE.p - targets.front().p).norm() < o.settle_pos_tol_m &&
            AngleBetween(X_WE.q, targets.front().q) < o.settle_rot_tol_rad)
          break;
        if (!step(targets.front(), last_gripper, data::SegmentKind::kBridging) || success) {
          going = false;
          break;
        }
      }
      if (!going) break;
    } else if (!run(bridge, last_gripper, data::SegmentKind::kBridging)) {
      going = false;
      break;
    }
    res.bridge_ends.push_back({targets.front(), bridge.back(), env.EefPose_W()});
    // The re-targeted segment with the source's gripper commands.
    bool miss_now = false;
    // The push: at one step of this segment, drawn now (after the segment's own draws).
    const int push_at = o.push_probability > 0 && std::uniform_real_distribution<double>(0.0, 1.0)(rng) < o.push_probability
                            ? std::uniform_int_distribution<int>(s, e - 1)(rng)
                            : -1;
    for (int t = s; t < e; ++t) {
      if (t == push_at) {
        ++res.pushes;
        const Pose X_WE = env.EefPose_W();
        const Eigen::Vector3d dir_W = UpperHalfSphereDirection(rng, noise);
        Pose X_pushed = X_WE;
        X_pushed.p += std::uniform_real_distribution<double>(o.push_min_m, o.push_max_m)(rng) * dir_W;
        res.perturbations.push_back({X_WE, X_pushed});
        const double g = t > s ? d.gripper_action[t - 1] : last_gripper;
        if (!run(PathBetween(X_WE, X_pushed, o.path_step_m, o.path_step_rad), g, data::SegmentKind::kPerturbation) ||
            !run(PathBetween(X_pushed, targets[t - s], o.path_step_m, o.path_step_rad), g, data::SegmentKind::kBridging)) {
          going = false;
          break;
        }
      }
      // The miss: where the source first closes the fingers, close them beside the object instead,
      // open again and do this subtask over.
      if (o.miss_probability > 0 && !missed && !dropped && !regrasp && t > s && d.gripper_action[t] > 0 &&
          d.gripper_action[t - 1] <= 0 && std::uniform_real_distribution<double>(0.0, 1.0)(rng) < o.miss_probability) {
        missed = true;
        miss_now = true;
        ++res.misses;
        const Pose X_WE = env.EefPose_W();
        const double heading = std::uniform_real_distribution<double>(-M_PI, M_PI)(rng);
        const double dist = std::uniform_real_distribution<double>(o.miss_min_m, o.miss_max_m)(rng);
        // Up clear of the object, sideways, and down to the grasp's height again: sliding the open
        // fingers sideways at that height would drag the object along between them.
        Pose X_up = X_WE, X_miss = X_WE;
        X_up.p.z() += o.miss_lift_m;
        X_miss.p += dist * Eigen::Vector3d(std::cos(heading), std::sin(heading), 0.0);
        Pose X_over = X_miss;
        X_over.p.z() += o.miss_lift_m;
        res.perturbations.push_back({X_WE, X_miss});
        for (const auto& [X_a, X_b] : {std::pair{X_WE, X_up}, std::pair{X_up, X_over}, std::pair{X_over, X_miss}}) {
          going = going && run(PathBetween(X_a, X_b, o.path_step_m, o.path_step_rad), kGripperOpen,
                               data::SegmentKind::kPerturbation);
        }
        for (int k = 0; going && k < o.miss_closed_steps; ++k) {
          going = step(X_miss, d.gripper_action[t], data::SegmentKind::kPerturbation) && !success;
        }
        for (int k = 0; going && k < o.miss_open_steps; ++k) {
          going = step(X_miss, kGripperOpen, data::SegmentKind::kBridging) && !success;
        }
        last_gripper = kGripperOpen;
        last_target = X_miss;
        break;
      }
      last_gripper = d.gripper_action[t];
      if (track && t > s && env.IsGrasping(held)) {
        targets[t - s] = Compose(uncorrected[t - s], HeldObjectCorrection(d.eef_pose_W[t], d.subtask_object_pose_W[i - 1][t],
                                                                          env.EefPose_W(), env.ObjectPose_W(held)));
      }
      if (!step(targets[t - s], last_gripper, data::SegmentKind::kTask) || success) {
        going = false;
        break;
      }
    }
    if (miss_now) {
      if (!going) break;
      regrasping = true;
      --i;  // the loop's ++i comes back to this subtask
      continue;
    }
    last_target = targets.back();
  }
  // Hold the final target a little while the scene settles (a released cube landing).
  for (int k = 0; going && !success && k < o.tail_steps; ++k) {
    if (!step(last_target, last_gripper, data::SegmentKind::kTask)) break;
  }
  rec.observations.push_back(env.Observe(o.images));
  if (!rec.dones.empty()) rec.dones.back() = 1;
  rec.success = success;
  res.success = success;
  res.failure = success ? "" : (failure.empty() ? "no success" : failure);
  return res;
}

// ---- Generate --------------------------------------------------------------------------------

absl::StatusOr<GenerateSummary> Generate(const SourceSet& source, const GenerateConfig& config,
                                         const std::function<void(int64_t, int64_t)>& progress) {
  RETURN_IF_ERROR(ValidateOptions(config.options));
  if (config.num_demos < 0) return absl::InvalidArgumentError(absl::StrCat("--n ", config.num_demos, " < 0"));
  if (config.num_demos == 0 && config.max_attempts <= 0) {
    return absl::InvalidArgumentError("give a number of demos (--n) or of attempts (--attempts)");
  }
  if (config.workers < 1 || config.workers > 256) {
    return absl::InvalidArgumentError(absl::StrCat("--workers ", config.workers, " is outside 1..256"));
  }
  const int64_t max_attempts = config.max_attempts > 0 ? config.max_attempts : 20LL * config.num_demos + 100;
  std::unique_ptr<data::DatasetWriter> writer;
  if (!config.out_path.empty()) {
    data::DatasetWriterOptions wo;
    wo.env_name = source.env_name;
    wo.task_id = source.spec.id;
    wo.env_kwargs_json = source.env_kwargs_json;
    wo.overwrite = config.overwrite;
    wo.store_images = config.options.images;
    ASSIGN_OR_RETURN(writer, data::DatasetWriter::Create(config.out_path, wo));
  }
  // Every worker needs its own Env; build them before starting so errors surface here.
  std::vector<std::unique_ptr<Generator>> gens;
  for (int w = 0; w < config.workers; ++w) {
    ASSIGN_OR_RETURN(auto g, Generator::Create(source, config.options));
    gens.push_back(std::move(g));
  }

  const double t0 = NowS();
  std::mutex mu;
  std::condition_variable cv;
  std::map<int64_t, absl::StatusOr<AttemptResult>> ready;
  int64_t next_claim = 0, next_consume = 0;
  bool stop = false;
  // Workers may run ahead of the writer by this many attempts (bounds memory with images).
  const int64_t window = 4LL * config.workers;
  auto worker = [&](Generator* gen) {
    for (;;) {
      int64_t idx;
      {
        std::unique_lock<std::mutex> l(mu);
        cv.wait(l, [&] { return stop || next_claim < next_consume + window; });
        if (stop || next_claim >= max_attempts) return;
        idx = next_claim++;
      }
      auto r = gen->Attempt(config.seed, idx);
      if (r.ok() && !r->success) r->record = data::EpisodeRecord{};  // only successes are kept
      std::lock_guard<std::mutex> l(mu);
      ready.emplace(idx, std::move(r));
      cv.notify_all();
    }
  };
  std::vector<std::thread> pool;
  for (auto& g : gens) pool.emplace_back(worker, g.get());

  GenerateSummary sum;
  absl::Status error;
  while (next_consume < max_attempts) {
    absl::StatusOr<AttemptResult> r = absl::InternalError("unset");
    {
      std::unique_lock<std::mutex> l(mu);
      cv.wait(l, [&] { return ready.count(next_consume) > 0; });
      auto it = ready.find(next_consume);
      r = std::move(it->second);
      ready.erase(it);
      ++next_consume;
      cv.notify_all();
    }
    if (!r.ok()) {
      error = r.status();
      break;
    }
    ++sum.attempts;
    sum.steps += static_cast<int64_t>(r->perturbation_steps + r->bridging_steps + r->task_steps);
    if (r->success) {
      ++sum.successes;
      sum.drops_kept += r->drops;
      sum.misses_kept += r->misses;
      sum.pushes_kept += r->pushes;
      if (writer) {
        if (auto s = writer->AppendDemo(r->record); !s.ok()) {
          error = s;
          break;
        }
      }
    } else {
      ++sum.failures[r->failure.rfind("sim: ", 0) == 0 ? "sim error" : r->failure];
    }
    if (progress) progress(sum.attempts, sum.successes);
    if (config.num_demos > 0 && sum.successes >= config.num_demos) break;
  }
  {
    std::lock_guard<std::mutex> l(mu);
    stop = true;
    cv.notify_all();
  }
  for (auto& t : pool) t.join();
  sum.wall_s = NowS() - t0;
  if (!error.ok()) return error;
  if (config.num_demos > 0 && sum.successes < config.num_demos) {
    return absl::ResourceExhaustedError(absl::StrFormat(
        "only %d of %d demos succeeded in the attempt budget of %d attempts (efficiency %.1f%%); no output written",
        sum.successes, config.num_demos, max_attempts, 100.0 * sum.efficiency()));
  }
  if (writer) RETURN_IF_ERROR(writer->Finalize());
  return sum;
}

}  // namespace flare::augment
