#include "services/policy/policy_service.h"
#include "core/common/clock.h"

#include <chrono>

#include "absl/strings/str_cat.h"
#include "services/common/status_map.h"

namespace flare::services {
namespace {

using ::flare::NowS;

void InfoToProto(const policy::AdapterInfo& info, v1::AdapterInfo* p) {
  p->set_adapter_id(info.adapter_id);
  p->set_path(info.path);
  p->set_rank(info.rank);
  p->set_alpha(info.alpha);
  for (const auto& t : info.target_modules) p->add_target_modules(t);
  p->set_task_id(info.task_id);
  p->set_reset_object(info.reset_object);
  p->set_parameter_count(info.parameter_count);
  p->set_memory_bytes(info.memory_bytes);
  p->set_instruction(info.instruction);
  p->set_load_s(info.load_s);
}

std::string OutcomeOf(const absl::Status& s) { return s.ok() ? "ok" : absl::StatusCodeToString(s.code()); }

}  // namespace

PolicyServiceImpl::PolicyServiceImpl(policy::Policy* policy, const policy::BatcherOptions& batching)
    : policy_(policy), batching_(batching) {}

PolicyServiceImpl::~PolicyServiceImpl() = default;

absl::StatusOr<std::unique_ptr<PolicyServiceImpl>> PolicyServiceImpl::Create(policy::Policy* policy,
                                                                             const policy::BatcherOptions& batching,
                                                                             metrics::Registry& registry) {
  std::unique_ptr<PolicyServiceImpl> s(new PolicyServiceImpl(policy, batching));
  auto latency = registry.AddHistogramFamily("flare_policy_inference_seconds",
                                             "Infer time inside the server (queueing + forward pass), by adapter",
                                             metrics::DefaultLatencyBuckets_s());
  if (!latency.ok()) return latency.status();
  s->latency_family_ = *latency;
  auto requests = registry.AddCounterFamily("flare_policy_requests_total", "Policy RPCs by method and outcome");
  if (!requests.ok()) return requests.status();
  s->requests_family_ = *requests;
  auto loads = registry.AddCounterFamily("flare_policy_adapter_loads_total", "LoadAdapter calls by outcome");
  if (!loads.ok()) return loads.status();
  s->loads_family_ = *loads;
  auto batch = registry.AddHistogramFamily("flare_policy_batch_size", "Requests per forward pass",
                                           {1, 2, 4, 8, 16, 32, 64});
  if (!batch.ok()) return batch.status();
  auto batch_h = batch->WithLabels({});
  if (!batch_h.ok()) return batch_h.status();
  s->batch_size_ = *batch_h;
  auto swaps = registry.AddCounterFamily("flare_adapter_swaps_total",
                                         "Stream requests naming another adapter than the stream's previous one");
  if (!swaps.ok()) return swaps.status();
  auto swaps_c = swaps->WithLabels({});
  if (!swaps_c.ok()) return swaps_c.status();
  s->swaps_ = *swaps_c;
  auto loaded = registry.AddGaugeFamily("flare_policy_adapters_loaded", "Adapters in the registry");
  if (!loaded.ok()) return loaded.status();
  auto loaded_g = loaded->WithLabels({});
  if (!loaded_g.ok()) return loaded_g.status();
  s->adapters_loaded_ = *loaded_g;
  s->RefreshAdapterGauge();
  s->batcher_ = std::make_unique<policy::Batcher>(policy, batching);
  metrics::Histogram batch_size = s->batch_size_;
  s->batcher_->SetBatchObserver([batch_size](int n, double) { batch_size.Observe(n); });
  return s;
}

void PolicyServiceImpl::RefreshAdapterGauge() {
  adapters_loaded_.Set(static_cast<double>(policy_->ListAdapters().size()));
}

void PolicyServiceImpl::CountRequest(const std::string& method, const absl::Status& status) {
  const std::string key = absl::StrCat(method, "/", OutcomeOf(status));
  absl::MutexLock l(&mu_);
  auto it = requests_by_outcome_.find(key);
  if (it == requests_by_outcome_.end()) {
    auto c = requests_family_->WithLabels({{"method", method}, {"outcome", OutcomeOf(status)}});
    if (!c.ok()) return;
    it = requests_by_outcome_.emplace(key, *c).first;
  }
  it->second.Increment();
}

void PolicyServiceImpl::ObserveLatency(const std::string& adapter_id, double seconds) {
  absl::MutexLock l(&mu_);
  auto it = latency_by_adapter_.find(adapter_id);
  if (it == latency_by_adapter_.end()) {
    // Only loaded adapters (and "base") get a series, so a client cannot grow the label set at will.
    auto h = latency_family_->WithLabels({{"adapter", adapter_id}});
    if (!h.ok()) return;
    it = latency_by_adapter_.emplace(adapter_id, *h).first;
  }
  it->second.Observe(seconds);
}

absl::Status PolicyServiceImpl::DoInfer(const v1::InferRequest& request, v1::InferResponse* response) {
  const double t0 = NowS();
  if (request.adapter_id().empty()) {
    return absl::InvalidArgumentError("adapter_id is empty (use \"base\" for the bare backbone)");
  }
  if (!request.has_observation()) return absl::InvalidArgumentError("observation is missing");
  policy::InferRequest r;
  r.adapter_id = request.adapter_id();
  r.instruction = request.instruction();
  for (const auto& [key, list] : request.observation().low_dim()) {
    r.low_dim[key].assign(list.values().begin(), list.values().end());
  }
  if (policy_->config().obs_mode == "rgb") {
    for (const auto& named : request.observation().images()) {
      sim::Image& im = r.images[named.name()];
      im.width_px = named.image().width_px();
      im.height_px = named.image().height_px();
      im.rgb.assign(named.image().rgb().begin(), named.image().rgb().end());
    }
  }
  auto result = batcher_->Infer(std::move(r));
  if (!result.ok()) return result.status();
  response->set_adapter_id(request.adapter_id());
  for (const auto& a : result->chunk) {
    auto* act = response->mutable_chunk()->add_actions();
    act->mutable_values()->Add(a.begin(), a.end());
  }
  response->set_inference_s(result->inference_s);
  response->set_batch_size(result->batch_size);
  const double dt = NowS() - t0;
  response->set_server_s(dt);
  ObserveLatency(request.adapter_id(), dt);
  return absl::OkStatus();
}

grpc::Status PolicyServiceImpl::Infer(grpc::ServerContext*, const v1::InferRequest* request,
                                      v1::InferResponse* response) {
  absl::Status s = DoInfer(*request, response);
  CountRequest("Infer", s);
  return ToGrpcStatus(s);
}

grpc::Status PolicyServiceImpl::InferStream(grpc::ServerContext* context,
                                            grpc::ServerReaderWriter<v1::InferResponse, v1::InferRequest>* stream) {
  v1::InferRequest request;
  std::string previous_adapter;
  // Read returns false when the client half-closes or the call is cancelled (deadline, shutdown).
  while (stream->Read(&request)) {
    if (context->IsCancelled()) return grpc::Status(grpc::StatusCode::CANCELLED, "stream cancelled");
    if (!previous_adapter.empty() && previous_adapter != request.adapter_id()) swaps_.Increment();
    previous_adapter = request.adapter_id();
    v1::InferResponse response;
    absl::Status s = DoInfer(request, &response);
    CountRequest("InferStream", s);
    if (!s.ok()) return ToGrpcStatus(s);
    if (!stream->Write(response)) break;
  }
  return grpc::Status::OK;
}

grpc::Status PolicyServiceImpl::LoadAdapter(grpc::ServerContext*, const v1::LoadAdapterRequest* request,
                                            v1::LoadAdapterResponse* response) {
  absl::Status s;
  if (request->path().empty()) {
    s = absl::InvalidArgumentError("path is empty");
  } else {
    auto info = policy_->LoadAdapter(request->adapter_id(), request->path(), request->replace());
    s = info.status();
    if (info.ok()) InfoToProto(*info, response->mutable_adapter());
  }
  {
    absl::MutexLock l(&mu_);
    const std::string outcome = OutcomeOf(s);
    auto it = loads_by_outcome_.find(outcome);
    if (it == loads_by_outcome_.end()) {
      auto c = loads_family_->WithLabels({{"outcome", outcome}});
      if (c.ok()) it = loads_by_outcome_.emplace(outcome, *c).first;
    }
    if (it != loads_by_outcome_.end()) it->second.Increment();
  }
  RefreshAdapterGauge();
  CountRequest("LoadAdapter", s);
  return ToGrpcStatus(s);
}

grpc::Status PolicyServiceImpl::UnloadAdapter(grpc::ServerContext*, const v1::UnloadAdapterRequest* request,
                                              v1::UnloadAdapterResponse*) {
  absl::Status s = policy_->UnloadAdapter(request->adapter_id());
  RefreshAdapterGauge();
  CountRequest("UnloadAdapter", s);
  return ToGrpcStatus(s);
}

grpc::Status PolicyServiceImpl::ListAdapters(grpc::ServerContext*, const v1::ListAdaptersRequest*,
                                             v1::ListAdaptersResponse* response) {
  for (const auto& info : policy_->ListAdapters()) InfoToProto(info, response->add_adapters());
  CountRequest("ListAdapters", absl::OkStatus());
  return grpc::Status::OK;
}

grpc::Status PolicyServiceImpl::GetPolicyInfo(grpc::ServerContext*, const v1::GetPolicyInfoRequest*,
                                              v1::GetPolicyInfoResponse* response) {
  const policy::ModelConfig& c = policy_->config();
  response->set_obs_mode(c.obs_mode);
  response->set_chunk_size(c.chunk);
  response->set_action_dim(c.action_dim);
  response->set_max_objects(c.max_objects);
  for (const std::string& k : policy_->RequiredLowDimKeys()) response->add_required_low_dim_keys(k);
  if (c.obs_mode == "rgb") {
    for (const std::string& cam : c.cameras) response->add_required_images(cam);
    response->set_image_size_px(c.image_size);
  }
  response->set_adapter_root(policy_->adapter_root());
  response->set_max_batch(batching_.max_batch);
  response->set_max_batch_delay_s(absl::ToDoubleSeconds(batching_.max_delay));
  CountRequest("GetPolicyInfo", absl::OkStatus());
  return grpc::Status::OK;
}

}  // namespace flare::services
