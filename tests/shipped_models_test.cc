// The model sets kept in the repository (models/) load as they are and do their job on the
// simulator of this checkout: a change to the observation layout, the features or the task that
// breaks a shipped model fails here rather than in a user's evaluation.
#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <algorithm>
#include <array>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <sstream>

#include "absl/strings/match.h"
#include "core/common/paths.h"
#include "core/policy/policy.h"
#include "core/policy/runner.h"
#include "core/sim/env.h"
#include "core/sim/task_spec.h"

namespace flare::policy {
namespace {

std::unique_ptr<Policy> LoadShipped(const std::string& name) {
  auto policy = Policy::Load(ProjectRoot() + "/models/" + name);
  EXPECT_TRUE(policy.ok()) << policy.status();
  return policy.ok() ? *std::move(policy) : nullptr;
}

const AdapterInfo* Find(const std::vector<AdapterInfo>& list, const std::string& id) {
  auto it = std::find_if(list.begin(), list.end(), [&](const AdapterInfo& a) { return a.adapter_id == id; });
  return it == list.end() ? nullptr : &*it;
}

// Successes of a shipped set's adapter on one task over the first four rollout seeds (-1 when it
// cannot run: the failure is reported).
int SuccessesOnFourSeeds(const std::string& set, const std::string& task, const std::string& adapter) {
  auto policy = LoadShipped(set);
  if (policy == nullptr) return -1;
  auto spec = sim::LoadTaskSpec(sim::DefaultTaskConfigDir(), task);
  EXPECT_TRUE(spec.ok()) << spec.status();
  if (!spec.ok()) return -1;
  RolloutOptions o;
  o.adapter_id = adapter;
  o.n = 4;
  o.workers = 2;
  auto report = RunRollouts(policy.get(), *spec, o);
  EXPECT_TRUE(report.ok()) << report.status();
  return report.ok() ? report->successes : -1;
}

// models/vla_lowdim, the default set (README, scripts/run.sh, docker-compose): a task adapter and a
// base adapter for each of the three default tasks and (since session 31) for stack_d1,
// stack_three_d1, coffee_d1 and threading_d0, and the three reset skills the closed loop uses
// (since session 26 the pod's too, at twice the rank; the d1 tasks borrow their d0 variant's).
TEST(ShippedModels, TheDefaultSetHasSevenTasksAdaptersAndThreeResetSkills) {
  auto policy = LoadShipped("vla_lowdim");
  ASSERT_NE(policy, nullptr);
  const auto list = policy->ListAdapters();
  ASSERT_EQ(list.size(), 17u);
  for (const char* id : {"stack_d0", "stack_d0_noperturb", "stack_three_d0", "stack_three_d0_noperturb", "coffee_d0",
                         "coffee_d0_noperturb", "stack_d1", "stack_d1_noperturb", "stack_three_d1",
                         "stack_three_d1_noperturb", "coffee_d1", "coffee_d1_noperturb", "threading_d0",
                         "threading_d0_noperturb"}) {
    const AdapterInfo* a = Find(list, id);
    ASSERT_NE(a, nullptr) << id;
    EXPECT_EQ(a->reset_object, "") << id;
    EXPECT_EQ(a->rank, absl::StartsWith(id, "coffee_d1") ? 32 : 16) << id;  // coffee_d1's at twice the rank
  }
  const AdapterInfo* cube = Find(list, "stack_three_d0_reset_cubeC");
  const AdapterInfo* lid = Find(list, "coffee_d0_reset_coffee_machine_lid");
  const AdapterInfo* pod = Find(list, "coffee_d0_reset_coffee_pod");
  ASSERT_NE(cube, nullptr);
  ASSERT_NE(lid, nullptr);
  ASSERT_NE(pod, nullptr);
  EXPECT_EQ(cube->reset_object, "cubeC");
  EXPECT_EQ(lid->reset_object, "coffee_machine_lid");
  EXPECT_EQ(pod->reset_object, "coffee_pod");
  EXPECT_EQ(pod->rank, 32);
}

// Its stack_d0 retry adapter succeeds about nine times in ten under `flare rollout`
// (docs/results.md); on these four seeds at least three times.
TEST(ShippedModels, TheDefaultSetsStackAdapterStillDoesTheTask) {
  EXPECT_GE(SuccessesOnFourSeeds("vla_lowdim", "stack_d0", "stack_d0"), 3);
}

// The hand's position at each traced step of a one-episode rollout of the default set's stack_d0
// adapter (seed 100000), with the given faults.
std::vector<std::array<double, 3>> TracedHand(const std::string& dir, std::vector<std::pair<int, sim::Fault>> faults) {
  std::vector<std::array<double, 3>> out;
  auto policy = LoadShipped("vla_lowdim");
  auto spec = sim::LoadTaskSpec(sim::DefaultTaskConfigDir(), "stack_d0");
  if (policy == nullptr || !spec.ok()) return out;
  spec->horizon_steps = 12;
  RolloutOptions o;
  o.adapter_id = "stack_d0";
  o.n = 1;
  o.trace_dir = dir;
  o.trace_count = 1;
  o.faults = std::move(faults);
  auto report = RunRollouts(policy.get(), *spec, o);
  EXPECT_TRUE(report.ok()) << report.status();
  std::ifstream in(dir + "/stack_d0_stack_d0_seed100000.csv");
  std::string line;
  std::getline(in, line);
  std::vector<std::string> header;
  std::stringstream hs(line);
  for (std::string c; std::getline(hs, c, ',');) header.push_back(c);
  const size_t col = std::find(header.begin(), header.end(), "robot0_eef_pos_0") - header.begin();
  if (col + 2 >= header.size()) {
    ADD_FAILURE() << "no robot0_eef_pos columns in the trace of " << dir;
    return out;
  }
  while (std::getline(in, line)) {
    std::vector<double> v;
    std::stringstream ls(line);
    for (std::string c; std::getline(ls, c, ',');) v.push_back(std::stod(c));
    if (v.size() != header.size()) {
      ADD_FAILURE() << "a trace row of " << v.size() << " values under " << header.size() << " columns";
      return out;
    }
    out.push_back({v[col], v[col + 1], v[col + 2]});
  }
  return out;
}

double Distance(const std::array<double, 3>& a, const std::array<double, 3>& b) {
  return std::hypot(a[0] - b[0], a[1] - b[1], a[2] - b[2]);
}

// `flare rollout --fault`: a push of 0.1 m at step 5 moves the hand about that far between the
// observations of steps 4 and 5, where the same episode without it moves a few centimetres at most.
TEST(ShippedModels, ARolloutInjectsItsFaultAtItsStep) {
  const std::string dir = ::testing::TempDir() + "/rollout_fault";
  std::filesystem::remove_all(dir);
  sim::Fault push;
  push.kind = sim::FaultKind::kPushArm;
  push.magnitude = 0.1;
  const auto pushed = TracedHand(dir + "/pushed", {{5, push}});
  const auto clean = TracedHand(dir + "/clean", {});
  ASSERT_EQ(pushed.size(), 12u);
  ASSERT_EQ(clean.size(), 12u);
  EXPECT_LT(Distance(clean[4], clean[5]), 0.03);
  EXPECT_GT(Distance(pushed[4], pushed[5]), 0.07);
  EXPECT_EQ(Distance(pushed[3], clean[3]), 0.0);  // nothing differs before the fault
}

// The shipped set's policy and a task's spec, for rollouts of `adapter` (one episode by default).
struct ShippedRollout {
  std::unique_ptr<Policy> policy;
  absl::StatusOr<sim::TaskSpec> spec;
  RolloutOptions options;
};
ShippedRollout ShippedRolloutOf(const std::string& task, const std::string& adapter) {
  ShippedRollout r{LoadShipped("vla_lowdim"), sim::LoadTaskSpec(sim::DefaultTaskConfigDir(), task), {}};
  r.options.adapter_id = adapter;
  r.options.n = 1;
  return r;
}

TEST(ShippedModels, ARolloutRejectsANegativeFaultStepAndAnUnknownObject) {
  auto [policy, spec, o] = ShippedRolloutOf("stack_d0", "stack_d0");
  ASSERT_NE(policy, nullptr);
  ASSERT_TRUE(spec.ok()) << spec.status();
  sim::Fault topple;
  topple.kind = sim::FaultKind::kToppleObject;
  topple.object = "teapot";
  o.faults = {{-1, topple}};
  EXPECT_EQ(RunRollouts(policy.get(), *spec, o).status().code(), absl::StatusCode::kInvalidArgument);
  o.faults = {{0, topple}};
  auto r = RunRollouts(policy.get(), *spec, o);
  EXPECT_EQ(r.status().code(), absl::StatusCode::kNotFound);
  EXPECT_THAT(std::string(r.status().message()), ::testing::HasSubstr("unknown object 'teapot'"));
}

TEST(ShippedModels, ARolloutKicksAHandHeldStillAndRejectsABadKick) {
  auto [policy, spec, o] = ShippedRolloutOf("stack_three_d0", "stack_three_d0");
  ASSERT_NE(policy, nullptr);
  ASSERT_TRUE(spec.ok()) << spec.status();
  o.n = 2;
  o.workers = 2;
  // Held still for 3 steps: the hand pauses that long before every grasp, so each episode is kicked.
  o.stall_kick.still_steps = 3;
  o.stall_kick.max_kicks = 2;
  auto r = RunRollouts(policy.get(), *spec, o);
  ASSERT_TRUE(r.ok()) << r.status();
  for (const EpisodeOutcome& e : r->episodes) EXPECT_EQ(e.stall_kicks, 2) << e.seed;
  o.stall_kick.gripper = 3;
  const absl::Status bad = RunRollouts(policy.get(), *spec, o).status();
  EXPECT_EQ(bad.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(std::string(bad.message()), ::testing::HasSubstr("gripper 3"));
}

// models/vla_lowdim_pod: the backbone pre-trained with the pod reset demos and the objects' tilt
// (docs/reset.md, session 10), its coffee_d0 retry and base adapters and the learned pod reset skill.
TEST(ShippedModels, ThePodSetHasTiltFeaturesTheCoffeeAdaptersAndThePodSkill) {
  auto policy = LoadShipped("vla_lowdim_pod");
  ASSERT_NE(policy, nullptr);
  EXPECT_TRUE(policy->config().object_axes);
  const auto list = policy->ListAdapters();
  ASSERT_EQ(list.size(), 3u);
  const AdapterInfo* task = Find(list, "coffee_d0");
  const AdapterInfo* base = Find(list, "coffee_d0_noperturb");
  const AdapterInfo* pod = Find(list, "coffee_d0_reset_coffee_pod");
  ASSERT_NE(task, nullptr);
  ASSERT_NE(base, nullptr);
  ASSERT_NE(pod, nullptr);
  EXPECT_EQ(task->rank, 16);
  EXPECT_EQ(base->rank, 16);
  EXPECT_EQ(pod->rank, 32);
  EXPECT_EQ(pod->reset_object, "coffee_pod");
}

// The pod skill of a set (the default one and the pod set each have one) infers from a scene with
// the pod knocked over (the topple fault of the robustness runs), and its first action is finite
// and inside the action range.
void ExpectThePodSkillActsOnAToppledPod(const std::string& set) {
  auto policy = LoadShipped(set);
  ASSERT_NE(policy, nullptr);
  auto spec = sim::LoadTaskSpec(sim::DefaultTaskConfigDir(), "coffee_d0");
  ASSERT_TRUE(spec.ok()) << spec.status();
  auto env = sim::Env::Create(*spec);
  ASSERT_TRUE(env.ok()) << env.status();
  ASSERT_TRUE((*env)->Reset(7).ok());
  sim::Fault topple;
  topple.kind = sim::FaultKind::kToppleObject;
  topple.object = "coffee_pod";
  topple.seed = 7;
  ASSERT_TRUE((*env)->InjectFault(topple).ok());
  PolicyRunner runner(policy.get(), "coffee_d0_reset_coffee_pod", "");
  auto a = runner.Act((*env)->Observe(false));
  ASSERT_TRUE(a.ok()) << a.status();
  for (double x : *a) {
    EXPECT_TRUE(std::isfinite(x));
    EXPECT_LE(std::abs(x), 1.0 + 1e-9);
  }
}

TEST(ShippedModels, ThePodSetsPodSkillActsOnAToppledPod) { ExpectThePodSkillActsOnAToppledPod("vla_lowdim_pod"); }

TEST(ShippedModels, TheDefaultSetsPodSkillActsOnAToppledPod) { ExpectThePodSkillActsOnAToppledPod("vla_lowdim"); }

// Its coffee_d0 retry adapter succeeds 71/100 under `flare rollout` (docs/reset.md); on these
// four seeds it succeeds at least twice (3 of 4 when this test was written).
TEST(ShippedModels, ThePodSetsCoffeeAdapterStillDoesTheTask) {
  EXPECT_GE(SuccessesOnFourSeeds("vla_lowdim_pod", "coffee_d0", "coffee_d0"), 2);
}

}  // namespace
}  // namespace flare::policy
