// Headless offscreen rendering of a MuJoCo model through OSMesa (default) or EGL (-DFLARE_GL=egl).
// Internal to flare_sim.
#pragma once

#include <mujoco/mujoco.h>

#include <memory>
#include <string>

#include "absl/status/statusor.h"
#include "core/sim/types.h"

namespace flare::sim {

class Renderer {
 public:
  // Creates a GL context and MuJoCo's GPU-side resources for `m`.
  static absl::StatusOr<std::unique_ptr<Renderer>> Create(const mjModel* m);
  ~Renderer();
  Renderer(const Renderer&) = delete;
  Renderer& operator=(const Renderer&) = delete;

  // Renders camera `camera_id` at the given size; makes the context current on the calling thread.
  absl::StatusOr<Image> Render(const mjModel* m, mjData* d, int camera_id, int width_px, int height_px);

  // "OSMesa" or "EGL", as built.
  static const char* BackendName();

  int max_width_px() const;
  int max_height_px() const;

 private:
  struct Impl;
  explicit Renderer(std::unique_ptr<Impl> impl);
  std::unique_ptr<Impl> impl_;
};

}  // namespace flare::sim
