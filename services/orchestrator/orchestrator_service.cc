#include "services/orchestrator/orchestrator_service.h"

#include "absl/strings/str_cat.h"
#include "core/orchestrator/report.h"
#include "core/sim/task_spec.h"
#include "services/common/fault_proto.h"
#include "services/common/status_map.h"

namespace flare::orch {
namespace {

using services::ToGrpcStatus;

v1::EpisodeOutcome OutcomeToProto(const std::string& o) {
  if (o == "success") return v1::EPISODE_OUTCOME_SUCCESS;
  if (o == "failure") return v1::EPISODE_OUTCOME_FAILURE;
  return v1::EPISODE_OUTCOME_ERROR;
}

void RowToProto(const EpisodeRow& r, v1::EpisodeResult* out) {
  out->set_evaluation_id(r.evaluation_id);
  v1::EpisodeSpec* s = out->mutable_spec();
  s->set_task_id(r.task_id);
  if (auto m = ParseMethod(r.method); m.ok()) s->set_method(MethodToProto(*m));
  s->set_trial(r.trial);
  s->set_seed(r.seed);
  out->set_outcome(OutcomeToProto(r.outcome));
  out->set_steps(r.steps);
  out->set_resets(r.resets_started);
  out->set_video_path(r.video_path);
  out->set_wall_time_s(r.wall_s);
  out->set_error_message(r.error.empty() ? r.failure_reason : r.error);
}

void RatesToProto(const std::vector<CellSummary>& cells, google::protobuf::RepeatedPtrField<v1::SuccessRate>* out) {
  for (const CellSummary& c : cells) {
    v1::SuccessRate* r = out->Add();
    r->set_task_id(c.task_id);
    if (auto m = ParseMethod(c.method); m.ok()) r->set_method(MethodToProto(*m));
    r->set_episodes(c.episodes);
    r->set_successes(c.successes);
    r->set_success_rate(c.rate);
  }
}

}  // namespace

absl::StatusOr<Method> MethodFromProto(v1::Method m) {
  switch (m) {
    case v1::METHOD_BASE: return Method::kBase;
    case v1::METHOD_RETRY: return Method::kRetry;
    case v1::METHOD_FLARE: return Method::kFlare;
    case v1::METHOD_RESET_ONLY: return Method::kResetOnly;
    case v1::METHOD_ORACLE: return Method::kOracle;
    case v1::METHOD_ORACLE_RESET_ONLY: return Method::kOracleResetOnly;
    default: return absl::InvalidArgumentError(absl::StrCat("method ", v1::Method_Name(m), " is not a method to run"));
  }
}

v1::Method MethodToProto(Method m) {
  switch (m) {
    case Method::kBase: return v1::METHOD_BASE;
    case Method::kRetry: return v1::METHOD_RETRY;
    case Method::kFlare: return v1::METHOD_FLARE;
    case Method::kResetOnly: return v1::METHOD_RESET_ONLY;
    case Method::kOracle: return v1::METHOD_ORACLE;
    case Method::kOracleResetOnly: return v1::METHOD_ORACLE_RESET_ONLY;
  }
  return v1::METHOD_UNSPECIFIED;
}

OrchestratorServiceImpl::OrchestratorServiceImpl(FarmSetup setup, std::unique_ptr<ResultsDb> db, std::string config_dir,
                                                 std::string out_dir)
    : setup_(std::move(setup)), db_(std::move(db)), config_dir_(std::move(config_dir)), out_dir_(std::move(out_dir)) {}

absl::StatusOr<EvalSpec> OrchestratorServiceImpl::SpecFromRequest(const v1::RunEvaluationRequest& req) const {
  EvalSpec spec;
  spec.evaluation_id = req.evaluation_id();
  if (spec.evaluation_id.empty()) return absl::InvalidArgumentError("evaluation_id is empty");
  if (spec.evaluation_id.find('/') != std::string::npos || spec.evaluation_id.find("..") != std::string::npos) {
    return absl::InvalidArgumentError("evaluation_id must not contain '/' or '..'");
  }
  spec.task_ids.assign(req.task_ids().begin(), req.task_ids().end());
  for (int m : req.methods()) {
    absl::StatusOr<Method> pm = MethodFromProto(static_cast<v1::Method>(m));
    if (!pm.ok()) return pm.status();
    spec.methods.push_back(*pm);
  }
  spec.trials = req.trials_per_task();
  spec.base_seed = req.base_seed();
  spec.horizon_steps = req.horizon_steps();
  spec.runner.stall_kick.still_steps = req.stall_kick_still_steps();
  if (req.stall_kick_distance_m() != 0) spec.runner.stall_kick.distance_m = req.stall_kick_distance_m();
  if (absl::Status s = sim::ValidateStallKick(spec.runner.stall_kick); !s.ok()) return s;
  spec.max_concurrent = req.max_concurrent_episodes() > 0 ? req.max_concurrent_episodes() : 2;
  spec.videos_per_cell = req.record_videos() ? 1 : 0;
  spec.out_dir = out_dir_ + "/" + spec.evaluation_id;
  for (const v1::ScheduledFault& f : req.faults()) {
    ScheduledFault sf;
    sf.step = f.step();
    absl::StatusOr<sim::FaultKind> kind = services::FaultKindFromProto(f.kind());
    if (!kind.ok()) return absl::InvalidArgumentError(absl::StrCat("a scheduled fault: ", kind.status().message()));
    sf.fault.kind = *kind;
    sf.fault.object = f.object();
    sf.fault.magnitude = f.magnitude();
    spec.faults.push_back(sf);
  }
  if (spec.task_ids.empty()) return absl::InvalidArgumentError("no tasks to evaluate");
  if (spec.methods.empty()) return absl::InvalidArgumentError("no methods to evaluate");
  if (spec.trials < 1) return absl::InvalidArgumentError(absl::StrCat("trials_per_task must be >= 1, got ", spec.trials));
  for (const std::string& t : spec.task_ids) {
    if (absl::StatusOr<sim::TaskSpec> ts = sim::LoadTaskSpec(config_dir_, t); !ts.ok()) return ts.status();
    for (Method m : spec.methods) {
      absl::StatusOr<MethodAdapters> a = AdaptersFor(t, m, setup_.adapter_ids);
      if (!a.ok()) return a.status();
      spec.adapters[t][m] = *a;
    }
  }
  return spec;
}

grpc::Status OrchestratorServiceImpl::RunEvaluation(grpc::ServerContext* context,
                                                    const v1::RunEvaluationRequest* request,
                                                    grpc::ServerWriter<v1::EvaluationProgress>* writer) {
  absl::StatusOr<EvalSpec> spec = SpecFromRequest(*request);
  if (!spec.ok()) return ToGrpcStatus(spec.status());
  if (absl::Status s = ValidateSpec(*spec, config_dir_, setup_.links); !s.ok()) return ToGrpcStatus(s);
  std::unique_lock<std::mutex> lock(run_mu_, std::try_to_lock);
  if (!lock.owns_lock()) return ToGrpcStatus(absl::UnavailableError("another evaluation is running; retry later"));
  const int total = static_cast<int>(spec->task_ids.size() * spec->methods.size()) * spec->trials;
  std::mutex write_mu;
  bool client_gone = false;
  absl::StatusOr<FarmStats> stats =
      orch::RunEvaluation(*spec, config_dir_, setup_.links, *db_, [&](const FarmProgress& p) {
        std::lock_guard<std::mutex> l(write_mu);
        if (client_gone || context->IsCancelled()) return;  // the evaluation goes on; it can be re-attached
        v1::EvaluationProgress msg;
        msg.set_evaluation_id(spec->evaluation_id);
        msg.set_episodes_done(p.done);
        msg.set_episodes_total(total);
        if (p.latest != nullptr) RowToProto(*p.latest, msg.mutable_latest());
        client_gone = !writer->Write(msg);
      });
  if (!stats.ok()) return ToGrpcStatus(stats.status());
  absl::StatusOr<std::vector<EpisodeRow>> rows = db_->Episodes(spec->evaluation_id);
  if (!rows.ok()) return ToGrpcStatus(rows.status());
  v1::EvaluationProgress last;
  last.set_evaluation_id(spec->evaluation_id);
  last.set_episodes_done(static_cast<int>(rows->size()));
  last.set_episodes_total(total);
  RatesToProto(Summarize(*rows), last.mutable_rates());
  last.set_finished(true);
  writer->Write(last);
  return grpc::Status::OK;
}

grpc::Status OrchestratorServiceImpl::GetResults(grpc::ServerContext*, const v1::GetResultsRequest* request,
                                                 v1::GetResultsResponse* response) {
  if (request->evaluation_id().empty()) return ToGrpcStatus(absl::InvalidArgumentError("evaluation_id is empty"));
  absl::StatusOr<std::vector<EpisodeRow>> rows = db_->Episodes(request->evaluation_id());
  if (!rows.ok()) return ToGrpcStatus(rows.status());
  if (rows->empty()) {
    return ToGrpcStatus(absl::NotFoundError(absl::StrCat("no episodes stored for evaluation '",
                                                         request->evaluation_id(), "'")));
  }
  std::vector<EpisodeRow> kept;
  for (const EpisodeRow& r : *rows) {
    if (!request->task_id().empty() && r.task_id != request->task_id()) continue;
    if (request->method() != v1::METHOD_UNSPECIFIED) {
      absl::StatusOr<Method> m = MethodFromProto(request->method());
      if (!m.ok()) return ToGrpcStatus(m.status());
      if (r.method != MethodName(*m)) continue;
    }
    RowToProto(r, response->add_episodes());
    kept.push_back(r);
  }
  RatesToProto(Summarize(kept), response->mutable_rates());
  return grpc::Status::OK;
}

grpc::Status OrchestratorServiceImpl::RunEpisode(grpc::ServerContext*, const v1::RunEpisodeRequest* request,
                                                 v1::EpisodeResult* response) {
  const v1::EpisodeSpec& ps = request->spec();
  absl::StatusOr<Method> method = MethodFromProto(ps.method());
  if (!method.ok()) return ToGrpcStatus(method.status());
  absl::StatusOr<sim::TaskSpec> task = sim::LoadTaskSpec(config_dir_, ps.task_id());
  if (!task.ok()) return ToGrpcStatus(task.status());
  absl::StatusOr<MethodAdapters> ad = AdaptersFor(ps.task_id(), *method, setup_.adapter_ids);
  if (!ad.ok()) return ToGrpcStatus(ad.status());
  EpisodeSpec es;
  es.task_id = ps.task_id();
  es.method = *method;
  es.trial = ps.trial();
  es.seed = ps.seed();
  es.task_adapter_id = ps.task_adapter_id().empty() ? ad->task_adapter_id : ps.task_adapter_id();
  es.reset_adapter_ids = ad->reset_adapter_ids;
  es.horizon_steps = ps.horizon_steps();
  if (es.horizon_steps < 0) return ToGrpcStatus(absl::InvalidArgumentError("horizon_steps must be >= 0"));
  absl::StatusOr<std::unique_ptr<SimLink>> sim = setup_.links.make_sim(0);
  if (!sim.ok()) return ToGrpcStatus(sim.status());
  absl::StatusOr<std::unique_ptr<PolicyLink>> policy = setup_.links.make_policy();
  if (!policy.ok()) return ToGrpcStatus(policy.status());
  std::unique_ptr<MonitorLink> monitor;
  if (MethodUsesMonitor(*method)) {
    absl::StatusOr<std::unique_ptr<MonitorLink>> m = setup_.links.make_monitor(*method);
    if (!m.ok()) return ToGrpcStatus(m.status());
    monitor = std::move(*m);
  }
  RunnerOptions opts;
  absl::StatusOr<EpisodeOutcome> out = orch::RunEpisode(es, *task, **sim, **policy, monitor.get(), opts);
  if (!out.ok()) return ToGrpcStatus(out.status());
  response->mutable_spec()->CopyFrom(ps);
  response->set_outcome(out->success ? v1::EPISODE_OUTCOME_SUCCESS : v1::EPISODE_OUTCOME_FAILURE);
  response->set_steps(out->steps);
  response->set_resets(out->resets_started);
  response->set_wall_time_s(out->wall_s);
  if (!out->success) response->set_error_message(FailureReasonName(out->failure_reason));
  for (const FsmEvent& e : out->events) {
    v1::EpisodeEvent* ev = response->add_events();
    ev->set_step(e.sim_step);
    ev->set_time_s(e.wall_s);
    ev->set_object(e.object);
    if (e.trigger == Trigger::kOodConfirmed) ev->set_kind(v1::EVENT_KIND_RESET_STARTED);
    if (e.trigger == Trigger::kSceneValid || e.trigger == Trigger::kResetBudgetSpent) {
      ev->set_kind(v1::EVENT_KIND_RESET_DONE);
    }
  }
  return grpc::Status::OK;
}

}  // namespace flare::orch
