// The one mapping between core statuses (absl::Status) and wire statuses (grpc::Status), each way.
// Codes share their numeric values in both libraries; the mapping is still spelled out so that a
// code one side does not know becomes UNKNOWN instead of an out-of-range value.
#pragma once

#include <grpcpp/support/status.h>

#include "absl/status/status.h"

namespace flare::services {

// Same code, same message (the caller's mistake is quoted to the caller unchanged).
grpc::Status ToGrpcStatus(const absl::Status& status);
// Same code, same message; the error details payload is dropped.
absl::Status FromGrpcStatus(const grpc::Status& status);

}  // namespace flare::services
