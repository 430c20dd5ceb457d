#include "services/arbiter/arbiter_service.h"
#include "core/common/clock.h"

#include <chrono>
#include <cmath>
#include <condition_variable>
#include <deque>
#include <mutex>
#include <thread>

#include "absl/strings/ascii.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"
#include "absl/time/clock.h"
#include "services/common/pose_proto.h"
#include "services/common/status_map.h"

namespace flare::services {
namespace {

using ::flare::NowS;

std::string Outcome(const absl::Status& status) {
  return status.ok() ? "ok" : absl::AsciiStrToLower(absl::StatusCodeToString(status.code()));
}

// The call's deadline: the client's, capped so that a call without one still ends.
absl::Time CallDeadline(const grpc::ServerContext* context, double max_call_s) {
  const absl::Time cap = absl::Now() + absl::Seconds(max_call_s);
  const auto deadline = context->deadline();
  if (deadline == std::chrono::system_clock::time_point::max()) return cap;
  return std::min(cap, absl::FromChrono(deadline));
}

}  // namespace

absl::StatusOr<arbiter::Frame> FrameFromProto(const v1::EpisodeFrame& in) {
  arbiter::Frame f;
  f.step = in.step();
  f.time_s = in.time_s();
  if (!std::isfinite(f.time_s)) return absl::InvalidArgumentError(absl::StrCat("frame at step ", in.step(), ": time_s is not finite"));
  for (const v1::NamedImage& named : in.images()) {
    const v1::Image& im = named.image();
    if (im.width_px() <= 0 || im.height_px() <= 0 || im.width_px() > 4096 || im.height_px() > 4096 ||
        im.rgb().size() != static_cast<size_t>(3) * im.width_px() * im.height_px()) {
      return absl::InvalidArgumentError(absl::StrCat("frame at step ", in.step(), ", image ", named.name(), ": ",
                                                     im.width_px(), "x", im.height_px(), " pixels with ", im.rgb().size(),
                                                     " bytes (expected 3 bytes per pixel, sides in [1, 4096])"));
    }
    arbiter::FrameImage image;
    image.name = named.name();
    image.rgb.width_px = im.width_px();
    image.rgb.height_px = im.height_px();
    image.rgb.rgb.assign(im.rgb().begin(), im.rgb().end());
    f.images.push_back(std::move(image));
  }
  for (const auto& [name, jpeg] : in.jpeg_images()) {
    if (jpeg.size() < 4 || static_cast<unsigned char>(jpeg[0]) != 0xFF || static_cast<unsigned char>(jpeg[1]) != 0xD8) {
      return absl::InvalidArgumentError(absl::StrCat("frame at step ", in.step(), ", jpeg image ", name, ": not a JPEG"));
    }
    arbiter::FrameImage image;
    image.name = name;
    image.jpeg = jpeg;
    f.images.push_back(std::move(image));
  }
  if (in.has_privileged()) {
    arbiter::PrivilegedSnapshot p;
    for (const auto& [k, v] : in.privileged().ood_predicates()) p.ood_predicates[k] = v;
    for (const auto& [k, v] : in.privileged().subtask_signals()) p.subtask_signals[k] = v;
    p.grasped_objects.assign(in.privileged().grasped_objects().begin(), in.privileged().grasped_objects().end());
    p.moving_objects.assign(in.privileged().moving_objects().begin(), in.privileged().moving_objects().end());
    if (in.privileged().has_eef_pose_world()) p.eef_pose_W = PoseFromProto(in.privileged().eef_pose_world());
    p.success = in.privileged().success();
    f.privileged = std::move(p);
  }
  return f;
}

arbiter::TaskContext TaskContextFromProto(const v1::TaskContext& in) {
  arbiter::TaskContext t;
  t.task_id = in.task_id();
  t.instruction = in.instruction();
  for (const auto& s : in.reset_skills()) {
    t.reset_skills.push_back({s.object(), s.instruction(), {s.ood_predicates().begin(), s.ood_predicates().end()}});
  }
  return t;
}

void FailureAnalysisToProto(const arbiter::FailureAnalysis& a, v1::FailureAnalysis* out) {
  out->set_failure_reason(a.failure_reason);
  switch (a.recovery_strategy) {
    case arbiter::RecoveryStrategy::kRetry: out->set_recovery_strategy(v1::RECOVERY_STRATEGY_RETRY); break;
    case arbiter::RecoveryStrategy::kReset: out->set_recovery_strategy(v1::RECOVERY_STRATEGY_RESET); break;
    case arbiter::RecoveryStrategy::kUndecided: out->set_recovery_strategy(v1::RECOVERY_STRATEGY_UNDECIDED); break;
    case arbiter::RecoveryStrategy::kUnspecified: out->set_recovery_strategy(v1::RECOVERY_STRATEGY_UNSPECIFIED); break;
  }
  out->set_reset_object(a.reset_object);
  for (const auto& o : a.error_group) out->add_error_group(o);
  out->set_failure_timestep(a.failure_timestep);
  out->set_failure_description(a.failure_description);
  out->set_confidence(a.confidence);
  out->set_backend(a.backend);
  out->set_latency_ms(a.latency_ms);
  out->set_raw_response(a.raw_response);
  out->set_from_privileged_state(a.from_privileged_state);
  out->set_undecided_reason(a.undecided_reason);
  out->set_model_calls(a.model_calls);
  out->set_http_retries(a.http_retries);
  out->set_parse_failures(a.parse_failures);
}

void VerdictToProto(const arbiter::Verdict& v, v1::Verdict* out) {
  out->set_step(v.step);
  out->set_option(v.option);
  out->set_reset_skill(v.reset_skill);
  out->set_scene_valid(v.scene_valid);
  out->set_confidence(v.confidence);
  out->set_rationale(v.rationale);
  out->set_latency_ms(v.latency_ms);
  out->set_undecided(v.undecided);
  out->set_unrecoverable(v.unrecoverable);
  out->set_backend(v.backend);
  out->set_from_privileged_state(v.from_privileged_state);
}

absl::StatusOr<std::unique_ptr<ArbiterServiceImpl>> ArbiterServiceImpl::Create(
    const ArbiterServiceOptions& options, std::shared_ptr<const arbiter::TaskCatalog> catalog,
    std::map<std::string, std::unique_ptr<arbiter::Analyst>> analysts, metrics::Registry& registry) {
  if (!analysts.count(options.default_backend)) {
    return absl::InvalidArgumentError(absl::StrCat("the default backend \"", options.default_backend, "\" is not among the configured ones"));
  }
  if (!(options.default_period_s > 0) || options.monitor_window_frames < 1 || !(options.max_call_s > 0)) {
    return absl::InvalidArgumentError("default_period_s, monitor_window_frames and max_call_s must be positive");
  }
  auto requests = registry.AddCounterFamily("flare_arbiter_requests_total", "Arbiter calls by backend, method and outcome.");
  if (!requests.ok()) return requests.status();
  auto seconds = registry.AddHistogramFamily("flare_arbiter_request_seconds", "Arbiter call latency by backend and outcome.",
                                             metrics::ExponentialBuckets(0.0001, 2.5, 16));
  if (!seconds.ok()) return seconds.status();
  auto parse = registry.AddCounterFamily("flare_arbiter_parse_failures_total", "Model replies rejected by extraction or validation.");
  if (!parse.ok()) return parse.status();
  auto retries = registry.AddCounterFamily("flare_arbiter_http_retries_total", "HTTP attempts beyond the first.");
  if (!retries.ok()) return retries.status();
  auto streams = registry.AddGaugeFamily("flare_arbiter_monitor_streams", "Open Monitor streams.");
  if (!streams.ok()) return streams.status();
  auto gauge = streams->WithLabels({});
  if (!gauge.ok()) return gauge.status();
  Families families{*requests, *seconds, *parse, *retries, *gauge};
  return std::unique_ptr<ArbiterServiceImpl>(
      new ArbiterServiceImpl(options, std::move(catalog), std::move(analysts), families));
}

ArbiterServiceImpl::ArbiterServiceImpl(const ArbiterServiceOptions& options,
                                       std::shared_ptr<const arbiter::TaskCatalog> catalog,
                                       std::map<std::string, std::unique_ptr<arbiter::Analyst>> analysts, Families families)
    : options_(options), catalog_(std::move(catalog)), analysts_(std::move(analysts)), families_(families) {}

absl::StatusOr<arbiter::Analyst*> ArbiterServiceImpl::FindAnalyst(const std::string& name_in) const {
  const std::string name = name_in.empty() ? options_.default_backend : name_in;
  auto it = analysts_.find(name);
  if (it == analysts_.end()) {
    std::vector<std::string> names;
    for (const auto& [n, a] : analysts_) names.push_back(n);
    return absl::NotFoundError(absl::StrCat("backend \"", name, "\" is not served here (served: ", absl::StrJoin(names, ", "), ")"));
  }
  return it->second.get();
}

void ArbiterServiceImpl::Record(const std::string& backend, const std::string& method, const std::string& outcome,
                                double seconds, int parse_failures, int http_retries) {
  if (auto c = families_.requests.WithLabels({{"backend", backend}, {"method", method}, {"outcome", outcome}}); c.ok()) c->Increment();
  if (auto h = families_.seconds.WithLabels({{"backend", backend}, {"outcome", outcome}}); h.ok()) h->Observe(seconds);
  if (auto p = families_.parse_failures.WithLabels({{"backend", backend}}); p.ok()) p->Increment(parse_failures);
  if (auto r = families_.http_retries.WithLabels({{"backend", backend}}); r.ok()) r->Increment(http_retries);
}

grpc::Status ArbiterServiceImpl::AnalyzeEpisode(grpc::ServerContext* context, const v1::AnalyzeEpisodeRequest* request,
                                                v1::FailureAnalysis* response) {
  return ToGrpcStatus(DoAnalyze(context, *request, response));
}

absl::Status ArbiterServiceImpl::DoAnalyze(grpc::ServerContext* context, const v1::AnalyzeEpisodeRequest& request,
                                           v1::FailureAnalysis* response) {
  const double start = NowS();
  absl::StatusOr<arbiter::Analyst*> analyst = FindAnalyst(request.backend());
  if (!analyst.ok()) return analyst.status();
  const std::string backend = (*analyst)->backend();
  auto fail = [&](const absl::Status& status) {
    Record(backend, "analyze", Outcome(status), NowS() - start, 0, 0);
    return status;
  };
  arbiter::Episode episode;
  episode.episode_id = request.episode_id();
  episode.task = TaskContextFromProto(request.context());
  episode.num_steps = request.num_steps();
  episode.video_mp4 = request.video_mp4();
  if (request.num_steps() < 0) return fail(absl::InvalidArgumentError(absl::StrCat("num_steps ", request.num_steps(), " is negative")));
  for (const v1::EpisodeFrame& f : request.frames()) {
    absl::StatusOr<arbiter::Frame> frame = FrameFromProto(f);
    if (!frame.ok()) return fail(frame.status());
    episode.frames.push_back(*std::move(frame));
  }
  arbiter::CallOptions call;
  call.deadline = CallDeadline(context, options_.max_call_s);
  call.samples = std::max(1, request.samples());
  absl::StatusOr<arbiter::FailureAnalysis> analysis = (*analyst)->Analyze(episode, call);
  if (!analysis.ok()) return fail(analysis.status());
  FailureAnalysisToProto(*analysis, response);
  const std::string outcome = analysis->recovery_strategy == arbiter::RecoveryStrategy::kUndecided ? "undecided" : "ok";
  Record(backend, "analyze", outcome, NowS() - start, analysis->parse_failures, analysis->http_retries);
  return absl::OkStatus();
}

grpc::Status ArbiterServiceImpl::Monitor(grpc::ServerContext* context,
                                         grpc::ServerReaderWriter<v1::Verdict, v1::MonitorRequest>* stream) {
  families_.streams.Increment();
  const absl::Status status = DoMonitor(context, stream);
  families_.streams.Decrement();
  return ToGrpcStatus(status);
}

absl::Status ArbiterServiceImpl::DoMonitor(grpc::ServerContext* context,
                                           grpc::ServerReaderWriter<v1::Verdict, v1::MonitorRequest>* stream) {
  v1::MonitorRequest first;
  if (!stream->Read(&first)) return absl::InvalidArgumentError("the stream ended before its MonitorContext");
  if (!first.has_context()) return absl::InvalidArgumentError("the first Monitor request must carry a MonitorContext");
  const v1::MonitorContext& mc = first.context();
  absl::StatusOr<arbiter::Analyst*> analyst_or = FindAnalyst(mc.backend());
  if (!analyst_or.ok()) return analyst_or.status();
  arbiter::Analyst* analyst = *analyst_or;
  if (auto entry = catalog_->Find(mc.task().task_id()); !entry.ok()) return entry.status();
  if (!(mc.period_s() >= 0) || !std::isfinite(mc.period_s())) {
    return absl::InvalidArgumentError(absl::StrCat("period_s ", mc.period_s(), " must be a finite number >= 0"));
  }
  if (mc.samples() < 0 || mc.samples() > 16) return absl::InvalidArgumentError(absl::StrCat("samples ", mc.samples(), " is outside [0, 16]"));
  const double period_s = mc.period_s() > 0 ? mc.period_s() : options_.default_period_s;
  arbiter::MonitorWindow base;
  base.task = TaskContextFromProto(mc.task());
  for (const auto& o : mc.options()) base.options.push_back({o.letter(), o.description(), o.reset_skill()});
  const std::string backend = analyst->backend();

  // Shared between this reader and the judging thread.
  std::mutex mu;
  std::condition_variable cv;
  std::deque<arbiter::Frame> window;
  std::string active_reset_skill = mc.active_reset_skill();
  bool pending = false, done = false;

  std::thread judge([&] {
    while (true) {
      arbiter::MonitorWindow w = base;
      {
        std::unique_lock<std::mutex> lock(mu);
        cv.wait(lock, [&] { return pending || done; });
        if (!pending) return;
        pending = false;
        w.frames.assign(window.begin(), window.end());
        w.active_reset_skill = active_reset_skill;
      }
      const double start = NowS();
      arbiter::CallOptions call;
      call.deadline = CallDeadline(context, options_.max_call_s);
      call.samples = std::max(1, mc.samples());
      absl::StatusOr<arbiter::Verdict> verdict = analyst->Judge(w, call);
      arbiter::Verdict v;
      std::string outcome;
      if (verdict.ok()) {
        v = *std::move(verdict);
        outcome = v.undecided ? "undecided" : "ok";
      } else {
        outcome = Outcome(verdict.status());
        v.step = w.frames.back().step;
        v.undecided = true;
        v.backend = backend;
        v.from_privileged_state = analyst->from_privileged_state();
        v.rationale = absl::StrCat("backend error: ", verdict.status().ToString());
        v.latency_ms = (NowS() - start) * 1000;
      }
      Record(backend, "monitor", outcome, NowS() - start, v.parse_failures, v.http_retries);
      v1::Verdict out;
      VerdictToProto(v, &out);
      out.set_active_reset_skill(w.active_reset_skill);
      if (!stream->Write(out)) return;  // the client is gone
    }
  });

  absl::Status status;
  double last_judged_s = -1e300;
  int last_step = -1;
  v1::MonitorRequest request;
  while (stream->Read(&request)) {
    if (request.has_context()) {
      status = absl::InvalidArgumentError("a MonitorContext may only come first");
      break;
    }
    if (request.has_mode()) {
      std::lock_guard<std::mutex> lock(mu);
      active_reset_skill = request.mode().active_reset_skill();
      last_judged_s = -1e300;  // judge the next frame in the new mode
      continue;
    }
    if (!request.has_frame()) {
      status = absl::InvalidArgumentError("a Monitor request carries neither a frame nor a mode");
      break;
    }
    absl::StatusOr<arbiter::Frame> frame = FrameFromProto(request.frame());
    if (!frame.ok()) {
      status = frame.status();
      break;
    }
    if (frame->step < last_step) {
      status = absl::InvalidArgumentError(absl::StrCat("frame step ", frame->step, " comes after step ", last_step,
                                                       ": frames must be in step order"));
      break;
    }
    last_step = frame->step;
    std::lock_guard<std::mutex> lock(mu);
    const double t = frame->time_s;
    window.push_back(*std::move(frame));
    while (static_cast<int>(window.size()) > options_.monitor_window_frames) window.pop_front();
    if (t - last_judged_s >= period_s - 1e-9) {
      last_judged_s = t;
      pending = true;
      cv.notify_one();
    }
  }
  {
    std::lock_guard<std::mutex> lock(mu);
    done = true;
    if (!status.ok()) pending = false;
  }
  cv.notify_one();
  judge.join();
  return status;
}

}  // namespace flare::services
