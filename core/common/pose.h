// Rigid transforms in SE(3) with Eigen. Naming follows the monogram convention:
// X_AB is the pose of frame B measured in frame A; p_AB_A a position; R_AB a rotation.
#pragma once

#include <random>

#include <Eigen/Geometry>

namespace flare {

struct Pose {
  Eigen::Vector3d p = Eigen::Vector3d::Zero();
  Eigen::Quaterniond q = Eigen::Quaterniond::Identity();  // unit quaternion, w >= 0 not enforced

  static Pose Identity() { return Pose{}; }
  Eigen::Matrix3d R() const { return q.toRotationMatrix(); }
  Eigen::Isometry3d ToIsometry() const;
  static Pose FromIsometry(const Eigen::Isometry3d& X);
};

// X_AC = X_AB * X_BC.
Pose Compose(const Pose& X_AB, const Pose& X_BC);
// X_BA from X_AB.
Pose Inverse(const Pose& X_AB);
// Spherical interpolation on the shortest arc, s in [0, 1]; position interpolated linearly.
Pose Interpolate(const Pose& X_0, const Pose& X_1, double s);
// Shortest-arc SLERP between unit quaternions.
Eigen::Quaterniond SlerpShortest(const Eigen::Quaterniond& q0, const Eigen::Quaterniond& q1, double s);
// The world-frame rotation vector w (axis * angle, |angle| <= pi) with q_to = exp(w) * q_from.
Eigen::Vector3d RotationVectorBetween(const Eigen::Quaterniond& q_from, const Eigen::Quaterniond& q_to);
// Quaternion of the rotation vector w (axis * angle).
Eigen::Quaterniond QuatFromRotationVector(const Eigen::Vector3d& w);
// Angle of the rotation between two orientations, radians in [0, pi].
double AngleBetween(const Eigen::Quaterniond& a, const Eigen::Quaterniond& b);
// A unit direction uniform on the upper half sphere (z >= 0), drawn from `rng` through `n01`, a
// standard normal distribution: three normal draws, z folded up, until the vector is not zero.
Eigen::Vector3d UpperHalfSphereDirection(std::mt19937_64& rng, std::normal_distribution<double>& n01);
// Yaw-only rotation about world z.
Eigen::Quaterniond QuatFromYaw(double yaw_rad);
// MuJoCo stores quaternions as (w, x, y, z).
Eigen::Quaterniond QuatFromWxyz(const double* wxyz);
void QuatToWxyz(const Eigen::Quaterniond& q, double* wxyz);

}  // namespace flare
