#include "services/orchestrator/farm_setup.h"

#include <algorithm>
#include <mutex>

#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"
#include "core/arbiter/arbiter.h"
#include "core/common/paths.h"
#include "core/orchestrator/inprocess.h"
#include "core/orchestrator/local_links.h"
#include "core/policy/policy.h"
#include "core/sim/task_spec.h"
#include "services/orchestrator/grpc_links.h"

#include <grpcpp/grpcpp.h>
#include "flare/v1/policy.grpc.pb.h"
#include "services/common/status_map.h"

namespace flare::orch {
namespace {

// What the farm needs to know of flare-policy at `address` before it starts: the adapters it has
// loaded, and the camera size every observation must carry (0: a low_dim model).
struct RemotePolicyFacts {
  std::vector<std::string> adapter_ids;
  int observation_image_px = 0;
};

absl::StatusOr<RemotePolicyFacts> AskRemotePolicy(const std::string& address, const services::ClientSecurity& security) {
  auto ch = services::MakeChannel(address, security);
  if (!ch->WaitForConnected(std::chrono::system_clock::now() + std::chrono::seconds(5))) {
    return absl::UnavailableError(absl::StrCat("flare-policy at ", address, " is unreachable"));
  }
  auto stub = v1::PolicyService::NewStub(ch);
  auto deadline = [](grpc::ClientContext* ctx) {
    ctx->set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(10));
  };
  auto failed = [&](const absl::Status& s, const char* rpc) {
    return absl::Status(s.code(), absl::StrCat("flare-policy at ", address, *rpc ? " " : "", rpc, ": ", s.message()));
  };
  RemotePolicyFacts facts;
  {
    v1::ListAdaptersResponse resp;
    grpc::ClientContext ctx;
    deadline(&ctx);
    if (auto s = services::FromGrpcStatus(stub->ListAdapters(&ctx, v1::ListAdaptersRequest(), &resp)); !s.ok()) {
      return failed(s, "");  // the first call: its message is the service's as it is
    }
    for (const auto& a : resp.adapters()) facts.adapter_ids.push_back(a.adapter_id());
  }
  v1::GetPolicyInfoResponse resp;
  grpc::ClientContext ctx;
  deadline(&ctx);
  if (auto s = services::FromGrpcStatus(stub->GetPolicyInfo(&ctx, v1::GetPolicyInfoRequest(), &resp)); !s.ok()) {
    return failed(s, "GetPolicyInfo");
  }
  facts.observation_image_px = resp.required_images_size() > 0 ? resp.image_size_px() : 0;
  return facts;
}

}  // namespace

absl::StatusOr<MethodAdapters> AdaptersFor(const std::string& task_id, Method method,
                                           const std::vector<std::string>& ids) {
  auto has = [&](const std::string& id) { return std::find(ids.begin(), ids.end(), id) != ids.end(); };
  MethodAdapters a;
  const bool base_family = method == Method::kBase || method == Method::kResetOnly || method == Method::kOracleResetOnly;
  // The first name present wins: <task>_base or <task>_noperturb (trained without perturbation &
  // bridging); <task>_retry or <task> (trained with it).
  const std::vector<std::string> names = base_family
                                             ? std::vector<std::string>{task_id + "_base", task_id + "_noperturb"}
                                             : std::vector<std::string>{task_id + "_retry", task_id};
  for (const std::string& n : names) {
    if (has(n)) {
      a.task_adapter_id = n;
      break;
    }
  }
  if (a.task_adapter_id.empty()) {
    return absl::InvalidArgumentError(absl::StrCat("method '", MethodName(method), "' on task '", task_id,
                                                   "' needs adapter '", absl::StrJoin(names, "' or '"),
                                                   "', which the policy lacks (",
                                                   ids.empty() ? "none loaded" : absl::StrJoin(ids, ", "), ")"));
  }
  if (MethodUsesMonitor(method)) {
    const std::string prefix = absl::StrCat(task_id, "_reset_");
    for (const std::string& id : ids) {
      if (absl::StartsWith(id, prefix)) a.reset_adapter_ids[id.substr(prefix.size())] = id;
    }
    // A reset skill is the object's, not the variant's: a d1 task takes its d0 variant's skill
    // for an object it has none of its own for.
    if (absl::EndsWith(task_id, "_d1")) {
      const std::string d0_prefix = absl::StrCat(task_id.substr(0, task_id.size() - 3), "_d0_reset_");
      for (const std::string& id : ids) {
        if (absl::StartsWith(id, d0_prefix)) a.reset_adapter_ids.emplace(id.substr(d0_prefix.size()), id);
      }
    }
  }
  return a;
}

absl::StatusOr<FarmSetup> MakeFarm(const FarmOptions& o) {
  FarmSetup setup;
  GrpcLinkOptions link_options;
  link_options.security = o.security;
  const std::string config_dir = o.config_dir.empty() ? sim::DefaultTaskConfigDir() : o.config_dir;
  std::vector<std::string> parts;

  // The policy first: an rgb policy needs every observation to carry its cameras at its size.
  if (o.policy_address.empty()) {
    const std::string dir = o.model_dir.empty() ? ProjectRoot() + "/models/vla_lowdim" : o.model_dir;
    absl::StatusOr<std::unique_ptr<policy::Policy>> p = policy::Policy::Load(dir);
    if (!p.ok()) return absl::Status(p.status().code(), absl::StrCat("policy model ", dir, ": ", p.status().message()));
    std::shared_ptr<policy::Policy> shared(std::move(*p));
    for (const policy::AdapterInfo& a : shared->ListAdapters()) setup.adapter_ids.push_back(a.adapter_id);
    if (shared->config().obs_mode == "rgb") link_options.observation_image_px = shared->config().image_size;
    setup.links.make_policy = [shared]() -> absl::StatusOr<std::unique_ptr<PolicyLink>> {
      return std::unique_ptr<PolicyLink>(new LocalPolicy(shared));
    };
    parts.push_back(absl::StrCat("policy: in-process (", dir, ")"));
  } else {
    absl::StatusOr<RemotePolicyFacts> facts = AskRemotePolicy(o.policy_address, o.security);
    if (!facts.ok()) return facts.status();
    setup.adapter_ids = facts->adapter_ids;
    link_options.observation_image_px = facts->observation_image_px;
    const std::string addr = o.policy_address;
    setup.links.make_policy = [addr, link_options]() { return ConnectPolicy(addr, link_options); };
    setup.links.check_adapter = [addr, link_options](const std::string& id) {
      return CheckAdapterLoaded(addr, id, link_options);
    };
    parts.push_back(absl::StrCat("policy: gRPC (", addr, ")"));
  }

  if (o.sim_addresses.empty()) {
    setup.links.num_sim_replicas = 1;
    const int obs_px = link_options.observation_image_px;
    setup.links.make_sim = [config_dir, obs_px](int) -> absl::StatusOr<std::unique_ptr<SimLink>> {
      return std::unique_ptr<SimLink>(new InProcessSim(config_dir, 84, obs_px));
    };
    parts.push_back("sim: in-process");
  } else {
    for (const std::string& addr : o.sim_addresses) {
      if (absl::StatusOr<std::unique_ptr<SimLink>> s = ConnectSim(addr, link_options); !s.ok()) return s.status();
    }
    const std::vector<std::string> addrs = o.sim_addresses;
    setup.links.num_sim_replicas = static_cast<int>(addrs.size());
    setup.links.make_sim = [addrs, link_options](int replica) { return ConnectSim(addrs[replica], link_options); };
    parts.push_back(absl::StrCat("sim: ", addrs.size(), " replica(s) over gRPC (", absl::StrJoin(addrs, ", "), ")"));
  }

  if (o.arbiter_address.empty()) {
    absl::StatusOr<std::shared_ptr<const arbiter::TaskCatalog>> cat = arbiter::TaskCatalog::Load(config_dir);
    if (!cat.ok()) return cat.status();
    std::shared_ptr<const arbiter::TaskCatalog> catalog = *cat;
    setup.links.make_monitor = [catalog](Method m) -> absl::StatusOr<std::unique_ptr<MonitorLink>> {
      if (!MethodUsesOracle(m)) {
        return absl::FailedPreconditionError(absl::StrCat(
            "method '", MethodName(m), "' needs an MLLM arbiter (--arbiter host:port); only 'oracle' and 'oracle_reset_only' run without one"));
      }
      return std::unique_ptr<MonitorLink>(new OracleMonitor(catalog));
    };
    parts.push_back("monitor: oracle in-process (privileged state)");
  } else {
    const std::string addr = o.arbiter_address, backend = o.arbiter_backend;
    setup.links.make_monitor = [addr, backend, link_options](Method m) {
      return ConnectMonitor(addr, MethodUsesOracle(m) ? "oracle" : backend, link_options);
    };
    parts.push_back(absl::StrCat("monitor: gRPC (", addr, ", backend ", backend.empty() ? "default" : backend,
                                 "; oracle for methods oracle and oracle_reset_only)"));
  }
  setup.description = absl::StrJoin(parts, "; ");
  return setup;
}

}  // namespace flare::orch
