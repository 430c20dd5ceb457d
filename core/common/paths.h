#pragma once
// Where the project's own files (configs/, models/) live at run time.
#include <string>

namespace flare {

// The source checkout this binary was built from, or $FLARE_ROOT when set (an installed image).
// Only paths.cc sees the build-time path, so the compile commands of every other file stay the
// same across checkouts and ccache can share them.
std::string ProjectRoot();

}  // namespace flare
