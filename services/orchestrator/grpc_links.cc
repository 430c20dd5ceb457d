#include "services/orchestrator/grpc_links.h"

#include <grpcpp/grpcpp.h>

#include <chrono>
#include <condition_variable>
#include <mutex>

#include "absl/strings/str_cat.h"
#include "flare/v1/arbiter.grpc.pb.h"
#include "flare/v1/policy.grpc.pb.h"
#include "flare/v1/sim.grpc.pb.h"
#include "services/common/fault_proto.h"
#include "services/common/pose_proto.h"
#include "services/common/status_map.h"

namespace flare::orch {
namespace {

using services::FromGrpcStatus;
using services::PoseFromProto;
using services::PoseToProto;

std::chrono::system_clock::time_point After(double s) {
  return std::chrono::system_clock::now() + std::chrono::microseconds(static_cast<int64_t>(s * 1e6));
}

absl::StatusOr<std::shared_ptr<grpc::Channel>> Dial(const std::string& address, const std::string& what,
                                                    const GrpcLinkOptions& o) {
  std::shared_ptr<grpc::Channel> ch = services::MakeChannel(address, o.security, 64 << 20);
  if (!ch->WaitForConnected(After(o.connect_timeout_s))) {
    return absl::UnavailableError(absl::StrCat(what, " at ", address, " is unreachable (no connection within ",
                                               o.connect_timeout_s, " s",
                                               o.security.tls ? "; TLS: check that it serves TLS with a certificate "
                                                                "--tls_ca trusts, for --tls_server_name"
                                                              : "",
                                               ")"));
  }
  return ch;
}

absl::Status WithContext(const absl::Status& s, const std::string& what) {
  if (s.ok()) return s;
  return absl::Status(s.code(), absl::StrCat(what, ": ", s.message()));
}

sim::Image ImageFromProto(const v1::Image& p) {
  sim::Image img;
  img.width_px = p.width_px();
  img.height_px = p.height_px();
  img.rgb.assign(p.rgb().begin(), p.rgb().end());
  return img;
}

void ObservationFromProto(const v1::Observation& p, sim::Observation* o) {
  o->time_s = p.time_s();
  o->step = p.step();
  o->low_dim.clear();
  for (const auto& [k, v] : p.low_dim()) o->low_dim[k].assign(v.values().begin(), v.values().end());
  o->images.clear();
  for (const v1::NamedImage& named : p.images()) o->images[named.name()] = ImageFromProto(named.image());
}

class GrpcSim : public SimLink {
 public:
  GrpcSim(std::string address, std::shared_ptr<grpc::Channel> ch, GrpcLinkOptions o)
      : address_(std::move(address)), stub_(v1::SimService::NewStub(ch)), opts_(o) {}
  ~GrpcSim() override { Close(); }

  absl::StatusOr<sim::Observation> Reset(const std::string& task_id, uint64_t seed) override {
    if (task_id != task_id_ || session_.empty()) {
      Close();
      v1::CreateSessionRequest req;
      req.set_task_id(task_id);
      const int px = opts_.observation_image_px > 0 ? opts_.observation_image_px : opts_.image_px;
      req.set_image_width_px(px);
      req.set_image_height_px(px);
      req.set_render_images(opts_.observation_image_px > 0);
      v1::CreateSessionResponse resp;
      grpc::ClientContext ctx;
      ctx.set_deadline(After(opts_.create_session_deadline_s));
      if (auto s = FromGrpcStatus(stub_->CreateSession(&ctx, req, &resp)); !s.ok()) {
        return WithContext(s, absl::StrCat("sim ", address_, " CreateSession"));
      }
      session_ = resp.session_id();
      task_id_ = task_id;
    }
    v1::ResetRequest req;
    req.set_session_id(session_);
    req.set_seed(seed);
    v1::ResetResponse resp;
    grpc::ClientContext ctx;
    ctx.set_deadline(After(opts_.unary_deadline_s));
    if (auto s = FromGrpcStatus(stub_->Reset(&ctx, req, &resp)); !s.ok()) {
      session_.clear();  // a restarted server forgets sessions: make a new one next time
      return WithContext(s, absl::StrCat("sim ", address_, " Reset"));
    }
    sim::Observation obs;
    ObservationFromProto(resp.observation(), &obs);
    return obs;
  }

  absl::StatusOr<SimStepOut> Step(const sim::Action& action) override {
    if (session_.empty()) return absl::FailedPreconditionError("Step before Reset");
    if (stream_ == nullptr) {
      stream_ctx_ = std::make_unique<grpc::ClientContext>();
      stream_ctx_->set_deadline(After(opts_.stream_deadline_s));
      stream_ = stub_->Step(stream_ctx_.get());
    }
    v1::StepRequest req;
    req.set_session_id(session_);
    for (double a : action) req.mutable_action()->add_values(a);
    v1::StepResponse resp;
    if (!stream_->Write(req) || !stream_->Read(&resp)) {
      grpc::Status st = stream_->Finish();
      stream_.reset();
      stream_ctx_.reset();
      absl::Status s = FromGrpcStatus(st);
      if (s.ok()) s = absl::UnavailableError("the Step stream closed");
      if (s.code() == absl::StatusCode::kNotFound || s.code() == absl::StatusCode::kUnavailable) session_.clear();
      return WithContext(s, absl::StrCat("sim ", address_, " Step"));
    }
    SimStepOut out;
    ObservationFromProto(resp.observation(), &out.observation);
    out.success = resp.success();
    return out;
  }

  absl::Status InjectFault(const sim::Fault& fault) override {
    v1::InjectFaultRequest req;
    req.set_session_id(session_);
    req.set_kind(services::FaultKindToProto(fault.kind));
    req.set_object(fault.object);
    req.set_magnitude(fault.magnitude);
    req.set_seed(fault.seed);
    v1::InjectFaultResponse resp;
    grpc::ClientContext ctx;
    ctx.set_deadline(After(opts_.unary_deadline_s));
    return WithContext(FromGrpcStatus(stub_->InjectFault(&ctx, req, &resp)), absl::StrCat("sim ", address_, " InjectFault"));
  }

  absl::StatusOr<MonitorFrame> Frame(bool with_images) override {
    v1::GetPrivilegedStateRequest req;
    req.set_session_id(session_);
    v1::GetPrivilegedStateResponse resp;
    grpc::ClientContext ctx;
    ctx.set_deadline(After(opts_.unary_deadline_s));
    if (auto s = FromGrpcStatus(stub_->GetPrivilegedState(&ctx, req, &resp)); !s.ok()) {
      return WithContext(s, absl::StrCat("sim ", address_, " GetPrivilegedState"));
    }
    MonitorFrame f;
    f.step = resp.state().step();
    for (const auto& [k, v] : resp.state().ood_predicates()) f.ood_predicates[k] = v;
    for (const auto& [k, v] : resp.state().object_poses_world()) f.object_poses_W[k] = PoseFromProto(v);
    f.grasped_objects.assign(resp.state().grasped_objects().begin(), resp.state().grasped_objects().end());
    if (resp.state().has_eef_pose_world()) f.eef_pose_W = PoseFromProto(resp.state().eef_pose_world());
    if (with_images) {
      for (const char* cam : {"agentview", "robot0_eye_in_hand"}) {
        absl::StatusOr<sim::Image> img = Render(cam, opts_.image_px, opts_.image_px);
        if (!img.ok()) return img.status();
        f.images[cam] = std::move(*img);
      }
    }
    return f;
  }

  absl::StatusOr<sim::Image> Render(const std::string& camera, int w, int h) override {
    v1::RenderRequest req;
    req.set_session_id(session_);
    req.set_camera(camera);
    req.set_width_px(w);
    req.set_height_px(h);
    v1::RenderResponse resp;
    grpc::ClientContext ctx;
    ctx.set_deadline(After(opts_.unary_deadline_s));
    if (auto s = FromGrpcStatus(stub_->Render(&ctx, req, &resp)); !s.ok()) {
      return WithContext(s, absl::StrCat("sim ", address_, " Render"));
    }
    return ImageFromProto(resp.image());
  }

  std::string Name() const override { return address_; }

 private:
  void Close() {
    if (stream_ != nullptr) {
      stream_->WritesDone();
      (void)stream_->Finish();
      stream_.reset();
      stream_ctx_.reset();
    }
    if (!session_.empty()) {
      v1::CloseSessionRequest req;
      req.set_session_id(session_);
      v1::CloseSessionResponse resp;
      grpc::ClientContext ctx;
      ctx.set_deadline(After(2.0));
      (void)stub_->CloseSession(&ctx, req, &resp);
      session_.clear();
    }
  }

  std::string address_;
  std::unique_ptr<v1::SimService::Stub> stub_;
  GrpcLinkOptions opts_;
  std::string session_, task_id_;
  std::unique_ptr<grpc::ClientContext> stream_ctx_;
  std::unique_ptr<grpc::ClientReaderWriter<v1::StepRequest, v1::StepResponse>> stream_;
};

class GrpcPolicy : public PolicyLink {
 public:
  GrpcPolicy(std::string address, std::shared_ptr<grpc::Channel> ch, GrpcLinkOptions o)
      : address_(std::move(address)), stub_(v1::PolicyService::NewStub(ch)), opts_(o) {}
  ~GrpcPolicy() override { EndEpisode(); }

  absl::StatusOr<std::vector<sim::Action>> Infer(const PolicyQuery& q) override {
    if (stream_ == nullptr) {
      ctx_ = std::make_unique<grpc::ClientContext>();
      ctx_->set_deadline(After(opts_.stream_deadline_s));
      stream_ = stub_->InferStream(ctx_.get());
    }
    v1::InferRequest req;
    req.set_adapter_id(q.adapter_id);
    req.set_instruction(q.instruction);
    v1::Observation* o = req.mutable_observation();
    o->set_time_s(q.observation.time_s);
    o->set_step(q.observation.step);
    for (const auto& [k, v] : q.observation.low_dim) {
      auto& fl = (*o->mutable_low_dim())[k];
      for (double x : v) fl.add_values(x);
    }
    for (const auto& [name, img] : q.observation.images) {  // an rgb policy's cameras
      v1::NamedImage* named = o->add_images();
      named->set_name(name);
      named->mutable_image()->set_width_px(img.width_px);
      named->mutable_image()->set_height_px(img.height_px);
      named->mutable_image()->set_rgb(img.rgb.data(), img.rgb.size());
    }
    v1::InferResponse resp;
    if (!stream_->Write(req) || !stream_->Read(&resp)) {
      absl::Status s = FromGrpcStatus(stream_->Finish());
      stream_.reset();
      ctx_.reset();
      if (s.ok()) s = absl::UnavailableError("the InferStream closed");
      return WithContext(s, absl::StrCat("policy ", address_, " InferStream"));
    }
    std::vector<sim::Action> out;
    for (const v1::Action& a : resp.chunk().actions()) {
      if (a.values_size() != 7) {
        return absl::InternalError(absl::StrCat("policy ", address_, " returned an action of ", a.values_size(),
                                                " values (7 expected)"));
      }
      sim::Action x;
      for (int i = 0; i < 7; ++i) x[i] = a.values(i);
      out.push_back(x);
    }
    return out;
  }

  void EndEpisode() override {
    if (stream_ == nullptr) return;
    stream_->WritesDone();
    (void)stream_->Finish();
    stream_.reset();
    ctx_.reset();
  }

 private:
  std::string address_;
  std::unique_ptr<v1::PolicyService::Stub> stub_;
  GrpcLinkOptions opts_;
  std::unique_ptr<grpc::ClientContext> ctx_;
  std::unique_ptr<grpc::ClientReaderWriter<v1::InferRequest, v1::InferResponse>> stream_;
};

// One Monitor stream per episode; each Judge writes one frame and reads its verdict (the stream's
// period is set below the frame spacing, so the arbiter judges every frame it is sent).
class GrpcMonitor : public MonitorLink {
 public:
  GrpcMonitor(std::string address, std::shared_ptr<grpc::Channel> ch, std::string backend, GrpcLinkOptions o)
      : address_(std::move(address)), stub_(v1::ArbiterService::NewStub(ch)), backend_(std::move(backend)), opts_(o) {}
  ~GrpcMonitor() override { EndEpisode(); }

  absl::StatusOr<MonitorVerdict> Judge(const MonitorQuery& q) override {
    std::unique_lock<std::mutex> l(mu_);
    if (stream_ == nullptr || q.task_id != task_id_) {
      CloseLocked();
      auto ctx = std::make_unique<grpc::ClientContext>();
      ctx->set_deadline(After(opts_.stream_deadline_s));
      {
        std::lock_guard<std::mutex> c(ctx_mu_);
        ctx_ = std::move(ctx);
      }
      stream_ = stub_->Monitor(ctx_.get());
      v1::MonitorRequest first;
      v1::MonitorContext* mc = first.mutable_context();
      mc->mutable_task()->set_task_id(q.task_id);
      mc->set_backend(backend_);
      mc->set_period_s(1e-6);
      mc->set_active_reset_skill(q.resetting ? q.reset_object : "");
      mode_ = mc->active_reset_skill();
      task_id_ = q.task_id;
      if (!stream_->Write(first)) return Broken("Monitor (context)");
    }
    const std::string mode = q.resetting ? q.reset_object : "";
    if (mode != mode_) {
      v1::MonitorRequest m;
      m.mutable_mode()->set_active_reset_skill(mode);
      if (!stream_->Write(m)) return Broken("Monitor (mode)");
      mode_ = mode;
    }
    v1::MonitorRequest fr;
    v1::EpisodeFrame* f = fr.mutable_frame();
    f->set_step(q.frame.step);
    f->set_time_s(q.frame.step * sim::kControlPeriod_s);
    v1::PrivilegedState* ps = f->mutable_privileged();
    ps->set_step(q.frame.step);
    for (const auto& [k, v] : q.frame.ood_predicates) (*ps->mutable_ood_predicates())[k] = v;
    for (const std::string& o : q.frame.grasped_objects) ps->add_grasped_objects(o);
    if (q.frame.eef_pose_W.has_value()) PoseToProto(*q.frame.eef_pose_W, ps->mutable_eef_pose_world());
    for (const auto& [name, img] : q.frame.images) {
      v1::NamedImage* ni = f->add_images();
      ni->set_name(name + "_image");
      ni->mutable_image()->set_width_px(img.width_px);
      ni->mutable_image()->set_height_px(img.height_px);
      ni->mutable_image()->set_rgb(std::string(img.rgb.begin(), img.rgb.end()));
    }
    if (!stream_->Write(fr)) return Broken("Monitor (frame)");
    // Wait for the verdict unlocked, so that EndEpisode can cancel; it then waits for this read
    // to come back before it closes the stream.
    grpc::ClientReaderWriter<v1::MonitorRequest, v1::Verdict>* stream = stream_.get();
    reading_ = true;
    l.unlock();
    v1::Verdict v;
    const bool got = stream->Read(&v);
    l.lock();
    reading_ = false;
    read_done_.notify_all();
    if (!got) return Broken("Monitor (verdict)");
    MonitorVerdict out;
    out.confidence = v.confidence();
    out.rationale = absl::StrCat("[", v.backend(), "] ", v.rationale());
    if (v.unrecoverable()) {
      out.kind = MonitorVerdict::Kind::kUnrecoverable;
    } else if (v.undecided()) {
      out.kind = MonitorVerdict::Kind::kUndecided;
    } else if (!v.reset_skill().empty()) {
      out.kind = MonitorVerdict::Kind::kReset;
      out.reset_object = v.reset_skill();
    } else {
      out.kind = q.resetting ? MonitorVerdict::Kind::kSceneValid : MonitorVerdict::Kind::kContinue;
    }
    return out;
  }

  bool NeedsImages() const override { return backend_ != "oracle"; }
  std::string BackendName() const override { return backend_.empty() ? "default" : backend_; }

  // Cancels the stream first (under ctx_mu_ only, so a Judge blocked in a write or a read returns),
  // then waits for a read in flight to come back before closing: the stream outlives its last use.
  void EndEpisode() override {
    {
      std::lock_guard<std::mutex> c(ctx_mu_);
      if (ctx_ != nullptr) ctx_->TryCancel();
    }
    std::unique_lock<std::mutex> l(mu_);
    read_done_.wait(l, [this] { return !reading_; });
    CloseLocked();
  }

 private:
  absl::Status Broken(const std::string& what) {
    absl::Status s = stream_ != nullptr ? FromGrpcStatus(stream_->Finish()) : absl::OkStatus();
    DropStreamLocked();
    if (s.ok()) s = absl::UnavailableError("the stream closed");
    return WithContext(s, absl::StrCat("arbiter ", address_, " ", what));
  }
  void CloseLocked() {
    if (stream_ == nullptr) return;
    stream_->WritesDone();
    (void)stream_->Finish();
    DropStreamLocked();
  }
  void DropStreamLocked() {
    stream_.reset();
    std::lock_guard<std::mutex> c(ctx_mu_);
    ctx_.reset();
  }

  std::string address_;
  std::unique_ptr<v1::ArbiterService::Stub> stub_;
  std::string backend_;
  GrpcLinkOptions opts_;
  std::mutex mu_;  // the stream and the episode's state; not held while Judge waits for a verdict
  std::condition_variable read_done_;
  bool reading_ = false;  // Judge waits for a verdict (unlocked)
  std::string task_id_, mode_;
  std::mutex ctx_mu_;  // ctx_ itself, so that EndEpisode can cancel while Judge holds mu_
  std::unique_ptr<grpc::ClientContext> ctx_;
  std::unique_ptr<grpc::ClientReaderWriter<v1::MonitorRequest, v1::Verdict>> stream_;
};

}  // namespace

absl::StatusOr<std::unique_ptr<SimLink>> ConnectSim(const std::string& address, const GrpcLinkOptions& options) {
  absl::StatusOr<std::shared_ptr<grpc::Channel>> ch = Dial(address, "flare-sim", options);
  if (!ch.ok()) return ch.status();
  return std::unique_ptr<SimLink>(new GrpcSim(address, *ch, options));
}

absl::StatusOr<std::unique_ptr<PolicyLink>> ConnectPolicy(const std::string& address, const GrpcLinkOptions& options) {
  absl::StatusOr<std::shared_ptr<grpc::Channel>> ch = Dial(address, "flare-policy", options);
  if (!ch.ok()) return ch.status();
  return std::unique_ptr<PolicyLink>(new GrpcPolicy(address, *ch, options));
}

absl::StatusOr<std::unique_ptr<MonitorLink>> ConnectMonitor(const std::string& address, const std::string& backend,
                                                            const GrpcLinkOptions& options) {
  absl::StatusOr<std::shared_ptr<grpc::Channel>> ch = Dial(address, "flare-arbiter", options);
  if (!ch.ok()) return ch.status();
  return std::unique_ptr<MonitorLink>(new GrpcMonitor(address, *ch, backend, options));
}

absl::Status CheckAdapterLoaded(const std::string& address, const std::string& adapter_id,
                                const GrpcLinkOptions& options) {
  absl::StatusOr<std::shared_ptr<grpc::Channel>> ch = Dial(address, "flare-policy", options);
  if (!ch.ok()) return ch.status();
  auto stub = v1::PolicyService::NewStub(*ch);
  v1::ListAdaptersRequest req;
  v1::ListAdaptersResponse resp;
  grpc::ClientContext ctx;
  ctx.set_deadline(After(options.unary_deadline_s));
  if (auto s = FromGrpcStatus(stub->ListAdapters(&ctx, req, &resp)); !s.ok()) {
    return WithContext(s, absl::StrCat("policy ", address, " ListAdapters"));
  }
  for (const auto& a : resp.adapters()) {
    if (a.adapter_id() == adapter_id) return absl::OkStatus();
  }
  return absl::NotFoundError(absl::StrCat("adapter '", adapter_id, "' is not loaded in flare-policy at ", address));
}

}  // namespace flare::orch
