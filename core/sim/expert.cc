#include "core/sim/expert.h"

#include <algorithm>
#include <cmath>
#include <random>

#include "absl/strings/str_cat.h"
#include "core/sim/model_builder.h"
#include "core/sim/task_logic.h"
#include "core/sim/expert_plan.h"

namespace flare::sim {


Eigen::Vector3d Horizontal(const Eigen::Vector3d& v) {
  Eigen::Vector3d h(v.x(), v.y(), 0.0);
  const double n = h.norm();
  return n > 1e-9 ? Eigen::Vector3d(h / n) : Eigen::Vector3d::UnitX();
}

class PhaseExpert : public ScriptedExpert {
 public:
  PhaseExpert(std::vector<Phase> phases, double speed) : phases_(std::move(phases)), speed_(speed) {}

  Action Act(const Env& env) override {
    const Pose X_WE = env.EefPose_W();
    while (index_ < phases_.size()) {
      Phase& ph = phases_[index_];
      if (!entered_) {
        if (ph.skip && ph.skip(env)) {
          ++index_;
          continue;
        }
        if (ph.on_enter) ph.on_enter(env);
        if (index_ > 0 && phases_[index_ - 1].gripper != ph.gripper) integral_m_.setZero();
        entered_ = true;
        steps_in_phase_ = 0;
      }
      if (!ph.hold_object.empty() && ph.retry_from >= 0 && !env.IsGrasping(ph.hold_object)) {
        // Lost the object: pick it again rather than chase an object that is not in the hand.
        if (regrasps_ < kMaxRegrasps) {
          ++regrasps_;
          index_ = static_cast<size_t>(ph.retry_from);
          entered_ = false;
          integral_m_.setZero();
          continue;
        }
        index_ = phases_.size();  // give up: hold still, the attempt fails
        break;
      }
      const Pose X_WT = ph.target(env);
      const double e_pos = (X_WT.p - X_WE.p).norm();
      const double e_rot = AngleBetween(X_WE.q, X_WT.q);
      const bool reached = (e_pos < ph.pos_tol_m && e_rot < ph.rot_tol_rad) || (ph.done && ph.done(env));
      if ((reached && steps_in_phase_ >= ph.min_steps) || steps_in_phase_ >= ph.max_steps) {
        if (ph.verify && ph.retry_from >= 0 && !ph.verify(env) && regrasps_ < kMaxRegrasps) {
          ++regrasps_;
          index_ = static_cast<size_t>(ph.retry_from);
          entered_ = false;
          integral_m_.setZero();
          continue;
        }
        ++index_;
        entered_ = false;
        continue;
      }
      ++steps_in_phase_;
      // Integral action removes the controller's steady-state sag under a held load (OSC has
      // no integrator and compensates only the arm's own gravity).
      const Eigen::Vector3d e = X_WT.p - X_WE.p;
      if (ph.gripper <= 0.0) {
        integral_m_.setZero();  // no load in the hand, nothing to compensate
      } else if (e.norm() < 0.03) {
        integral_m_ += e;
      } else {
        integral_m_ *= 0.8;
      }
      for (int i = 0; i < 3; ++i) integral_m_(i) = std::clamp(integral_m_(i), -0.08, 0.08);
      Pose X_WT_corrected = X_WT;
      X_WT_corrected.p += 0.15 * integral_m_;
      return ActionToward(X_WE, X_WT_corrected, ph.gripper, ph.gain * speed_);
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
  Eigen::Vector3d integral_m_ = Eigen::Vector3d::Zero();
  int regrasps_ = 0;
  bool entered_ = false;
  int steps_in_phase_ = 0;
};

Style DrawStyle(std::mt19937_64& rng) {
  std::uniform_real_distribution<double> speed(0.75, 1.0), hover(0.06, 0.10), dz(-0.003, 0.003);
  std::uniform_int_distribution<int> pause(3, 6);
  Style st;
  st.speed = speed(rng);
  st.hover_m = hover(rng);
  st.pause_steps = pause(rng);
  st.grasp_dz_m = dz(rng);
  return st;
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

// Pick `object` from the top: hover, descend to `grasp_height_m` above its frame, close, lift.
void AddPick(std::vector<Phase>& plan, const std::string& object, double grasp_height_m, double lift_z_m,
             const Style& st, std::function<Eigen::Quaterniond(const Env&)> grasp_q, double descend_tol_m) {
  auto q_memo = std::make_shared<Eigen::Quaterniond>(Eigen::Quaterniond::Identity());
  plan.push_back({"approach_" + object,
                  [=](const Env& env) {
                    // Travel no lower than the hand already is until above the object, so open
                    // fingers never sweep through a neighbour (a cube just stacked, say).
                    const Pose X = env.ObjectPose_W(object);
                    Pose T = At(X.p + Eigen::Vector3d(0, 0, grasp_height_m + st.hover_m), *q_memo);
                    const Eigen::Vector3d e = T.p - env.EefPose_W().p;
                    if (st.travel_high && std::hypot(e.x(), e.y()) > 0.02) {
                      T.p.z() = std::max(T.p.z(), env.EefPose_W().p.z());
                    }
                    return T;
                  },
                  st.open, 0.01, 0.08, 0, 80, 1.0, [=](const Env& env) { *q_memo = grasp_q(env); }});
  plan.push_back({"descend_" + object,
                  [=](const Env& env) {
                    const Pose X = env.ObjectPose_W(object);
                    return At(X.p + Eigen::Vector3d(0, 0, grasp_height_m + st.grasp_dz_m), *q_memo);
                  },
                  st.open, descend_tol_m, 0.05, 0, 60, 0.8});
  // The hand holds still where the descent ended while the fingers close: chasing the object
  // as the pads push it would shove a light one (the 9 g pod) out of the closing fingers.
  auto close_at = std::make_shared<Pose>();
  plan.push_back({"close_" + object, [=](const Env&) { return *close_at; }, kClose, 1.0, 10.0, st.pause_steps + 4,
                  st.pause_steps + 4, 1.0, [=](const Env& env) {
                    const Pose X = env.ObjectPose_W(object);
                    *close_at = At(X.p + Eigen::Vector3d(0, 0, grasp_height_m + st.grasp_dz_m), *q_memo);
                  }});
  const int approach = static_cast<int>(plan.size()) - 3;
  plan.push_back({"lift_" + object,
                  [=](const Env& env) {
                    const Pose X_WE = env.EefPose_W();
                    return At(Eigen::Vector3d(X_WE.p.x(), X_WE.p.y(), lift_z_m), *q_memo);
                  },
                  kClose, 0.01, 0.1, 0, 40});
  // A missed grasp shows at the lift: try the pick again.
  plan.back().hold_object = object;
  plan.back().retry_from = approach;
}

// Yaw of `q` about world z (for upright bodies).
double YawOf(const Eigen::Quaterniond& q) {
  const Eigen::Vector3d x = q * Eigen::Vector3d::UnitX();
  return std::atan2(x.y(), x.x());
}

// Grip-site target that brings the held object's position to p_WO_target and turns it about
// world z to yaw_target: the hand keeps pointing down and only yaws, so an object that pivots in
// the grasp is not chased around the finger axis.
Pose CarryTargetYaw(const Env& env, const std::string& object, const Eigen::Vector3d& p_WO_target,
                    double yaw_error_rad) {
  const Pose X_WE = env.EefPose_W(), X_WO = env.ObjectPose_W(object);
  Pose X;
  X.q = (QuatFromYaw(yaw_error_rad) * X_WE.q).normalized();
  // The object's offset from the grip site turns with the hand.
  const Eigen::Vector3d r_EO_W = X_WO.p - X_WE.p;
  X.p = p_WO_target - QuatFromYaw(yaw_error_rad) * r_EO_W;
  return X;
}

// Place the held object: carry above the goal, align there, lower, release, retreat.
void AddPlace(std::vector<Phase>& plan, const std::string& object, std::function<PlaceGoal(const Env&)> goal,
              double above_m, const Style& st, double pos_tol_m, LowerStyle lower) {
  auto target_at = [=](double dz) {
    return [=](const Env& env) {
      PlaceGoal g = goal(env);
      g.p_WO.z() += dz;
      return CarryTargetYaw(env, object, g.p_WO, g.yaw_error_rad);
    };
  };
  // Travel at the lift height until above the goal, so the object never sweeps low over obstacles.
  auto travel_z = std::make_shared<double>(0.0);
  plan.push_back({"carry_" + object,
                  [=](const Env& env) {
                    Pose X = target_at(above_m)(env);
                    X.p.z() = std::max(X.p.z(), *travel_z);
                    return X;
                  },
                  kClose, 0.01, 0.1, 0, 120, 1.0, [=](const Env& env) { *travel_z = env.EefPose_W().p.z(); }});
  plan.push_back({"above_" + object, target_at(above_m), kClose, 0.006, 0.05, 0, 60});
  if (lower.no_rise_in_align) {
    // Align over the goal at 0.3 * above_m, but never climb back up to that height after an
    // overshoot: in one state the expert then either holds its height or lowers, never both
    // climbs and lowers, which a policy cloned from it averaged into a hover.
    plan.push_back({"align_" + object,
                    [=](const Env& env) {
                      const double held_above_goal_m = env.ObjectPose_W(object).p.z() - goal(env).p_WO.z();
                      return target_at(std::min(0.3 * above_m, std::max(0.0, held_above_goal_m)))(env);
                    },
                    kClose, pos_tol_m, 0.03, 0, 40, 0.7});
  } else {
    plan.push_back({"align_" + object, target_at(0.3 * above_m), kClose, pos_tol_m, 0.03, 0, 40, 0.7});
  }
  // Lowering aims `lower.press_m` below the goal and ends once the held object's frame is lower than
  // the goal by `lower.done_below_goal_m`: the hand presses rather than creeps, and the release
  // starts from a state the scene shows. (Ending on the distance to the goal, which a load-sagging
  // controller approaches ever slower, taught a policy to hover short of it.)
  plan.push_back({"lower_" + object, target_at(-lower.press_m), kClose, 0.0, 0.06, 2, 25, 0.6});
  plan.back().done = [=](const Env& env) {
    return env.ObjectPose_W(object).p.z() < goal(env).p_WO.z() - lower.done_below_goal_m;
  };
  int approach = -1;
  for (int i = static_cast<int>(plan.size()) - 1; i >= 0; --i) {
    if (plan[i].name == "approach_" + object) {
      approach = i;
      break;
    }
  }
  for (size_t i = plan.size() - 4; i < plan.size(); ++i) {
    plan[i].hold_object = object;
    plan[i].retry_from = approach;
  }
  if (lower.settle_before_release) {
    auto settle_at = std::make_shared<Pose>();
    // Two steps more than the pause: the pressing hand takes about two to come to rest.
    plan.push_back({"settle_" + object, [=](const Env&) { return *settle_at; }, kClose, 1.0, 10.0,
                    st.pause_steps + 2, st.pause_steps + 2, 1.0, [=](const Env& env) { *settle_at = env.EefPose_W(); }});
  }
  plan.push_back({"release_" + object, [=](const Env& env) { return env.EefPose_W(); }, st.open, 1.0, 10.0,
                  st.pause_steps + 2, st.pause_steps + 2});
  auto retreat = std::make_shared<Pose>();
  plan.push_back({"retreat_" + object, [=](const Env&) { return *retreat; }, st.open, 0.01, 0.1, 0, 30, 1.0,
                  [=](const Env& env) {
                    *retreat = env.EefPose_W();
                    retreat->p.z() += 0.07;
                  }});
}

// The yaw in {reference + offset + k * period} nearest to `current`.
double NearestSymmetricYaw(double reference, double offset, double period, double current) {
  const double base = reference + offset;
  const double k = std::round((current - base) / period);
  return base + k * period;
}

void AddVerify(std::vector<Phase>& plan, const std::string& retry_phase, std::function<bool(const Env&)> ok) {
  int target = -1;
  for (int i = static_cast<int>(plan.size()) - 1; i >= 0; --i) {
    if (plan[i].name == retry_phase) {
      target = i;
      break;
    }
  }
  Phase& last = plan.back();
  last.verify = std::move(ok);
  last.retry_from = target;
}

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


absl::StatusOr<std::unique_ptr<ScriptedExpert>> ScriptedExpert::Create(const TaskSpec& spec, uint64_t seed) {
  std::mt19937_64 rng(seed * 0xD1B54A32D192ED03ULL + 7);
  const Style st = DrawStyle(rng);
  std::vector<Phase> plan;
  if (!spec.reset_skill.empty()) {
    plan = ResetPlan(spec, st);
    if (plan.empty()) {
      return absl::UnimplementedError(absl::StrCat("no scripted reset expert for skill '", spec.reset_skill, "' of task ",
                                                   spec.id));
    }
    return std::unique_ptr<ScriptedExpert>(new PhaseExpert(std::move(plan), st.speed));
  }
  switch (spec.kind) {
    case TaskKind::kStack:
    case TaskKind::kStackThree: plan = StackPlan(spec, st); break;
    case TaskKind::kCoffee: plan = CoffeePlan(spec, st); break;
    case TaskKind::kThreading: plan = ThreadingPlan(st); break;
    case TaskKind::kThreePieceAssembly: return MakeThreePieceExpert(st);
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


}  // namespace flare::sim
