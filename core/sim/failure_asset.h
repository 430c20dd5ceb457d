// FLARE's "semantic failure asset" (reset pipeline stage 3): the objects of one failure's error
// group and their poses relative to each other, cut out of the simulator state at the failure
// timestep. Stage 4 places the whole group, relative poses kept, into new scenes.
//
// The group's frame G: origin on the table top (z = 0.8 m) under the anchor object's centre, yaw
// of the anchor's body x axis projected on the table. Member poses are stored as X_GO, so a new
// placement is one planar move of G (x, y, yaw) and every member keeps its height above the table
// and its tilt relative to gravity (a toppled pod stays toppled).
//
// JSON form (one file per asset; "flare_failure_asset" is the format's version):
//   {"flare_failure_asset": 1, "task_id": "coffee_d0", "skill": "coffee_pod", "anchor": "coffee_pod",
//    "objects": [{"name": "coffee_pod", "p_GO_m": [x, y, z], "q_GO_wxyz": [w, x, y, z]}, ...],
//    "joints": {"coffee_lid_hinge": 0.3},            (optional: internal joints of group members)
//    "hand": {"p_GE_m": [x, y, z], "q_GE_wxyz": [w, x, y, z], "gripper_closed": true},
//                                  (optional: where the failure left the hand, in G; reset scenes
//                                   may start with the hand there, as the closed loop does)
//    "at_failure": {"p_WG_m": [x, y, z], "q_WG_wxyz": [w, x, y, z]},
//                                  (optional: where G stood in the world at the failure, for the
//                                   record; stage 4 draws new poses without it, docs/reset.md)
//    "source": {...free-form provenance: episode, step, fault...}}
#pragma once

#include <map>
#include <optional>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "core/common/pose.h"

namespace flare::sim {

struct FailureAssetObject {
  std::string name;  // body name of a free object of the task's model
  Pose X_GO;         // its pose in the group frame G
};

struct FailureAssetHand {
  Pose X_GE;                    // the grip site in the group frame G
  bool gripper_closed = false;  // the fingers closed (on nothing or on a member) at the failure
};

struct FailureAsset {
  std::string task_id;
  std::string skill;   // the reset skill's object name (TaskSpec::reset_skills[].object)
  std::string anchor;  // the member that defines G; objects[0] has this name
  std::vector<FailureAssetObject> objects;
  std::map<std::string, double> joints_rad;  // e.g. the coffee lid's hinge when the machine is a member
  std::optional<FailureAssetHand> hand;       // absent in assets from before it was recorded
  std::optional<Pose> X_WG_failure;           // G in the world at the failure; absent in older assets
  std::string source_json = "{}";            // provenance, kept verbatim (a JSON object)
};

// The group frame of an anchor pose: on the table top under it, yawed like its x axis (its y axis
// when x points nearly straight up or down).
Pose GroupFrame_W(const Pose& X_W_anchor);

std::string FailureAssetToJson(const FailureAsset& asset);
// Parses and validates an asset. INVALID_ARGUMENT naming `source` and the field: not JSON, wrong
// version, missing/empty task_id, skill or anchor, no objects, objects[0] not the anchor, a
// duplicate member, a position that is not 3 finite numbers, a quaternion that is not 4 finite
// numbers of norm near 1, a joint value that is not finite, a hand that is not an object with a
// position within 1 m of G, a unit quaternion and a boolean gripper_closed, an at_failure that is
// not an object with a position on the table top (z 0.8 m, |x| and |y| within 1 m) and a unit
// quaternion.
absl::StatusOr<FailureAsset> ParseFailureAsset(const std::string& json_text, const std::string& source);
absl::StatusOr<FailureAsset> ReadFailureAssetFile(const std::string& path);
// All *.json assets in `dir` (sorted by name) whose task and skill match (empty matches any).
// NOT_FOUND when the directory is missing; a file that fails to parse is an error.
absl::StatusOr<std::vector<FailureAsset>> ReadFailureAssetDir(const std::string& dir, const std::string& task_id,
                                                              const std::string& skill);

}  // namespace flare::sim
