#include "core/common/pose.h"

#include <cmath>

namespace flare {

Eigen::Isometry3d Pose::ToIsometry() const {
  Eigen::Isometry3d X = Eigen::Isometry3d::Identity();
  X.linear() = q.normalized().toRotationMatrix();
  X.translation() = p;
  return X;
}

Pose Pose::FromIsometry(const Eigen::Isometry3d& X) {
  Pose out;
  out.p = X.translation();
  out.q = Eigen::Quaterniond(X.linear()).normalized();
  return out;
}

Pose Compose(const Pose& X_AB, const Pose& X_BC) {
  Pose X_AC;
  X_AC.p = X_AB.p + X_AB.q * X_BC.p;
  X_AC.q = (X_AB.q * X_BC.q).normalized();
  return X_AC;
}

Pose Inverse(const Pose& X_AB) {
  Pose X_BA;
  X_BA.q = X_AB.q.conjugate().normalized();
  X_BA.p = -(X_BA.q * X_AB.p);
  return X_BA;
}

Eigen::Quaterniond SlerpShortest(const Eigen::Quaterniond& q0, const Eigen::Quaterniond& q1, double s) {
  Eigen::Quaterniond a = q0.normalized();
  Eigen::Quaterniond b = q1.normalized();
  // Flip the target into the same hemisphere so the arc is the short one.
  if (a.dot(b) < 0.0) b.coeffs() = -b.coeffs();
  return a.slerp(s, b).normalized();
}

Pose Interpolate(const Pose& X_0, const Pose& X_1, double s) {
  Pose out;
  out.p = (1.0 - s) * X_0.p + s * X_1.p;
  out.q = SlerpShortest(X_0.q, X_1.q, s);
  return out;
}

Eigen::Vector3d RotationVectorBetween(const Eigen::Quaterniond& q_from, const Eigen::Quaterniond& q_to) {
  Eigen::Quaterniond dq = (q_to.normalized() * q_from.normalized().conjugate()).normalized();
  if (dq.w() < 0.0) dq.coeffs() = -dq.coeffs();
  const double sin_half = dq.vec().norm();
  if (sin_half < 1e-12) return 2.0 * dq.vec();
  const double angle = 2.0 * std::atan2(sin_half, dq.w());
  return dq.vec() / sin_half * angle;
}

Eigen::Quaterniond QuatFromRotationVector(const Eigen::Vector3d& w) {
  const double angle = w.norm();
  if (angle < 1e-12) return Eigen::Quaterniond(1.0, 0.5 * w.x(), 0.5 * w.y(), 0.5 * w.z()).normalized();
  return Eigen::Quaterniond(Eigen::AngleAxisd(angle, w / angle));
}

double AngleBetween(const Eigen::Quaterniond& a, const Eigen::Quaterniond& b) {
  return RotationVectorBetween(a, b).norm();
}

Eigen::Vector3d UpperHalfSphereDirection(std::mt19937_64& rng, std::normal_distribution<double>& n01) {
  Eigen::Vector3d d;
  do {
    d = Eigen::Vector3d(n01(rng), n01(rng), std::abs(n01(rng)));
  } while (d.norm() < 1e-9);
  return d.normalized();
}

Eigen::Quaterniond QuatFromYaw(double yaw_rad) {
  return Eigen::Quaterniond(Eigen::AngleAxisd(yaw_rad, Eigen::Vector3d::UnitZ()));
}

Eigen::Quaterniond QuatFromWxyz(const double* wxyz) {
  return Eigen::Quaterniond(wxyz[0], wxyz[1], wxyz[2], wxyz[3]);
}

void QuatToWxyz(const Eigen::Quaterniond& q, double* wxyz) {
  wxyz[0] = q.w();
  wxyz[1] = q.x();
  wxyz[2] = q.y();
  wxyz[3] = q.z();
}

}  // namespace flare
