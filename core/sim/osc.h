// OSC_POSE: operational-space control of the grip site's pose (robosuite's controller, rebuilt).
// Internal to flare_sim; includes MuJoCo.
#pragma once

#include <mujoco/mujoco.h>

#include <Eigen/Dense>
#include <array>

#include "core/common/pose.h"

namespace flare::sim {

// The world pose of site `site_id` in `d` (mj_kinematics-level quantities current).
Pose SitePoseOf_W(const mjData* d, int site_id);

struct OscGains {
  double kp_pos = 150.0;
  double kp_ori = 150.0;
  double damping_ratio = 1.0;  // critical damping: kd = 2 * sqrt(kp) * ratio
  double kp_null = 10.0;
};

class OscController {
 public:
  // `arm_dofs` are the 7 dof indices of the arm joints, `arm_actuators` their motor ids.
  OscController(const mjModel* m, int site_id, std::array<int, 7> arm_dofs, std::array<int, 7> arm_qpos,
                std::array<int, 7> arm_actuators, const double* q_posture_rad, OscGains gains = {});

  // Sets the goal pose X_WG (world frame) held until the next call.
  void SetGoal(const Pose& X_WG) { goal_ = X_WG; }
  const Pose& goal() const { return goal_; }

  // Computes joint torques for the current state and writes them into d->ctrl (clamped to limits).
  // Requires mj_forward-level quantities (positions, mass matrix) to be current.
  void ComputeTorques(const mjModel* m, mjData* d);

  Pose SitePose_W(const mjData* d) const { return SitePoseOf_W(d, site_id_); }

 private:
  int site_id_;
  std::array<int, 7> dofs_, qpos_, actuators_;
  Eigen::Matrix<double, 7, 1> q_posture_;
  OscGains gains_;
  Pose goal_;
  // Scratch buffers sized to nv, reused every call to keep the hot path allocation-free.
  Eigen::Matrix<double, 3, Eigen::Dynamic, Eigen::RowMajor> jacp_, jacr_;
  Eigen::MatrixXd M_full_;
};

}  // namespace flare::sim
