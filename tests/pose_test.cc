#include "core/common/pose.h"

#include <gtest/gtest.h>

#include <cmath>
#include <random>

#include "core/common/stats.h"

namespace flare {
namespace {

Pose RandomPose(std::mt19937_64& rng) {
  std::normal_distribution<double> n(0.0, 1.0);
  Pose X;
  X.p = Eigen::Vector3d(n(rng), n(rng), n(rng));
  X.q = Eigen::Quaterniond(n(rng), n(rng), n(rng), n(rng)).normalized();
  return X;
}

TEST(PoseTest, ComposeWithInverseIsIdentity) {
  std::mt19937_64 rng(1);
  for (int i = 0; i < 50; ++i) {
    const Pose X = RandomPose(rng);
    const Pose I = Compose(X, Inverse(X));
    EXPECT_LT(I.p.norm(), 1e-12);
    EXPECT_LT(AngleBetween(I.q, Eigen::Quaterniond::Identity()), 1e-9);
  }
}

TEST(PoseTest, ComposeMatchesIsometryProduct) {
  std::mt19937_64 rng(2);
  const Pose A = RandomPose(rng), B = RandomPose(rng);
  const Eigen::Isometry3d expected = A.ToIsometry() * B.ToIsometry();
  const Pose C = Compose(A, B);
  EXPECT_LT((C.ToIsometry().matrix() - expected.matrix()).norm(), 1e-12);
}

TEST(PoseTest, ObjectCentricTransformFollowsTheObject) {
  // MimicGen's rule: T_obj_now * inv(T_obj_src) * T_target_src keeps the target fixed in the object frame.
  std::mt19937_64 rng(3);
  const Pose obj_src = RandomPose(rng), obj_now = RandomPose(rng), target_src = RandomPose(rng);
  const Pose target_now = Compose(obj_now, Compose(Inverse(obj_src), target_src));
  const Pose rel_src = Compose(Inverse(obj_src), target_src);
  const Pose rel_now = Compose(Inverse(obj_now), target_now);
  EXPECT_LT((rel_src.p - rel_now.p).norm(), 1e-12);
  EXPECT_LT(AngleBetween(rel_src.q, rel_now.q), 1e-9);
}

TEST(PoseTest, SlerpHitsEndPointsAndStaysUnit) {
  std::mt19937_64 rng(4);
  const Pose A = RandomPose(rng), B = RandomPose(rng);
  EXPECT_LT(AngleBetween(SlerpShortest(A.q, B.q, 0.0), A.q), 1e-9);
  EXPECT_LT(AngleBetween(SlerpShortest(A.q, B.q, 1.0), B.q), 1e-9);
  for (double s = 0; s <= 1.0; s += 0.1) EXPECT_NEAR(SlerpShortest(A.q, B.q, s).norm(), 1.0, 1e-12);
}

TEST(PoseTest, SlerpTakesTheShortestArc) {
  const Eigen::Quaterniond a = QuatFromYaw(0.0);
  Eigen::Quaterniond b = QuatFromYaw(0.4);
  b.coeffs() = -b.coeffs();  // same rotation, opposite hemisphere
  const Eigen::Quaterniond mid = SlerpShortest(a, b, 0.5);
  EXPECT_NEAR(AngleBetween(mid, QuatFromYaw(0.2)), 0.0, 1e-9);
}

TEST(PoseTest, RotationVectorRoundTrip) {
  const Eigen::Vector3d w(0.3, -0.2, 0.9);
  const Eigen::Quaterniond q0 = QuatFromYaw(0.7);
  const Eigen::Quaterniond q1 = QuatFromRotationVector(w) * q0;
  EXPECT_LT((RotationVectorBetween(q0, q1) - w).norm(), 1e-12);
}

TEST(StatsTest, WilsonIntervalMatchesKnownValues) {
  // 45 of 50: the 95% Wilson interval is about [0.786, 0.957].
  const Interval ci = WilsonInterval(45, 50);
  EXPECT_NEAR(ci.lo, 0.7864, 1e-3);
  EXPECT_NEAR(ci.hi, 0.9565, 1e-3);
  const Interval all = WilsonInterval(50, 50);
  EXPECT_NEAR(all.hi, 1.0, 1e-12);
  EXPECT_GT(all.lo, 0.92);
}

TEST(StatsTest, McNemarExactPIsTwiceTheBinomialTail) {
  EXPECT_DOUBLE_EQ(McNemarExactP(9, 0), 2.0 / 512);  // 9 discordant pairs all one way
  EXPECT_DOUBLE_EQ(McNemarExactP(0, 6), 2.0 / 64);
  EXPECT_NEAR(McNemarExactP(1, 9), 2.0 * 11 / 1024, 1e-12);  // (C(10,0) + C(10,1)) / 2^10, twice
  EXPECT_DOUBLE_EQ(McNemarExactP(5, 5), 1.0);                 // capped at 1
  EXPECT_DOUBLE_EQ(McNemarExactP(0, 0), 1.0);
  const double big = McNemarExactP(400, 600);                  // no overflow at large n
  EXPECT_GT(big, 0.0);
  EXPECT_LT(big, 1e-9);
}

TEST(PoseTest, UpperHalfSphereDirectionsAreUnitUpwardAndUniform) {
  std::mt19937_64 rng(7);
  std::normal_distribution<double> n01(0.0, 1.0);
  Eigen::Vector3d sum = Eigen::Vector3d::Zero();
  const int n = 20000;
  for (int i = 0; i < n; ++i) {
    const Eigen::Vector3d d = UpperHalfSphereDirection(rng, n01);
    ASSERT_NEAR(d.norm(), 1.0, 1e-12);
    ASSERT_GE(d.z(), 0.0);
    sum += d;
  }
  // Uniform on the half sphere: the mean of z is 1/2, of x and y 0.
  EXPECT_NEAR(sum.z() / n, 0.5, 0.01);
  EXPECT_NEAR(sum.x() / n, 0.0, 0.01);
  EXPECT_NEAR(sum.y() / n, 0.0, 0.01);
}

TEST(StatsTest, QuantileInterpolates) {
  EXPECT_DOUBLE_EQ(Quantile({1, 2, 3, 4}, 0.5), 2.5);
  EXPECT_DOUBLE_EQ(Quantile({5}, 0.99), 5);
  EXPECT_DOUBLE_EQ(Quantile({}, 0.5), 0);
}

}  // namespace
}  // namespace flare
