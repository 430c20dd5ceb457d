#include "services/sim/sim_service.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <exception>
#include <utility>
#include <vector>

#include "absl/cleanup/cleanup.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/strings/str_join.h"
#include "core/common/status_macros.h"
#include "core/sim/env.h"
#include "core/sim/types.h"
#include "services/common/fault_proto.h"
#include "services/common/pose_proto.h"
#include "services/common/status_map.h"

namespace flare::services {

struct SimServiceImpl::Session {
  absl::Mutex mu;
  std::unique_ptr<sim::Env> env ABSL_GUARDED_BY(mu);
  bool closed ABSL_GUARDED_BY(mu) = false;  // set by CloseSession; calls already waiting then fail
  std::string task_id;
  int image_width_px = kDefaultImageSide_px;
  int image_height_px = kDefaultImageSide_px;
  bool render_images = false;
  const TaskMetrics* metrics = nullptr;  // points into task_metrics_, which never changes
};

namespace {

using Clock = std::chrono::steady_clock;

double SecondsSince(Clock::time_point start) {
  return std::chrono::duration<double>(Clock::now() - start).count();
}

// Any exception from below (e.g. std::bad_alloc) becomes INTERNAL instead of ending the process.
template <typename Fn>
absl::Status GuardExceptions(const char* rpc, Fn&& fn) {
  try {
    return fn();
  } catch (const std::exception& e) {
    return absl::InternalError(absl::StrCat(rpc, ": unexpected exception: ", e.what()));
  } catch (...) {
    return absl::InternalError(absl::StrCat(rpc, ": unexpected non-standard exception"));
  }
}

// ---- validation of wire input --------------------------------------------------------------

// 0 means `fallback`; otherwise the side must lie in [kMinImageSide_px, kMaxImageSide_px].
absl::StatusOr<int> ImageSide(const char* field, int32_t value_px, int fallback_px) {
  if (value_px == 0) return fallback_px;
  if (value_px < kMinImageSide_px || value_px > kMaxImageSide_px) {
    return absl::InvalidArgumentError(absl::StrCat(field, " = ", value_px, " is outside [", kMinImageSide_px,
                                                   ", ", kMaxImageSide_px, "] (0 means the default)"));
  }
  return value_px;
}

absl::Status CheckSessionId(const std::string& session_id) {
  if (session_id.empty()) return absl::InvalidArgumentError("session_id is empty");
  return absl::OkStatus();
}

absl::StatusOr<sim::Action> ActionFromProto(const v1::Action& proto) {
  sim::Action action{};
  if (proto.values_size() != static_cast<int>(action.size())) {
    return absl::InvalidArgumentError(absl::StrCat("action has ", proto.values_size(), " values; an OSC_POSE action has ",
                                                   action.size()));
  }
  // Finiteness and range are the core's to check (Env::Step), so its message reaches the caller.
  std::copy(proto.values().begin(), proto.values().end(), action.begin());
  return action;
}

absl::StatusOr<std::vector<double>> StateFromProto(const v1::SimState& proto) {
  std::vector<double> state(proto.values().begin(), proto.values().end());
  // Env::SetState checks the size; a NaN would poison the physics silently, so it stops here.
  for (size_t i = 0; i < state.size(); ++i) {
    if (!std::isfinite(state[i])) {
      return absl::InvalidArgumentError(absl::StrCat("state value ", i, " is ", state[i], "; states must be finite"));
    }
  }
  return state;
}

// ---- core -> wire --------------------------------------------------------------------------

void ImageToProto(const sim::Image& image, v1::Image* proto) {
  proto->set_width_px(image.width_px);
  proto->set_height_px(image.height_px);
  proto->set_rgb(reinterpret_cast<const char*>(image.rgb.data()), image.rgb.size());
}

void ObservationToProto(const sim::Observation& obs, v1::Observation* proto) {
  proto->set_time_s(obs.time_s);
  proto->set_step(obs.step);
  auto& low_dim = *proto->mutable_low_dim();
  for (const auto& [key, values] : obs.low_dim) {
    low_dim[key].mutable_values()->Add(values.begin(), values.end());
  }
  for (const auto& [name, image] : obs.images) {  // std::map: sorted by name
    v1::NamedImage* named = proto->add_images();
    named->set_name(name);
    ImageToProto(image, named->mutable_image());
  }
}

void TaskInfoToProto(const sim::TaskSpec& spec, v1::TaskInfo* proto) {
  proto->set_task_id(spec.id);
  proto->set_kind(sim::TaskKindName(spec.kind));
  proto->set_instruction(spec.instruction);
  proto->set_horizon_steps(spec.horizon_steps);
  for (const sim::Subtask& subtask : spec.subtasks) proto->add_subtask_objects(subtask.object);
  for (const sim::ResetSkill& skill : spec.reset_skills) {
    v1::ResetSkillInfo* info = proto->add_reset_skills();
    info->set_object(skill.object);
    info->set_instruction(skill.instruction);
    for (const std::string& predicate : skill.ood_predicates) info->add_ood_predicates(predicate);
  }
}

template <typename Map, typename ProtoMap>
void CopyMap(const Map& from, ProtoMap* to) {
  for (const auto& [key, value] : from) (*to)[key] = value;
}

// ---- state by layout -----------------------------------------------------------------------

absl::Status SetStateByLayout(sim::Env& env, const v1::SimState& proto) {
  ASSIGN_OR_RETURN(std::vector<double> state, StateFromProto(proto));
  switch (proto.layout()) {
    case v1::STATE_LAYOUT_UNSPECIFIED:
    case v1::STATE_LAYOUT_FULL: return env.SetState(state);
    case v1::STATE_LAYOUT_FLAT: return env.SetFlatState(state);
    default:
      return absl::InvalidArgumentError(absl::StrCat("state layout ", static_cast<int>(proto.layout()), " is unknown"));
  }
}

absl::StatusOr<std::vector<double>> GetStateByLayout(const sim::Env& env, v1::StateLayout layout) {
  switch (layout) {
    case v1::STATE_LAYOUT_UNSPECIFIED:
    case v1::STATE_LAYOUT_FULL: return env.GetState();
    case v1::STATE_LAYOUT_FLAT: return env.GetFlatState();
    default:
      return absl::InvalidArgumentError(absl::StrCat("state layout ", static_cast<int>(layout), " is unknown"));
  }
}

}  // namespace

// ---- construction --------------------------------------------------------------------------

absl::StatusOr<std::unique_ptr<SimServiceImpl>> SimServiceImpl::Create(const SimServiceOptions& options,
                                                                      metrics::Registry& registry) {
  if (options.max_sessions < 1) {
    return absl::InvalidArgumentError(absl::StrCat("max_sessions = ", options.max_sessions, " must be at least 1"));
  }
  SimServiceOptions normalised = options;
  if (normalised.config_dir.empty()) normalised.config_dir = sim::DefaultTaskConfigDir();

  // Every task config is loaded and validated now, so a broken file stops start-up, not a client.
  ASSIGN_OR_RETURN(std::vector<std::string> task_ids, sim::ListTaskIds(normalised.config_dir));
  if (task_ids.empty()) {
    return absl::FailedPreconditionError(absl::StrCat("no task configs in '", normalised.config_dir, "'"));
  }
  std::map<std::string, sim::TaskSpec> specs;
  for (const std::string& task_id : task_ids) {
    ASSIGN_OR_RETURN(sim::TaskSpec spec, sim::LoadTaskSpec(normalised.config_dir, task_id));
    specs.emplace(task_id, std::move(spec));
  }

  std::unique_ptr<SimServiceImpl> service(new SimServiceImpl(normalised, std::move(specs)));
  ASSIGN_OR_RETURN(metrics::GaugeFamily active,
                   registry.AddGaugeFamily("flare_sim_active_sessions", "Open simulator sessions."));
  ASSIGN_OR_RETURN(service->active_sessions_, active.WithLabels({}));
  ASSIGN_OR_RETURN(metrics::HistogramFamily render,
                   registry.AddHistogramFamily("flare_sim_render_seconds", "Wall time of one Render call.",
                                               metrics::DefaultLatencyBuckets_s()));
  ASSIGN_OR_RETURN(service->render_seconds_, render.WithLabels({}));
  ASSIGN_OR_RETURN(metrics::CounterFamily steps,
                   registry.AddCounterFamily("flare_sim_steps_total", "Control steps simulated."));
  ASSIGN_OR_RETURN(metrics::HistogramFamily step_seconds,
                   registry.AddHistogramFamily("flare_sim_step_seconds",
                                               "Wall time of one control step, observation included.",
                                               metrics::DefaultLatencyBuckets_s()));
  // One series per known task up front: the label set is small and fixed, and series exist at 0.
  for (const auto& [task_id, spec] : service->specs_) {
    TaskMetrics& task_metrics = service->task_metrics_[task_id];
    ASSIGN_OR_RETURN(task_metrics.steps, steps.WithLabels({{"task", task_id}}));
    ASSIGN_OR_RETURN(task_metrics.step_seconds, step_seconds.WithLabels({{"task", task_id}}));
  }
  service->active_sessions_.Set(0);
  return service;
}

SimServiceImpl::SimServiceImpl(const SimServiceOptions& options, std::map<std::string, sim::TaskSpec> specs)
    : options_(options), specs_(std::move(specs)) {}

SimServiceImpl::~SimServiceImpl() = default;

int SimServiceImpl::active_sessions() const {
  absl::MutexLock lock(&sessions_mu_);
  return static_cast<int>(sessions_.size());
}

template <typename Fn>
absl::Status SimServiceImpl::WithSession(const std::string& session_id, Fn&& fn) {
  RETURN_IF_ERROR(CheckSessionId(session_id));
  std::shared_ptr<Session> session;
  {
    absl::MutexLock lock(&sessions_mu_);
    auto it = sessions_.find(session_id);
    if (it != sessions_.end()) session = it->second;
  }
  if (session == nullptr) return absl::NotFoundError(absl::StrCat("no session '", session_id, "'"));
  absl::MutexLock lock(&session->mu);
  if (session->closed) return absl::NotFoundError(absl::StrCat("session '", session_id, "' was closed"));
  return fn(*session);
}

// ---- RPC bodies ----------------------------------------------------------------------------

absl::Status SimServiceImpl::DoCreateSession(const v1::CreateSessionRequest& request,
                                             v1::CreateSessionResponse* response) {
  auto spec_it = specs_.find(request.task_id());
  if (spec_it == specs_.end()) {
    std::vector<std::string> known;
    for (const auto& [task_id, spec] : specs_) known.push_back(task_id);
    return absl::NotFoundError(
        absl::StrCat("unknown task '", request.task_id(), "'; known tasks: ", absl::StrJoin(known, ", ")));
  }
  const sim::TaskSpec& spec = spec_it->second;

  auto session = std::make_shared<Session>();
  session->task_id = spec.id;
  ASSIGN_OR_RETURN(session->image_width_px,
                   ImageSide("image_width_px", request.image_width_px(), kDefaultImageSide_px));
  ASSIGN_OR_RETURN(session->image_height_px,
                   ImageSide("image_height_px", request.image_height_px(), kDefaultImageSide_px));
  session->render_images = request.render_images();
  session->metrics = &task_metrics_.at(spec.id);

  // Reserve a slot first, so that concurrent creations cannot overshoot the limit.
  {
    absl::MutexLock lock(&sessions_mu_);
    const int open = static_cast<int>(sessions_.size()) + pending_sessions_;
    if (open >= options_.max_sessions) {
      return absl::ResourceExhaustedError(absl::StrCat("the server holds its maximum of ", options_.max_sessions,
                                                       " sessions; close one or use another server"));
    }
    ++pending_sessions_;
  }
  // Gives the slot back on every path out, an exception from the core included.
  bool slot_released = false;
  absl::Cleanup release_slot = [&] {
    if (slot_released) return;
    absl::MutexLock lock(&sessions_mu_);
    --pending_sessions_;
  };

  sim::EnvOptions env_options;
  env_options.image_width_px = session->image_width_px;
  env_options.image_height_px = session->image_height_px;
  env_options.render_images = session->render_images;
  absl::StatusOr<std::unique_ptr<sim::Env>> env = sim::Env::Create(spec, env_options);
  const absl::Status create_status = env.status();
  int state_size = 0;
  std::vector<std::string> object_names;
  if (create_status.ok()) {
    state_size = (*env)->StateSize();
    object_names = (*env)->ObjectNames();
    absl::MutexLock session_lock(&session->mu);  // not shared yet; the lock keeps the annotations honest
    session->env = std::move(env).value();
  }

  absl::MutexLock lock(&sessions_mu_);
  --pending_sessions_;
  slot_released = true;
  if (!create_status.ok()) return create_status;
  std::string session_id;
  do {
    session_id = absl::StrFormat("%016x", absl::Uniform<uint64_t>(id_bitgen_));
  } while (sessions_.count(session_id) > 0);
  sessions_.emplace(session_id, std::move(session));
  active_sessions_.Set(static_cast<double>(sessions_.size()));

  response->set_session_id(session_id);
  TaskInfoToProto(spec, response->mutable_task());
  response->set_state_size(state_size);
  for (const std::string& name : object_names) response->add_object_names(name);
  response->set_control_period_s(sim::kControlPeriod_s);
  return absl::OkStatus();
}

absl::Status SimServiceImpl::DoReset(const v1::ResetRequest& request, v1::ResetResponse* response) {
  return WithSession(request.session_id(), [&](Session& session) ABSL_EXCLUSIVE_LOCKS_REQUIRED(session.mu) {
    sim::Env& env = *session.env;
    // A failed reset (e.g. a bad initial state) leaves the session as it was, not half reset.
    const std::vector<double> previous = env.GetState();
    absl::Status status = env.Reset(request.seed());
    if (status.ok() && request.has_initial_state()) status = SetStateByLayout(env, request.initial_state());
    if (!status.ok()) {
      env.SetState(previous).IgnoreError();  // its own state always fits
      return status;
    }
    ObservationToProto(env.Observe(session.render_images), response->mutable_observation());
    return absl::OkStatus();
  });
}

absl::Status SimServiceImpl::DoStep(const v1::StepRequest& request, v1::StepResponse* response) {
  ASSIGN_OR_RETURN(const sim::Action action, ActionFromProto(request.action()));
  return WithSession(request.session_id(), [&](Session& session) ABSL_EXCLUSIVE_LOCKS_REQUIRED(session.mu) {
    sim::Env& env = *session.env;
    const Clock::time_point start = Clock::now();
    ASSIGN_OR_RETURN(const sim::StepResult result, env.Step(action));
    ObservationToProto(env.Observe(session.render_images), response->mutable_observation());
    session.metrics->step_seconds.Observe(SecondsSince(start));
    session.metrics->steps.Increment();

    response->set_reward(result.reward);
    response->set_success(result.success);
    response->set_done(result.done);
    CopyMap(env.SubtaskSignals(), response->mutable_subtask_signals());
    CopyMap(env.OodPredicates(), response->mutable_ood_predicates());
    PoseToProto(result.target_pose_W, response->mutable_target_pose_world());
    return absl::OkStatus();
  });
}

absl::Status SimServiceImpl::DoGetState(const v1::GetStateRequest& request, v1::GetStateResponse* response) {
  return WithSession(request.session_id(), [&](Session& session) ABSL_EXCLUSIVE_LOCKS_REQUIRED(session.mu) {
    ASSIGN_OR_RETURN(const std::vector<double> state, GetStateByLayout(*session.env, request.layout()));
    v1::SimState* proto = response->mutable_state();
    proto->set_layout(request.layout() == v1::STATE_LAYOUT_FLAT ? v1::STATE_LAYOUT_FLAT : v1::STATE_LAYOUT_FULL);
    proto->mutable_values()->Add(state.begin(), state.end());
    return absl::OkStatus();
  });
}

absl::Status SimServiceImpl::DoSetState(const v1::SetStateRequest& request, v1::SetStateResponse* response) {
  return WithSession(request.session_id(), [&](Session& session) ABSL_EXCLUSIVE_LOCKS_REQUIRED(session.mu) {
    RETURN_IF_ERROR(SetStateByLayout(*session.env, request.state()));
    ObservationToProto(session.env->Observe(session.render_images), response->mutable_observation());
    return absl::OkStatus();
  });
}

absl::Status SimServiceImpl::DoInjectFault(const v1::InjectFaultRequest& request,
                                           v1::InjectFaultResponse* response) {
  sim::Fault fault;
  ASSIGN_OR_RETURN(fault.kind, FaultKindFromProto(request.kind()));
  if (!std::isfinite(request.magnitude())) {
    return absl::InvalidArgumentError(absl::StrCat("fault magnitude ", request.magnitude(), " is not finite"));
  }
  fault.object = request.object();
  fault.magnitude = request.magnitude();
  fault.seed = request.seed();
  return WithSession(request.session_id(), [&](Session& session) ABSL_EXCLUSIVE_LOCKS_REQUIRED(session.mu) {
    RETURN_IF_ERROR(session.env->InjectFault(fault));
    ObservationToProto(session.env->Observe(session.render_images), response->mutable_observation());
    return absl::OkStatus();
  });
}

absl::Status SimServiceImpl::DoRender(const v1::RenderRequest& request, v1::RenderResponse* response) {
  if (request.camera().empty()) return absl::InvalidArgumentError("camera is empty");
  return WithSession(request.session_id(), [&](Session& session) ABSL_EXCLUSIVE_LOCKS_REQUIRED(session.mu) {
    ASSIGN_OR_RETURN(const int width_px, ImageSide("width_px", request.width_px(), session.image_width_px));
    ASSIGN_OR_RETURN(const int height_px, ImageSide("height_px", request.height_px(), session.image_height_px));
    const Clock::time_point start = Clock::now();
    ASSIGN_OR_RETURN(const sim::Image image, session.env->Render(request.camera(), width_px, height_px));
    render_seconds_.Observe(SecondsSince(start));
    ImageToProto(image, response->mutable_image());
    return absl::OkStatus();
  });
}

absl::Status SimServiceImpl::DoGetPrivilegedState(const v1::GetPrivilegedStateRequest& request,
                                                  v1::GetPrivilegedStateResponse* response) {
  return WithSession(request.session_id(), [&](Session& session) ABSL_EXCLUSIVE_LOCKS_REQUIRED(session.mu) {
    const sim::Env& env = *session.env;
    v1::PrivilegedState* state = response->mutable_state();
    state->set_time_s(env.time_s());
    state->set_step(env.step_count());
    PoseToProto(env.EefPose_W(), state->mutable_eef_pose_world());
    for (const std::string& object : env.ObjectNames()) {
      PoseToProto(env.ObjectPose_W(object), &(*state->mutable_object_poses_world())[object]);
      if (env.IsGrasping(object)) state->add_grasped_objects(object);
    }
    for (const std::string& object : env.LooseMovingObjects()) state->add_moving_objects(object);
    state->set_gripper_opening_m(env.GripperOpening_m());
    state->set_lid_angle_rad(env.LidAngle_rad());
    CopyMap(env.OodPredicates(), state->mutable_ood_predicates());
    CopyMap(env.SubtaskSignals(), state->mutable_subtask_signals());
    state->set_success(env.Success());
    return absl::OkStatus();
  });
}

absl::Status SimServiceImpl::DoCloseSession(const v1::CloseSessionRequest& request) {
  RETURN_IF_ERROR(CheckSessionId(request.session_id()));
  std::shared_ptr<Session> session;
  {
    absl::MutexLock lock(&sessions_mu_);
    auto it = sessions_.find(request.session_id());
    if (it == sessions_.end()) return absl::NotFoundError(absl::StrCat("no session '", request.session_id(), "'"));
    session = std::move(it->second);
    sessions_.erase(it);
    active_sessions_.Set(static_cast<double>(sessions_.size()));
  }
  // Waits for a call in progress on it; calls queued behind it then see `closed`.
  absl::MutexLock lock(&session->mu);
  session->closed = true;
  session->env.reset();  // free the model now, not when the last waiting call lets go
  return absl::OkStatus();
}

// ---- gRPC overrides: validate, call the body, map the status --------------------------------

grpc::Status SimServiceImpl::ListTasks(grpc::ServerContext*, const v1::ListTasksRequest*,
                                       v1::ListTasksResponse* response) {
  for (const auto& [task_id, spec] : specs_) TaskInfoToProto(spec, response->add_tasks());
  return grpc::Status::OK;
}

grpc::Status SimServiceImpl::CreateSession(grpc::ServerContext*, const v1::CreateSessionRequest* request,
                                           v1::CreateSessionResponse* response) {
  return ToGrpcStatus(GuardExceptions("CreateSession", [&] { return DoCreateSession(*request, response); }));
}

grpc::Status SimServiceImpl::Reset(grpc::ServerContext*, const v1::ResetRequest* request,
                                   v1::ResetResponse* response) {
  return ToGrpcStatus(GuardExceptions("Reset", [&] { return DoReset(*request, response); }));
}

grpc::Status SimServiceImpl::Step(grpc::ServerContext*,
                                  grpc::ServerReaderWriter<v1::StepResponse, v1::StepRequest>* stream) {
  v1::StepRequest request;
  v1::StepResponse response;
  // Read returns false when the client half-closes or the call is cancelled (deadline, shutdown).
  while (stream->Read(&request)) {
    response.Clear();
    const absl::Status status = GuardExceptions("Step", [&] { return DoStep(request, &response); });
    if (!status.ok()) return ToGrpcStatus(status);
    if (!stream->Write(response)) break;  // the client has gone
  }
  return grpc::Status::OK;
}

grpc::Status SimServiceImpl::GetState(grpc::ServerContext*, const v1::GetStateRequest* request,
                                      v1::GetStateResponse* response) {
  return ToGrpcStatus(GuardExceptions("GetState", [&] { return DoGetState(*request, response); }));
}

grpc::Status SimServiceImpl::SetState(grpc::ServerContext*, const v1::SetStateRequest* request,
                                      v1::SetStateResponse* response) {
  return ToGrpcStatus(GuardExceptions("SetState", [&] { return DoSetState(*request, response); }));
}

grpc::Status SimServiceImpl::InjectFault(grpc::ServerContext*, const v1::InjectFaultRequest* request,
                                         v1::InjectFaultResponse* response) {
  return ToGrpcStatus(GuardExceptions("InjectFault", [&] { return DoInjectFault(*request, response); }));
}

grpc::Status SimServiceImpl::Render(grpc::ServerContext*, const v1::RenderRequest* request,
                                    v1::RenderResponse* response) {
  return ToGrpcStatus(GuardExceptions("Render", [&] { return DoRender(*request, response); }));
}

grpc::Status SimServiceImpl::GetPrivilegedState(grpc::ServerContext*, const v1::GetPrivilegedStateRequest* request,
                                                v1::GetPrivilegedStateResponse* response) {
  return ToGrpcStatus(GuardExceptions("GetPrivilegedState", [&] { return DoGetPrivilegedState(*request, response); }));
}

grpc::Status SimServiceImpl::CloseSession(grpc::ServerContext*, const v1::CloseSessionRequest* request,
                                          v1::CloseSessionResponse*) {
  return ToGrpcStatus(GuardExceptions("CloseSession", [&] { return DoCloseSession(*request); }));
}

}  // namespace flare::services
