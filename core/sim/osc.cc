#include "core/sim/osc.h"

#include <algorithm>
#include <cmath>

namespace flare::sim {
namespace {

// Inverse of a small symmetric positive semi-definite matrix, pseudo-inverse near singularities.
template <int N>
Eigen::Matrix<double, N, N> PinvSym(const Eigen::Matrix<double, N, N>& A) {
  Eigen::SelfAdjointEigenSolver<Eigen::Matrix<double, N, N>> es(A);
  Eigen::Matrix<double, N, 1> inv = es.eigenvalues();
  for (int i = 0; i < N; ++i) inv(i) = inv(i) > 1e-6 ? 1.0 / inv(i) : 0.0;
  return es.eigenvectors() * inv.asDiagonal() * es.eigenvectors().transpose();
}

}  // namespace

OscController::OscController(const mjModel* m, int site_id, std::array<int, 7> arm_dofs, std::array<int, 7> arm_qpos,
                             std::array<int, 7> arm_actuators, const double* q_posture_rad, OscGains gains)
    : site_id_(site_id), dofs_(arm_dofs), qpos_(arm_qpos), actuators_(arm_actuators), gains_(gains) {
  for (int i = 0; i < 7; ++i) q_posture_(i) = q_posture_rad[i];
  jacp_.resize(3, m->nv);
  jacr_.resize(3, m->nv);
  M_full_.resize(m->nv, m->nv);
}

Pose SitePoseOf_W(const mjData* d, int site_id) {
  Pose X;
  X.p = Eigen::Vector3d(d->site_xpos[3 * site_id], d->site_xpos[3 * site_id + 1], d->site_xpos[3 * site_id + 2]);
  Eigen::Map<const Eigen::Matrix<double, 3, 3, Eigen::RowMajor>> R(d->site_xmat + 9 * site_id);
  X.q = Eigen::Quaterniond(Eigen::Matrix3d(R)).normalized();
  return X;
}

void OscController::ComputeTorques(const mjModel* m, mjData* d) {
  // Jacobians of the grip site and the joint-space mass matrix, restricted to the arm's dofs.
  mj_jacSite(m, d, jacp_.data(), jacr_.data(), site_id_);
  mj_fullM(m, M_full_.data(), d->qM);  // symmetric, so row/column-major does not matter
  Eigen::Matrix<double, 6, 7> J;
  Eigen::Matrix<double, 7, 7> M;
  Eigen::Matrix<double, 7, 1> qd, q, bias;
  for (int i = 0; i < 7; ++i) {
    J.block<3, 1>(0, i) = jacp_.col(dofs_[i]);
    J.block<3, 1>(3, i) = jacr_.col(dofs_[i]);
    for (int k = 0; k < 7; ++k) M(i, k) = M_full_(dofs_[i], dofs_[k]);
    qd(i) = d->qvel[dofs_[i]];
    q(i) = d->qpos[qpos_[i]];
    bias(i) = d->qfrc_bias[dofs_[i]];
  }
  const Eigen::Matrix<double, 7, 7> M_inv = M.ldlt().solve(Eigen::Matrix<double, 7, 7>::Identity());

  // Task-space errors: position and world-frame rotation vector toward the goal.
  const Pose X_WS = SitePose_W(d);
  const Eigen::Vector3d e_pos = goal_.p - X_WS.p;
  const Eigen::Vector3d e_ori = RotationVectorBetween(X_WS.q, goal_.q);
  const Eigen::Matrix<double, 6, 1> v = J * qd;

  const double kd_pos = 2.0 * std::sqrt(gains_.kp_pos) * gains_.damping_ratio;
  const double kd_ori = 2.0 * std::sqrt(gains_.kp_ori) * gains_.damping_ratio;
  const Eigen::Vector3d acc_pos = gains_.kp_pos * e_pos - kd_pos * v.head<3>();
  const Eigen::Vector3d acc_ori = gains_.kp_ori * e_ori - kd_ori * v.tail<3>();

  // Uncoupled position and orientation: each block gets its own operational-space inertia.
  const Eigen::Matrix<double, 3, 7> Jp = J.topRows<3>(), Jr = J.bottomRows<3>();
  const Eigen::Matrix3d lambda_pos = PinvSym<3>(Jp * M_inv * Jp.transpose());
  const Eigen::Matrix3d lambda_ori = PinvSym<3>(Jr * M_inv * Jr.transpose());
  const Eigen::Matrix<double, 6, 6> lambda_full = PinvSym<6>(J * M_inv * J.transpose());

  Eigen::Matrix<double, 7, 1> tau =
      Jp.transpose() * (lambda_pos * acc_pos) + Jr.transpose() * (lambda_ori * acc_ori);

  // Posture in the null space of the task: N^T = I - J^T Jbar^T with Jbar = M^-1 J^T Lambda.
  const Eigen::Matrix<double, 7, 6> Jbar = M_inv * J.transpose() * lambda_full;
  const Eigen::Matrix<double, 7, 7> N_T = Eigen::Matrix<double, 7, 7>::Identity() - J.transpose() * Jbar.transpose();
  const double kd_null = 2.0 * std::sqrt(gains_.kp_null);
  const Eigen::Matrix<double, 7, 1> tau_posture = M * (gains_.kp_null * (q_posture_ - q) - kd_null * qd);
  tau += N_T * tau_posture;

  // Gravity and Coriolis compensation.
  tau += bias;
  for (int i = 0; i < 7; ++i) {
    const int a = actuators_[i];
    const double lo = m->actuator_ctrlrange[2 * a], hi = m->actuator_ctrlrange[2 * a + 1];
    d->ctrl[a] = std::clamp(tau(i), lo, hi);
  }
}

}  // namespace flare::sim
