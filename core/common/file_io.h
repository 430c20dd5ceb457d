// Files written so that a reader never sees half of one: the bytes go to a temporary name beside
// the target, unique to this process and call, and are renamed over it.
#pragma once

#include <string>

#include "absl/status/status.h"

namespace flare {

// PERMISSION_DENIED when the temporary file cannot be created, DATA_LOSS when writing it fails,
// INTERNAL when the rename fails; the temporary file is removed on every error.
absl::Status WriteFileAtomically(const std::string& path, const std::string& bytes);

}  // namespace flare
