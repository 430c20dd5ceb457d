#include "core/orchestrator/local_links.h"

#include "absl/strings/str_cat.h"
#include "core/arbiter/arbiter.h"
#include "core/policy/policy.h"

namespace flare::orch {

LocalPolicy::LocalPolicy(std::shared_ptr<policy::Policy> policy) : policy_(std::move(policy)) {}

absl::StatusOr<std::vector<sim::Action>> LocalPolicy::Infer(const PolicyQuery& query) {
  policy::InferRequest req;
  req.adapter_id = query.adapter_id;
  req.low_dim = query.observation.low_dim;
  req.images = query.observation.images;  // present when the sim renders them for an rgb policy
  req.instruction = query.instruction;
  absl::StatusOr<policy::InferResult> r = policy_->Infer(req);
  if (!r.ok()) return r.status();
  std::vector<sim::Action> out;
  out.reserve(r->chunk.size());
  for (const policy::Action7& a : r->chunk) out.push_back(a);
  return out;
}

OracleMonitor::OracleMonitor(std::shared_ptr<const arbiter::TaskCatalog> catalog) : catalog_(std::move(catalog)) {}

absl::StatusOr<MonitorVerdict> OracleMonitor::Judge(const MonitorQuery& query) {
  absl::StatusOr<const arbiter::TaskCatalog::Entry*> entry = catalog_->Find(query.task_id);
  if (!entry.ok()) return entry.status();
  const arbiter::Verdict v = (*entry)->oracle.VerdictFromPredicates(query.frame.ood_predicates, query.frame.step,
                                                                     query.resetting ? query.reset_object : "",
                                                                     query.frame.grasped_objects, query.frame.eef_pose_W);
  MonitorVerdict out;
  out.confidence = v.confidence;
  out.rationale = absl::StrCat("[oracle] ", v.rationale);
  if (v.unrecoverable) {
    out.kind = MonitorVerdict::Kind::kUnrecoverable;
  } else if (v.undecided) {
    out.kind = MonitorVerdict::Kind::kUndecided;
  } else if (!v.reset_skill.empty()) {
    out.kind = MonitorVerdict::Kind::kReset;
    out.reset_object = v.reset_skill;
  } else {
    out.kind = query.resetting ? MonitorVerdict::Kind::kSceneValid : MonitorVerdict::Kind::kContinue;
  }
  return out;
}

}  // namespace flare::orch
