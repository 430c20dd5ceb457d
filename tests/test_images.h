// Images for tests.
#pragma once

#include <cstdint>

#include "core/sim/types.h"

namespace flare::testing {

// A width x height image of one colour.
inline sim::Image SolidImage(int width_px, int height_px, uint8_t r, uint8_t g, uint8_t b) {
  sim::Image image;
  image.width_px = width_px;
  image.height_px = height_px;
  for (int i = 0; i < width_px * height_px; ++i) image.rgb.insert(image.rgb.end(), {r, g, b});
  return image;
}

}  // namespace flare::testing
