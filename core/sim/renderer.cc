#include "core/sim/renderer.h"

#include <GL/osmesa.h>

#include <cstring>
#include <mutex>
#include <vector>

#include "absl/strings/str_cat.h"

namespace flare::sim {

struct Renderer::Impl {
  OSMesaContext ctx = nullptr;
  std::vector<unsigned char> default_buffer;  // OSMesa needs a bound buffer; drawing goes to MuJoCo's FBO
  mjvScene scene;
  mjvCamera camera;
  mjvOption option;
  mjrContext context;
  bool made = false;

  ~Impl() {
    if (made) {
      if (ctx) OSMesaMakeCurrent(ctx, default_buffer.data(), GL_UNSIGNED_BYTE, 4, 4);
      mjr_freeContext(&context);
      mjv_freeScene(&scene);
    }
    if (ctx) OSMesaDestroyContext(ctx);
  }
};

Renderer::Renderer(std::unique_ptr<Impl> impl) : impl_(std::move(impl)) {}
Renderer::~Renderer() = default;

absl::StatusOr<std::unique_ptr<Renderer>> Renderer::Create(const mjModel* m) {
  auto impl = std::make_unique<Impl>();
  impl->ctx = OSMesaCreateContextExt(OSMESA_RGBA, 24, 8, 0, nullptr);
  if (impl->ctx == nullptr) return absl::UnavailableError("OSMesa: could not create a rendering context");
  impl->default_buffer.resize(4 * 4 * 4);
  if (!OSMesaMakeCurrent(impl->ctx, impl->default_buffer.data(), GL_UNSIGNED_BYTE, 4, 4)) {
    return absl::UnavailableError("OSMesa: could not make the context current");
  }
  mjv_defaultScene(&impl->scene);
  mjv_defaultCamera(&impl->camera);
  mjv_defaultOption(&impl->option);
  mjr_defaultContext(&impl->context);
  mjv_makeScene(m, &impl->scene, 2000);
  mjr_makeContext(m, &impl->context, mjFONTSCALE_100);
  impl->made = true;
  mjr_setBuffer(mjFB_OFFSCREEN, &impl->context);
  if (impl->context.currentBuffer != mjFB_OFFSCREEN) {
    return absl::UnavailableError("MuJoCo: offscreen framebuffer is not available in this GL context");
  }
  return std::unique_ptr<Renderer>(new Renderer(std::move(impl)));
}

int Renderer::max_width_px() const { return impl_->context.offWidth; }
int Renderer::max_height_px() const { return impl_->context.offHeight; }

absl::StatusOr<Image> Renderer::Render(const mjModel* m, mjData* d, int camera_id, int width_px, int height_px) {
  if (width_px < 1 || height_px < 1 || width_px > max_width_px() || height_px > max_height_px()) {
    return absl::InvalidArgumentError(absl::StrCat("image size ", width_px, " x ", height_px, " is outside 1 x 1 .. ",
                                                   max_width_px(), " x ", max_height_px()));
  }
  if (!OSMesaMakeCurrent(impl_->ctx, impl_->default_buffer.data(), GL_UNSIGNED_BYTE, 4, 4)) {
    return absl::UnavailableError("OSMesa: could not make the context current");
  }
  mjr_setBuffer(mjFB_OFFSCREEN, &impl_->context);
  impl_->camera.type = mjCAMERA_FIXED;
  impl_->camera.fixedcamid = camera_id;
  mjv_updateScene(m, d, &impl_->option, nullptr, &impl_->camera, mjCAT_ALL, &impl_->scene);
  const mjrRect viewport{0, 0, width_px, height_px};
  mjr_render(viewport, &impl_->scene, &impl_->context);
  Image out;
  out.width_px = width_px;
  out.height_px = height_px;
  out.rgb.resize(static_cast<size_t>(width_px) * height_px * 3);
  std::vector<unsigned char> flipped(out.rgb.size());
  mjr_readPixels(flipped.data(), nullptr, viewport, &impl_->context);
  // OpenGL returns the bottom row first.
  const size_t row = static_cast<size_t>(width_px) * 3;
  for (int y = 0; y < height_px; ++y) {
    std::memcpy(out.rgb.data() + y * row, flipped.data() + (height_px - 1 - y) * row, row);
  }
  return out;
}

}  // namespace flare::sim
