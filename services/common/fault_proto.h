// The one mapping between the simulator's fault kinds and the wire's, each way.
#pragma once

#include "absl/status/statusor.h"
#include "core/sim/types.h"
#include "flare/v1/sim.pb.h"

namespace flare::services {

// INVALID_ARGUMENT naming the kind for FAULT_KIND_UNSPECIFIED or a value this build does not know.
absl::StatusOr<sim::FaultKind> FaultKindFromProto(v1::FaultKind kind);
v1::FaultKind FaultKindToProto(sim::FaultKind kind);

}  // namespace flare::services
