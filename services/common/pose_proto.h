// The one mapping between core poses and the wire's (positions in metres, quaternions w, x, y, z).
#pragma once

#include "core/sim/types.h"
#include "flare/v1/common.pb.h"

namespace flare::services {

void PoseToProto(const Pose& pose, v1::Pose* proto);
Pose PoseFromProto(const v1::Pose& proto);

}  // namespace flare::services
