#include "core/sim/env.h"

#include "core/common/status_macros.h"

#include <mujoco/mujoco.h>

#include <algorithm>
#include <atomic>
#include <cmath>
#include <cstring>
#include <mutex>
#include <random>
#include <set>
#include <stdexcept>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "core/sim/failure_scene.h"
#include "core/sim/model_builder.h"
#include "core/sim/osc.h"
#include "core/sim/renderer.h"
#include "core/sim/still.h"
#include "core/sim/task_logic.h"

namespace flare::sim {
namespace {

// MuJoCo's default error handler exits the process; a server must not. Errors become
// exceptions caught at this library's edge, warnings are counted.
void ThrowingMujocoError(const char* msg) { throw std::runtime_error(absl::StrCat("MuJoCo error: ", msg)); }
std::atomic<int> g_mujoco_warnings{0};
void CountingMujocoWarning(const char*) { ++g_mujoco_warnings; }
void InstallMujocoHandlers() {
  static std::once_flag once;
  std::call_once(once, [] {
    mju_user_error = ThrowingMujocoError;
    mju_user_warning = CountingMujocoWarning;
  });
}

struct ModelDeleter { void operator()(mjModel* m) const { mj_deleteModel(m); } };
struct DataDeleter { void operator()(mjData* d) const { mj_deleteData(d); } };

// Loads MJCF text through a virtual file system, returning MuJoCo's own message on failure.
absl::StatusOr<mjModel*> LoadXmlString(const std::string& xml) {
  mjVFS vfs;
  mj_defaultVFS(&vfs);
  const char* name = "flare_model.xml";
  if (mj_makeEmptyFileVFS(&vfs, name, static_cast<int>(xml.size())) != 0) {
    return absl::InternalError("MuJoCo VFS: could not allocate the model file");
  }
  const int idx = mj_findFileVFS(&vfs, name);
  std::memcpy(vfs.filedata[idx], xml.data(), xml.size());
  char error[1024] = {0};
  mjModel* m = mj_loadXML(name, &vfs, error, sizeof(error));
  mj_deleteVFS(&vfs);
  if (m == nullptr) return absl::InvalidArgumentError(absl::StrCat("MJCF does not load: ", error));
  return m;
}

}  // namespace

absl::StatusOr<Pose> RobotHomeEefPose_W() {
  static const absl::StatusOr<Pose>* const home = [] {
    InstallMujocoHandlers();
    absl::StatusOr<mjModel*> loaded = LoadXmlString(RobotOnlyXml());
    if (!loaded.ok()) return new absl::StatusOr<Pose>(loaded.status());
    std::unique_ptr<mjModel, ModelDeleter> m(*loaded);
    std::unique_ptr<mjData, DataDeleter> d(mj_makeData(m.get()));
    const int site = mj_name2id(m.get(), mjOBJ_SITE, "grip_site");
    if (site < 0) return new absl::StatusOr<Pose>(absl::InternalError("the arm's model has no grip_site"));
    for (int i = 0; i < 7; ++i) {
      const int j = mj_name2id(m.get(), mjOBJ_JOINT, absl::StrCat("robot0_joint", i + 1).c_str());
      if (j < 0) return new absl::StatusOr<Pose>(absl::InternalError(absl::StrCat("the arm's model has no robot0_joint", i + 1)));
      d->qpos[m->jnt_qposadr[j]] = kPandaQ0_rad[i];
    }
    mj_kinematics(m.get(), d.get());
    return new absl::StatusOr<Pose>(SitePoseOf_W(d.get(), site));
  }();
  return *home;
}

const char* FaultKindName(FaultKind kind) {
  switch (kind) {
    case FaultKind::kDisplaceObject: return "displace_object";
    case FaultKind::kToppleObject: return "topple_object";
    case FaultKind::kDropObject: return "drop_object";
    case FaultKind::kPushArm: return "push_arm";
  }
  return "unknown";
}

namespace {

// A cube's orientation turned by a symmetry of the cube that brings the body axis nearest the
// world's up onto the body's own z axis (a quarter turn for a cube on a side, a half turn about x
// for one on its top): the identity for a cube resting on its bottom face or tilted less than 45
// degrees off it, so a cube that fell on another face is observed as every cube of the policies'
// data was (their raw quaternions put it far outside the data's statistics).
Eigen::Quaterniond CubeRestingOnItsBottom(const Eigen::Quaterniond& q_WB) {
  const Eigen::Matrix3d R = q_WB.toRotationMatrix();
  int up_axis = 2;
  double up = R(2, 2);
  for (int i = 0; i < 3; ++i) {
    for (double sign : {1.0, -1.0}) {
      if (sign * R(2, i) > up) {
        up = sign * R(2, i);
        up_axis = sign > 0 ? i : i + 3;  // 3..5: the axis pointing down
      }
    }
  }
  if (up_axis == 2) return q_WB;
  Eigen::Quaterniond S;  // in the body frame: takes the body z axis to the axis that points up
  if (up_axis == 5) {
    S = Eigen::AngleAxisd(M_PI, Eigen::Vector3d::UnitX());
  } else {
    const Eigen::Vector3d to = (up_axis < 3 ? 1.0 : -1.0) * Eigen::Vector3d::Unit(up_axis % 3);
    S = Eigen::AngleAxisd(M_PI / 2, Eigen::Vector3d::UnitZ().cross(to).normalized());
  }
  return (q_WB * S).normalized();
}

}  // namespace

struct Env::Impl : public SceneQuery {
  TaskSpec spec;
  EnvOptions options;
  BuiltModel built;
  std::unique_ptr<mjModel, ModelDeleter> m;
  std::unique_ptr<mjData, DataDeleter> d;
  std::unique_ptr<OscController> osc;
  mutable std::unique_ptr<Renderer> renderer;

  int site_id = -1;
  std::array<int, 7> arm_dofs{}, arm_qpos{}, arm_act{};
  int finger_qpos[2] = {-1, -1};
  int finger_act[2] = {-1, -1};
  int pad_geom[2] = {-1, -1};
  int lid_qpos = -1;
  int lid_joint = -1;
  std::map<std::string, int> body_of;       // object name -> body id
  std::map<std::string, int> free_qpos_of;  // object name -> qpos address of its free joint
  std::map<std::string, int> free_dof_of;
  std::map<std::string, Pose> initial_pose;
  int step_count = 0;
  int still_steps = 0;  // control steps in a row the grip site moved less than kStillStepTol_m
  int drop_steps_remaining = 0;  // a drop fault holds the gripper open for this many steps
  std::vector<double>* control_log = nullptr;  // benchmark only

  // ---- SceneQuery -----------------------------------------------------------------------
  Pose ObjectPose_W(const std::string& object) const override {
    auto it = body_of.find(object);
    if (it == body_of.end()) return Pose{};
    const int b = it->second;
    Pose X;
    X.p = Eigen::Vector3d(d->xpos[3 * b], d->xpos[3 * b + 1], d->xpos[3 * b + 2]);
    X.q = QuatFromWxyz(d->xquat + 4 * b).normalized();
    return X;
  }
  Pose InitialObjectPose_W(const std::string& object) const override {
    auto it = initial_pose.find(object);
    return it == initial_pose.end() ? Pose{} : it->second;
  }
  int RootBody(int geom) const { return m->body_rootid[m->geom_bodyid[geom]]; }
  bool GeomOnObject(int geom, int body) const { return m->body_rootid[m->geom_bodyid[geom]] == body; }
  // Root bodies each pad touched during the last control step. Stiff pad contacts rest almost
  // exactly on the surface and flicker in and out of MuJoCo's contact list at equilibrium, so a
  // grasp counts a pad that touched the object at any substep of the last step.
  std::set<int> pad_touched[2];
  void RecordPadContacts() {
    for (int i = 0; i < d->ncon; ++i) {
      const mjContact& c = d->contact[i];
      for (int s = 0; s < 2; ++s) {
        if (c.geom1 == pad_geom[s]) pad_touched[s].insert(RootBody(c.geom2));
        if (c.geom2 == pad_geom[s]) pad_touched[s].insert(RootBody(c.geom1));
      }
    }
  }

  bool IsGrasping(const std::string& object) const override {
    auto it = body_of.find(object);
    if (it == body_of.end()) return false;
    if (pad_touched[0].count(it->second) && pad_touched[1].count(it->second)) return true;
    bool touch[2] = {false, false};
    for (int i = 0; i < d->ncon; ++i) {
      const mjContact& c = d->contact[i];
      for (int s = 0; s < 2; ++s) {
        if ((c.geom1 == pad_geom[s] && GeomOnObject(c.geom2, it->second)) ||
            (c.geom2 == pad_geom[s] && GeomOnObject(c.geom1, it->second))) {
          touch[s] = true;
        }
      }
    }
    return touch[0] && touch[1];
  }
  bool InContact(const std::string& a, const std::string& b) const override {
    auto ia = body_of.find(a), ib = body_of.find(b);
    if (ia == body_of.end() || ib == body_of.end()) return false;
    for (int i = 0; i < d->ncon; ++i) {
      const int r1 = RootBody(d->contact[i].geom1), r2 = RootBody(d->contact[i].geom2);
      if ((r1 == ia->second && r2 == ib->second) || (r1 == ib->second && r2 == ia->second)) return true;
    }
    return false;
  }
  double LidAngle_rad() const override { return lid_qpos >= 0 ? d->qpos[lid_qpos] : 0.0; }
  bool AtRest(const std::string& object) const override {
    auto it = free_dof_of.find(object);
    if (it == free_dof_of.end()) return true;  // fixed to the world
    const Eigen::Map<const Eigen::Vector3d> v(d->qvel + it->second), w(d->qvel + it->second + 3);
    return v.norm() < kAtRestSpeed_mps && w.norm() < kAtRestTurn_radps;
  }

  // ---- helpers ------------------------------------------------------------------------
  // Clears the simulation state, then sets the arm to its home pose plus N(0, 0.02 rad) per joint
  // (clamped to the joint ranges) and the fingers fully open. Returns the seed's generator, with the
  // arm's draws taken, for the rest of the scene.
  std::mt19937_64 ResetArmForSeed(uint64_t seed) {
    mj_resetData(m.get(), d.get());
    return SetArmHome(seed);
  }
  // The arm's home joints with the seed's noise, fingers open; the rest of the state untouched.
  std::mt19937_64 SetArmHome(uint64_t seed) {
    std::mt19937_64 rng(seed * 0x9E3779B97F4A7C15ULL + 12345);
    std::normal_distribution<double> noise(0.0, 0.02);
    mjModel* mm = m.get();
    mjData* dd = d.get();
    for (int i = 0; i < 7; ++i) {
      const int j = mm->dof_jntid[arm_dofs[i]];
      dd->qpos[arm_qpos[i]] = std::clamp(kPandaQ0_rad[i] + noise(rng), mm->jnt_range[2 * j], mm->jnt_range[2 * j + 1]);
    }
    for (int k = 0; k < 2; ++k) dd->qpos[finger_qpos[k]] = kFingerMaxOpening_m;
    return rng;
  }

  // Drives the grip site to X_WE_target under the OSC, through the point 8 cm above it, at most
  // 1 cm and 3 degrees per control step (150 steps per leg at most), the gripper commanded closed
  // or open; then holds still for 0.5 s.
  void DriveHandTo(const Pose& X_WE_target, bool gripper_closed) {
    SetGripperCommand(gripper_closed ? 1.0 : -1.0);
    Pose above = X_WE_target;
    above.p.z() += 0.08;
    Pose goal = osc->SitePose_W(d.get());
    for (const Pose& waypoint : {above, X_WE_target}) {
      for (int k = 0; k < 150; ++k) {
        Eigen::Vector3d dp = waypoint.p - goal.p;
        if (dp.norm() > 0.01) dp *= 0.01 / dp.norm();
        goal.p += dp;
        const double angle = AngleBetween(goal.q, waypoint.q);
        goal.q = SlerpShortest(goal.q, waypoint.q, angle > 0.05 ? 0.05 / angle : 1.0);
        osc->SetGoal(goal);
        PhysicsSteps(25);
        if (dp.norm() < 1e-9 && angle < 1e-9) break;
      }
    }
    PhysicsSteps(250);
  }

  // After the state was set by hand: recompute, hold the hand where it is with the fingers open,
  // and let 0.2 s of physics settle the scene.
  absl::Status HoldOpenAndSettle() {
    mj_forward(m.get(), d.get());
    osc->SetGoal(osc->SitePose_W(d.get()));
    drop_steps_remaining = 0;
    SetGripperCommand(-1.0);
    try {
      PhysicsSteps(100);
    } catch (const std::exception& e) {
      return absl::InternalError(e.what());
    }
    return absl::OkStatus();
  }

  void SetGripperCommand(double g) {
    if (drop_steps_remaining > 0) g = -1.0;
    const double target = kFingerMaxOpening_m * (1.0 - std::clamp(g, -1.0, 1.0)) / 2.0;
    for (int s = 0; s < 2; ++s) d->ctrl[finger_act[s]] = target;
  }
  void PhysicsSteps(int n) {
    pad_touched[0].clear();
    pad_touched[1].clear();
    for (int i = 0; i < n; ++i) {
      mj_step1(m.get(), d.get());
      RecordPadContacts();
      osc->ComputeTorques(m.get(), d.get());
      if (control_log) control_log->insert(control_log->end(), d->ctrl, d->ctrl + m->nu);
      mj_step2(m.get(), d.get());
    }
    mj_forward(m.get(), d.get());
  }
  void SetFreePose(const std::string& object, const Pose& X) {
    const int a = free_qpos_of.at(object);
    d->qpos[a] = X.p.x();
    d->qpos[a + 1] = X.p.y();
    d->qpos[a + 2] = X.p.z();
    QuatToWxyz(X.q.normalized(), d->qpos + a + 3);
    const int v = free_dof_of.at(object);
    for (int k = 0; k < 6; ++k) d->qvel[v + k] = 0;
  }
  const ObjectInfo* Info(const std::string& object) const {
    for (const auto& o : built.objects)
      if (o.name == object) return &o;
    return nullptr;
  }
};

Env::Env(std::unique_ptr<Impl> impl) : impl_(std::move(impl)) {}
Env::~Env() = default;

absl::StatusOr<std::unique_ptr<Env>> Env::Create(const TaskSpec& spec, const EnvOptions& options) {
  InstallMujocoHandlers();
  auto impl = std::make_unique<Impl>();
  impl->spec = spec;
  impl->options = options;
  impl->built = BuildModel(spec);
  if (!options.model_xml_override.empty()) impl->built.xml = options.model_xml_override;
  if (options.image_width_px < 1 || options.image_width_px > 512 || options.image_height_px < 1 ||
      options.image_height_px > 512) {
    return absl::InvalidArgumentError(absl::StrCat("image size ", options.image_width_px, " x ",
                                                   options.image_height_px, " is outside 1..512"));
  }
  try {
    auto m = LoadXmlString(impl->built.xml);
    if (!m.ok()) return m.status();
    impl->m.reset(*m);
    impl->d.reset(mj_makeData(impl->m.get()));
  } catch (const std::exception& e) {
    return absl::InvalidArgumentError(e.what());
  }
  const mjModel* mm = impl->m.get();
  auto id = [&](mjtObj type, const std::string& name) { return mj_name2id(mm, type, name.c_str()); };
  impl->site_id = id(mjOBJ_SITE, "grip_site");
  for (int i = 0; i < 7; ++i) {
    const int j = id(mjOBJ_JOINT, absl::StrCat("robot0_joint", i + 1));
    const int a = id(mjOBJ_ACTUATOR, absl::StrCat("robot0_torque", i + 1));
    if (j < 0 || a < 0) {
      return absl::InvalidArgumentError(absl::StrCat("model has no robot0_joint", i + 1, " or its motor"));
    }
    impl->arm_dofs[i] = mm->jnt_dofadr[j];
    impl->arm_qpos[i] = mm->jnt_qposadr[j];
    impl->arm_act[i] = a;
  }
  const char* sides[2] = {"left", "right"};
  for (int s = 0; s < 2; ++s) {
    const int j = id(mjOBJ_JOINT, absl::StrCat("robot0_finger_joint_", sides[s]));
    impl->finger_act[s] = id(mjOBJ_ACTUATOR, absl::StrCat("robot0_gripper_", sides[s]));
    impl->pad_geom[s] = id(mjOBJ_GEOM, absl::StrCat("robot0_pad_", sides[s]));
    if (j < 0 || impl->finger_act[s] < 0 || impl->pad_geom[s] < 0) {
      return absl::InvalidArgumentError("model lacks the gripper's finger joints, actuators or pads");
    }
    impl->finger_qpos[s] = mm->jnt_qposadr[j];
  }
  if (impl->site_id < 0) return absl::InvalidArgumentError("model has no grip_site");
  for (const auto& o : impl->built.objects) {
    const int b = id(mjOBJ_BODY, o.name);
    const int j = id(mjOBJ_JOINT, o.name + "_joint");
    if (b < 0 || j < 0) return absl::InvalidArgumentError(absl::StrCat("model lacks object body/joint '", o.name, "'"));
    impl->body_of[o.name] = b;
    impl->free_qpos_of[o.name] = mm->jnt_qposadr[j];
    impl->free_dof_of[o.name] = mm->jnt_dofadr[j];
  }
  for (const auto& p : spec.placement) {
    if (!impl->body_of.count(p.object)) {
      return absl::InvalidArgumentError(absl::StrCat(spec.source_path, ": placement names object '", p.object,
                                                     "', which the ", TaskKindName(spec.kind), " model lacks"));
    }
  }
  const int lid = id(mjOBJ_JOINT, "coffee_lid_hinge");
  impl->lid_qpos = lid >= 0 ? mm->jnt_qposadr[lid] : -1;
  impl->lid_joint = lid;
  for (size_t i = 0; i < spec.failure_assets.size(); ++i) {
    const FailureAsset& a = spec.failure_assets[i];
    for (const auto& o : a.objects) {
      if (!impl->body_of.count(o.name)) {
        return absl::InvalidArgumentError(absl::StrCat("failure asset ", i, " (", a.skill, "): member '", o.name,
                                                       "' is not an object of task ", spec.id));
      }
    }
    for (const auto& [joint, q] : a.joints_rad) {
      if (joint != "coffee_lid_hinge" || lid < 0) {
        return absl::InvalidArgumentError(absl::StrCat("failure asset ", i, " (", a.skill, "): unknown joint '", joint,
                                                       "' (only coffee_lid_hinge, on coffee tasks)"));
      }
    }
  }
  impl->osc = std::make_unique<OscController>(mm, impl->site_id, impl->arm_dofs, impl->arm_qpos, impl->arm_act,
                                              kPandaQ0_rad);
  // Checked once here, so that HomeEefPose_W can read it unchecked.
  if (absl::StatusOr<Pose> home = RobotHomeEefPose_W(); !home.ok()) return home.status();
  auto env = std::unique_ptr<Env>(new Env(std::move(impl)));
  if (auto s = env->Reset(0); !s.ok()) return s;
  return env;
}

namespace {
// A reset skill's object is restored (its condition, without the hand's return): the object's own
// condition (task_logic's ResetSkillSuccess) and, for a skill whose scenes keep its own object in
// the task's range, that object back within kTaskRangeMargin_m of the range: the task's policy
// learned to pick it only there. (The lid's anchor is the machine, which stays.)
bool ResetObjectRestored(const TaskSpec& spec, const SceneQuery& scene) {
  const ResetSkill* skill = FindResetSkill(spec, spec.reset_skill);
  if (skill != nullptr && skill->group_placement == "task_range" && skill->error_group[0] == skill->object) {
    for (const PlacementRange& r : spec.placement) {
      if (r.object == skill->error_group[0] && !InTaskRange(r, scene.ObjectPose_W(r.object).p)) return false;
    }
  }
  return flare::sim::ResetSkillSuccess(spec.kind, spec.reset_skill, scene);
}
}  // namespace

absl::Status Env::Reset(uint64_t seed) {
  Impl& s = *impl_;
  if (!s.spec.reset_skill.empty()) {
    if (s.spec.failure_assets.empty()) {
      return absl::FailedPreconditionError(absl::StrCat("reset skill ", s.spec.reset_skill, " of task ", s.spec.id,
                                                        " has no failure assets to build scenes from"));
    }
    std::mt19937_64 rng(seed * 0xA24BAED4963EE407ULL + 99);
    const ResetSkill* skill = FindResetSkill(s.spec, s.spec.reset_skill);
    // The skill's predicates hold and its condition does not.
    auto a_failure = [&] {
      const auto preds = OodPredicates();
      bool failing = skill == nullptr || skill->ood_predicates.empty();
      for (const auto& p : skill ? skill->ood_predicates : std::vector<std::string>{})
        failing = failing || (preds.count(p) && preds.at(p));
      // The object's condition alone: a restored object is no failure wherever the hand is.
      return failing && !ResetObjectRestored(s.spec, s);
    };
    for (int draw = 0; draw < 20; ++draw) {
      const FailureAsset& asset = s.spec.failure_assets[rng() % s.spec.failure_assets.size()];
      auto layout = SampleFailureLayout(s.spec, s.built.objects, asset, rng);
      if (!layout.ok()) return layout.status();
      RETURN_IF_ERROR(ResetToLayout(seed, *layout));
      // A group that rested on the robot (say) collapses here: let it, and keep only scenes that
      // are still failures after 1 s, i.e. the skill's predicates hold and its condition does not.
      try {
        s.PhysicsSteps(500);
      } catch (const std::exception& e) {
        return absl::InternalError(e.what());
      }
      s.d->time = 0;
      for (const auto& o : s.built.objects) s.initial_pose[o.name] = s.ObjectPose_W(o.name);
      if (!a_failure()) continue;
      if (!asset.hand || skill == nullptr ||
          std::uniform_real_distribution<double>(0.0, 1.0)(rng) >= skill->hand_start_prob) {
        return absl::OkStatus();
      }
      // Start with the hand where the failure left it, relative to the group, as in the loop;
      // a scene the hand disturbed out of failing is drawn again.
      try {
        s.DriveHandTo(Compose(GroupFrame_W(s.ObjectPose_W(asset.anchor)), asset.hand->X_GE),
                      asset.hand->gripper_closed);
      } catch (const std::exception& e) {
        return absl::InternalError(e.what());
      }
      s.d->time = 0;
      for (const auto& o : s.built.objects) s.initial_pose[o.name] = s.ObjectPose_W(o.name);
      if (a_failure()) return absl::OkStatus();
    }
    return absl::FailedPreconditionError(absl::StrCat("the failure assets of ", s.spec.reset_skill, " (task ", s.spec.id,
                                                      ") settle into scenes that are no failure of the skill (20 draws)"));
  }
  mjModel* m = s.m.get();
  mjData* d = s.d.get();
  std::mt19937_64 rng = s.ResetArmForSeed(seed);
  if (s.lid_qpos >= 0) d->qpos[s.lid_qpos] = 2.0 * M_PI / 3.0;

  // Objects: uniform x, y, yaw in their ranges; reject overlaps of horizontal radii.
  std::vector<std::pair<Eigen::Vector2d, double>> placed;
  for (const auto& pr : s.spec.placement) {
    const ObjectInfo* info = s.Info(pr.object);
    std::uniform_real_distribution<double> ux(pr.x_min_m, pr.x_max_m), uy(pr.y_min_m, pr.y_max_m),
        uyaw(pr.yaw_min_rad, pr.yaw_max_rad);
    bool ok = false;
    Eigen::Vector2d xy;
    double yaw = 0;
    for (int attempt = 0; attempt < 5000 && !ok; ++attempt) {
      xy = Eigen::Vector2d(ux(rng), uy(rng));
      yaw = uyaw(rng);
      ok = true;
      for (const auto& [other, r] : placed) {
        if ((xy - other).norm() <= r + info->horizontal_radius_m) {
          ok = false;
          break;
        }
      }
    }
    if (!ok) {
      return absl::FailedPreconditionError(absl::StrCat("task ", s.spec.id, ": could not place '", pr.object,
                                                        "' without overlap in 5000 tries (seed ", seed, ")"));
    }
    placed.push_back({xy, info->horizontal_radius_m});
    Pose X;
    X.p = Eigen::Vector3d(xy.x(), xy.y(), kTableTop_m + info->rest_height_m + 0.002);
    X.q = QuatFromYaw(yaw);
    s.SetFreePose(pr.object, X);
  }
  mj_forward(m, d);
  s.osc->SetGoal(s.osc->SitePose_W(d));
  s.drop_steps_remaining = 0;
  s.SetGripperCommand(-1.0);
  // Let objects settle onto the table while the arm holds its pose.
  s.PhysicsSteps(100);
  d->time = 0;
  s.step_count = 0;
  s.still_steps = 0;
  s.initial_pose.clear();
  for (const auto& o : s.built.objects) s.initial_pose[o.name] = s.ObjectPose_W(o.name);
  return absl::OkStatus();
}

absl::Status Env::ResetToLayout(uint64_t seed, const SceneLayout& layout) {
  Impl& s = *impl_;
  mjModel* m = s.m.get();
  mjData* d = s.d.get();
  for (const auto& [name, X] : layout.X_WO) {
    if (!s.body_of.count(name)) return absl::InvalidArgumentError(absl::StrCat("layout names unknown object '", name, "'"));
    if (!X.p.allFinite() || !X.q.coeffs().allFinite() || X.q.norm() < 0.5) {
      return absl::InvalidArgumentError(absl::StrCat("layout pose of '", name, "' is not a finite pose"));
    }
  }
  for (const auto& o : s.built.objects) {
    if (!layout.X_WO.count(o.name)) return absl::InvalidArgumentError(absl::StrCat("layout lacks object '", o.name, "'"));
  }
  for (const auto& [joint, q] : layout.joints_rad) {
    if (joint != "coffee_lid_hinge" || s.lid_qpos < 0) {
      return absl::InvalidArgumentError(absl::StrCat("layout names unknown joint '", joint, "'"));
    }
    if (!std::isfinite(q)) return absl::InvalidArgumentError(absl::StrCat("layout joint '", joint, "' is not finite"));
  }
  std::mt19937_64 rng = s.ResetArmForSeed(seed);
  if (s.lid_qpos >= 0) {
    auto it = layout.joints_rad.find("coffee_lid_hinge");
    d->qpos[s.lid_qpos] = it != layout.joints_rad.end() ? std::clamp(it->second, 0.0, 2.0 * M_PI / 3.0) : 2.0 * M_PI / 3.0;
  }
  for (const auto& [name, X] : layout.X_WO) s.SetFreePose(name, X);
  RETURN_IF_ERROR(s.HoldOpenAndSettle());
  d->time = 0;
  s.step_count = 0;
  s.still_steps = 0;
  s.initial_pose.clear();
  for (const auto& o : s.built.objects) s.initial_pose[o.name] = s.ObjectPose_W(o.name);
  return absl::OkStatus();
}

absl::StatusOr<StepResult> Env::Step(const Action& action) {
  Impl& s = *impl_;
  for (int i = 0; i < 7; ++i) {
    if (!std::isfinite(action[i])) {
      return absl::InvalidArgumentError(absl::StrCat("action[", i, "] is ", std::isnan(action[i]) ? "NaN" : "infinite"));
    }
    if (std::abs(action[i]) > 1.0 + 1e-6) {
      return absl::InvalidArgumentError(absl::StrFormat("action[%d] = %g is outside [-1, 1]", i, action[i]));
    }
  }
  const Pose X_WE = s.osc->SitePose_W(s.d.get());
  Pose goal;
  goal.p = X_WE.p + kActionPosScale_m * Eigen::Vector3d(action[0], action[1], action[2]);
  goal.q = (QuatFromRotationVector(kActionRotScale_rad * Eigen::Vector3d(action[3], action[4], action[5])) * X_WE.q)
               .normalized();
  s.osc->SetGoal(goal);
  s.SetGripperCommand(action[6]);
  try {
    s.PhysicsSteps(kPhysicsStepsPerControl);
  } catch (const std::exception& e) {
    return absl::InternalError(e.what());
  }
  if (s.drop_steps_remaining > 0) --s.drop_steps_remaining;
  ++s.step_count;
  s.still_steps = NextStillSteps(s.still_steps, (s.osc->SitePose_W(s.d.get()).p - X_WE.p).norm());
  StepResult r;
  r.success = Success();
  r.reward = r.success ? 1.0 : 0.0;
  r.done = r.success || s.step_count >= s.spec.horizon_steps;
  r.target_pose_W = goal;
  return r;
}

Observation Env::Observe(bool with_images) const {
  const Impl& s = *impl_;
  const mjData* d = s.d.get();
  Observation o;
  o.time_s = d->time;
  o.step = s.step_count;
  const Pose X_WE = s.osc->SitePose_W(d);
  auto xyzw = [](const Eigen::Quaterniond& q) { return std::vector<double>{q.x(), q.y(), q.z(), q.w()}; };
  o.low_dim["robot0_eef_pos"] = {X_WE.p.x(), X_WE.p.y(), X_WE.p.z()};
  o.low_dim["robot0_eef_quat"] = xyzw(X_WE.q);
  o.low_dim["robot0_gripper_qpos"] = {d->qpos[s.finger_qpos[0]], -d->qpos[s.finger_qpos[1]]};
  o.low_dim[kStillStepsKey] = {static_cast<double>(s.still_steps)};
  std::vector<double> q(7), qd(7);
  for (int i = 0; i < 7; ++i) {
    q[i] = d->qpos[s.arm_qpos[i]];
    qd[i] = d->qvel[s.arm_dofs[i]];
  }
  o.low_dim["robot0_joint_pos"] = q;
  o.low_dim["robot0_joint_vel"] = qd;
  std::vector<double> all;
  for (const auto& obj : s.built.objects) {
    Pose X = s.ObjectPose_W(obj.name);
    // An object alike end to end, within 25 degrees of standing on its top, is reported turned over
    // about its own x axis: a pod the pod reset stood on its top looks to the task's policy as every
    // pod of its data did (its raw quaternion was far outside their statistics). Lying or tilted
    // less, as the pod reset turns it, it is reported as it is.
    const bool on_its_top = (X.q * Eigen::Vector3d::UnitZ()).z() < -std::cos(25 * M_PI / 180);
    if (obj.symmetry == ObjectInfo::Symmetry::kEndsAlike && on_its_top) {
      X.q = (X.q * Eigen::Quaterniond(Eigen::AngleAxisd(M_PI, Eigen::Vector3d::UnitX()))).normalized();
    }
    if (obj.symmetry == ObjectInfo::Symmetry::kFacesAlike) X.q = CubeRestingOnItsBottom(X.q);
    o.low_dim[obj.name + "_pos"] = {X.p.x(), X.p.y(), X.p.z()};
    o.low_dim[obj.name + "_quat"] = xyzw(X.q);
    all.insert(all.end(), {X.p.x(), X.p.y(), X.p.z(), X.q.x(), X.q.y(), X.q.z(), X.q.w()});
  }
  if (s.lid_qpos >= 0) {
    // The coffee lid: its front edge (the centre of the side away from the hinge, 8.8 cm out) and
    // its orientation, under their own keys. Not in "object": the shipped backbone's statistics
    // for a third object slot are the level stack cubes' (the tilted lid's quaternion lands at up to
    // 37 standard deviations), and a lid there took the coffee_d0 retry
    // adapter from 75/100 to 10/100 (docs/reset.md); a backbone trained with the lid observed
    // would take it in.
    const int lid_body = s.m->jnt_bodyid[s.lid_joint];
    const Eigen::Map<const Eigen::Matrix<double, 3, 3, Eigen::RowMajor>> R(d->xmat + 9 * lid_body);
    const Eigen::Vector3d p = Eigen::Map<const Eigen::Vector3d>(d->xpos + 3 * lid_body) + R * Eigen::Vector3d(0, 0.088, 0);
    const Eigen::Quaterniond q(d->xquat[4 * lid_body], d->xquat[4 * lid_body + 1], d->xquat[4 * lid_body + 2],
                               d->xquat[4 * lid_body + 3]);
    o.low_dim["coffee_lid_pos"] = {p.x(), p.y(), p.z()};
    o.low_dim["coffee_lid_quat"] = xyzw(q);
  }
  o.low_dim["object"] = all;
  if (with_images) {
    for (const char* cam : {"agentview", "robot0_eye_in_hand"}) {
      auto img = Render(cam, s.options.image_width_px, s.options.image_height_px);
      if (img.ok()) o.images[std::string(cam) + "_image"] = std::move(*img);
    }
  }
  return o;
}

absl::StatusOr<Image> Env::Render(const std::string& camera, int width_px, int height_px) const {
  const Impl& s = *impl_;
  const int cam = mj_name2id(s.m.get(), mjOBJ_CAMERA, camera.c_str());
  if (cam < 0) return absl::NotFoundError(absl::StrCat("unknown camera '", camera, "' (agentview, robot0_eye_in_hand)"));
  if (!s.renderer) {
    auto r = Renderer::Create(s.m.get());
    if (!r.ok()) return r.status();
    s.renderer = std::move(*r);
  }
  return s.renderer->Render(s.m.get(), s.d.get(), cam, width_px, height_px);
}

int Env::StateSize() const {
  const mjModel* m = impl_->m.get();
  return 1 + m->nq + m->nv + m->na + m->nv + m->nu + 2;
}

std::vector<double> Env::GetState() const {
  const mjModel* m = impl_->m.get();
  const mjData* d = impl_->d.get();
  std::vector<double> st;
  st.reserve(StateSize());
  st.push_back(d->time);
  st.insert(st.end(), d->qpos, d->qpos + m->nq);
  st.insert(st.end(), d->qvel, d->qvel + m->nv);
  st.insert(st.end(), d->act, d->act + m->na);
  st.insert(st.end(), d->qacc_warmstart, d->qacc_warmstart + m->nv);
  st.insert(st.end(), d->ctrl, d->ctrl + m->nu);
  st.push_back(impl_->step_count);
  st.push_back(impl_->drop_steps_remaining);
  return st;
}

absl::Status Env::SetState(const std::vector<double>& st) {
  Impl& s = *impl_;
  const mjModel* m = s.m.get();
  mjData* d = s.d.get();
  if (static_cast<int>(st.size()) != StateSize()) {
    return absl::InvalidArgumentError(absl::StrCat("state has ", st.size(), " values, expected ", StateSize(),
                                                   " for task ", s.spec.id,
                                                   " ([time, qpos, qvel, act, qacc_warmstart, ctrl, step, drop])"));
  }
  for (size_t i = 0; i < st.size(); ++i) {
    if (!std::isfinite(st[i])) return absl::InvalidArgumentError(absl::StrCat("state[", i, "] is not finite"));
  }
  size_t k = 0;
  d->time = st[k++];
  for (int i = 0; i < m->nq; ++i) d->qpos[i] = st[k++];
  for (int i = 0; i < m->nv; ++i) d->qvel[i] = st[k++];
  for (int i = 0; i < m->na; ++i) d->act[i] = st[k++];
  for (int i = 0; i < m->nv; ++i) d->qacc_warmstart[i] = st[k++];
  for (int i = 0; i < m->nu; ++i) d->ctrl[i] = st[k++];
  s.step_count = static_cast<int>(st[k++]);
  s.drop_steps_remaining = static_cast<int>(st[k++]);
  s.still_steps = 0;  // not in the state: a restored state starts its count afresh
  s.pad_touched[0].clear();
  s.pad_touched[1].clear();
  // mj_forward overwrites qacc_warmstart; restore it so the next step starts the solver exactly
  // where the original trajectory did (bit-exact continuation).
  std::vector<double> warmstart(d->qacc_warmstart, d->qacc_warmstart + m->nv);
  mj_forward(m, d);
  std::copy(warmstart.begin(), warmstart.end(), d->qacc_warmstart);
  return absl::OkStatus();
}

std::vector<double> Env::GetFlatState() const {
  const mjModel* m = impl_->m.get();
  const mjData* d = impl_->d.get();
  std::vector<double> st;
  st.push_back(d->time);
  st.insert(st.end(), d->qpos, d->qpos + m->nq);
  st.insert(st.end(), d->qvel, d->qvel + m->nv);
  return st;
}

absl::Status Env::SetFlatState(const std::vector<double>& flat) {
  const mjModel* m = impl_->m.get();
  mjData* d = impl_->d.get();
  if (static_cast<int>(flat.size()) != 1 + m->nq + m->nv) {
    return absl::InvalidArgumentError(absl::StrCat("flat state has ", flat.size(), " values, expected ",
                                                   1 + m->nq + m->nv, " ([time, qpos, qvel])"));
  }
  d->time = flat[0];
  std::copy(flat.begin() + 1, flat.begin() + 1 + m->nq, d->qpos);
  std::copy(flat.begin() + 1 + m->nq, flat.end(), d->qvel);
  std::fill(d->qacc_warmstart, d->qacc_warmstart + m->nv, 0.0);
  mj_forward(m, d);
  impl_->still_steps = 0;
  return absl::OkStatus();
}

absl::Status Env::HomeArm(uint64_t seed) {
  Impl& s = *impl_;
  mjModel* m = s.m.get();
  mjData* d = s.d.get();
  s.SetArmHome(seed);
  for (int i = 0; i < 7; ++i) d->qvel[s.arm_dofs[i]] = 0;
  for (int j = 0; j < m->njnt; ++j) {
    if (m->jnt_qposadr[j] == s.finger_qpos[0] || m->jnt_qposadr[j] == s.finger_qpos[1]) d->qvel[m->jnt_dofadr[j]] = 0;
  }
  std::fill(d->qacc_warmstart, d->qacc_warmstart + m->nv, 0.0);
  RETURN_IF_ERROR(s.HoldOpenAndSettle());
  s.still_steps = 0;
  return absl::OkStatus();
}

absl::Status Env::InjectFault(const Fault& fault) {
  Impl& s = *impl_;
  std::mt19937_64 rng(fault.seed ^ 0xF1A2E5ULL);
  std::uniform_real_distribution<double> u(0.0, 2 * M_PI);
  auto need_object = [&]() -> absl::Status {
    if (!s.body_of.count(fault.object)) {
      std::string names;
      for (const auto& o : s.built.objects) names += (names.empty() ? "" : ", ") + o.name;
      return absl::NotFoundError(absl::StrCat("unknown object '", fault.object, "' (task ", s.spec.id, " has ", names, ")"));
    }
    return absl::OkStatus();
  };
  if (!std::isfinite(fault.magnitude) || fault.magnitude < 0 || fault.magnitude > 1.0) {
    return absl::InvalidArgumentError(absl::StrCat("fault magnitude ", fault.magnitude, " is outside [0, 1]"));
  }
  switch (fault.kind) {
    case FaultKind::kDisplaceObject: {
      if (auto st = need_object(); !st.ok()) return st;
      Pose X = s.ObjectPose_W(fault.object);
      const double th = u(rng);
      X.p.x() = std::clamp(X.p.x() + fault.magnitude * std::cos(th), -0.35, 0.35);
      X.p.y() = std::clamp(X.p.y() + fault.magnitude * std::sin(th), -0.35, 0.35);
      X.p.z() += 0.005;
      s.SetFreePose(fault.object, X);
      break;
    }
    case FaultKind::kToppleObject: {
      if (auto st = need_object(); !st.ok()) return st;
      Pose X = s.ObjectPose_W(fault.object);
      const double th = u(rng);
      const Eigen::Vector3d axis(std::cos(th), std::sin(th), 0.0);
      X.q = (Eigen::Quaterniond(Eigen::AngleAxisd(M_PI / 2, axis)) * X.q).normalized();
      X.p.z() += 0.04;
      s.SetFreePose(fault.object, X);
      break;
    }
    case FaultKind::kDropObject:
      s.drop_steps_remaining = 10;
      break;
    case FaultKind::kPushArm: {
      // Shift the arm's joints so the grip site moves about `magnitude` metres in a random direction.
      const double th = u(rng);
      const Eigen::Vector3d dx(fault.magnitude * std::cos(th), fault.magnitude * std::sin(th), 0.3 * fault.magnitude);
      Eigen::Matrix<double, 3, Eigen::Dynamic, Eigen::RowMajor> jacp(3, s.m->nv);
      mj_jacSite(s.m.get(), s.d.get(), jacp.data(), nullptr, s.site_id);
      Eigen::Matrix<double, 3, 7> J;
      for (int i = 0; i < 7; ++i) J.col(i) = jacp.col(s.arm_dofs[i]);
      const Eigen::Matrix<double, 7, 1> dq = J.transpose() * (J * J.transpose() + 1e-4 * Eigen::Matrix3d::Identity()).ldlt().solve(dx);
      for (int i = 0; i < 7; ++i) {
        const int j = s.m->dof_jntid[s.arm_dofs[i]];
        double& qi = s.d->qpos[s.arm_qpos[i]];
        qi = std::clamp(qi + dq(i), s.m->jnt_range[2 * j], s.m->jnt_range[2 * j + 1]);
        s.d->qvel[s.arm_dofs[i]] = 0;
      }
      break;
    }
  }
  mj_forward(s.m.get(), s.d.get());
  return absl::OkStatus();
}

bool Env::Success() const {
  return impl_->spec.reset_skill.empty() ? TaskSuccess(impl_->spec.kind, *impl_) : ResetSkillSuccess();
}
bool Env::ResetSkillSuccess() const {
  if (impl_->spec.reset_skill.empty()) return false;
  const ResetSkill* skill = FindResetSkill(impl_->spec, impl_->spec.reset_skill);
  if (skill != nullptr && skill->hand_home_tol_m > 0 && !HandAtHome(EefPose_W(), HomeEefPose_W(), skill->hand_home_tol_m)) {
    return false;
  }
  return ResetObjectRestored(impl_->spec, *impl_);
}
std::map<std::string, int> Env::SubtaskSignals() const {
  if (!impl_->spec.reset_skill.empty()) return ResetSkillSubtaskSignals(impl_->spec, *impl_);
  return TaskSubtaskSignals(impl_->spec.kind, *impl_);
}
double Env::HorizontalRadius_m(const std::string& object) const {
  const ObjectInfo* info = impl_->Info(object);
  return info ? info->horizontal_radius_m : 0.0;
}
double Env::RestHeight_m(const std::string& object) const {
  const ObjectInfo* info = impl_->Info(object);
  return info ? info->rest_height_m : 0.0;
}
std::map<std::string, bool> Env::OodPredicates() const {
  return TaskOodPredicates(impl_->spec.kind, *impl_, impl_->spec.placement);
}
Pose Env::EefPose_W() const { return impl_->osc->SitePose_W(impl_->d.get()); }
Pose Env::HomeEefPose_W() const { return *RobotHomeEefPose_W(); }

int Env::PhysicsOverflows() const {
  const mjData* d = impl_->d.get();
  return d->warning[mjWARN_CONTACTFULL].number + d->warning[mjWARN_CNSTRFULL].number;
}
Pose Env::ObjectPose_W(const std::string& object) const { return impl_->ObjectPose_W(object); }
std::vector<std::string> Env::ObjectNames() const {
  std::vector<std::string> names;
  for (const auto& o : impl_->built.objects) names.push_back(o.name);
  return names;
}
double Env::GripperOpening_m() const {
  return impl_->d->qpos[impl_->finger_qpos[0]] + impl_->d->qpos[impl_->finger_qpos[1]];
}
bool Env::IsGrasping(const std::string& object) const { return impl_->IsGrasping(object); }
bool Env::InContact(const std::string& a, const std::string& b) const { return impl_->InContact(a, b); }
std::vector<std::string> Env::LooseMovingObjects() const {
  std::vector<std::string> out;
  for (const std::string& o : ObjectNames()) {
    if (!impl_->AtRest(o) && !impl_->IsGrasping(o)) out.push_back(o);
  }
  return out;
}
double Env::LidAngle_rad() const { return impl_->LidAngle_rad(); }
const TaskSpec& Env::spec() const { return impl_->spec; }
const std::string& Env::model_xml() const { return impl_->built.xml; }
int Env::step_count() const { return impl_->step_count; }
double Env::time_s() const { return impl_->d->time; }
int Env::nq() const { return impl_->m->nq; }
int Env::nv() const { return impl_->m->nv; }

void Env::SetControlLog(std::vector<double>* log) { impl_->control_log = log; }

void Env::ReplayPhysicsOnly(const std::vector<double>& control_log) {
  mjModel* m = impl_->m.get();
  mjData* d = impl_->d.get();
  const size_t nu = m->nu;
  for (size_t k = 0; k + nu <= control_log.size(); k += nu) {
    std::copy(control_log.begin() + k, control_log.begin() + k + nu, d->ctrl);
    mj_step(m, d);
  }
}

absl::StatusOr<int> SettleWithArmHeld(Env& env, int max_steps) {
  const std::vector<std::string> names = env.ObjectNames();
  int steps = 0;
  for (; steps < max_steps; ++steps) {
    std::vector<Pose> before;
    for (const auto& name : names) before.push_back(env.ObjectPose_W(name));
    ASSIGN_OR_RETURN(StepResult r, env.Step({0, 0, 0, 0, 0, 0, -1}));
    (void)r;
    bool still = true;
    for (size_t k = 0; k < names.size() && still; ++k) {
      const Pose X = env.ObjectPose_W(names[k]);
      still = (X.p - before[k].p).norm() < 5e-4 && AngleBetween(X.q, before[k].q) < 5e-3;
    }
    if (still) break;
  }
  return steps;
}

}  // namespace flare::sim
