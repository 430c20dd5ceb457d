// JSON-lines files (one JSON object per line, blank lines skipped), read with every error naming
// the file and line.
#pragma once

#include <functional>
#include <string>

#include "absl/status/status.h"
#include "nlohmann/json.hpp"

namespace flare {

// Calls `visit(object, where)` for each non-blank line, where `where` is "path:line" for the
// visitor's own messages; stops at the first error. NOT_FOUND when the file cannot be opened,
// INVALID_ARGUMENT "path:line: not a JSON object" for a line that is not one, else the visitor's
// status as it is.
absl::Status ForEachJsonLine(const std::string& path,
                             const std::function<absl::Status(const nlohmann::json&, const std::string&)>& visit);

}  // namespace flare
