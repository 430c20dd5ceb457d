#include "core/sim/task_logic.h"

#include <algorithm>
#include <cmath>

#include "core/sim/model_builder.h"

namespace flare::sim {
namespace {

constexpr double kDeg = M_PI / 180.0;

double HorizontalDistance_m(const Eigen::Vector3d& a, const Eigen::Vector3d& b) {
  return std::hypot(a.x() - b.x(), a.y() - b.y());
}

Eigen::Vector3d Transform(const Pose& X_WB, const double* p_B) {
  return X_WB.p + X_WB.q * Eigen::Vector3d(p_B[0], p_B[1], p_B[2]);
}

bool OnTable(const Pose& X_WB) {
  return X_WB.p.z() > kTableTop_m - 0.05 && std::abs(X_WB.p.x()) < 0.42 && std::abs(X_WB.p.y()) < 0.42;
}

bool StackSuccess(const SceneQuery& s) {
  const Pose a = s.ObjectPose_W("cubeA");
  return !s.IsGrasping("cubeA") && a.p.z() > kTableTop_m + 0.04 && s.InContact("cubeA", "cubeB");
}

bool CubeAOnB(const SceneQuery& s) {
  return StackSuccess(s) && s.ObjectPose_W("cubeA").p.z() > s.ObjectPose_W("cubeB").p.z() + 0.03;
}

bool StackThreeSuccess(const SceneQuery& s) {
  const Pose c = s.ObjectPose_W("cubeC");
  return StackSuccess(s) && !s.IsGrasping("cubeC") && c.p.z() > kTableTop_m + 0.08 && s.InContact("cubeC", "cubeA");
}

bool ThreadingSuccess(const SceneQuery& s) {
  const Eigen::Vector3d shaft = NeedleShaftCenter_W(s.ObjectPose_W("needle"));
  const Eigen::Vector3d ring = TripodRingCenter_W(s.ObjectPose_W("tripod"));
  return (shaft - ring).norm() < 0.012;
}

bool PieceOneInserted(const SceneQuery& s) {
  const Pose base = s.ObjectPose_W("base"), p1 = s.ObjectPose_W("piece_1");
  return HorizontalDistance_m(base.p, p1.p) < 0.02 && p1.p.z() < base.p.z() + 0.01;
}

bool ThreePieceSuccess(const SceneQuery& s) {
  const Pose base = s.ObjectPose_W("base"), p1 = s.ObjectPose_W("piece_1"), p2 = s.ObjectPose_W("piece_2");
  const bool p1_ok = HorizontalDistance_m(base.p, p1.p) < 0.02 && !s.IsGrasping("piece_1");
  const bool p2_ok = HorizontalDistance_m(p1.p, p2.p) < 0.02 && std::abs(p2.p.z() - (base.p.z() + 0.08)) < 0.02 &&
                     !s.IsGrasping("piece_2");
  return p1_ok && p2_ok;
}

}  // namespace

double TiltFromUp_rad(const Pose& X_WB) {
  const Eigen::Vector3d z = X_WB.q * Eigen::Vector3d::UnitZ();
  return std::acos(std::clamp(z.z(), -1.0, 1.0));
}

double AxisTiltFromVertical_rad(const Pose& X_WB) {
  const double t = TiltFromUp_rad(X_WB);
  return std::min(t, M_PI - t);
}

double BoxTiltFromFlat_rad(const Pose& X_WB) {
  const Eigen::Matrix3d R = X_WB.R();
  const double best = std::max({std::abs(R(2, 0)), std::abs(R(2, 1)), std::abs(R(2, 2))});
  return std::acos(std::clamp(best, -1.0, 1.0));
}

Eigen::Vector3d CoffeeHolderCenter_W(const Pose& X_W_machine) { return Transform(X_W_machine, kCoffeeHolderCenter_m); }
Eigen::Vector3d TripodRingCenter_W(const Pose& X_W_tripod) { return Transform(X_W_tripod, kTripodRingCenter_m); }
Eigen::Vector3d NeedleShaftCenter_W(const Pose& X_W_needle) { return Transform(X_W_needle, kNeedleShaftCenter_m); }

// "At or above the floor", allowing for soft-contact penetration.
constexpr double kSeatTolerance_m = 0.002;

bool CoffeePodSeated(const SceneQuery& s) {
  const Pose machine = s.ObjectPose_W("coffee_machine"), pod = s.ObjectPose_W("coffee_pod");
  const Eigen::Vector3d holder = CoffeeHolderCenter_W(machine);
  const double floor_top_z = machine.p.z() + kCoffeeHolderFloorTop_m;
  const double lid_underside_z = machine.p.z() + kCoffeeLidUnderside_m;
  const double pod_bottom_z = pod.p.z() - kCoffeePodHalfHeight_m, pod_top_z = pod.p.z() + kCoffeePodHalfHeight_m;
  return HorizontalDistance_m(pod.p, holder) <= 0.0052 && AxisTiltFromVertical_rad(pod) < 15 * kDeg &&
         pod_bottom_z >= floor_top_z - kSeatTolerance_m && pod_top_z <= lid_underside_z + 0.001;
}

bool TaskSuccess(TaskKind kind, const SceneQuery& s) {
  switch (kind) {
    case TaskKind::kStack: return StackSuccess(s);
    case TaskKind::kStackThree: return StackThreeSuccess(s);
    case TaskKind::kCoffee: return s.LidAngle_rad() < 15 * kDeg && CoffeePodSeated(s);
    case TaskKind::kThreading: return ThreadingSuccess(s);
    case TaskKind::kThreePieceAssembly: return ThreePieceSuccess(s);
  }
  return false;
}

bool InReach_W(const Eigen::Vector3d& p) {
  return std::hypot(p.x() - kRobotBaseX_m, p.y()) <= kReachRadius_m && p.x() >= -0.30 && std::abs(p.x()) < 0.4 &&
         std::abs(p.y()) < 0.4;
}

namespace {
// Resting on the table top with the frame `rest_m` above it (soft contacts sink a few mm).
bool RestsOnTable(const Pose& X, double rest_m, double tol_m = 0.006) {
  return std::abs(X.p.z() - (kTableTop_m + rest_m)) < tol_m;
}
}  // namespace

bool ResetSkillSuccess(TaskKind kind, const std::string& skill, const SceneQuery& s) {
  auto free_and_reachable = [&](const std::string& obj) { return !s.IsGrasping(obj) && InReach_W(s.ObjectPose_W(obj).p); };
  switch (kind) {
    case TaskKind::kCoffee:
      if (skill == "coffee_pod") {
        const Pose pod = s.ObjectPose_W("coffee_pod");
        return free_and_reachable("coffee_pod") && AxisTiltFromVertical_rad(pod) < 15 * kDeg &&
               RestsOnTable(pod, kCoffeePodHalfHeight_m) && !s.InContact("coffee_pod", "coffee_machine");
      }
      if (skill == "coffee_machine_lid") return s.LidAngle_rad() > 100 * kDeg;
      return false;
    case TaskKind::kStackThree:
      if (skill == "cubeC") {
        const Pose c = s.ObjectPose_W("cubeC");
        return free_and_reachable("cubeC") && BoxTiltFromFlat_rad(c) < 10 * kDeg && RestsOnTable(c, 0.02);
      }
      return false;
    case TaskKind::kThreading:
      if (skill == "tripod") {
        const Pose t = s.ObjectPose_W("tripod");
        return free_and_reachable("tripod") && TiltFromUp_rad(t) < 10 * kDeg && RestsOnTable(t, 0.0, 0.01);
      }
      return false;
    case TaskKind::kThreePieceAssembly:
      if (skill == "piece_1") {
        const Pose p1 = s.ObjectPose_W("piece_1");
        return free_and_reachable("piece_1") && TiltFromUp_rad(p1) < 10 * kDeg && RestsOnTable(p1, 0.017) &&
               !s.InContact("piece_1", "base");
      }
      if (skill == "piece_2") {
        const Pose p2 = s.ObjectPose_W("piece_2");
        return free_and_reachable("piece_2") && TiltFromUp_rad(p2) < 10 * kDeg && RestsOnTable(p2, 0.06, 0.008) &&
               !s.InContact("piece_2", "base") && !s.InContact("piece_2", "piece_1");
      }
      return false;
    case TaskKind::kStack: return false;
  }
  return false;
}

bool HandAtHome(const Pose& X_WE, const Pose& X_WH, double tol_m) {
  return (X_WE.p - X_WH.p).norm() <= tol_m && AngleBetween(X_WE.q, X_WH.q) <= 20 * kDeg;
}

std::map<std::string, int> ResetSkillSubtaskSignals(const TaskSpec& spec, const SceneQuery& s) {
  const ResetSkill* skill = FindResetSkill(spec, spec.reset_skill);
  if (skill == nullptr || skill->error_group.empty()) return {};
  return {{"grasp", s.IsGrasping(skill->error_group[0])}};
}

std::map<std::string, int> TaskSubtaskSignals(TaskKind kind, const SceneQuery& s) {
  switch (kind) {
    case TaskKind::kStack: return {{"grasp", s.IsGrasping("cubeA")}};
    case TaskKind::kStackThree:
      return {{"grasp_1", s.IsGrasping("cubeA")}, {"stack_1", CubeAOnB(s)}, {"grasp_2", s.IsGrasping("cubeC")}};
    case TaskKind::kCoffee: return {{"grasp", s.IsGrasping("coffee_pod")}};
    case TaskKind::kThreading: return {{"grasp", s.IsGrasping("needle")}};
    case TaskKind::kThreePieceAssembly:
      return {{"grasp_1", s.IsGrasping("piece_1")},
              {"insert_1", PieceOneInserted(s) && !s.IsGrasping("piece_1")},
              {"grasp_2", s.IsGrasping("piece_2")}};
  }
  return {};
}

bool InTaskRange(const PlacementRange& r, const Eigen::Vector3d& p, double margin_m) {
  return p.x() >= r.x_min_m - margin_m && p.x() <= r.x_max_m + margin_m && p.y() >= r.y_min_m - margin_m &&
         p.y() <= r.y_max_m + margin_m;
}

std::map<std::string, bool> TaskOodPredicates(TaskKind kind, const SceneQuery& s,
                                              const std::vector<PlacementRange>& placement) {
  std::map<std::string, bool> out;
  switch (kind) {
    case TaskKind::kStack: break;
    case TaskKind::kStackThree: {
      const Pose c = s.ObjectPose_W("cubeC");
      const bool held = s.IsGrasping("cubeC");
      // At rest only: a cube tumbling after a fall is tilted for a few steps and most land flat
      // (which the task's policy picks again); a reset started on that transient costs the task.
      out["cubeC_tilted"] = !held && OnTable(c) && BoxTiltFromFlat_rad(c) > 20 * kDeg && s.AtRest("cubeC");
      out["cubeC_off_table"] = !held && !OnTable(c);
      break;
    }
    case TaskKind::kCoffee: {
      const Pose machine = s.ObjectPose_W("coffee_machine"), pod = s.ObjectPose_W("coffee_pod");
      const bool held = s.IsGrasping("coffee_pod");
      const bool seated = CoffeePodSeated(s);
      const Eigen::Vector3d holder = CoffeeHolderCenter_W(machine);
      const bool near_holder = HorizontalDistance_m(pod.p, holder) < 0.05 && pod.p.z() > machine.p.z() + 0.12;
      // On the table only: a pod that fell off it is out of every skill's reach (pod_off_table), however it lies.
      // Every predicate of a reset skill waits for its object to rest, as cube C's does: a pod let
      // go above the holder slides into its seat, one knocked over rolls for a few steps, and a lid
      // pressed shut can still push a pod into its seat.
      const bool pod_at_rest = s.AtRest("coffee_pod");
      out["pod_toppled"] =
          !held && !near_holder && OnTable(pod) && AxisTiltFromVertical_rad(pod) > 45 * kDeg && pod_at_rest;
      out["pod_jammed"] = !held && near_holder && !seated && pod_at_rest;
      out["pod_off_table"] = !held && !near_holder && !OnTable(pod);
      out["lid_closed_on_unseated_pod"] = s.LidAngle_rad() < 60 * kDeg && !seated && pod_at_rest;
      for (const PlacementRange& r : placement) {
        if (r.object != "coffee_pod") continue;
        // Standing on the table top itself (not on the machine's base or against it; at its height
        // but beyond its edge is pod_off_table alone), upright.
        const bool standing =
            AxisTiltFromVertical_rad(pod) < 15 * kDeg && RestsOnTable(pod, kCoffeePodHalfHeight_m) && OnTable(pod);
        out["pod_out_of_range"] = !held && standing && pod_at_rest && !InTaskRange(r, pod.p);
      }
      break;
    }
    case TaskKind::kThreading: {
      const Pose tripod = s.ObjectPose_W("tripod"), start = s.InitialObjectPose_W("tripod");
      // Knocked over once it rests: a bumped tripod rocks past the angle and back.
      out["tripod_knocked_over"] = TiltFromUp_rad(tripod) > 30 * kDeg && s.AtRest("tripod");
      out["tripod_moved"] = HorizontalDistance_m(tripod.p, start.p) > 0.03;
      break;
    }
    case TaskKind::kThreePieceAssembly: {
      const Pose p1 = s.ObjectPose_W("piece_1"), p2 = s.ObjectPose_W("piece_2");
      // Both at rest only: a piece let go above the base wobbles into its seat.
      out["t_block_tilted"] = !s.IsGrasping("piece_1") && TiltFromUp_rad(p1) > 15 * kDeg && s.AtRest("piece_1");
      const double d12 = HorizontalDistance_m(p1.p, p2.p);
      const bool resting_on_assembly = d12 < 0.12 && p2.p.z() > kTableTop_m + 0.075;
      out["u_block_misplaced"] = !s.IsGrasping("piece_2") && s.AtRest("piece_2") &&
                                 (TiltFromUp_rad(p2) > 20 * kDeg || (resting_on_assembly && d12 > 0.02));
      break;
    }
  }
  return out;
}

}  // namespace flare::sim
