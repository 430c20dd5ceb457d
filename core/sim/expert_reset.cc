// Scripted reset experts (reset pipeline stage 5): one plan per object-centric reset skill,
// standing in for the paper's human reset demonstrations.
//
// Every skill but the lid's is "reorient and set down": grasp the object aligned with its own
// frame (the hand approaches along the object's up axis, fingers across one of its horizontal
// axes), lift it, turn it in the air until the axis that must end up vertical is vertical
// (closed loop on the measured object pose), carry it to a free spot within reach, lower it
// until it rests, release and back away. The coffee lid is pushed open along its hinge's arc.
#include <algorithm>
#include <cmath>
#include <memory>
#include <optional>

#include "core/sim/expert_plan.h"
#include "core/sim/model_builder.h"
#include "core/sim/task_logic.h"

namespace flare::sim {
namespace {

constexpr double kDeg = M_PI / 180.0;
// Objects are turned and set down no nearer to the robot than this (world x).
constexpr double kTurnMinX_m = -0.08;

// Per-episode measurements the phases share.
struct Memo {
  Pose grasp_W;                                   // grip-site pose of the pick
  Eigen::Vector3d up_O = Eigen::Vector3d::UnitZ();  // object axis that must end up vertical
  Eigen::Vector3d spot_W = Eigen::Vector3d::Zero();  // where the object goes (x, y)
  Pose hold_W;                                    // a pose held while the gripper acts
  bool standing_at_start = false;                 // a two-stage skill skips its first stage
};

// What differs between the reorient-and-set-down skills.
struct ReorientSkill {
  std::string object;
  // Fills memo->grasp_W and memo->up_O from the scene when the approach starts.
  std::function<void(const Env&, Memo*)> plan_grasp;
  double final_tilt_rad = 0;  // leave the object this far from upright (the pod: see PodGrasp)
  double rest_z_m = 0;        // the frame's height above the table when the object stands on it
  double lift_z_m = 0.15;     // lift height above the table
  double grasp_above_m = 0;   // grip height above the frame when upright (for the lowering target)
  // When set, the lowering ends once this (the held object's lowest point above the table) is
  // under 3 mm: a tilted object is let go as it touches, not pressed on toward its target.
  std::function<double(const Env&)> clearance_m;
  // When set (a "task_range" skill), the object, once standing, is picked from the top and set
  // down again inside this box (world x, y; the task's placement range for it), where the task's
  // policy learned to pick it, and the hand goes home. Turned upright in one go it cannot be set
  // down there: near the robot the arm cannot turn it past 45 degrees.
  std::optional<PlacementRange> spot_range;
  double upright_rest_z_m = 0;  // the frame's height above the table when it stands upright
};

// The hand orientation pointing along -up_W with the fingers along `finger_W` (made orthogonal).
// Of the two signs of the finger axis, the one whose hand x axis points most nearly along the
// arm's heading toward `p_W`: the wrist (q7) then stays near its middle. (The other sign can
// leave q7 at its limit for objects beside the robot, where the hand then cannot descend.)
Eigen::Quaterniond AlignedGrasp(const Eigen::Vector3d& up_W, const Eigen::Vector3d& finger_W, const Eigen::Vector3d& p_W) {
  const Eigen::Vector3d z = -up_W.normalized();
  const Eigen::Vector3d heading = Horizontal(p_W - Eigen::Vector3d(kRobotBaseX_m, 0, 0));
  Eigen::Quaterniond best = Eigen::Quaterniond::Identity();
  double best_score = -1e9;
  for (double sign : {1.0, -1.0}) {
    Eigen::Vector3d y = sign * (finger_W - finger_W.dot(z) * z);
    if (y.norm() < 1e-6) continue;
    y.normalize();
    Eigen::Matrix3d R;
    R.col(0) = y.cross(z);
    R.col(1) = y;
    R.col(2) = z;
    const double score = R.col(0).dot(heading);
    if (score > best_score) {
      best_score = score;
      best = Eigen::Quaterniond(R);
    }
  }
  return best.normalized();
}

// The object axis (of +-x, +-y, +-z) nearest to world up.
Eigen::Vector3d MostVerticalAxis(const Eigen::Quaterniond& q_WO) {
  Eigen::Vector3d best = Eigen::Vector3d::UnitZ();
  double best_z = -2;
  for (int i = 0; i < 3; ++i)
    for (double s : {1.0, -1.0}) {
      const Eigen::Vector3d a = s * Eigen::Vector3d::Unit(i);
      const double z = (q_WO * a).z();
      if (z > best_z) {
        best_z = z;
        best = a;
      }
    }
  return best;
}

// Grip-site target that carries the held object's frame to p_WO_goal while turning it so that
// its up axis comes within `final_tilt_rad` of vertical (about the horizontal axis up x Z).
Pose ReorientTarget(const Env& env, const std::string& object, const Eigen::Vector3d& up_O, double final_tilt_rad,
                    const Eigen::Vector3d& p_WO_goal) {
  const Pose X_WE = env.EefPose_W(), X_WO = env.ObjectPose_W(object);
  const Eigen::Vector3d u = X_WO.q * up_O;
  const Eigen::Vector3d k = u.cross(Eigen::Vector3d::UnitZ());
  const double angle = std::acos(std::clamp(u.z(), -1.0, 1.0));
  Eigen::Quaterniond R = Eigen::Quaterniond::Identity();
  if (k.norm() > 1e-6 && angle > final_tilt_rad) R = Eigen::AngleAxisd(angle - final_tilt_rad, k.normalized());
  return At(p_WO_goal - R * (X_WO.p - X_WE.p), (R * X_WE.q).normalized());
}

// A free spot on the table within reach for `object`, clear of every other object by 3 cm, the
// one nearest to where the object is now (a grid search; the object's own place when none is
// free). With `range`, the free spot inside it (1 cm grid) nearest to its centre, when one is free.
Eigen::Vector3d FreeSpot(const Env& env, const std::string& object, const std::optional<PlacementRange>& range = {}) {
  const Eigen::Vector3d now = range ? Eigen::Vector3d(0.5 * (range->x_min_m + range->x_max_m),
                                                      0.5 * (range->y_min_m + range->y_max_m), kTableTop_m)
                                    : env.ObjectPose_W(object).p;
  const double r = env.HorizontalRadius_m(object);
  Eigen::Vector3d best(now.x(), now.y(), kTableTop_m);
  double best_d = 1e9;
  const double x0 = range ? range->x_min_m : kTurnMinX_m - 0.04, x1 = range ? range->x_max_m : 0.16;
  const double y0 = range ? range->y_min_m : -0.28, y1 = range ? range->y_max_m : 0.28;
  const double step = range ? 0.01 : 0.02;
  for (double x = x0; x <= x1 + 1e-9; x += step) {
    for (double y = y0; y <= y1 + 1e-9; y += step) {
      const Eigen::Vector3d p(x, y, kTableTop_m);
      if (!InReach_W(p) || std::hypot(p.x() - kRobotBaseX_m, p.y()) > kReachRadius_m - 0.06) continue;
      bool clear = true;
      for (const auto& other : env.ObjectNames()) {
        if (other == object) continue;
        const Eigen::Vector3d o = env.ObjectPose_W(other).p;
        if (std::hypot(p.x() - o.x(), p.y() - o.y()) <= r + env.HorizontalRadius_m(other) + 0.03) {
          clear = false;
          break;
        }
      }
      const double d = std::hypot(p.x() - now.x(), p.y() - now.y());
      if (clear && d < best_d) {
        best_d = d;
        best = p;
      }
    }
  }
  if (range.has_value() && best_d > 1e8) return FreeSpot(env, object);  // nothing free in the range
  return best;
}

std::vector<Phase> ReorientPlan(const ReorientSkill& sk, const Style& st) {
  auto memo = std::make_shared<Memo>();
  std::vector<Phase> plan;
  const std::string obj = sk.object;
  // Rise first: the hand starts low over the workspace.
  plan.push_back({"rise", [=](const Env&) { return memo->hold_W; }, st.open, 0.01, 0.2, 0, 25, 1.0,
                  [=](const Env& env) {
                    memo->hold_W = env.EefPose_W();
                    memo->hold_W.p.z() = std::max(memo->hold_W.p.z(), kTableTop_m + 0.28);
                    const Pose X_WO = env.ObjectPose_W(obj);
                    memo->standing_at_start = sk.spot_range.has_value() &&
                                              AxisTiltFromVertical_rad(X_WO) < 20 * kDeg &&
                                              X_WO.p.z() - kTableTop_m - sk.upright_rest_z_m < 0.01;
                  }});
  // Approach along the grasp's own axis (the hand's -z), then descend onto the grasp.
  auto offset_along_hand = [](const Pose& X, double d) { return At(X.p - d * (X.q * Eigen::Vector3d::UnitZ()), X.q); };
  // Plans the grasp, approaches it, descends and closes: phases PREFIX + obj; returns the approach's index.
  auto push_grasp = [&](const std::string& prefix) {
    const int first = static_cast<int>(plan.size());
    plan.push_back({"approach_" + prefix + obj,
                    [=](const Env& env) {
                      Pose T = offset_along_hand(memo->grasp_W, st.hover_m);
                      // Travel at the current height until over the object, then go down to the hover pose.
                      const Eigen::Vector3d e = T.p - env.EefPose_W().p;
                      if (std::hypot(e.x(), e.y()) > 0.03) T.p.z() = std::max(T.p.z(), env.EefPose_W().p.z());
                      return T;
                    },
                    st.open, 0.01, 0.08, 0, 100, 1.0, [=](const Env& env) { sk.plan_grasp(env, memo.get()); }});
    plan.push_back({"descend_" + prefix + obj, [=](const Env&) { return memo->grasp_W; }, st.open, 0.004, 0.05, 0, 60,
                    0.8});
    plan.push_back({"close_" + prefix + obj, [=](const Env&) { return memo->hold_W; }, kClose, 1.0, 10.0,
                    st.pause_steps + 4, st.pause_steps + 4, 1.0,
                    [=](const Env& env) { memo->hold_W = env.EefPose_W(); }});
    return first;
  };
  const int approach = push_grasp("");
  plan.push_back({"lift_" + obj,
                  [=](const Env& env) {
                    const Pose X_WE = env.EefPose_W();
                    return At(Eigen::Vector3d(memo->hold_W.p.x(), memo->hold_W.p.y(), kTableTop_m + sk.lift_z_m), X_WE.q);
                  },
                  kClose, 0.015, 1.0, 0, 40});
  plan.back().hold_object = obj;
  plan.back().retry_from = approach;
  // Turn upright in the air, then carry to the free spot.
  plan.push_back({"turn_" + obj,
                  [=](const Env& env) {
                    // Turn away from the robot's base: close to it the folded arm cannot point the hand sideways.
                    const Pose X_WO = env.ObjectPose_W(obj);
                    return ReorientTarget(env, obj, memo->up_O, sk.final_tilt_rad,
                                          Eigen::Vector3d(std::max(X_WO.p.x(), kTurnMinX_m), X_WO.p.y(),
                                                          kTableTop_m + sk.lift_z_m));
                  },
                  kClose, 0.02, 0.06, 0, 60});
  plan.back().hold_object = obj;
  plan.back().retry_from = approach;
  plan.push_back({"carry_" + obj,
                  [=](const Env& env) {
                    return ReorientTarget(env, obj, memo->up_O, sk.final_tilt_rad,
                                          memo->spot_W + Eigen::Vector3d(0, 0, sk.lift_z_m));
                  },
                  kClose, 0.01, 0.06, 0, 120, 1.0,
                  [=](const Env& env) { memo->spot_W = FreeSpot(env, obj); }});
  plan.back().hold_object = obj;
  plan.back().retry_from = approach;
  // The frame's height when the object stands (tilted by final_tilt) a few millimetres above the table.
  plan.push_back({"lower_" + obj,
                  [=](const Env& env) {
                    return ReorientTarget(env, obj, memo->up_O, sk.final_tilt_rad,
                                          memo->spot_W + Eigen::Vector3d(0, 0, sk.rest_z_m + 0.005));
                  },
                  kClose, 0.004, 0.06, 2, 50, 0.6});
  plan.back().hold_object = obj;
  plan.back().retry_from = approach;
  if (sk.clearance_m) plan.back().done = [=](const Env& env) { return sk.clearance_m(env) < 0.003; };
  plan.push_back({"release_" + obj, [=](const Env&) { return memo->hold_W; }, st.open, 1.0, 10.0, st.pause_steps + 4,
                  st.pause_steps + 4, 1.0, [=](const Env& env) { memo->hold_W = env.EefPose_W(); }});
  // Back away along the hand's axis, then up.
  plan.push_back({"back_off", [=](const Env&) { return offset_along_hand(memo->hold_W, 0.06); }, st.open, 0.01, 0.2, 0,
                  30});
  if (sk.spot_range.has_value()) {
    // Only a standing object goes on to the second stage; one that fell back is picked again.
    plan.back().verify = [=](const Env& env) { return AxisTiltFromVertical_rad(env.ObjectPose_W(obj)) < 20 * kDeg; };
    plan.back().retry_from = approach;
    // An object already standing on the table at the start (a pod that landed upright out of the
    // task's range) needs no standing up: the plan goes straight to the second stage.
    for (size_t i = approach; i < plan.size(); ++i) plan[i].skip = [=](const Env&) { return memo->standing_at_start; };
    // Second stage: up a little, pointing down; pick the standing object from the top; carry it
    // into the range; set it down, let go, and go home, the fingers wide open as at home.
    plan.push_back({"clear_" + obj,
                    [=](const Env& env) {
                      Pose X = env.EefPose_W();
                      X.p.z() = std::max(X.p.z(), kTableTop_m + 0.17);
                      const Eigen::Vector3d z_W = X.q * Eigen::Vector3d::UnitZ();
                      X.q = (Eigen::Quaterniond::FromTwoVectors(z_W, -Eigen::Vector3d::UnitZ()) * X.q).normalized();
                      return X;
                    },
                    st.open, 0.015, 0.15, 0, 60});
    const int repick = push_grasp("top_");
    plan.push_back({"lift_top_" + obj,
                    [=](const Env&) {
                      return At(Eigen::Vector3d(memo->hold_W.p.x(), memo->hold_W.p.y(), kTableTop_m + 0.13), memo->hold_W.q);
                    },
                    kClose, 0.015, 1.0, 0, 40});
    plan.back().hold_object = obj;
    plan.back().retry_from = repick;
    plan.push_back({"carry_top_" + obj,
                    [=](const Env& env) {
                      const Eigen::Vector3d o = env.ObjectPose_W(obj).p, e = env.EefPose_W().p;
                      return At(Eigen::Vector3d(e.x() + memo->spot_W.x() - o.x(), e.y() + memo->spot_W.y() - o.y(),
                                                kTableTop_m + 0.13),
                                memo->hold_W.q);
                    },
                    kClose, 0.006, 0.1, 0, 120, 1.0,
                    [=](const Env& env) { memo->spot_W = FreeSpot(env, obj, sk.spot_range); }});
    plan.back().hold_object = obj;
    plan.back().retry_from = repick;
    plan.push_back({"lower_top_" + obj,
                    [=](const Env& env) {
                      const Eigen::Vector3d o = env.ObjectPose_W(obj).p, e = env.EefPose_W().p;
                      const Eigen::Vector3d goal(memo->spot_W.x(), memo->spot_W.y(), kTableTop_m + sk.upright_rest_z_m + 0.004);
                      return At(e + (goal - o), memo->hold_W.q);
                    },
                    kClose, 0.004, 0.1, 2, 60, 0.6});
    plan.back().hold_object = obj;
    plan.back().retry_from = repick;
    if (sk.clearance_m) plan.back().done = [=](const Env& env) { return sk.clearance_m(env) < 0.003; };
    plan.push_back({"release_top_" + obj, [=](const Env&) { return memo->hold_W; }, st.open, 1.0, 10.0,
                    st.pause_steps + 4, st.pause_steps + 4, 1.0, [=](const Env& env) { memo->hold_W = env.EefPose_W(); }});
    plan.push_back({"up_from_" + obj,
                    [=](const Env&) {
                      return At(Eigen::Vector3d(memo->hold_W.p.x(), memo->hold_W.p.y(), kTableTop_m + 0.15), memo->hold_W.q);
                    },
                    st.open, 0.015, 0.2, 0, 40});
    plan.push_back({"home", [=](const Env& env) { return env.HomeEefPose_W(); }, kOpen, 0.005, 0.05, 0, 120});
    return plan;
  }
  // Up, turning the hand to point down again (the shortest turn, so its heading stays).
  plan.push_back({"retreat_up",
                  [=](const Env& env) {
                    Pose X = env.EefPose_W();
                    X.p.z() = std::max(X.p.z(), kTableTop_m + 0.25);
                    const Eigen::Vector3d z_W = X.q * Eigen::Vector3d::UnitZ();
                    X.q = (Eigen::Quaterniond::FromTwoVectors(z_W, -Eigen::Vector3d::UnitZ()) * X.q).normalized();
                    return X;
                  },
                  st.open, 0.01, 0.1, 0, 80});
  return plan;
}

// The pod: lying (tilt > 45 deg) it is grasped across its middle with the fingers square to its
// axis and turned up about the finger axis, so the hand ends up pointing sideways; the wrist would
// touch the table with the pod fully upright at table height, so the pod is set down tilted by
// 35 degrees and falls back onto its base (it tips only beyond 46 degrees). The end that goes up is
// the one pointing away from the robot, so the hand points outward. Standing (a pod jammed on the
// holder) it is picked from the top like the task's expert does.
void PodGrasp(const Env& env, Memo* m) {
  const Pose X = env.ObjectPose_W("coffee_pod");
  const Eigen::Vector3d axis = X.q * Eigen::Vector3d::UnitZ();
  const Eigen::Quaterniond q_now = env.EefPose_W().q;
  if (AxisTiltFromVertical_rad(X) > 45 * kDeg) {
    const Eigen::Vector3d out = Horizontal(X.p - Eigen::Vector3d(kRobotBaseX_m, 0, 0));
    m->up_O = axis.dot(out) >= 0 ? Eigen::Vector3d::UnitZ() : Eigen::Vector3d(-Eigen::Vector3d::UnitZ());
    const Eigen::Vector3d finger = Eigen::Vector3d::UnitZ().cross(Horizontal(axis));
    m->grasp_W = At(X.p, AlignedGrasp(Eigen::Vector3d::UnitZ(), finger, X.p));
  } else {
    const double sign = axis.z() >= 0 ? 1.0 : -1.0;  // either end of the pod may be up
    m->up_O = sign * Eigen::Vector3d::UnitZ();
    const double face = NearestSymmetricYaw(YawOf(X.q), 0.0, M_PI / 6, YawOf(q_now));
    m->grasp_W = At(X.p + sign * axis * (kCoffeePodHalfHeight_m - 0.012),
                    AlignedGrasp(sign * axis, Eigen::Vector3d(std::cos(face), std::sin(face), 0), X.p));
  }
}

// The tripod, knocked over: its post lies level, so it is grasped from the top across the post
// just below the ring and turned up about the finger axis (the hand ends up pointing where the
// tripod's top pointed: this works when that is away from the robot). Standing, it is grasped the
// same way from above.
void TripodGrasp(const Env& env, Memo* m) {
  const Pose X = env.ObjectPose_W("tripod");
  const Eigen::Vector3d axis = X.q * Eigen::Vector3d::UnitZ();
  const Eigen::Vector3d grip = X.p + X.q * Eigen::Vector3d(0, 0, 0.095);
  m->up_O = Eigen::Vector3d::UnitZ();
  const Eigen::Vector3d finger = TiltFromUp_rad(X) > 45 * kDeg ? Eigen::Vector3d(Eigen::Vector3d::UnitZ().cross(Horizontal(axis)))
                                                                : Eigen::Vector3d(X.q * Eigen::Vector3d::UnitX());
  m->grasp_W = At(grip, AlignedGrasp(Eigen::Vector3d::UnitZ(), finger, grip));
}

// Boxes (the cube, the pieces): along the axis nearest to up, fingers across the object axis that
// is most horizontal of `finger_axes_O` (both when any will do), at `grip_O` in the object frame.
std::function<void(const Env&, Memo*)> BoxGrasp(const std::string& object, Eigen::Vector3d grip_O,
                                                std::vector<Eigen::Vector3d> finger_axes_O, bool up_is_z) {
  return [=](const Env& env, Memo* m) {
    const Pose X = env.ObjectPose_W(object);
    m->up_O = up_is_z ? Eigen::Vector3d::UnitZ() : MostVerticalAxis(X.q);
    const Eigen::Vector3d up_W = X.q * m->up_O;
    std::vector<Eigen::Vector3d> axes = finger_axes_O;
    if (axes.empty()) {
      for (int i = 0; i < 3; ++i)
        if (std::abs(m->up_O(i)) < 0.5) axes.push_back(Eigen::Vector3d::Unit(i));
    }
    const Eigen::Quaterniond q_now = env.EefPose_W().q;
    Eigen::Quaterniond best;
    double best_cost = 1e9;
    for (const auto& a : axes) {
      const Eigen::Vector3d a_W = X.q * a;
      const Eigen::Quaterniond q = AlignedGrasp(up_W, a_W, X.p);
      const double cost = AngleBetween(q, q_now) + 2.0 * std::abs(a_W.z());
      if (cost < best_cost) {
        best_cost = cost;
        best = q;
      }
    }
    // The grip point: for the cube its centre; for the pieces a point on their upright axis.
    const Eigen::Vector3d p = X.p + X.q * (up_is_z ? grip_O : Eigen::Vector3d(m->up_O * grip_O.z()));
    m->grasp_W = At(p, best);
  };
}

// The lid: pushed open from the front. With the hand pointing down the fingers cannot get under
// the lid, but a push backwards on its front edge turns it open whenever the edge is above the
// hinge (torque 0.088 m * F * sin(angle)); the push follows the edge as it rises, and past upright
// gravity opens the lid the rest of the way.
std::vector<Phase> LidPlan(const Style& st) {
  auto edge_M = [](const Env& env, double dy, double dz) {
    const double th = env.LidAngle_rad();
    const double r = 0.088;
    return Eigen::Vector3d(0, kCoffeeHingePos_m[1] + r * std::cos(th) + dy, kCoffeeHingePos_m[2] + r * std::sin(th) + dz);
  };
  auto in_machine = [](const Env& env, const Eigen::Vector3d& p_M) {
    const Pose X_WM = env.ObjectPose_W("coffee_machine");
    return At(X_WM.p + X_WM.q * p_M, TopDownGrasp(X_WM.q * Eigen::Vector3d::UnitX(), env.EefPose_W().q));
  };
  std::vector<Phase> plan;
  plan.push_back({"lid_rise",
                  [=](const Env& env) {
                    Pose X = in_machine(env, edge_M(env, 0.06, 0.10));
                    X.p.z() = std::max(X.p.z(), env.EefPose_W().p.z());
                    return X;
                  },
                  kClose, 0.015, 0.15, 0, 60});
  plan.push_back({"lid_front_high", [=](const Env& env) { return in_machine(env, edge_M(env, 0.045, 0.08)); }, kClose,
                  0.01, 0.1, 0, 60});
  // Fingertips (0.9 cm below the grip site) level with the edge, in front of it.
  plan.push_back({"lid_front_low", [=](const Env& env) { return in_machine(env, edge_M(env, 0.03, 0.004)); }, kClose,
                  0.006, 0.08, 0, 50, 0.8});
  plan.push_back({"lid_push", [=](const Env& env) { return in_machine(env, edge_M(env, -0.025, 0.004)); }, kClose,
                  0.002, 0.08, 0, 120, 0.6});
  plan.back().verify = [](const Env& env) { return env.LidAngle_rad() > 1.75; };
  plan.push_back({"lid_clear",
                  [=](const Env& env) {
                    Pose X = env.EefPose_W();
                    X.p.z() = std::max(X.p.z(), kTableTop_m + 0.40);
                    return X;
                  },
                  st.open, 0.01, 0.3, 0, 30});
  return plan;
}

}  // namespace

std::vector<Phase> ResetPlan(const TaskSpec& spec, const Style& style) {
  Style st = style;
  const std::string& skill = spec.reset_skill;
  ReorientSkill sk;
  sk.object = skill;
  // A skill whose scenes keep the object in the task's range puts it back there.
  const ResetSkill* info = FindResetSkill(spec, skill);
  if (info != nullptr && info->group_placement == "task_range") {
    for (const PlacementRange& r : spec.placement)
      if (r.object == skill) sk.spot_range = r;
  }
  if (skill == "coffee_machine_lid") return LidPlan(st);
  if (skill == "coffee_pod") {
    st.open = -0.7;
    sk.plan_grasp = PodGrasp;
    // A lying pod is set down tilted (see PodGrasp); its frame is then higher by r sin + h cos - h.
    sk.final_tilt_rad = 35 * kDeg;
    sk.rest_z_m = kCoffeePodRadius_m * std::sin(sk.final_tilt_rad) + kCoffeePodHalfHeight_m * std::cos(sk.final_tilt_rad) + 0.004;
    sk.upright_rest_z_m = kCoffeePodHalfHeight_m;
    sk.clearance_m = [](const Env& env) {
      const Pose X = env.ObjectPose_W("coffee_pod");
      const double a = AxisTiltFromVertical_rad(X);
      return X.p.z() - kTableTop_m - kCoffeePodRadius_m * std::sin(a) - kCoffeePodHalfHeight_m * std::cos(a);
    };
  } else if (skill == "cubeC") {
    st.open = kOpen;  // fully open, as the stack experts (expert_stack.cc)
    sk.plan_grasp = BoxGrasp("cubeC", Eigen::Vector3d::Zero(), {}, false);
    sk.rest_z_m = 0.02;
  } else if (skill == "tripod") {
    sk.plan_grasp = TripodGrasp;
    sk.final_tilt_rad = 15 * kDeg;  // as the pod: the wrist stays clear of the table
    sk.rest_z_m = 0.0;
    sk.lift_z_m = 0.22;
  } else if (skill == "piece_1") {
    // The ridge's upper cube, fingers across the ridge (its local x).
    sk.plan_grasp = BoxGrasp("piece_1", Eigen::Vector3d(0, 0, 0.066), {Eigen::Vector3d::UnitX()}, true);
    sk.rest_z_m = 0.017;
    sk.lift_z_m = 0.20;
  } else if (skill == "piece_2") {
    // The top cube, fingers across either of its axes.
    sk.plan_grasp = BoxGrasp("piece_2", Eigen::Vector3d(0, 0, 0.079), {Eigen::Vector3d::UnitX(), Eigen::Vector3d::UnitY()},
                             true);
    sk.rest_z_m = 0.06;
    sk.lift_z_m = 0.24;
  } else {
    return {};
  }
  return ReorientPlan(sk, st);
}

}  // namespace flare::sim
