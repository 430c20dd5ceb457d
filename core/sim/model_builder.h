// Generates the MJCF for a task: the project's Panda (from its published DH parameters), the
// table, the two cameras and the task kind's objects. Internal to flare_sim.
#pragma once

#include <string>
#include <string_view>
#include <vector>

#include "absl/status/statusor.h"

#include "core/sim/task_spec.h"

namespace flare::sim {

// Geometry facts about one free object that placement, experts and predicates need.
struct ObjectInfo {
  std::string name;             // body name, also the object's name in observations
  double horizontal_radius_m;   // for placement rejection
  double rest_height_m;         // height of the body frame above the table top when resting upright
  // How the object is observed (Env::Observe), as a camera would see it; its true pose
  // (Env::ObjectPose_W) is unchanged whatever the symmetry.
  //   kEndsAlike   alike end to end (the pod, a plain prism): standing on its top it is observed the
  //                right way up;
  //   kFacesAlike  alike on every face (a cube): lying on another face it is observed as the same
  //                cube resting on its bottom face.
  enum class Symmetry { kNone, kEndsAlike, kFacesAlike };
  Symmetry symmetry = Symmetry::kNone;
};

struct BuiltModel {
  std::string xml;
  std::vector<ObjectInfo> objects;
};

inline constexpr double kTableTop_m = 0.8;
inline constexpr double kRobotBaseX_m = -0.56;
inline constexpr double kRobotBaseZ_m = 0.912;
// Initial joint posture q0 (robosuite's Panda default).
inline constexpr double kPandaQ0_rad[7] = {0.0, 0.19634954, 0.0, -2.61799388, 0.0, 2.94159265, 0.78539816};
inline constexpr double kFingerMaxOpening_m = 0.04;  // per finger

// Coffee machine layout, in the machine's root frame (at the table surface).
inline constexpr double kCoffeeHolderCenter_m[3] = {0.0, 0.1061, 0.174};
inline constexpr double kCoffeeHolderInnerRadius_m = 0.028;
inline constexpr double kCoffeeHolderFloorTop_m = 0.151;
inline constexpr double kCoffeeLidUnderside_m = 0.207;   // when closed
inline constexpr double kCoffeeHingePos_m[3] = {0.0, 0.0605, 0.2165};
inline constexpr double kCoffeePodHalfHeight_m = 0.0231;
inline constexpr double kCoffeePodRadius_m = 0.0243;
// Threading: ring centre in the tripod frame; needle shaft centre in the needle frame.
inline constexpr double kTripodRingCenter_m[3] = {0.0, 0.0, 0.13};
inline constexpr double kNeedleShaftCenter_m[3] = {0.0, 0.08, 0.0};
inline constexpr double kNeedleShaftHalfLength_m = 0.06;

BuiltModel BuildModel(const TaskSpec& spec);

// `xml` (a BuildModel output) with its <size .../> element replaced by `size_xml`, for runs that
// measure or exercise the contact and constraint room; NotFound when `xml` has no <size> element.
absl::StatusOr<std::string> WithSizeElement(std::string xml, std::string_view size_xml);

// The Panda alone on its base, no table or objects: for what depends on the arm only (the home
// grip site, sim::RobotHomeEefPose_W).
std::string RobotOnlyXml();

}  // namespace flare::sim
