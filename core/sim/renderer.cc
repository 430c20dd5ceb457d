#include "core/sim/renderer.h"

// The GL context comes from OSMesa (CPU, the default) or from EGL (a GPU, or Mesa's surfaceless
// platform): chosen at build time with -DFLARE_GL=egl, because MuJoCo's GL loader takes its function
// pointers from whichever of libOSMesa/libEGL the process has loaded, so one binary holds one of them.
#ifdef FLARE_GL_EGL
#include <EGL/egl.h>
#include <EGL/eglext.h>
#else
#include <GL/osmesa.h>
#endif

#include <cstring>
#include <vector>

#include "absl/strings/str_cat.h"

namespace flare::sim {
namespace {

#ifdef FLARE_GL_EGL
// A surfaceless EGL context on the first EGL device (NVIDIA, or Mesa's llvmpipe), else on the
// default display.
class GlContext {
 public:
  absl::Status Create() {
    // One display per process, initialised once and never terminated: eglTerminate is not
    // reference-counted, so one renderer terminating it would break every other one.
    static const EGLDisplay shared_display = [] {
      EGLDisplay d = EGL_NO_DISPLAY;
      auto query_devices = reinterpret_cast<PFNEGLQUERYDEVICESEXTPROC>(eglGetProcAddress("eglQueryDevicesEXT"));
      auto get_platform_display =
          reinterpret_cast<PFNEGLGETPLATFORMDISPLAYEXTPROC>(eglGetProcAddress("eglGetPlatformDisplayEXT"));
      if (query_devices != nullptr && get_platform_display != nullptr) {
        EGLDeviceEXT devices[8];
        EGLint count = 0;
        if (query_devices(8, devices, &count) && count > 0) {
          d = get_platform_display(EGL_PLATFORM_DEVICE_EXT, devices[0], nullptr);
        }
      }
      if (d == EGL_NO_DISPLAY) d = eglGetDisplay(EGL_DEFAULT_DISPLAY);
      EGLint major = 0, minor = 0;
      if (d != EGL_NO_DISPLAY && !eglInitialize(d, &major, &minor)) d = EGL_NO_DISPLAY;
      return d;
    }();
    display_ = shared_display;
    if (display_ == EGL_NO_DISPLAY) return absl::UnavailableError("EGL: no display or device could be initialised");
    const EGLint config_attribs[] = {EGL_RED_SIZE,   8, EGL_GREEN_SIZE,      8, EGL_BLUE_SIZE, 8,
                                     EGL_ALPHA_SIZE, 8, EGL_DEPTH_SIZE,      24, EGL_STENCIL_SIZE, 8,
                                     EGL_SURFACE_TYPE, EGL_PBUFFER_BIT, EGL_RENDERABLE_TYPE, EGL_OPENGL_BIT, EGL_NONE};
    EGLConfig config;
    EGLint num_configs = 0;
    if (!eglChooseConfig(display_, config_attribs, &config, 1, &num_configs) || num_configs < 1) {
      return absl::UnavailableError("EGL: no RGBA8/depth24 OpenGL config");
    }
    if (!eglBindAPI(EGL_OPENGL_API)) return absl::UnavailableError("EGL: the OpenGL API is not available");
    context_ = eglCreateContext(display_, config, EGL_NO_CONTEXT, nullptr);
    if (context_ == EGL_NO_CONTEXT) {
      return absl::UnavailableError(absl::StrCat("EGL: eglCreateContext failed (error 0x", absl::Hex(eglGetError()), ")"));
    }
    return MakeCurrent();
  }
  absl::Status MakeCurrent() {
    if (!eglMakeCurrent(display_, EGL_NO_SURFACE, EGL_NO_SURFACE, context_)) {
      return absl::UnavailableError("EGL: could not make the context current (surfaceless)");
    }
    return absl::OkStatus();
  }
  void Release() { eglMakeCurrent(display_, EGL_NO_SURFACE, EGL_NO_SURFACE, EGL_NO_CONTEXT); }
  ~GlContext() {
    if (display_ != EGL_NO_DISPLAY && context_ != EGL_NO_CONTEXT) eglDestroyContext(display_, context_);
  }
  static const char* Name() { return "EGL"; }

 private:
  EGLDisplay display_ = EGL_NO_DISPLAY;
  EGLContext context_ = EGL_NO_CONTEXT;
};
#else
class GlContext {
 public:
  absl::Status Create() {
    ctx_ = OSMesaCreateContextExt(OSMESA_RGBA, 24, 8, 0, nullptr);
    if (ctx_ == nullptr) return absl::UnavailableError("OSMesa: could not create a rendering context");
    buffer_.resize(4 * 4 * 4);
    return MakeCurrent();
  }
  // OSMesa needs a bound buffer; drawing goes to MuJoCo's offscreen framebuffer.
  absl::Status MakeCurrent() {
    if (!OSMesaMakeCurrent(ctx_, buffer_.data(), GL_UNSIGNED_BYTE, 4, 4)) {
      return absl::UnavailableError("OSMesa: could not make the context current");
    }
    return absl::OkStatus();
  }
  // Leaves no context current on the calling thread.
  void Release() { OSMesaMakeCurrent(nullptr, nullptr, 0, 0, 0); }
  ~GlContext() {
    if (ctx_) OSMesaDestroyContext(ctx_);
  }
  static const char* Name() { return "OSMesa"; }

 private:
  OSMesaContext ctx_ = nullptr;
  std::vector<unsigned char> buffer_;
};
#endif

}  // namespace

// One renderer's GL state. Between calls no context is current on any thread.
struct Renderer::Impl {
  GlContext gl;
  mjvScene scene;
  mjvCamera camera;
  mjvOption option;
  mjrContext context;
  bool made = false;

  ~Impl() {
    if (made) {
      (void)gl.MakeCurrent();
      mjr_freeContext(&context);
      mjv_freeScene(&scene);
      gl.Release();
    }
  }
};

Renderer::Renderer(std::unique_ptr<Impl> impl) : impl_(std::move(impl)) {}
Renderer::~Renderer() = default;

const char* Renderer::BackendName() { return GlContext::Name(); }

absl::StatusOr<std::unique_ptr<Renderer>> Renderer::Create(const mjModel* m) {
  auto impl = std::make_unique<Impl>();
  if (absl::Status s = impl->gl.Create(); !s.ok()) return s;
  mjv_defaultScene(&impl->scene);
  mjv_defaultCamera(&impl->camera);
  mjv_defaultOption(&impl->option);
  mjr_defaultContext(&impl->context);
  mjv_makeScene(m, &impl->scene, 2000);
  mjr_makeContext(m, &impl->context, mjFONTSCALE_100);
  impl->made = true;
  mjr_setBuffer(mjFB_OFFSCREEN, &impl->context);
  if (impl->context.currentBuffer != mjFB_OFFSCREEN) {
    return absl::UnavailableError(
        absl::StrCat("MuJoCo: offscreen framebuffer is not available in this ", GlContext::Name(), " context"));
  }
  impl->gl.Release();
  return std::unique_ptr<Renderer>(new Renderer(std::move(impl)));
}

int Renderer::max_width_px() const { return impl_->context.offWidth; }
int Renderer::max_height_px() const { return impl_->context.offHeight; }

absl::StatusOr<Image> Renderer::Render(const mjModel* m, mjData* d, int camera_id, int width_px, int height_px) {
  if (width_px < 1 || height_px < 1 || width_px > max_width_px() || height_px > max_height_px()) {
    return absl::InvalidArgumentError(absl::StrCat("image size ", width_px, " x ", height_px, " is outside 1 x 1 .. ",
                                                   max_width_px(), " x ", max_height_px()));
  }
  if (absl::Status s = impl_->gl.MakeCurrent(); !s.ok()) return s;
  // A context left current on this thread would dangle once its renderer is destroyed elsewhere
  // (flare-sim closes sessions on any gRPC thread), and the thread's next MakeCurrent would touch it.
  struct ReleaseOnExit {
    GlContext& gl;
    ~ReleaseOnExit() { gl.Release(); }
  } release{impl_->gl};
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
