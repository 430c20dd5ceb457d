#include "services/common/fault_proto.h"

#include "absl/strings/str_cat.h"

namespace flare::services {

absl::StatusOr<sim::FaultKind> FaultKindFromProto(v1::FaultKind kind) {
  switch (kind) {
    case v1::FAULT_KIND_DISPLACE: return sim::FaultKind::kDisplaceObject;
    case v1::FAULT_KIND_TOPPLE: return sim::FaultKind::kToppleObject;
    case v1::FAULT_KIND_DROP: return sim::FaultKind::kDropObject;
    case v1::FAULT_KIND_PUSH_ARM: return sim::FaultKind::kPushArm;
    default:
      return absl::InvalidArgumentError(absl::StrCat("fault kind ", static_cast<int>(kind), " (",
                                                     v1::FaultKind_Name(kind), ") is not a fault to inject"));
  }
}

v1::FaultKind FaultKindToProto(sim::FaultKind kind) {
  switch (kind) {
    case sim::FaultKind::kDisplaceObject: return v1::FAULT_KIND_DISPLACE;
    case sim::FaultKind::kToppleObject: return v1::FAULT_KIND_TOPPLE;
    case sim::FaultKind::kDropObject: return v1::FAULT_KIND_DROP;
    case sim::FaultKind::kPushArm: return v1::FAULT_KIND_PUSH_ARM;
  }
  return v1::FAULT_KIND_UNSPECIFIED;
}

}  // namespace flare::services
