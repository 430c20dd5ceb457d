#include "core/sim/failure_scene.h"

#include <algorithm>
#include <cmath>
#include <map>

#include "absl/strings/str_cat.h"
#include "core/sim/task_logic.h"

namespace flare::sim {
namespace {

const ObjectInfo* Find(const std::vector<ObjectInfo>& objects, const std::string& name) {
  for (const auto& o : objects)
    if (o.name == name) return &o;
  return nullptr;
}

bool Overlaps(const Eigen::Vector3d& a, double ra, const Eigen::Vector3d& b, double rb) {
  return std::hypot(a.x() - b.x(), a.y() - b.y()) <= ra + rb;
}

}  // namespace

bool GroupPlacementValid(const std::vector<ObjectInfo>& objects, const FailureAsset& asset, const SceneLayout& layout) {
  std::map<std::string, bool> member;
  for (const auto& m : asset.objects) member[m.name] = true;
  for (const auto& m : asset.objects) {
    const ObjectInfo* info = Find(objects, m.name);
    auto it = layout.X_WO.find(m.name);
    if (info == nullptr || it == layout.X_WO.end()) return false;
    const Eigen::Vector3d& p = it->second.p;
    const double edge = 0.4 - info->horizontal_radius_m;
    if (std::abs(p.x()) > edge || std::abs(p.y()) > edge || !InReach_W(p)) return false;
    for (const auto& [other, X] : layout.X_WO) {
      if (member.count(other)) continue;
      const ObjectInfo* oi = Find(objects, other);
      if (oi && Overlaps(p, info->horizontal_radius_m, X.p, oi->horizontal_radius_m)) return false;
    }
  }
  return true;
}

absl::StatusOr<SceneLayout> SampleFailureLayout(const TaskSpec& spec, const std::vector<ObjectInfo>& objects,
                                                const FailureAsset& asset, std::mt19937_64& rng) {
  std::map<std::string, bool> member;
  for (const auto& m : asset.objects) {
    if (Find(objects, m.name) == nullptr) {
      return absl::InvalidArgumentError(absl::StrCat("failure asset member '", m.name, "' is not an object of task ", spec.id));
    }
    member[m.name] = true;
  }
  double x_range[2] = {kGroupX_m[0], kGroupX_m[1]}, y_range[2] = {kGroupY_m[0], kGroupY_m[1]},
         yaw_range[2] = {0.0, 2 * M_PI};
  // A skill with "task_range" placement (the coffee machine's lid, the coffee pod) is re-placed
  // within the task's own range for its anchor.
  const ResetSkill* skill = FindResetSkill(spec, asset.skill);
  const PlacementRange* misplaced_from = nullptr;  // set: the anchor goes outside this range
  if (skill != nullptr && skill->group_placement == "task_range") {
    bool upright_own_object = false;
    for (const auto& m : asset.objects) {
      if (m.name == asset.anchor && asset.anchor == skill->object) {
        upright_own_object = AxisTiltFromVertical_rad(m.X_GO) < 15 * M_PI / 180;
      }
    }
    for (const auto& pr : spec.placement) {
      if (pr.object != asset.anchor) continue;
      if (upright_own_object) {
        misplaced_from = &pr;
        x_range[0] = std::max(x_range[0], pr.x_min_m - kMisplacedReach_m);
        x_range[1] = std::min(x_range[1], pr.x_max_m + kMisplacedReach_m);
        y_range[0] = std::max(y_range[0], pr.y_min_m - kMisplacedReach_m);
        y_range[1] = std::min(y_range[1], pr.y_max_m + kMisplacedReach_m);
        continue;
      }
      x_range[0] = pr.x_min_m, x_range[1] = pr.x_max_m;
      y_range[0] = pr.y_min_m, y_range[1] = pr.y_max_m;
      yaw_range[0] = pr.yaw_min_rad, yaw_range[1] = pr.yaw_max_rad;
    }
  }
  std::uniform_real_distribution<double> ux(x_range[0], x_range[1]), uy(y_range[0], y_range[1]),
      uyaw(yaw_range[0], yaw_range[1]);
  std::string obstacle = "the table edge or the reach limit";
  for (int g = 0; g < kGroupTries; ++g) {
    SceneLayout layout;
    Pose X_WG;
    X_WG.p = Eigen::Vector3d(ux(rng), uy(rng), kTableTop_m);
    X_WG.q = QuatFromYaw(uyaw(rng));
    if (misplaced_from != nullptr && InTaskRange(*misplaced_from, X_WG.p)) {
      obstacle = "the task's range (a standing object is re-placed outside it)";
      continue;
    }
    for (const auto& m : asset.objects) layout.X_WO[m.name] = Compose(X_WG, m.X_GO);
    layout.joints_rad = asset.joints_rad;
    if (!GroupPlacementValid(objects, asset, layout)) continue;
    // The rest of the scene, with the task's ranges, clear of the group and of each other.
    bool ok = true;
    for (const auto& pr : spec.placement) {
      if (member.count(pr.object)) continue;
      const ObjectInfo* info = Find(objects, pr.object);
      std::uniform_real_distribution<double> px(pr.x_min_m, pr.x_max_m), py(pr.y_min_m, pr.y_max_m),
          pyaw(pr.yaw_min_rad, pr.yaw_max_rad);
      bool placed = false;
      for (int t = 0; t < kObjectTries && !placed; ++t) {
        Pose X;
        X.p = Eigen::Vector3d(px(rng), py(rng), kTableTop_m + info->rest_height_m + 0.002);
        X.q = QuatFromYaw(pyaw(rng));
        placed = true;
        for (const auto& [other, Xo] : layout.X_WO) {
          if (Overlaps(X.p, info->horizontal_radius_m, Xo.p, Find(objects, other)->horizontal_radius_m)) {
            placed = false;
            break;
          }
        }
        if (placed) layout.X_WO[pr.object] = X;
      }
      if (!placed) {
        obstacle = absl::StrCat("'", pr.object, "' in its placement range");
        ok = false;
        break;
      }
    }
    if (ok) return layout;
  }
  return absl::FailedPreconditionError(absl::StrCat("no valid placement of the ", asset.skill, " failure asset of task ",
                                                    spec.id, " in ", kGroupTries, " tries (blocked by ", obstacle, ")"));
}

absl::StatusOr<FailureAsset> ExtractFailureAsset(const Env& env, const std::string& skill,
                                                 const std::vector<std::string>& group, const std::string& source_json) {
  if (group.empty()) return absl::InvalidArgumentError("the error group is empty");
  const std::vector<std::string> names = env.ObjectNames();
  for (const auto& g : group) {
    if (std::find(names.begin(), names.end(), g) == names.end()) {
      return absl::InvalidArgumentError(absl::StrCat("error group member '", g, "' is not an object of task ", env.spec().id));
    }
    if (env.IsGrasping(g)) {
      return absl::FailedPreconditionError(absl::StrCat("error group member '", g, "' is in the gripper"));
    }
  }
  const Pose X_WA = env.ObjectPose_W(group[0]);
  if (X_WA.p.z() > kTableTop_m + 0.25 || X_WA.p.z() < kTableTop_m - 0.05 || std::abs(X_WA.p.x()) > 0.4 ||
      std::abs(X_WA.p.y()) > 0.4) {
    return absl::FailedPreconditionError(absl::StrCat("anchor '", group[0], "' at (", X_WA.p.x(), ", ", X_WA.p.y(), ", ",
                                                      X_WA.p.z(), ") is not resting on the table"));
  }
  FailureAsset a;
  a.task_id = env.spec().id;
  a.skill = skill;
  a.anchor = group[0];
  a.X_WG_failure = GroupFrame_W(X_WA);
  const Pose X_GW = Inverse(*a.X_WG_failure);
  for (const auto& g : group) {
    if (std::any_of(a.objects.begin(), a.objects.end(), [&](const FailureAssetObject& o) { return o.name == g; })) continue;
    a.objects.push_back({g, Compose(X_GW, env.ObjectPose_W(g))});
  }
  if (std::find(group.begin(), group.end(), "coffee_machine") != group.end()) {
    a.joints_rad["coffee_lid_hinge"] = env.LidAngle_rad();
  }
  a.source_json = source_json;
  return a;
}

}  // namespace flare::sim
