// Scripted expert plan for Threading.
#include <algorithm>
#include <cmath>

#include "core/sim/expert_plan.h"
#include "core/sim/model_builder.h"
#include "core/sim/task_logic.h"

namespace flare::sim {

std::vector<Phase> ThreadingPlan(const Style& st) { return {}; }

}  // namespace flare::sim
