#include "core/common/paths.h"

#include <cstdlib>

namespace flare {

std::string ProjectRoot() {
  if (const char* env = std::getenv("FLARE_ROOT"); env != nullptr && *env != '\0') return env;
  return FLARE_SOURCE_DIR;
}

}  // namespace flare
