// The gRPC half of `flare bench sim`: Step round trips over loopback against in-process steps.
#pragma once

#include <string>

namespace flare::cli {

// Starts flare-sim's service in this process on a loopback port and prints p50/p99 of one Step
// round trip over the stream next to the same step in-process. Returns an exit code.
int RunGrpcStepBench(const std::string& task_id, int steps);

}  // namespace flare::cli
