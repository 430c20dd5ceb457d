#include "core/sim/env.h"

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <future>
#include <thread>

#include <cmath>
#include <limits>

#include "core/sim/expert.h"
#include "core/sim/model_builder.h"
#include "core/sim/stall_kick.h"
#include "core/sim/task_logic.h"
#include "core/sim/still.h"

namespace flare::sim {
namespace {

using ::testing::HasSubstr;

std::unique_ptr<Env> MakeEnv(const std::string& task, EnvOptions opts = {}) {
  auto spec = LoadTaskSpec(DefaultTaskConfigDir(), task);
  EXPECT_TRUE(spec.ok()) << spec.status();
  auto env = Env::Create(*spec, opts);
  EXPECT_TRUE(env.ok()) << env.status();
  return std::move(*env);
}

constexpr Action kHold = {0, 0, 0, 0, 0, 0, -1};

TEST(EnvTest, EveryTaskLoadsStepsAndObserves) {
  for (const char* task : {"stack_d0", "stack_d1", "stack_three_d0", "stack_three_d1", "coffee_d0", "coffee_d1",
                           "threading_d0", "three_piece_assembly_d0", "three_piece_assembly_d1"}) {
    auto env = MakeEnv(task);
    ASSERT_TRUE(env->Reset(7).ok()) << task;
    for (int t = 0; t < 3; ++t) ASSERT_TRUE(env->Step(kHold).ok()) << task;
    const Observation obs = env->Observe(false);
    EXPECT_EQ(obs.step, 3) << task;
    EXPECT_NEAR(obs.time_s, 3 * kControlPeriod_s, 1e-9) << task;
    EXPECT_EQ(obs.low_dim.at("robot0_eef_pos").size(), 3u);
    EXPECT_EQ(obs.low_dim.at("robot0_eef_quat").size(), 4u);
    EXPECT_EQ(obs.low_dim.at("robot0_joint_pos").size(), 7u);
    EXPECT_EQ(obs.low_dim.at("object").size(), 7 * env->ObjectNames().size()) << task;
    EXPECT_FALSE(env->Success()) << task << " must not start solved";
    // Objects rest on the table after the reset settles them.
    for (const auto& name : env->ObjectNames()) EXPECT_GT(env->ObjectPose_W(name).p.z(), 0.79) << task << " " << name;
  }
}

TEST(EnvTest, TheCoffeeLidsFrontEdgeIsObservedWhereItsHingeAngleSaysItIs) {
  auto env = MakeEnv("coffee_d0");
  ASSERT_TRUE(env->Reset(3).ok());
  const Observation obs = env->Observe(false);
  const std::vector<double>& p = obs.low_dim.at("coffee_lid_pos");
  const Pose X_WM = env->ObjectPose_W("coffee_machine");
  const double th = env->LidAngle_rad();
  const Eigen::Vector3d edge_W =
      X_WM.p + X_WM.q * Eigen::Vector3d(0, kCoffeeHingePos_m[1] + 0.088 * std::cos(th), kCoffeeHingePos_m[2] + 0.088 * std::sin(th));
  EXPECT_LT((Eigen::Vector3d(p[0], p[1], p[2]) - edge_W).norm(), 1e-3);
  // Under its own keys only: the policies' object slots stay the free objects.
  EXPECT_EQ(obs.low_dim.at("object").size(), 14u);
  EXPECT_EQ(obs.low_dim.at("coffee_lid_quat").size(), 4u);
}

// Writes an object's free-joint pose into the flat state (found by its current position).
void SetObjectPose(Env& env, const std::string& object, const Pose& X) {
  std::vector<double> flat = env.GetFlatState();
  const Pose now = env.ObjectPose_W(object);
  for (int i = 1; i + 6 < 1 + env.nq(); ++i) {
    if (flat[i] == now.p.x() && flat[i + 1] == now.p.y() && flat[i + 2] == now.p.z()) {
      const Eigen::Quaterniond q = X.q.normalized();
      for (int k = 0; k < 7; ++k) flat[i + k] = std::vector<double>{X.p.x(), X.p.y(), X.p.z(), q.w(), q.x(), q.y(), q.z()}[k];
      ASSERT_TRUE(env.SetFlatState(flat).ok());
      return;
    }
  }
  FAIL() << object << " not found in the flat state";
}

// An object's orientation as observed (low_dim KEY holds x, y, z, w).
Eigen::Quaterniond ObservedQuat(const Env& env, const std::string& key) {
  const std::vector<double> q = env.Observe(false).low_dim.at(key);
  return Eigen::Quaterniond(q[3], q[0], q[1], q[2]);
}

// The pod is alike end to end: standing on its top it is observed the right way up; lying, as it is.
TEST(EnvTest, APodStandingOnItsTopIsObservedTheRightWayUp) {
  auto env = MakeEnv("coffee_d0");
  ASSERT_TRUE(env->Reset(3).ok());
  const Pose upright = env->ObjectPose_W("coffee_pod");
  auto observed_q = [&] { return ObservedQuat(*env, "coffee_pod_quat"); };
  ASSERT_LT(AngleBetween(observed_q(), upright.q), 1e-6);
  const auto turned = [&](double angle_rad) {
    return Pose{upright.p, upright.q * Eigen::Quaterniond(Eigen::AngleAxisd(angle_rad, Eigen::Vector3d::UnitX()))};
  };
  SetObjectPose(*env, "coffee_pod", turned(M_PI - 0.2));  // on its top, 11 degrees off
  EXPECT_GT(AngleBetween(env->ObjectPose_W("coffee_pod").q, upright.q), 2.9);  // the true pose is unchanged
  EXPECT_LT(AngleBetween(observed_q(), turned(-0.2).q), 1e-6);
  const std::vector<double> slot = env->Observe(false).low_dim.at("object");  // the pod's slot: the second
  EXPECT_LT(AngleBetween(Eigen::Quaterniond(slot[13], slot[10], slot[11], slot[12]), turned(-0.2).q), 1e-6);
  SetObjectPose(*env, "coffee_pod", turned(M_PI / 2 + 0.3));  // lying, a little past level
  EXPECT_LT(AngleBetween(observed_q(), turned(M_PI / 2 + 0.3).q), 1e-6);
}

// The angle between two orientations, up to quarter turns of the second about its own z axis.
double QuarterTurnsApart(const Eigen::Quaterniond& a, const Eigen::Quaterniond& b) {
  double best = M_PI;
  for (int k = 0; k < 4; ++k) {
    best = std::min(best, AngleBetween(a, b * Eigen::Quaterniond(Eigen::AngleAxisd(k * M_PI / 2, Eigen::Vector3d::UnitZ()))));
  }
  return best;
}

// A cube is alike on every face: lying on another face it is observed resting on its bottom one,
// its heading that of its faces (up to a quarter turn); resting on its bottom or tilted less than
// 45 degrees, as it is.
TEST(EnvTest, ACubeLyingOnAnotherFaceIsObservedRestingOnItsBottom) {
  auto env = MakeEnv("stack_three_d0");
  ASSERT_TRUE(env->Reset(5).ok());
  const Pose flat = env->ObjectPose_W("cubeC");
  auto observed_q = [&] { return ObservedQuat(*env, "cubeC_quat"); };
  ASSERT_LT(AngleBetween(observed_q(), flat.q), 1e-6);
  const auto turned = [&](const Eigen::Vector3d& body_axis, double angle_rad) {
    return Pose{flat.p, flat.q * Eigen::Quaterniond(Eigen::AngleAxisd(angle_rad, body_axis))};
  };
  SetObjectPose(*env, "cubeC", turned(Eigen::Vector3d::UnitX(), 0.3));  // tilted 17 degrees
  EXPECT_LT(AngleBetween(observed_q(), turned(Eigen::Vector3d::UnitX(), 0.3).q), 1e-6);
  for (const Eigen::Vector3d& axis : {Eigen::Vector3d::UnitX(), Eigen::Vector3d::UnitY()}) {
    for (double angle_rad : {M_PI / 2, -M_PI / 2, M_PI}) {
      SetObjectPose(*env, "cubeC", turned(axis, angle_rad));  // on a side face, or on its top
      EXPECT_GT(AngleBetween(env->ObjectPose_W("cubeC").q, flat.q), 1.5);  // the true pose is unchanged
      EXPECT_LT(QuarterTurnsApart(observed_q(), flat.q), 1e-6) << axis.transpose() << " " << angle_rad;
    }
  }
  // On its side and turned about the up axis: observed flat, with the heading turned alike.
  const Pose yawed{flat.p, Eigen::Quaterniond(Eigen::AngleAxisd(0.4, Eigen::Vector3d::UnitZ())) * flat.q};
  SetObjectPose(*env, "cubeC", Pose{flat.p, yawed.q * Eigen::Quaterniond(Eigen::AngleAxisd(M_PI / 2, Eigen::Vector3d::UnitY()))});
  EXPECT_LT(QuarterTurnsApart(observed_q(), yawed.q), 1e-6);
  const std::vector<double> slot = env->Observe(false).low_dim.at("object");  // cube C's slot: the third
  EXPECT_LT(QuarterTurnsApart(Eigen::Quaterniond(slot[20], slot[17], slot[18], slot[19]), yawed.q), 1e-6);
}

// The oracle calls cube C tilted only once it rests tilted: not while it falls.
TEST(EnvTest, ACubeFallingTiltedIsNoTiltedCubeUntilItRests) {
  auto env = MakeEnv("stack_three_d0");
  ASSERT_TRUE(env->Reset(5).ok());
  const Pose flat = env->ObjectPose_W("cubeC");
  const Pose tilted_in_air{flat.p + Eigen::Vector3d(0, 0, 0.1),
                           flat.q * Eigen::Quaterniond(Eigen::AngleAxisd(0.6, Eigen::Vector3d::UnitX()))};
  SetObjectPose(*env, "cubeC", tilted_in_air);  // still: set, not yet moving
  EXPECT_TRUE(env->OodPredicates().at("cubeC_tilted"));
  ASSERT_TRUE(env->Step(kHold).ok());  // falling, about 0.5 m/s after one control step
  EXPECT_GT(AngleBetween(env->ObjectPose_W("cubeC").q, flat.q), 0.5);
  EXPECT_FALSE(env->OodPredicates().at("cubeC_tilted"));
}

// A cube let fall is a loose moving object while it falls, and none once it lies still.
TEST(EnvTest, AFallingCubeIsMovingUntilItRests) {
  auto env = MakeEnv("stack_three_d0");
  ASSERT_TRUE(env->Reset(5).ok());
  EXPECT_THAT(env->LooseMovingObjects(), ::testing::IsEmpty());
  const Pose flat = env->ObjectPose_W("cubeC");
  SetObjectPose(*env, "cubeC", Pose{flat.p + Eigen::Vector3d(0, 0, 0.1), flat.q});
  ASSERT_TRUE(env->Step(kHold).ok());
  EXPECT_THAT(env->LooseMovingObjects(), ::testing::ElementsAre("cubeC"));
  for (int i = 0; i < 40; ++i) ASSERT_TRUE(env->Step(kHold).ok());
  EXPECT_THAT(env->LooseMovingObjects(), ::testing::IsEmpty());
}

// The home grip site comes from the arm alone (no task scene), and it is where the grip site of
// every task's model is with the arm's joints set to home: the arm's base is the same in all tasks.
TEST(EnvTest, TheHomeGripSiteOfTheArmAloneIsEveryTasksHome) {
  absl::StatusOr<Pose> home = RobotHomeEefPose_W();
  ASSERT_TRUE(home.ok()) << home.status();
  for (const std::string task : {"stack_d0", "coffee_d0", "threading_d0"}) {
    auto env = MakeEnv(task);
    std::vector<double> flat = env->GetFlatState();  // [time, qpos, qvel]; the arm's joints come first
    for (int i = 0; i < 7; ++i) flat[1 + i] = kPandaQ0_rad[i];
    ASSERT_TRUE(env->SetFlatState(flat).ok());
    const Pose at = env->EefPose_W();
    EXPECT_LT((at.p - home->p).norm(), 1e-9) << task;
    EXPECT_GT(std::abs(at.q.dot(home->q)), 1 - 1e-12) << task;
    EXPECT_LT((env->HomeEefPose_W().p - home->p).norm(), 1e-12) << task;
  }
}

// A scene with more contacts than the model has room for is reported, not silently simulated.
TEST(EnvTest, AStepThatRunsOutOfContactRoomIsCounted) {
  auto spec = LoadTaskSpec(DefaultTaskConfigDir(), "stack_d0");
  ASSERT_TRUE(spec.ok());
  auto xml = WithSizeElement(BuildModel(*spec).xml, "<size nconmax=\"2\" njmax=\"8\"/>");
  ASSERT_TRUE(xml.ok()) << xml.status();
  EnvOptions opts;
  opts.model_xml_override = *xml;
  auto env = Env::Create(*spec, opts);
  ASSERT_TRUE(env.ok()) << env.status();
  for (int t = 0; t < 5; ++t) ASSERT_TRUE(env->get()->Step(kHold).ok());
  EXPECT_GT((*env)->PhysicsOverflows(), 0);
  EXPECT_EQ(MakeEnv("stack_d0")->PhysicsOverflows(), 0);
}

TEST(ModelBuilderTest, ReplacingTheSizeElementOfAModelWithoutOneIsNotFound) {
  auto xml = WithSizeElement("<mujoco><worldbody/></mujoco>", "<size nconmax=\"2\"/>");
  EXPECT_EQ(xml.status().code(), absl::StatusCode::kNotFound);
  auto unclosed = WithSizeElement("<mujoco><size nconmax=\"5\"", "<size nconmax=\"2\"/>");
  EXPECT_EQ(unclosed.status().code(), absl::StatusCode::kNotFound);
}

TEST(EnvTest, RejectsNanActionNamingTheComponent) {
  auto env = MakeEnv("stack_d0");
  Action a = kHold;
  a[2] = std::numeric_limits<double>::quiet_NaN();
  auto r = env->Step(a);
  EXPECT_EQ(r.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(r.status().message(), HasSubstr("action[2] is NaN"));
  EXPECT_EQ(env->step_count(), 0) << "a rejected action must not advance the simulation";
}

TEST(EnvTest, RejectsInfiniteAndOutOfRangeActions) {
  auto env = MakeEnv("stack_d0");
  Action a = kHold;
  a[0] = std::numeric_limits<double>::infinity();
  EXPECT_THAT(env->Step(a).status().message(), HasSubstr("action[0] is infinite"));
  a[0] = 1.5;
  auto r = env->Step(a);
  EXPECT_EQ(r.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(r.status().message(), HasSubstr("outside [-1, 1]"));
}

TEST(EnvTest, MjcfThatDoesNotLoadReportsMujocosMessage) {
  auto spec = LoadTaskSpec(DefaultTaskConfigDir(), "stack_d0");
  EnvOptions opts;
  opts.model_xml_override = "<mujoco><worldbody><geom type='sphere' size='-1'/></worldbody></mujoco>";
  auto env = Env::Create(*spec, opts);
  EXPECT_EQ(env.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(env.status().message(), HasSubstr("MJCF does not load"));
}

TEST(EnvTest, SameSeedSameSceneDifferentSeedDifferentScene) {
  auto env = MakeEnv("stack_d1");
  ASSERT_TRUE(env->Reset(11).ok());
  const std::vector<double> a = env->GetState();
  ASSERT_TRUE(env->Reset(12).ok());
  const std::vector<double> b = env->GetState();
  ASSERT_TRUE(env->Reset(11).ok());
  EXPECT_EQ(env->GetState(), a);
  EXPECT_NE(a, b);
}

TEST(EnvTest, RestoringAStateReplaysBitForBit) {
  for (const char* task : {"stack_three_d0", "coffee_d0"}) {
    auto env = MakeEnv(task);
    ASSERT_TRUE(env->Reset(5).ok());
    auto expert = ScriptedExpert::Create(env->spec(), 5);
    for (int t = 0; t < 30; ++t) ASSERT_TRUE(env->Step((*expert)->Act(*env)).ok());
    const std::vector<double> saved = env->GetState();
    std::vector<Action> actions;
    std::vector<std::vector<double>> states;
    for (int t = 0; t < 40; ++t) {
      actions.push_back((*expert)->Act(*env));
      ASSERT_TRUE(env->Step(actions.back()).ok());
      states.push_back(env->GetState());
    }
    ASSERT_TRUE(env->SetState(saved).ok());
    EXPECT_EQ(env->GetState(), saved) << task << ": GetState right after SetState must return it unchanged";
    for (size_t t = 0; t < actions.size(); ++t) {
      ASSERT_TRUE(env->Step(actions[t]).ok());
      ASSERT_EQ(env->GetState(), states[t]) << task << ": diverged at replay step " << t;
    }
  }
}

TEST(EnvTest, StateOfWrongSizeIsRejected) {
  auto env = MakeEnv("stack_d0");
  std::vector<double> st = env->GetState();
  st.pop_back();
  const absl::Status s = env->SetState(st);
  EXPECT_EQ(s.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(s.message(), HasSubstr("expected " + std::to_string(env->StateSize())));
  st.push_back(std::nan(""));
  EXPECT_THAT(env->SetState(st).message(), HasSubstr("is not finite"));
}

TEST(EnvTest, ZeroActionHoldsTheEndEffector) {
  auto env = MakeEnv("stack_d0");
  const Pose start = env->EefPose_W();
  for (int t = 0; t < 20; ++t) ASSERT_TRUE(env->Step(kHold).ok());
  EXPECT_LT((env->EefPose_W().p - start.p).norm(), 0.002);
}

TEST(EnvTest, PositiveXActionMovesTheEndEffectorAlongX) {
  auto env = MakeEnv("stack_d0");
  const Pose start = env->EefPose_W();
  for (int t = 0; t < 5; ++t) ASSERT_TRUE(env->Step({1, 0, 0, 0, 0, 0, -1}).ok());
  const Eigen::Vector3d d = env->EefPose_W().p - start.p;
  // Each step's goal is 0.05 m ahead of the current pose; with kp = 150 and critical damping the
  // grip site settles near kp * 0.05 / kd = 0.31 m/s, about 15 mm per 50 ms step.
  EXPECT_GT(d.x(), 0.03);
  EXPECT_LT(d.x(), 0.25 + 1e-9);
  EXPECT_LT(std::hypot(d.y(), d.z()), 0.2 * d.x());
}

// flare-sim opens and closes rendering sessions on whichever gRPC thread serves the call: a
// renderer destroyed on one thread must not break the next one made on it or on another thread.
TEST(EnvTest, RenderersComeAndGoAcrossThreads) {
  for (int round = 0; round < 3; ++round) {
    auto a = MakeEnv("stack_d0");
    ASSERT_TRUE(a->Render("agentview", 32, 32).ok());
    auto b = MakeEnv("stack_d0");
    ASSERT_TRUE(b->Render("agentview", 32, 32).ok());
    a.reset();  // destroyed while b's context is the current one
    ASSERT_TRUE(b->Render("agentview", 32, 32).ok());
    std::thread t([&] {
      auto c = MakeEnv("stack_d0");
      EXPECT_TRUE(c->Render("agentview", 32, 32).ok());
      EXPECT_TRUE(b->Render("agentview", 32, 32).ok());
    });
    t.join();
    b.reset();
  }
  auto d = MakeEnv("stack_d0");
  EXPECT_TRUE(d->Render("agentview", 32, 32).ok());
  // Rendered on a worker thread, destroyed on this one; the worker then renders a new environment.
  std::promise<void> rendered, destroyed;
  std::thread worker([&] {
    EXPECT_TRUE(d->Render("agentview", 32, 32).ok());
    rendered.set_value();
    destroyed.get_future().wait();
    auto e = MakeEnv("stack_d0");
    EXPECT_TRUE(e->Render("agentview", 32, 32).ok());
  });
  rendered.get_future().wait();
  d.reset();
  destroyed.set_value();
  worker.join();
}

TEST(EnvTest, RendersBothCamerasAndRejectsBadCameraOrSize) {
  auto env = MakeEnv("stack_d0");
  for (const char* cam : {"agentview", "robot0_eye_in_hand"}) {
    auto img = env->Render(cam, 84, 84);
    ASSERT_TRUE(img.ok()) << img.status();
    EXPECT_EQ(img->rgb.size(), 84u * 84u * 3u);
    int distinct = 0;
    for (size_t i = 3; i < img->rgb.size(); i += 3) distinct += img->rgb[i] != img->rgb[0];
    EXPECT_GT(distinct, 100) << cam << " rendered a flat image";
  }
  EXPECT_EQ(env->Render("nope", 84, 84).status().code(), absl::StatusCode::kNotFound);
  EXPECT_EQ(env->Render("agentview", 5000, 84).status().code(), absl::StatusCode::kInvalidArgument);
}

TEST(EnvTest, ObservationWithImagesCarriesBothCameras) {
  EnvOptions opts;
  opts.image_width_px = 32;
  opts.image_height_px = 24;
  auto env = MakeEnv("coffee_d0", opts);
  const Observation obs = env->Observe(true);
  ASSERT_EQ(obs.images.count("agentview_image"), 1u);
  ASSERT_EQ(obs.images.count("robot0_eye_in_hand_image"), 1u);
  EXPECT_EQ(obs.images.at("agentview_image").width_px, 32);
  EXPECT_EQ(obs.images.at("agentview_image").height_px, 24);
}

TEST(EnvTest, ToppleFaultRaisesThePodPredicate) {
  auto env = MakeEnv("coffee_d0");
  EXPECT_FALSE(env->OodPredicates().at("pod_toppled"));
  ASSERT_TRUE(env->InjectFault({FaultKind::kToppleObject, "coffee_pod", 0.0, 3}).ok());
  for (int t = 0; t < 10; ++t) ASSERT_TRUE(env->Step(kHold).ok());
  EXPECT_TRUE(env->OodPredicates().at("pod_toppled"));
}

// The task's own placement range is where pod_out_of_range is measured from: every episode starts
// with the pod inside it; displaced 15 cm away, standing, the predicate holds once it rests.
TEST(EnvTest, APodDisplacedFarFromItsRangeIsOutOfRange) {
  auto env = MakeEnv("coffee_d0");
  for (uint64_t seed = 0; seed < 5; ++seed) {
    ASSERT_TRUE(env->Reset(seed).ok());
    EXPECT_FALSE(env->OodPredicates().at("pod_out_of_range")) << "seed " << seed;
  }
  ASSERT_TRUE(env->InjectFault({FaultKind::kDisplaceObject, "coffee_pod", 0.15, 1}).ok());
  for (int t = 0; t < 20; ++t) ASSERT_TRUE(env->Step(kHold).ok());
  const Eigen::Vector3d p = env->ObjectPose_W("coffee_pod").p;
  EXPECT_FALSE(InTaskRange(env->spec().placement[1], p)) << p.transpose();
  EXPECT_TRUE(env->OodPredicates().at("pod_out_of_range")) << p.transpose();
}

TEST(EnvTest, SettlingWithTheArmHeldStopsOnceTheObjectsRest) {
  auto env = MakeEnv("coffee_d0");
  ASSERT_TRUE(env->InjectFault({FaultKind::kToppleObject, "coffee_pod", 0.0, 1}).ok());  // tips over now
  const Eigen::Vector3d p_WE_before = env->EefPose_W().p;
  auto steps = SettleWithArmHeld(*env);
  ASSERT_TRUE(steps.ok()) << steps.status();
  EXPECT_GT(*steps, 0);
  EXPECT_LT(*steps, kMaxSettleSteps);
  auto again = SettleWithArmHeld(*env);  // already at rest: the first step is still
  ASSERT_TRUE(again.ok());
  EXPECT_EQ(*again, 0);
  EXPECT_LT((env->EefPose_W().p - p_WE_before).norm(), 0.01);
}

TEST(EnvTest, DisplaceFaultMovesTheObjectByTheMagnitude) {
  auto env = MakeEnv("stack_d0");
  const Eigen::Vector3d before = env->ObjectPose_W("cubeB").p;
  ASSERT_TRUE(env->InjectFault({FaultKind::kDisplaceObject, "cubeB", 0.1, 4}).ok());
  const Eigen::Vector3d after = env->ObjectPose_W("cubeB").p;
  EXPECT_NEAR(std::hypot(after.x() - before.x(), after.y() - before.y()), 0.1, 1e-6);
}

TEST(EnvTest, FaultOnUnknownObjectIsNotFound) {
  auto env = MakeEnv("stack_d0");
  const absl::Status s = env->InjectFault({FaultKind::kToppleObject, "teapot", 0.0, 1});
  EXPECT_EQ(s.code(), absl::StatusCode::kNotFound);
  EXPECT_THAT(s.message(), HasSubstr("unknown object 'teapot'"));
}

TEST(EnvTest, PushFaultMovesTheArm) {
  auto env = MakeEnv("stack_d0");
  const Pose before = env->EefPose_W();
  ASSERT_TRUE(env->InjectFault({FaultKind::kPushArm, "", 0.1, 9}).ok());
  EXPECT_GT((env->EefPose_W().p - before.p).norm(), 0.05);
}

TEST(EnvTest, AFaultPushesTheSameWayInTheSameEpisodeAndAnotherWayInAnother) {
  // FaultForEpisode is the one rule by which the farm and `flare rollout` give each episode its
  // fault: the same (fault, episode seed) is the same push, another episode seed another push.
  const Fault push{FaultKind::kPushArm, "", 0.1, 7};
  auto pushed_by = [&](uint64_t episode_seed) {
    auto env = MakeEnv("stack_d0");
    EXPECT_TRUE(env->Reset(5).ok());
    const Eigen::Vector3d before = env->EefPose_W().p;
    EXPECT_TRUE(env->InjectFault(FaultForEpisode(push, episode_seed)).ok());
    return Eigen::Vector3d(env->EefPose_W().p - before);
  };
  const Eigen::Vector3d a = pushed_by(100000), again = pushed_by(100000), other = pushed_by(100001);
  EXPECT_LT((a - again).norm(), 1e-9);
  EXPECT_GT((a - other).norm(), 0.02);
  EXPECT_EQ(FaultForEpisode(push, 100000).seed, SplitMix64(7 ^ 100000));
  EXPECT_EQ(FaultForEpisode(push, 100000).kind, FaultKind::kPushArm);
}

TEST(EnvTest, DropFaultReleasesAHeldObject) {
  auto env = MakeEnv("stack_d0");
  ASSERT_TRUE(env->Reset(2).ok());
  auto expert = ScriptedExpert::Create(env->spec(), 2);
  int t = 0;
  for (; t < 200 && !(env->IsGrasping("cubeA") && (*expert)->PhaseName().rfind("carry", 0) == 0); ++t) {
    ASSERT_TRUE(env->Step((*expert)->Act(*env)).ok());
  }
  ASSERT_TRUE(env->IsGrasping("cubeA")) << "the expert should be carrying cube A by now";
  ASSERT_TRUE(env->InjectFault({FaultKind::kDropObject, "", 0.0, 0}).ok());
  for (int k = 0; k < 6; ++k) ASSERT_TRUE(env->Step({0, 0, 0, 0, 0, 0, 1}).ok());  // asks to keep it closed
  EXPECT_FALSE(env->IsGrasping("cubeA"));
}

TEST(EnvTest, StillStepsCountHeldStillStepsAndRestartOnMotionAndRestore) {
  auto env = MakeEnv("stack_d0");
  ASSERT_TRUE(env->Reset(3).ok());
  auto still = [&] { return env->Observe(false).low_dim.at(kStillStepsKey).at(0); };
  EXPECT_EQ(still(), 0);
  // Holding the pose: the settled arm moves well under a millimetre a step.
  for (int t = 0; t < 6; ++t) ASSERT_TRUE(env->Step(kHold).ok());
  EXPECT_EQ(still(), 6);
  const std::vector<double> state = env->GetState();
  // Moving (1 cm a step at full scale along x): the count restarts.
  ASSERT_TRUE(env->Step({1, 0, 0, 0, 0, 0, -1}).ok());
  EXPECT_EQ(still(), 0);
  ASSERT_TRUE(env->Step(kHold).ok());
  ASSERT_TRUE(env->Step(kHold).ok());
  EXPECT_LT(still(), 2) << "the hand is still decelerating";
  ASSERT_TRUE(env->SetState(state).ok());
  EXPECT_EQ(still(), 0) << "a restored state starts its count afresh";
}

TEST(StallKickTest, ParsesItsFieldsAndNamesWhatIsWrong) {
  absl::StatusOr<StallKick> k = ParseStallKick("30:0.1:1");
  ASSERT_TRUE(k.ok()) << k.status();
  EXPECT_EQ(k->still_steps, 30);
  EXPECT_DOUBLE_EQ(k->distance_m, 0.1);
  EXPECT_DOUBLE_EQ(k->gripper, 1.0);
  ASSERT_TRUE(ParseStallKick("25").ok());
  EXPECT_DOUBLE_EQ(ParseStallKick("25")->distance_m, StallKick{}.distance_m);
  for (const auto& [text, why] : std::vector<std::pair<std::string, std::string>>{
           {"0", "STILL_STEPS is not an integer >= 1"},
           {"x", "STILL_STEPS is not an integer >= 1"},
           {"30:far", "DISTANCE_M is not a number"},
           {"30:0.9", "distance_m 0.9 is outside (0, 0.5]"},
           {"30:0.1:2", "gripper 2 is outside [-1, 1]"},
           {"30:0.1:1:4", "more than three fields"}}) {
    absl::StatusOr<StallKick> bad = ParseStallKick(text);
    EXPECT_EQ(bad.status().code(), absl::StatusCode::kInvalidArgument) << text;
    EXPECT_THAT(bad.status().message(), HasSubstr(why)) << text;
  }
}

TEST(StallKickTest, IsDueOnlyAtTheStillThresholdWithKicksLeft) {
  StallKick k;
  k.still_steps = 30;
  k.max_kicks = 2;
  Observation obs;
  EXPECT_FALSE(StallKickDue(k, obs, 0));  // no still count in the observation
  obs.low_dim[kStillStepsKey] = {29};
  EXPECT_FALSE(StallKickDue(k, obs, 0));
  obs.low_dim[kStillStepsKey] = {30};
  EXPECT_TRUE(StallKickDue(k, obs, 1));
  EXPECT_FALSE(StallKickDue(k, obs, 2));
  EXPECT_FALSE(StallKickDue(StallKick{}, obs, 0));  // off by default
}

TEST(StallKickTest, TargetsLieAtTheDistanceAboveTheHandAndRepeatPerSeedAndIndex) {
  Pose X_WE;
  X_WE.p = {0.1, -0.2, 1.0};
  X_WE.q = QuatFromYaw(0.7);
  for (int i = 0; i < 50; ++i) {
    const Pose X_WT = StallKickTarget(X_WE, 0.08, 1234 + i, i % 3);
    EXPECT_NEAR((X_WT.p - X_WE.p).norm(), 0.08, 1e-12);
    EXPECT_GE(X_WT.p.z(), X_WE.p.z());
    EXPECT_LT(AngleBetween(X_WT.q, X_WE.q), 1e-12);
  }
  EXPECT_LT((StallKickTarget(X_WE, 0.08, 5, 0).p - StallKickTarget(X_WE, 0.08, 5, 0).p).norm(), 1e-15);
  EXPECT_GT((StallKickTarget(X_WE, 0.08, 5, 0).p - StallKickTarget(X_WE, 0.08, 5, 1).p).norm(), 1e-3);
  EXPECT_GT((StallKickTarget(X_WE, 0.08, 5, 0).p - StallKickTarget(X_WE, 0.08, 6, 0).p).norm(), 1e-3);
}

TEST(StallKickTest, ItsActionsDriveTheHandToTheTargetWithTheGripperOpen) {
  auto env = MakeEnv("stack_d0");
  ASSERT_TRUE(env->Reset(2).ok());
  StallKick k;
  k.still_steps = 30;
  const Pose X_WT = StallKickTarget(env->EefPose_W(), k.distance_m, 2, 0);
  int steps = 0;
  for (; steps < 40; ++steps) {
    std::optional<Action> a = StallKickAction(k, env->EefPose_W(), X_WT);
    if (!a) break;
    EXPECT_DOUBLE_EQ((*a)[6], -1.0);
    ASSERT_TRUE(env->Step(*a).ok());
  }
  EXPECT_LT(steps, 40);
  EXPECT_LT((env->EefPose_W().p - X_WT.p).norm(), 0.01);
}

TEST(StallKickTest, TheHandPoseIsReadFromTheObservationOrItsAbsenceNamed) {
  auto env = MakeEnv("stack_d0");
  ASSERT_TRUE(env->Reset(2).ok());
  const Observation obs = env->Observe(false);
  absl::StatusOr<Pose> X = EefPoseOfObservation(obs);
  ASSERT_TRUE(X.ok()) << X.status();
  EXPECT_LT((X->p - env->EefPose_W().p).norm(), 1e-9);
  EXPECT_LT(AngleBetween(X->q, env->EefPose_W().q), 1e-6);
  Observation bad = obs;
  bad.low_dim.erase("robot0_eef_quat");
  EXPECT_EQ(EefPoseOfObservation(bad).status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(EefPoseOfObservation(bad).status().message(), HasSubstr("robot0_eef_quat"));
}

}  // namespace
}  // namespace flare::sim
