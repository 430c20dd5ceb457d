// Tests of core/augment: the geometry (SE(3), SLERP, perturbation bounds, bridging), the labels
// and mask of generated demos, determinism across worker counts, and every bad input of issue 3.
#include <unistd.h>

#include <cmath>
#include <filesystem>
#include <fstream>
#include <random>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "absl/strings/str_cat.h"
#include "core/augment/generator.h"
#include "core/augment/source.h"
#include "core/data/hdf5_writer.h"
#include "core/sim/env.h"
#include "core/sim/expert.h"
#include "gmock/gmock.h"
#include "gtest/gtest.h"

namespace flare::augment {
namespace {

using ::testing::HasSubstr;
namespace fs = std::filesystem;

constexpr double kDeg = M_PI / 180.0;

Pose RandomPose(std::mt19937_64& rng) {
  std::normal_distribution<double> n(0.0, 1.0);
  Pose X;
  X.p = Eigen::Vector3d(n(rng), n(rng), n(rng));
  X.q = Eigen::Quaterniond(n(rng), n(rng), n(rng), n(rng)).normalized();
  return X;
}

double PosErr(const Pose& a, const Pose& b) { return (a.p - b.p).norm(); }

// A fresh directory per test under the system temp dir.
std::string TestDir() {
  const auto* info = ::testing::UnitTest::GetInstance()->current_test_info();
  const fs::path dir = fs::temp_directory_path() / absl::StrCat("augment_test_", ::getpid(), "_", info->name());
  fs::remove_all(dir);
  fs::create_directories(dir);
  return dir.string();
}

// ---- SE(3) and interpolation ------------------------------------------------------------------

TEST(AugmentGeometryTest, TransformSegmentKeepsPosesRelativeToTheObject) {
  std::mt19937_64 rng(3);
  const Pose X_W_src = RandomPose(rng), X_W_now = RandomPose(rng);
  std::vector<Pose> targets;
  for (int i = 0; i < 20; ++i) targets.push_back(RandomPose(rng));
  const std::vector<Pose> out = TransformSegment(targets, X_W_src, X_W_now);
  ASSERT_EQ(out.size(), targets.size());
  for (size_t i = 0; i < targets.size(); ++i) {
    // inverse(X_W_now) * out == inverse(X_W_src) * target: the pose in the object's frame is unchanged.
    const Pose rel_new = Compose(Inverse(X_W_now), out[i]);
    const Pose rel_src = Compose(Inverse(X_W_src), targets[i]);
    EXPECT_LT(PosErr(rel_new, rel_src), 1e-9);
    EXPECT_LT(AngleBetween(rel_new.q, rel_src.q), 1e-9);
  }
}

TEST(AugmentGeometryTest, TransformSegmentWithUnmovedObjectIsIdentity) {
  std::mt19937_64 rng(4);
  const Pose X_W_obj = RandomPose(rng);
  const std::vector<Pose> targets = {RandomPose(rng), RandomPose(rng)};
  const std::vector<Pose> out = TransformSegment(targets, X_W_obj, X_W_obj);
  for (size_t i = 0; i < out.size(); ++i) {
    EXPECT_LT(PosErr(out[i], targets[i]), 1e-12);
    EXPECT_LT(AngleBetween(out[i].q, targets[i].q), 1e-9);
  }
}

TEST(AugmentGeometryTest, ASymmetricObjectTurnedByItsPeriodGivesTheSameSegment) {
  std::mt19937_64 rng(5);
  const Pose X_W_src = RandomPose(rng);
  const std::vector<Pose> targets = {RandomPose(rng), RandomPose(rng)};
  // The same object now turned by 5 periods of 30 degrees plus 4 degrees about its own z axis.
  Pose X_W_now = X_W_src;
  X_W_now.p += Eigen::Vector3d(0.05, -0.02, 0);
  const double period = M_PI / 6, kDeg = M_PI / 180;
  X_W_now.q = X_W_src.q * Eigen::Quaterniond(Eigen::AngleAxisd(5 * period + 4 * kDeg, Eigen::Vector3d::UnitZ()));
  const Pose sym = NearestSymmetricFrame(X_W_now, X_W_src, period);
  EXPECT_NEAR(AngleBetween(sym.q, X_W_src.q), 4 * kDeg, 1e-9);
  EXPECT_LT(PosErr(sym, X_W_now), 1e-12);
  // Re-targeted through the symmetric frame, the segment only shifts and turns by 4 degrees; through
  // the raw frame it swings 154 degrees around the object.
  const std::vector<Pose> out = TransformSegment(targets, X_W_src, sym);
  const std::vector<Pose> raw = TransformSegment(targets, X_W_src, X_W_now);
  EXPECT_NEAR(AngleBetween(out[0].q, targets[0].q), 4 * kDeg, 1e-9);
  EXPECT_NEAR(AngleBetween(raw[0].q, targets[0].q), 154 * kDeg, 1e-9);
  // No symmetry: unchanged.
  EXPECT_LT(AngleBetween(NearestSymmetricFrame(X_W_now, X_W_src, 0).q, X_W_now.q), 1e-12);
}

TEST(AugmentGeometryTest, ComposeAndInverseOfAKnownTransform) {
  Pose X_AB;
  X_AB.p = Eigen::Vector3d(1, 0, 0);
  X_AB.q = QuatFromYaw(M_PI / 2);
  Pose X_BC;
  X_BC.p = Eigen::Vector3d(1, 0, 0);
  const Pose X_AC = Compose(X_AB, X_BC);
  EXPECT_LT((X_AC.p - Eigen::Vector3d(1, 1, 0)).norm(), 1e-12);  // B's x axis points along A's y
  const Pose X_BA = Inverse(X_AB);
  EXPECT_LT((X_BA.p - Eigen::Vector3d(0, 1, 0)).norm(), 1e-12);
  EXPECT_NEAR(AngleBetween(X_BA.q, QuatFromYaw(-M_PI / 2)), 0.0, 1e-9);
}

TEST(AugmentGeometryTest, InterpolationHitsBothEndsWithUnitQuaternions) {
  std::mt19937_64 rng(5);
  for (int k = 0; k < 20; ++k) {
    const Pose a = RandomPose(rng), b = RandomPose(rng);
    const std::vector<Pose> path = InterpolateSteps(a, b, 5);
    ASSERT_EQ(path.size(), 5u);
    EXPECT_EQ(path.back().p, b.p);  // exactly the target
    EXPECT_EQ(path.back().q.coeffs(), b.q.coeffs());
    for (const Pose& X : path) EXPECT_NEAR(X.q.norm(), 1.0, 1e-12);
    // The first waypoint is a fifth of the way, in position and in angle.
    EXPECT_NEAR((path.front().p - a.p).norm(), 0.2 * (b.p - a.p).norm(), 1e-9);
    EXPECT_NEAR(AngleBetween(a.q, path.front().q), 0.2 * AngleBetween(a.q, b.q), 1e-6);
  }
}

TEST(AugmentGeometryTest, InterpolationTakesTheShortestArc) {
  // q and -q are the same rotation: interpolating toward -q must not swing the long way round.
  Pose a;
  a.q = QuatFromYaw(0.0);
  Pose b;
  b.q = QuatFromYaw(170 * kDeg);
  b.q.coeffs() = -b.q.coeffs();
  const std::vector<Pose> path = InterpolateSteps(a, b, 10);
  double prev = 0;
  for (const Pose& X : path) {
    const double ang = AngleBetween(a.q, X.q);
    EXPECT_LE(ang, 170 * kDeg + 1e-9);
    EXPECT_GE(ang, prev - 1e-9);  // monotone along the arc
    prev = ang;
  }
  EXPECT_NEAR(AngleBetween(a.q, path[0].q), 17 * kDeg, 1e-6);
}

TEST(AugmentGeometryTest, PathBetweenRespectsTheSpeedLimits) {
  std::mt19937_64 rng(6);
  for (int k = 0; k < 20; ++k) {
    Pose a = RandomPose(rng), b = RandomPose(rng);
    a.p *= 0.2;
    b.p *= 0.2;
    const std::vector<Pose> path = PathBetween(a, b, 0.01, 0.1);
    Pose prev = a;
    for (const Pose& X : path) {
      EXPECT_LE((X.p - prev.p).norm(), 0.01 + 1e-9);
      EXPECT_LE(AngleBetween(prev.q, X.q), 0.1 + 1e-6);
      prev = X;
    }
    EXPECT_EQ(path.back().p, b.p);
  }
}

TEST(AugmentGeometryTest, HeldObjectCorrectionPutsTheHeldObjectOnTheSourcePath) {
  std::mt19937_64 rng(10);
  const Pose X_WE_src = RandomPose(rng), X_WO_src = RandomPose(rng), X_WE_now = RandomPose(rng),
             X_WO_now = RandomPose(rng);
  const Pose C = HeldObjectCorrection(X_WE_src, X_WO_src, X_WE_now, X_WO_now);
  const Pose X_EO_now = Compose(Inverse(X_WE_now), X_WO_now);
  // Any hand target of the source, corrected, carries the object where the source carried it.
  for (int k = 0; k < 5; ++k) {
    const Pose X_WT = RandomPose(rng);
    const Pose object_src = Compose(X_WT, Compose(Inverse(X_WE_src), X_WO_src));
    const Pose object_new = Compose(Compose(X_WT, C), X_EO_now);
    EXPECT_LT(PosErr(object_src, object_new), 1e-9);
    EXPECT_LT(AngleBetween(object_src.q, object_new.q), 1e-9);
  }
  // An object that sits in the hand as it did in the source needs no correction.
  const Pose none = HeldObjectCorrection(X_WE_src, X_WO_src, X_WE_now, Compose(X_WE_now, Compose(Inverse(X_WE_src), X_WO_src)));
  EXPECT_LT(none.p.norm(), 1e-9);
  EXPECT_LT(AngleBetween(none.q, Eigen::Quaterniond::Identity()), 1e-9);
}

// ---- perturbation ---------------------------------------------------------------------------

TEST(AugmentPerturbationTest, StaysWithinRotationTranslationAndWorkspace) {
  std::mt19937_64 rng(7);
  const Workspace ws;
  for (double r_deg : {15.0, 45.0, 60.0}) {
    for (double t_m : {0.1, 0.5, 0.7}) {
      for (int k = 0; k < 300; ++k) {
        Pose X;
        X.p = Eigen::Vector3d(-0.1, 0.0, 1.0);  // inside the workspace
        X.q = RandomPose(rng).q;
        const Pose P = SamplePerturbation(X, r_deg * kDeg, t_m, ws, rng);
        EXPECT_LE((P.p - X.p).norm(), t_m + 1e-12);
        EXPECT_LE(AngleBetween(X.q, P.q), r_deg * kDeg + 1e-9);
        for (int i = 0; i < 3; ++i) {
          EXPECT_GE(P.p(i), ws.lo_W_m(i) - 1e-12);
          EXPECT_LE(P.p(i), ws.hi_W_m(i) + 1e-12);
        }
      }
    }
  }
}

TEST(AugmentPerturbationTest, FromOutsideTheWorkspaceTheBoundStillHolds) {
  // Just after a grasp the hand is below the workspace's floor: clamping must not push it farther than t.
  std::mt19937_64 rng(8);
  Pose X;
  X.p = Eigen::Vector3d(0.0, 0.0, 0.82);
  for (int k = 0; k < 300; ++k) {
    const Pose P = SamplePerturbation(X, 15 * kDeg, 0.1, Workspace{}, rng);
    EXPECT_LE((P.p - X.p).norm(), 0.1 + 1e-12);
    EXPECT_GE(P.p.z(), X.p.z() - 1e-12);  // never lower than where it started, that is below the floor
  }
}

TEST(AugmentPerturbationTest, UsesTheWholeRange) {
  // Not a degenerate sampler: some samples come close to the bounds.
  std::mt19937_64 rng(9);
  Pose X;
  X.p = Eigen::Vector3d(-0.05, 0.0, 1.04);
  double max_d = 0, max_a = 0;
  for (int k = 0; k < 500; ++k) {
    const Pose P = SamplePerturbation(X, 45 * kDeg, 0.1, Workspace{}, rng);
    max_d = std::max(max_d, (P.p - X.p).norm());
    max_a = std::max(max_a, AngleBetween(X.q, P.q));
  }
  EXPECT_GT(max_d, 0.09);
  EXPECT_GT(max_a, 40 * kDeg);
}

TEST(AugmentOptionsTest, RejectsRotationAndTranslationOutOfRange) {
  AugmentOptions o;
  EXPECT_TRUE(ValidateOptions(o).ok());
  for (double r : {0.0, -5.0, 181.0, std::nan("")}) {
    o = AugmentOptions{};
    o.max_rot_deg = r;
    const absl::Status s = ValidateOptions(o);
    EXPECT_EQ(s.code(), absl::StatusCode::kInvalidArgument) << r;
    EXPECT_THAT(s.message(), HasSubstr("max rotation r"));
  }
  for (double t : {0.0, -0.1, 1.5}) {
    o = AugmentOptions{};
    o.max_trans_m = t;
    const absl::Status s = ValidateOptions(o);
    EXPECT_EQ(s.code(), absl::StatusCode::kInvalidArgument) << t;
    EXPECT_THAT(s.message(), HasSubstr("max translation t"));
  }
  for (double p : {-0.1, 1.5, std::nan("")}) {
    o = AugmentOptions{};
    o.drop_probability = p;
    const absl::Status s = ValidateOptions(o);
    EXPECT_EQ(s.code(), absl::StatusCode::kInvalidArgument) << p;
    EXPECT_THAT(s.message(), HasSubstr("drop probability"));
  }
  o = AugmentOptions{};
  o.drop_open_steps = 0;
  EXPECT_THAT(ValidateOptions(o).message(), HasSubstr("drop steps"));
}

TEST(AugmentSeedTest, AttemptSeedsDifferByIndexAndSeed) {
  EXPECT_EQ(AttemptSeed(1, 5), AttemptSeed(1, 5));
  EXPECT_NE(AttemptSeed(1, 5), AttemptSeed(1, 6));
  EXPECT_NE(AttemptSeed(1, 5), AttemptSeed(2, 5));
}

// ---- sources ----------------------------------------------------------------------------------

TEST(AugmentSourceTest, EnvNamesMapToTaskIds) {
  EXPECT_EQ(TaskIdFromEnvName("StackThree_D1"), "stack_three_d1");
  EXPECT_EQ(TaskIdFromEnvName("ThreePieceAssembly_D0"), "three_piece_assembly_d0");
  EXPECT_EQ(TaskIdFromEnvName("Coffee_D0"), "coffee_d0");
  EXPECT_EQ(EnvNameFromTaskId("stack_three_d1"), "StackThree_D1");
  EXPECT_EQ(EnvNameFromTaskId("coffee_d0"), "Coffee_D0");
}

TEST(AugmentSourceTest, FirstRisingEdge) {
  EXPECT_EQ(FirstRisingEdge({0, 0, 1, 1, 0, 1}), 2);
  EXPECT_EQ(FirstRisingEdge({1, 1, 0, 1}), 3);  // a signal already high at t = 0 is not a transition
  EXPECT_EQ(FirstRisingEdge({0, 0, 0}), -1);
}

// Records one scripted-expert demo on `env` with datagen_info, as `flare demos` does.
data::EpisodeRecord RecordExpertDemo(sim::Env& env, uint64_t seed) {
  EXPECT_TRUE(env.Reset(seed).ok());
  auto expert = sim::ScriptedExpert::Create(env.spec(), seed);
  EXPECT_TRUE(expert.ok());
  data::EpisodeRecord rec;
  rec.model_xml = env.model_xml();
  for (int t = 0; t < env.spec().horizon_steps; ++t) {
    rec.observations.push_back(env.Observe(false));
    rec.states.push_back(env.GetFlatState());
    rec.eef_pose_W.push_back(env.EefPose_W());
    for (const auto& name : env.ObjectNames()) rec.object_poses_W[name].push_back(env.ObjectPose_W(name));
    for (const auto& [sig, v] : env.SubtaskSignals()) rec.subtask_term_signals[sig].push_back(v);
    const sim::Action a = (*expert)->Act(env);
    auto r = env.Step(a);
    EXPECT_TRUE(r.ok());
    rec.actions.push_back(a);
    rec.target_pose_W.push_back(r->target_pose_W);
    rec.gripper_action.push_back(a[6]);
    rec.rewards.push_back(r->reward);
    rec.dones.push_back(r->success ? 1 : 0);
    if (r->success) {
      rec.success = true;
      break;
    }
  }
  rec.observations.push_back(env.Observe(false));
  return rec;
}

// Two stack_d0 expert demos, recorded once for the whole test binary.
const std::vector<data::EpisodeRecord>& StackRecords() {
  static const std::vector<data::EpisodeRecord>* records = [] {
    auto spec = sim::LoadTaskSpec(sim::DefaultTaskConfigDir(), "stack_d0");
    EXPECT_TRUE(spec.ok()) << spec.status();
    auto env = sim::Env::Create(*spec);
    EXPECT_TRUE(env.ok()) << env.status();
    auto* out = new std::vector<data::EpisodeRecord>;
    for (uint64_t s = 0; s < 2; ++s) out->push_back(RecordExpertDemo(**env, s));
    return out;
  }();
  return *records;
}

data::DatasetWriterOptions StackWriterOptions() {
  data::DatasetWriterOptions wo;
  wo.env_name = "Stack_D0";
  wo.task_id = "stack_d0";
  wo.store_images = false;
  return wo;
}

// Writes `records` to `path` (modified by `edit` first).
void WriteSource(const std::string& path, const std::function<void(data::EpisodeRecord&)>& edit = {},
                 data::DatasetWriterOptions wo = StackWriterOptions()) {
  auto w = data::DatasetWriter::Create(path, wo);
  ASSERT_TRUE(w.ok()) << w.status();
  for (data::EpisodeRecord rec : StackRecords()) {
    if (edit) edit(rec);
    ASSERT_TRUE((*w)->AppendDemo(rec).ok());
  }
  ASSERT_TRUE((*w)->Finalize().ok());
}

const SourceSet& StackSource() {
  static const SourceSet* set = [] {
    const std::string path = (fs::temp_directory_path() / absl::StrCat("augment_test_src_", ::getpid(), ".hdf5")).string();
    WriteSource(path);
    auto s = LoadSource(path, "", sim::DefaultTaskConfigDir());
    EXPECT_TRUE(s.ok()) << s.status();
    fs::remove(path);
    return new SourceSet(*s);
  }();
  return *set;
}

TEST(AugmentSourceTest, LoadsAndSegmentsAFlareSource) {
  const SourceSet& src = StackSource();
  EXPECT_EQ(src.spec.id, "stack_d0");
  EXPECT_EQ(src.env_name, "Stack_D0");
  ASSERT_EQ(src.demos.size(), 2u);
  for (const SourceDemo& d : src.demos) {
    ASSERT_EQ(d.boundaries.size(), 1u);  // stack: grasp, then the end
    EXPECT_GT(d.boundaries[0], 10);
    EXPECT_LT(d.boundaries[0], d.num_steps());
    EXPECT_EQ(d.subtask_object_pose_W.size(), 2u);
  }
}

TEST(AugmentBadInputTest, SourceWithoutDatagenInfo) {
  const std::string dir = TestDir();
  WriteSource(dir + "/src.hdf5", [](data::EpisodeRecord& r) {
    r.eef_pose_W.clear();
    r.target_pose_W.clear();
    r.gripper_action.clear();
    r.object_poses_W.clear();
    r.subtask_term_signals.clear();
  });
  auto s = LoadSource(dir + "/src.hdf5", "", sim::DefaultTaskConfigDir());
  EXPECT_EQ(s.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(s.status().message(), HasSubstr("has no datagen_info"));
}

TEST(AugmentBadInputTest, SourceWithoutSubtaskSignals) {
  const std::string dir = TestDir();
  WriteSource(dir + "/src.hdf5", [](data::EpisodeRecord& r) { r.subtask_term_signals.clear(); });
  auto s = LoadSource(dir + "/src.hdf5", "", sim::DefaultTaskConfigDir());
  EXPECT_EQ(s.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(s.status().message(), HasSubstr("subtask_term_signals lacks 'grasp'"));
}

TEST(AugmentBadInputTest, SignalThatNeverRises) {
  const std::string dir = TestDir();
  WriteSource(dir + "/src.hdf5", [](data::EpisodeRecord& r) {
    for (int& v : r.subtask_term_signals["grasp"]) v = 0;
  });
  auto s = LoadSource(dir + "/src.hdf5", "", sim::DefaultTaskConfigDir());
  EXPECT_EQ(s.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(s.status().message(), HasSubstr("'grasp' never goes from 0 to 1"));
}

TEST(AugmentBadInputTest, TaskMismatch) {
  const std::string dir = TestDir();
  WriteSource(dir + "/src.hdf5");
  auto s = LoadSource(dir + "/src.hdf5", "coffee_d0", sim::DefaultTaskConfigDir());
  EXPECT_EQ(s.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(s.status().message(), HasSubstr("task mismatch"));
  EXPECT_THAT(s.status().message(), HasSubstr("'stack_d0'"));
  EXPECT_THAT(s.status().message(), HasSubstr("'coffee_d0'"));
}

TEST(AugmentBadInputTest, ForeignSourceOfAnUnknownEnvironment) {
  const std::string dir = TestDir();
  data::DatasetWriterOptions wo = StackWriterOptions();
  wo.env_name = "Square_D0";
  wo.task_id = "";
  WriteSource(dir + "/src.hdf5", {}, wo);
  auto s = LoadSource(dir + "/src.hdf5", "", sim::DefaultTaskConfigDir());
  EXPECT_EQ(s.status().code(), absl::StatusCode::kNotFound);
  EXPECT_THAT(s.status().message(), HasSubstr("env_name 'Square_D0'"));
  EXPECT_THAT(s.status().message(), HasSubstr("unknown task 'square_d0'"));
}

TEST(AugmentBadInputTest, EmptyFile) {
  const std::string dir = TestDir();
  std::ofstream(dir + "/empty.hdf5").close();
  auto s = LoadSource(dir + "/empty.hdf5", "", sim::DefaultTaskConfigDir());
  EXPECT_EQ(s.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(s.status().message(), HasSubstr("is not an HDF5 file"));
}

TEST(AugmentBadInputTest, TruncatedFile) {
  const std::string dir = TestDir();
  WriteSource(dir + "/src.hdf5");
  fs::resize_file(dir + "/src.hdf5", fs::file_size(dir + "/src.hdf5") / 2);
  auto s = LoadSource(dir + "/src.hdf5", "", sim::DefaultTaskConfigDir());
  EXPECT_EQ(s.status().code(), absl::StatusCode::kDataLoss);
  EXPECT_THAT(s.status().message(), HasSubstr("truncated or corrupt"));
}

TEST(AugmentBadInputTest, MissingFile) {
  auto s = LoadSource("/nonexistent/src.hdf5", "", sim::DefaultTaskConfigDir());
  EXPECT_EQ(s.status().code(), absl::StatusCode::kNotFound);
}

// ---- attempts ---------------------------------------------------------------------------------

TEST(AugmentAttemptTest, LabelsAndMaskFollowTheSegments) {
  auto gen = Generator::Create(StackSource(), AugmentOptions{});
  ASSERT_TRUE(gen.ok()) << gen.status();
  int successes = 0;
  for (int i = 0; i < 3; ++i) {
    auto r = (*gen)->Attempt(11, i);
    ASSERT_TRUE(r.ok()) << r.status();
    const data::EpisodeRecord& rec = r->record;
    const size_t N = rec.actions.size();
    ASSERT_EQ(rec.segment_kind.size(), N);
    ASSERT_EQ(rec.train_mask.size(), N);
    ASSERT_EQ(rec.observations.size(), N + 1);
    int pert = 0, bridge = 0;
    for (size_t t = 0; t < N; ++t) {
      const auto kind = static_cast<data::SegmentKind>(rec.segment_kind[t]);
      if (kind == data::SegmentKind::kPerturbation) {
        ++pert;
        EXPECT_EQ(rec.train_mask[t], 0) << "a perturbation step is a training target at t = " << t;
      } else {
        if (kind == data::SegmentKind::kBridging) ++bridge;
        EXPECT_EQ(rec.train_mask[t], 1) << "step " << t << " of kind " << rec.segment_kind[t] << " is masked out";
      }
    }
    EXPECT_GT(pert, 0);
    EXPECT_GT(bridge, 0);
    EXPECT_EQ(pert, r->perturbation_steps);
    EXPECT_EQ(bridge, r->bridging_steps);
    // The episode starts with a perturbation (d_init), and every perturbation is followed by bridging.
    EXPECT_EQ(rec.segment_kind[0], static_cast<int>(data::SegmentKind::kPerturbation));
    for (size_t t = 1; t < N; ++t) {
      if (rec.segment_kind[t - 1] == static_cast<int>(data::SegmentKind::kPerturbation)) {
        EXPECT_NE(rec.segment_kind[t], static_cast<int>(data::SegmentKind::kTask)) << t;
      }
    }
    EXPECT_EQ(rec.src_demo_inds.size(), 2u);  // one source per subtask
    successes += r->success;
  }
  EXPECT_GT(successes, 0);
}

TEST(AugmentAttemptTest, BridgingEndsAtTheNextSegmentStart) {
  auto gen = Generator::Create(StackSource(), AugmentOptions{});
  ASSERT_TRUE(gen.ok()) << gen.status();
  int junctions = 0, arrived = 0;
  for (int i = 0; i < 2; ++i) {
    auto r = (*gen)->Attempt(12, i);
    ASSERT_TRUE(r.ok()) << r.status();
    ASSERT_FALSE(r->bridge_ends.empty());
    const data::EpisodeRecord& rec = r->record;
    size_t next = 0;
    for (size_t t = 1; t < rec.actions.size(); ++t) {
      if (rec.segment_kind[t - 1] != static_cast<int>(data::SegmentKind::kBridging) ||
          rec.segment_kind[t] != static_cast<int>(data::SegmentKind::kTask)) {
        continue;
      }
      ASSERT_LT(next, r->bridge_ends.size());
      const auto& b = r->bridge_ends[next++];
      // The commanded path ends exactly on the segment's first pose ...
      EXPECT_EQ(b.last_waypoint_W.p, b.segment_start_W.p);
      EXPECT_EQ(b.last_waypoint_W.q.coeffs(), b.segment_start_W.q.coeffs());
      // ... the task segment starts from where the bridging left the arm ...
      EXPECT_LT(PosErr(rec.eef_pose_W[t], b.reached_W), 1e-12);
      // ... and the arm settles there (1 cm and 5 degrees, or the 15 settle steps ran out).
      ++junctions;
      arrived += PosErr(b.reached_W, b.segment_start_W) < 0.011 && AngleBetween(b.reached_W.q, b.segment_start_W.q) < 5.1 * kDeg;
    }
    EXPECT_EQ(next, r->bridge_ends.size());
  }
  EXPECT_GE(arrived, junctions - 1) << arrived << " of " << junctions << " bridgings reached the segment start";
}

TEST(AugmentAttemptTest, PerturbationsRespectTheBounds) {
  AugmentOptions o;
  o.max_rot_deg = 30;
  o.max_trans_m = 0.1;
  auto gen = Generator::Create(StackSource(), o);
  ASSERT_TRUE(gen.ok()) << gen.status();
  auto r = (*gen)->Attempt(13, 0);
  ASSERT_TRUE(r.ok()) << r.status();
  ASSERT_EQ(r->perturbations.size(), 2u);  // d_init and the one junction of stack
  for (const auto& [from, to] : r->perturbations) {
    EXPECT_LE(PosErr(from, to), 0.1 + 1e-9);
    EXPECT_LE(AngleBetween(from.q, to.q), 30 * kDeg + 1e-9);
  }
}

TEST(AugmentAttemptTest, NoPerturbUsesFiveInterpolationStepsAndNoPerturbation) {
  AugmentOptions o;
  o.perturb = false;
  auto gen = Generator::Create(StackSource(), o);
  ASSERT_TRUE(gen.ok()) << gen.status();
  auto r = (*gen)->Attempt(14, 0);
  ASSERT_TRUE(r.ok()) << r.status();
  EXPECT_EQ(r->perturbation_steps, 0);
  EXPECT_EQ(r->bridging_steps, 10);  // 5 per subtask, 2 subtasks
  EXPECT_TRUE(r->perturbations.empty());
}

TEST(AugmentAttemptTest, PerturbationProbabilityChoosesPerJunction) {
  AugmentOptions o;
  o.perturb_probability = 0.0;  // perturbation on, but at no junction: MimicGen's interpolation
  auto none = Generator::Create(StackSource(), o);
  ASSERT_TRUE(none.ok()) << none.status();
  auto r = (*none)->Attempt(14, 0);
  ASSERT_TRUE(r.ok()) << r.status();
  EXPECT_EQ(r->perturbation_steps, 0);
  EXPECT_TRUE(r->perturbations.empty());
  EXPECT_EQ(r->bridging_steps, 10);  // 5 per subtask, 2 subtasks, as with --no-perturb
  o.perturb_probability = 0.5;
  auto half = Generator::Create(StackSource(), o);
  ASSERT_TRUE(half.ok());
  int perturbed = 0, junctions = 0;
  for (int seed = 0; seed < 12; ++seed) {
    auto a = (*half)->Attempt(seed, 0);
    ASSERT_TRUE(a.ok()) << a.status();
    perturbed += static_cast<int>(a->perturbations.size());
    junctions += 2;
  }
  EXPECT_GT(perturbed, 0);
  EXPECT_LT(perturbed, junctions);
  o.perturb_probability = 1.5;
  EXPECT_EQ(Generator::Create(StackSource(), o).status().code(), absl::StatusCode::kInvalidArgument);
}

TEST(AugmentAttemptTest, CleanLabelsKeepTheNoisyStatesAndRecordTheNoiseFreeActions) {
  AugmentOptions o;
  o.perturb = false;
  auto noisy_gen = Generator::Create(StackSource(), o);
  o.clean_action_labels = true;
  auto clean_gen = Generator::Create(StackSource(), o);
  ASSERT_TRUE(noisy_gen.ok() && clean_gen.ok());
  auto noisy = (*noisy_gen)->Attempt(14, 0);
  auto clean = (*clean_gen)->Attempt(14, 0);
  ASSERT_TRUE(noisy.ok() && clean.ok());
  const data::EpisodeRecord &n = noisy->record, &c = clean->record;
  // The same executed (noisy) actions: the same states, step for step.
  ASSERT_EQ(n.states.size(), c.states.size());
  EXPECT_EQ(n.states, c.states);
  // The labels differ by the noise alone: about o.action_noise per pose dimension, none on the gripper.
  double sq = 0;
  int count = 0;
  for (size_t t = 0; t < n.actions.size(); ++t) {
    for (int i = 0; i < 6; ++i) {
      if (std::fabs(n.actions[t][i]) < 1.0) {  // unclipped steps
        sq += std::pow(n.actions[t][i] - c.actions[t][i], 2);
        ++count;
      }
    }
    EXPECT_EQ(n.actions[t][6], c.actions[t][6]);
  }
  ASSERT_GT(count, 100);
  EXPECT_NEAR(std::sqrt(sq / count), o.action_noise, 0.3 * o.action_noise);
}

TEST(AugmentAttemptTest, HeldObjectCorrectionAppliesOnlyWhenAskedAndHolding) {
  AugmentOptions o;
  o.perturb = false;
  o.held_object_correction = true;
  auto gen = Generator::Create(StackSource(), o);
  ASSERT_TRUE(gen.ok()) << gen.status();
  auto r = (*gen)->Attempt(16, 0);
  ASSERT_TRUE(r.ok()) << r.status();
  // Applied at stack's one junction when cube A is in the hand there (never at subtask 0): the grasp
  // signal at the first step of the second bridging tells.
  const data::EpisodeRecord& rec = r->record;
  int second_bridge = -1;
  for (size_t t = 1; t < rec.segment_kind.size(); ++t) {
    if (rec.segment_kind[t] == static_cast<int>(data::SegmentKind::kBridging) &&
        rec.segment_kind[t - 1] == static_cast<int>(data::SegmentKind::kTask)) {
      second_bridge = static_cast<int>(t);
      break;
    }
  }
  ASSERT_GE(second_bridge, 0);
  EXPECT_EQ(r->held_object_corrections, rec.subtask_term_signals.at("grasp")[second_bridge]);
  o.held_object_correction = false;
  auto plain = Generator::Create(StackSource(), o);
  ASSERT_TRUE(plain.ok());
  auto p = (*plain)->Attempt(16, 0);
  ASSERT_TRUE(p.ok());
  EXPECT_EQ(p->held_object_corrections, 0);
}

// [begin, end) of the first run of perturbation (masked) steps in a record; -1s when none ends.
std::pair<int, int> FirstMaskedRun(const data::EpisodeRecord& rec) {
  int begin = -1;
  for (size_t t = 0; t < rec.segment_kind.size(); ++t) {
    const bool masked = rec.segment_kind[t] == static_cast<int>(data::SegmentKind::kPerturbation);
    if (masked && begin < 0) begin = static_cast<int>(t);
    if (!masked && begin >= 0) return {begin, static_cast<int>(t)};
  }
  return {-1, -1};
}

TEST(AugmentAttemptTest, ADropLetsTheHeldObjectGoClosesOnNothingAndGraspsItAgain) {
  AugmentOptions o;
  o.perturb = false;
  o.drop_probability = 1.0;
  auto gen = Generator::Create(StackSource(), o);
  ASSERT_TRUE(gen.ok()) << gen.status();
  const int run = o.drop_open_steps + o.drop_closed_steps;
  int regrasped = 0;
  for (int i = 0; i < 4; ++i) {
    auto r = (*gen)->Attempt(21, i);
    ASSERT_TRUE(r.ok()) << r.status();
    if (r->drops == 0) continue;  // cube A was not in the hand at the junction
    EXPECT_EQ(r->drops, 1);
    const data::EpisodeRecord& rec = r->record;
    const std::vector<int>& grasp = rec.subtask_term_signals.at("grasp");
    // Without perturbation the drop is the only masked run: the carry to a random pose, then the
    // gripper's `run` steps.
    const auto [begin, end] = FirstMaskedRun(rec);
    ASSERT_GE(begin, 1);
    ASSERT_GT(end - begin, run);
    EXPECT_EQ(r->perturbation_steps, end - begin);
    ASSERT_EQ(r->perturbations.size(), 1u);  // the carry's target
    const int first = end - run;
    EXPECT_EQ(grasp[first], 1) << "the cube is in the hand when the drop begins";
    EXPECT_GT(rec.object_poses_W.at("cubeA")[first].p.z(), rec.object_poses_W.at("cubeA")[0].p.z() + 0.02)
        << "let go above the table, not resting on it";
    for (int k = 0; k < run; ++k) {
      EXPECT_EQ(rec.train_mask[first + k], 0);
      if (k < o.drop_open_steps) EXPECT_EQ(rec.gripper_action[first + k], -1.0) << k;
      else EXPECT_GT(rec.gripper_action[first + k], 0.0) << "closing on nothing at " << k;
    }
    ASSERT_LT(static_cast<size_t>(first + run), rec.segment_kind.size());
    EXPECT_EQ(grasp[first + run], 0) << "the cube fell";
    // Back to the cube with an open hand, a training target.
    EXPECT_EQ(rec.segment_kind[first + run], static_cast<int>(data::SegmentKind::kBridging));
    EXPECT_EQ(rec.train_mask[first + run], 1);
    EXPECT_EQ(rec.gripper_action[first + run], -1.0);
    EXPECT_EQ(rec.src_demo_inds.size(), 3u);  // the grasp subtask twice, then the stacking
    int rises = 0;
    for (size_t t = 1; t < grasp.size(); ++t) rises += grasp[t] == 1 && grasp[t - 1] == 0;
    if (r->success) {
      EXPECT_GE(rises, 2) << "grasped again after the drop";
      ++regrasped;
    }
  }
  EXPECT_GT(regrasped, 0);
}

TEST(AugmentAttemptTest, AMissClosesBesideTheObjectOpensAndGraspsAgain) {
  AugmentOptions o;
  o.perturb = false;
  o.miss_probability = 1.0;
  auto gen = Generator::Create(StackSource(), o);
  ASSERT_TRUE(gen.ok()) << gen.status();
  int regrasped = 0;
  for (int i = 0; i < 4; ++i) {
    auto r = (*gen)->Attempt(31, i);
    ASSERT_TRUE(r.ok()) << r.status();
    ASSERT_EQ(r->misses, 1);
    ASSERT_EQ(r->perturbations.size(), 1u);
    const auto& [X_from, X_miss] = r->perturbations[0];
    const double sideways = std::hypot(X_miss.p.x() - X_from.p.x(), X_miss.p.y() - X_from.p.y());
    EXPECT_GE(sideways, o.miss_min_m - 1e-9);
    EXPECT_LE(sideways, o.miss_max_m + 1e-9);
    EXPECT_NEAR(X_miss.p.z(), X_from.p.z(), 1e-9);
    const data::EpisodeRecord& rec = r->record;
    // Without perturbation the miss is the only masked run: the carry sideways with the fingers
    // open, then miss_closed_steps closed, all masked; then the opening, a training target.
    const auto [begin, end] = FirstMaskedRun(rec);
    ASSERT_GE(begin, 1);
    ASSERT_GT(end - begin, o.miss_closed_steps);
    EXPECT_EQ(r->perturbation_steps, end - begin);
    for (int k = 0; k < o.miss_closed_steps; ++k) {
      EXPECT_GT(rec.gripper_action[end - o.miss_closed_steps + k], 0.0) << "closing beside the cube at " << k;
    }
    const std::vector<int>& grasp = rec.subtask_term_signals.at("grasp");
    EXPECT_EQ(grasp[end - 1], 0) << "the closed hand holds nothing";
    ASSERT_LE(static_cast<size_t>(end + o.miss_open_steps), rec.segment_kind.size());
    for (int k = 0; k < o.miss_open_steps; ++k) {
      EXPECT_EQ(rec.segment_kind[end + k], static_cast<int>(data::SegmentKind::kBridging)) << k;
      EXPECT_EQ(rec.train_mask[end + k], 1) << k;
      EXPECT_EQ(rec.gripper_action[end + k], -1.0) << "opening again at " << k;
    }
    EXPECT_EQ(rec.src_demo_inds.size(), 3u);  // the grasp subtask twice, then the stacking
    if (r->success) ++regrasped;
  }
  EXPECT_GT(regrasped, 0) << "a missed grasp is done again and the task still finishes";
}

TEST(AugmentAttemptTest, APushInASegmentCarriesTheHandOffAndBringsItBackToThatStep) {
  AugmentOptions o;
  o.perturb = false;
  o.push_probability = 1.0;
  auto gen = Generator::Create(StackSource(), o);
  ASSERT_TRUE(gen.ok()) << gen.status();
  int finished = 0;
  for (int i = 0; i < 4; ++i) {
    auto r = (*gen)->Attempt(41, i);
    ASSERT_TRUE(r.ok()) << r.status();
    EXPECT_EQ(r->pushes, static_cast<int>(r->record.src_demo_inds.size())) << "one push in every segment";
    ASSERT_EQ(r->perturbations.size(), static_cast<size_t>(r->pushes));
    for (const auto& [X_from, X_pushed] : r->perturbations) {
      const double dist = (X_pushed.p - X_from.p).norm();
      EXPECT_GE(dist, o.push_min_m - 1e-9);
      EXPECT_LE(dist, o.push_max_m + 1e-9);
      EXPECT_GE(X_pushed.p.z(), X_from.p.z() - 1e-9) << "never pushed down into the table";
      EXPECT_LT(AngleBetween(X_pushed.q, X_from.q), 1e-9);
    }
    // The push is masked and the way back is a training target.
    const data::EpisodeRecord& rec = r->record;
    const auto [begin, end] = FirstMaskedRun(rec);
    ASSERT_GE(begin, 0);
    ASSERT_LT(static_cast<size_t>(end), rec.segment_kind.size());
    EXPECT_EQ(rec.segment_kind[end], static_cast<int>(data::SegmentKind::kBridging));
    EXPECT_EQ(rec.train_mask[end], 1);
    if (r->success) ++finished;
  }
  EXPECT_GT(finished, 0) << "the segment goes on after the way back and the task still finishes";
}

TEST(AugmentOptionsTest, MissAndPushOptionsOutOfRangeAreNamed) {
  AugmentOptions o;
  o.miss_probability = 1.5;
  EXPECT_THAT(ValidateOptions(o).message(), HasSubstr("miss probability 1.5"));
  o.miss_probability = 0.5;
  o.miss_min_m = 0.2;
  o.miss_max_m = 0.1;
  EXPECT_EQ(ValidateOptions(o).code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(ValidateOptions(o).message(), HasSubstr("miss distances"));
  o.miss_min_m = 0.03;
  o.miss_open_steps = 0;
  EXPECT_THAT(ValidateOptions(o).message(), HasSubstr("miss steps"));
  o.miss_open_steps = 8;
  o.push_probability = -0.1;
  EXPECT_THAT(ValidateOptions(o).message(), HasSubstr("push probability -0.1"));
  o.push_probability = 0.5;
  o.push_max_m = 0.5;
  EXPECT_THAT(ValidateOptions(o).message(), HasSubstr("push distances"));
}

TEST(AugmentAttemptTest, HeldObjectTrackingCorrectsAgainAtEveryStepOfTheSegment) {
  AugmentOptions o;
  o.perturb = false;
  o.held_object_correction = true;
  auto once_gen = Generator::Create(StackSource(), o);
  o.held_object_correction = false;
  o.held_object_tracking = true;  // implies the correction at the segment's start
  auto track_gen = Generator::Create(StackSource(), o);
  ASSERT_TRUE(once_gen.ok() && track_gen.ok());
  auto once = (*once_gen)->Attempt(16, 0);
  auto track = (*track_gen)->Attempt(16, 0);
  ASSERT_TRUE(once.ok() && track.ok());
  ASSERT_EQ(once->held_object_corrections, 1);
  EXPECT_EQ(track->held_object_corrections, 1);
  const auto &a = once->record.target_pose_W, &b = track->record.target_pose_W;
  // The second segment's first task step: up to it both attempts command the same targets.
  const auto& kind = once->record.segment_kind;
  size_t first = 0;
  int segments = 0;
  for (size_t t = 1; t < kind.size() && first == 0; ++t) {
    if (kind[t] == static_cast<int>(data::SegmentKind::kTask) &&
        kind[t - 1] == static_cast<int>(data::SegmentKind::kBridging) && ++segments == 2) {
      first = t;
    }
  }
  ASSERT_GT(first, 0u);
  for (size_t t = 0; t <= first; ++t) EXPECT_LT(PosErr(a[t], b[t]), 1e-12) << t;
  // After it, the cube's small motion in the fingers moves the tracked targets.
  double most = 0;
  for (size_t t = first + 1; t < std::min(a.size(), b.size()); ++t) most = std::max(most, PosErr(a[t], b[t]));
  EXPECT_GT(most, 1e-6);
}

TEST(AugmentAttemptTest, SameSeedAndIndexGiveTheSameEpisode) {
  auto g1 = Generator::Create(StackSource(), AugmentOptions{});
  auto g2 = Generator::Create(StackSource(), AugmentOptions{});
  ASSERT_TRUE(g1.ok() && g2.ok());
  ASSERT_TRUE((*g2)->Attempt(15, 7).ok());  // a different history on g2 must not matter
  auto a = (*g1)->Attempt(15, 3), b = (*g2)->Attempt(15, 3), c = (*g1)->Attempt(15, 4);
  ASSERT_TRUE(a.ok() && b.ok() && c.ok());
  EXPECT_EQ(a->record.actions, b->record.actions);
  EXPECT_EQ(a->record.states, b->record.states);
  EXPECT_NE(a->record.actions, c->record.actions);
}

// ---- whole runs -------------------------------------------------------------------------------

data::EpisodeRecord ReadDemo(const std::string& path, int i) {
  auto r = data::DatasetReader::Open(path);
  EXPECT_TRUE(r.ok()) << r.status();
  auto d = (*r)->ReadDemo(absl::StrCat("demo_", i));
  EXPECT_TRUE(d.ok()) << d.status();
  return *d;
}

TEST(AugmentGenerateTest, SameSeedGivesTheSameFileWhateverTheWorkerCount) {
  const std::string dir = TestDir();
  GenerateConfig cfg;
  cfg.num_demos = 2;
  cfg.seed = 21;
  cfg.workers = 1;
  cfg.out_path = dir + "/w1.hdf5";
  auto s1 = Generate(StackSource(), cfg);
  ASSERT_TRUE(s1.ok()) << s1.status();
  cfg.workers = 2;
  cfg.out_path = dir + "/w2.hdf5";
  auto s2 = Generate(StackSource(), cfg);
  ASSERT_TRUE(s2.ok()) << s2.status();
  EXPECT_EQ(s1->attempts, s2->attempts);
  EXPECT_EQ(s1->successes, 2);
  EXPECT_EQ(s2->successes, 2);
  for (int i = 0; i < 2; ++i) {
    const data::EpisodeRecord a = ReadDemo(dir + "/w1.hdf5", i), b = ReadDemo(dir + "/w2.hdf5", i);
    EXPECT_EQ(a.actions, b.actions) << "demo_" << i;
    EXPECT_EQ(a.states, b.states) << "demo_" << i;
    EXPECT_EQ(a.segment_kind, b.segment_kind);
    EXPECT_EQ(a.src_demo_inds, b.src_demo_inds);
    EXPECT_TRUE(a.success);
  }
  // A different seed gives different demos.
  cfg.seed = 22;
  cfg.num_demos = 1;
  cfg.workers = 2;
  cfg.out_path = dir + "/other.hdf5";
  ASSERT_TRUE(Generate(StackSource(), cfg).ok());
  EXPECT_NE(ReadDemo(dir + "/w1.hdf5", 0).actions, ReadDemo(dir + "/other.hdf5", 0).actions);
}

TEST(AugmentGenerateTest, RefusesAnExistingOutputAndLeavesItIntact) {
  const std::string dir = TestDir();
  const std::string out = dir + "/out.hdf5";
  { std::ofstream(out) << "precious"; }
  GenerateConfig cfg;
  cfg.num_demos = 1;
  cfg.out_path = out;
  auto s = Generate(StackSource(), cfg);
  EXPECT_EQ(s.status().code(), absl::StatusCode::kAlreadyExists);
  EXPECT_THAT(s.status().message(), HasSubstr(out));
  std::ifstream in(out);
  std::string content;
  in >> content;
  EXPECT_EQ(content, "precious");
}

TEST(AugmentGenerateTest, OverwriteReplacesTheOutput) {
  const std::string dir = TestDir();
  const std::string out = dir + "/out.hdf5";
  { std::ofstream(out) << "old"; }
  GenerateConfig cfg;
  cfg.num_demos = 1;
  cfg.out_path = out;
  cfg.overwrite = true;
  auto s = Generate(StackSource(), cfg);
  ASSERT_TRUE(s.ok()) << s.status();
  auto r = data::DatasetReader::Open(out);
  ASSERT_TRUE(r.ok()) << r.status();
  EXPECT_EQ((*r)->NumDemos(), 1);
}

TEST(AugmentGenerateTest, ABudgetThatRunsOutLeavesNoFile) {
  const std::string dir = TestDir();
  GenerateConfig cfg;
  cfg.num_demos = 5;
  cfg.max_attempts = 2;
  cfg.out_path = dir + "/out.hdf5";
  auto s = Generate(StackSource(), cfg);
  EXPECT_EQ(s.status().code(), absl::StatusCode::kResourceExhausted);
  EXPECT_THAT(s.status().message(), HasSubstr("no output written"));
  EXPECT_TRUE(fs::is_empty(dir)) << "a partial or temporary file was left behind";
}

TEST(AugmentGenerateTest, BadOptionsAreRejectedBeforeAnyWork) {
  const std::string dir = TestDir();
  GenerateConfig cfg;
  cfg.num_demos = 1;
  cfg.out_path = dir + "/out.hdf5";
  cfg.options.max_trans_m = 2.0;
  auto s = Generate(StackSource(), cfg);
  EXPECT_EQ(s.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(s.status().message(), HasSubstr("max translation t = 2 m"));
  EXPECT_TRUE(fs::is_empty(dir));
}

TEST(AugmentGenerateTest, CountOnlyRunsExactlyTheAttempts) {
  GenerateConfig cfg;
  cfg.max_attempts = 2;
  cfg.workers = 2;
  auto s = Generate(StackSource(), cfg);
  ASSERT_TRUE(s.ok()) << s.status();
  EXPECT_EQ(s->attempts, 2);
  EXPECT_LE(s->successes, 2);
  int64_t failed = 0;
  for (const auto& [why, n] : s->failures) failed += n;
  EXPECT_EQ(failed + s->successes, 2);
}

}  // namespace
}  // namespace flare::augment
