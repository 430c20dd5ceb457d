#include "core/sim/expert.h"

#include <algorithm>
#include <cmath>
#include <random>

#include "absl/strings/str_cat.h"
#include "core/sim/model_builder.h"
#include "core/sim/task_logic.h"

namespace flare::sim {
namespace {

constexpr double kOpen = -1.0, kClose = 1.0;

Eigen::Vector3d Horizontal(const Eigen::Vector3d& v) {
  Eigen::Vector3d h(v.x(), v.y(), 0.0);
  const double n = h.norm();
  return n > 1e-9 ? Eigen::Vector3d(h / n) : Eigen::Vector3d::UnitX();
}

// One step of the plan: where the grip site should go, what the gripper does, and when it is done.
struct Phase {
  std::string name;
  std::function<Pose(const Env&)> target;
  double gripper = kOpen;
  double pos_tol_m = 0.004;
  double rot_tol_rad = 0.05;
  int min_steps = 0;
  int max_steps = 60;
  double gain = 1.0;
  std::function<void(const Env&)> on_enter;  // records measurements the later phases use
};

// Memory shared by a plan's phases (for example the held object's pose in the hand).
struct Memory {
  Pose X_EO;  // the held object in the grip-site frame, measured at grasp
  double target_yaw_rad = 0;
};

class PhaseExpert : public ScriptedExpert {
 public:
  PhaseExpert(std::vector<Phase> phases, double speed) : phases_(std::move(phases)), speed_(speed) {}

  Action Act(const Env& env) override {
    const Pose X_WE = env.EefPose_W();
    while (index_ < phases_.size()) {
      Phase& ph = phases_[index_];
      if (!entered_) {
        if (ph.on_enter) ph.on_enter(env);
        entered_ = true;
        steps_in_phase_ = 0;
      }
      const Pose X_WT = ph.target(env);
      const double e_pos = (X_WT.p - X_WE.p).norm();
      const double e_rot = AngleBetween(X_WE.q, X_WT.q);
      const bool reached = e_pos < ph.pos_tol_m && e_rot < ph.rot_tol_rad;
      if ((reached && steps_in_phase_ >= ph.min_steps) || steps_in_phase_ >= ph.max_steps) {
        ++index_;
        entered_ = false;
        continue;
      }
      ++steps_in_phase_;
      return ActionToward(X_WE, X_WT, ph.gripper, ph.gain * speed_);
    }
    // Plan finished: hold still with the last gripper command.
    const double g = phases_.empty() ? kOpen : phases_.back().gripper;
    return ActionToward(X_WE, X_WE, g);
  }
  bool Finished() const override { return index_ >= phases_.size(); }
  std::string PhaseName() const override { return index_ < phases_.size() ? phases_[index_].name : "done"; }

 private:
  std::vector<Phase> phases_;
  double speed_;
  size_t index_ = 0;
  bool entered_ = false;
  int steps_in_phase_ = 0;
};

// Per-episode variation drawn from the seed.
struct Style {
  double open = -0.4;  // gripper command while open: a partial opening clears neighbours better
  double speed;
  double hover_m;
  int pause_steps;
  double grasp_dz_m;
};

Style DrawStyle(std::mt19937_64& rng) {
  std::uniform_real_distribution<double> speed(0.75, 1.0), hover(0.06, 0.10), dz(-0.003, 0.003);
  std::uniform_int_distribution<int> pause(3, 6);
  return {-0.4, speed(rng), hover(rng), pause(rng), dz(rng)};
}

// Chooses which of an object's horizontal axes the fingers close along: the one nearest to the
// hand's current finger axis, so the wrist turns as little as possible.
// When another object stands close, the fingers close across the line to it instead, so an
// open finger never lands on the neighbour.
Eigen::Quaterniond GraspAboutBoxAxes(const Env& env, const std::string& object) {
  const Pose X_WO = env.ObjectPose_W(object);
  const Eigen::Quaterniond q_WE = env.EefPose_W().q;
  const Eigen::Vector3d ax = Horizontal(X_WO.q * Eigen::Vector3d::UnitX());
  const Eigen::Vector3d ay = Horizontal(X_WO.q * Eigen::Vector3d::UnitY());
  const Eigen::Quaterniond qx = TopDownGrasp(ax, q_WE), qy = TopDownGrasp(ay, q_WE);
  double nearest = 0.11;
  Eigen::Vector3d to_nearest = Eigen::Vector3d::Zero();
  for (const auto& other : env.ObjectNames()) {
    if (other == object) continue;
    const Eigen::Vector3d d = env.ObjectPose_W(other).p - X_WO.p;
    const double dist = std::hypot(d.x(), d.y());
    if (dist < nearest) {
      nearest = dist;
      to_nearest = Horizontal(d);
    }
  }
  if (to_nearest.norm() > 0.5) return std::abs(ax.dot(to_nearest)) <= std::abs(ay.dot(to_nearest)) ? qx : qy;
  return AngleBetween(qx, q_WE) <= AngleBetween(qy, q_WE) ? qx : qy;
}

Pose At(const Eigen::Vector3d& p, const Eigen::Quaterniond& q) {
  Pose X;
  X.p = p;
  X.q = q;
  return X;
}

// Grip-site target that brings the held object to X_WO_target, using the hand-object offset
// measured now (so slip in the grasp is corrected step by step).
Pose CarryTarget(const Env& env, const std::string& object, const Pose& X_WO_target) {
  const Pose X_EO = Compose(Inverse(env.EefPose_W()), env.ObjectPose_W(object));
  return Compose(X_WO_target, Inverse(X_EO));
}

// Pick `object` from the top: hover, descend to `grasp_height_m` above its frame, close, lift.
void AddPick(std::vector<Phase>& plan, const std::string& object, double grasp_height_m, double lift_z_m,
             const Style& st, std::function<Eigen::Quaterniond(const Env&)> grasp_q) {
  auto q_memo = std::make_shared<Eigen::Quaterniond>(Eigen::Quaterniond::Identity());
  plan.push_back({"approach_" + object,
                  [=](const Env& env) {
                    const Pose X = env.ObjectPose_W(object);
                    return At(X.p + Eigen::Vector3d(0, 0, grasp_height_m + st.hover_m), *q_memo);
                  },
                  st.open, 0.01, 0.08, 0, 80, 1.0, [=](const Env& env) { *q_memo = grasp_q(env); }});
  plan.push_back({"descend_" + object,
                  [=](const Env& env) {
                    const Pose X = env.ObjectPose_W(object);
                    return At(X.p + Eigen::Vector3d(0, 0, grasp_height_m + st.grasp_dz_m), *q_memo);
                  },
                  st.open, 0.004, 0.05, 0, 60, 0.8});
  plan.push_back({"close_" + object,
                  [=](const Env& env) {
                    const Pose X = env.ObjectPose_W(object);
                    return At(X.p + Eigen::Vector3d(0, 0, grasp_height_m + st.grasp_dz_m), *q_memo);
                  },
                  kClose, 1.0, 10.0, st.pause_steps + 4, st.pause_steps + 4});
  plan.push_back({"lift_" + object,
                  [=](const Env& env) {
                    const Pose X_WE = env.EefPose_W();
                    return At(Eigen::Vector3d(X_WE.p.x(), X_WE.p.y(), lift_z_m), *q_memo);
                  },
                  kClose, 0.01, 0.1, 0, 40});
}

// Place the held object at a pose: move above, descend, release, retreat.
void AddPlace(std::vector<Phase>& plan, const std::string& object, std::function<Pose(const Env&)> place_pose,
              double above_m, const Style& st, double pos_tol_m = 0.003) {
  plan.push_back({"carry_" + object,
                  [=](const Env& env) {
                    Pose X = place_pose(env);
                    X.p.z() += above_m;
                    return CarryTarget(env, object, X);
                  },
                  kClose, 0.006, 0.05, 0, 100});
  plan.push_back({"lower_" + object,
                  [=](const Env& env) { return CarryTarget(env, object, place_pose(env)); },
                  kClose, pos_tol_m, 0.04, 2, 60, 0.6});
  plan.push_back({"release_" + object, [=](const Env& env) { return env.EefPose_W(); }, st.open, 1.0, 10.0,
                  st.pause_steps + 2, st.pause_steps + 2});
  auto retreat = std::make_shared<Pose>();
  plan.push_back({"retreat_" + object, [=](const Env&) { return *retreat; }, st.open, 0.01, 0.1, 0, 30, 1.0,
                  [=](const Env& env) {
                    *retreat = env.EefPose_W();
                    retreat->p.z() += 0.07;
                  }});
}

std::vector<Phase> StackPlan(const TaskSpec& spec, const Style& st) {
  std::vector<Phase> plan;
  auto box_grasp = [](const std::string& obj) {
    return [obj](const Env& env) { return GraspAboutBoxAxes(env, obj); };
  };
  const double top = kTableTop_m;
  AddPick(plan, "cubeA", 0.0, top + 0.16, st, box_grasp("cubeA"));
  AddPlace(plan, "cubeA",
           [](const Env& env) {
             const Pose B = env.ObjectPose_W("cubeB");
             return At(B.p + Eigen::Vector3d(0, 0, 0.025 + 0.02 + 0.004), env.ObjectPose_W("cubeA").q);
           },
           0.04, st);
  if (spec.kind == TaskKind::kStackThree) {
    AddPick(plan, "cubeC", 0.0, top + 0.2, st, box_grasp("cubeC"));
    AddPlace(plan, "cubeC",
             [](const Env& env) {
               const Pose A = env.ObjectPose_W("cubeA");
               return At(A.p + Eigen::Vector3d(0, 0, 0.02 + 0.02 + 0.004), env.ObjectPose_W("cubeC").q);
             },
             0.04, st);
  }
  plan.push_back({"retreat_up", [](const Env& env) {
                    Pose X = env.EefPose_W();
                    X.p.z() = std::max(X.p.z(), kTableTop_m + 0.25);
                    return X;
                  },
                  kOpen, 0.01, 0.1, 0, 20});
  return plan;
}

}  // namespace

Action ActionToward(const Pose& X_WE, const Pose& X_WT, double gripper, double gain) {
  Action a{};
  const Eigen::Vector3d dp = (X_WT.p - X_WE.p) / kActionPosScale_m * gain;
  const Eigen::Vector3d dr = RotationVectorBetween(X_WE.q, X_WT.q) / kActionRotScale_rad * gain;
  for (int i = 0; i < 3; ++i) {
    a[i] = std::clamp(dp(i), -1.0, 1.0);
    a[3 + i] = std::clamp(dr(i), -1.0, 1.0);
  }
  a[6] = std::clamp(gripper, -1.0, 1.0);
  return a;
}

Eigen::Quaterniond TopDownGrasp(const Eigen::Vector3d& finger_axis_W, const Eigen::Quaterniond& q_WE_now) {
  const Eigen::Vector3d z = -Eigen::Vector3d::UnitZ();
  Eigen::Quaterniond best;
  double best_angle = 1e9;
  for (double sign : {1.0, -1.0}) {
    const Eigen::Vector3d y = sign * Horizontal(finger_axis_W);
    const Eigen::Vector3d x = y.cross(z);
    Eigen::Matrix3d R;
    R.col(0) = x;
    R.col(1) = y;
    R.col(2) = z;
    const Eigen::Quaterniond q(R);
    const double ang = AngleBetween(q, q_WE_now);
    if (ang < best_angle) {
      best_angle = ang;
      best = q;
    }
  }
  return best.normalized();
}

std::vector<Phase> CoffeePlan(const Style& st);
std::vector<Phase> ThreadingPlan(const Style& st);
std::vector<Phase> ThreePiecePlan(const Style& st);

absl::StatusOr<std::unique_ptr<ScriptedExpert>> ScriptedExpert::Create(const TaskSpec& spec, uint64_t seed) {
  std::mt19937_64 rng(seed * 0xD1B54A32D192ED03ULL + 7);
  const Style st = DrawStyle(rng);
  std::vector<Phase> plan;
  switch (spec.kind) {
    case TaskKind::kStack:
    case TaskKind::kStackThree: plan = StackPlan(spec, st); break;
    case TaskKind::kCoffee: plan = CoffeePlan(st); break;
    case TaskKind::kThreading: plan = ThreadingPlan(st); break;
    case TaskKind::kThreePieceAssembly: plan = ThreePiecePlan(st); break;
  }
  return std::unique_ptr<ScriptedExpert>(new PhaseExpert(std::move(plan), st.speed));
}

absl::StatusOr<ExpertEpisode> RunExpertEpisode(Env& env, ScriptedExpert& expert, const ExpertStepFn& on_step,
                                               bool with_images) {
  ExpertEpisode ep;
  for (int t = 0; t < env.spec().horizon_steps; ++t) {
    Observation obs;
    if (on_step) obs = env.Observe(with_images);
    const Action a = expert.Act(env);
    auto r = env.Step(a);
    if (!r.ok()) return r.status();
    if (on_step) on_step(obs, a, *r);
    ep.steps = t + 1;
    if (r->success) {
      ep.success = true;
      break;
    }
  }
  return ep;
}

// ---- coffee, threading, assembly plans ---------------------------------------------------

std::vector<Phase> CoffeePlan(const Style& st) { return {}; }
std::vector<Phase> ThreadingPlan(const Style& st) { return {}; }
std::vector<Phase> ThreePiecePlan(const Style& st) { return {}; }

}  // namespace flare::sim
