#include "core/reset/mining.h"

#include <algorithm>
#include <filesystem>
#include <fstream>
#include <memory>
#include <random>
#include <sstream>

#include <nlohmann/json.hpp>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/strings/strip.h"
#include "core/arbiter/episode_io.h"
#include "core/arbiter/parse.h"
#include "core/augment/source.h"
#include "core/common/json_lines.h"
#include "core/common/status_macros.h"
#include "core/data/hdf5_writer.h"
#include "core/reset/demos.h"
#include "core/sim/env.h"
#include "core/sim/expert.h"
#include "core/sim/failure_scene.h"
#include "core/sim/model_builder.h"

namespace flare::reset {
namespace {

using nlohmann::json;
namespace fs = std::filesystem;

absl::Status Bad(const std::string& where, const std::string& what) {
  return absl::InvalidArgumentError(absl::StrCat(where, ": ", what));
}

json AnalysisJson(const arbiter::FailureAnalysis& a) {
  return {{"failure_reason", a.failure_reason},
          {"recovery_strategy", arbiter::RecoveryStrategyName(a.recovery_strategy)},
          {"reset_object", a.reset_object.empty() ? json() : json(a.reset_object)},
          {"error_group", a.error_group},
          {"failure_timestep", a.failure_timestep},
          {"failure_description", a.failure_description},
          {"confidence", a.confidence},
          {"backend", a.backend}};
}

// When and how each skill's failure is staged (see MakeSyntheticFailures).
struct FaultPlan {
  std::string trigger_phase;  // inject when the expert enters this phase; empty: at a random early step
  sim::FaultKind kind = sim::FaultKind::kToppleObject;
  std::string object;
  bool expert_continues = false;  // the expert runs on after the fault (the lid closes on the pod)
  double magnitude = 0.1;         // the fault's magnitude (displace: metres)
  std::string stop_phase;         // with expert_continues: the expert stops when it enters this phase
  int delay_steps = 0;            // inject this many steps after the trigger phase begins
  bool lean_on_cube_b = false;    // instead of a fault: stage the cube leaning against cube B
};

// Sets cube C leaning against a random side face of cube B, `tilt_rad` from upright (the raised
// edge against B, so the face rests on it), cube A moved clear when in the way; settled. The sim's
// faults leave a toppled cube lying flat on a face (no failure), so this failure is staged.
absl::Status LeanCubeCOnB(sim::Env& env, uint64_t seed, double tilt_rad, int face) {
  sim::SceneLayout layout;
  for (const auto& n : env.ObjectNames()) layout.X_WO[n] = env.ObjectPose_W(n);
  const Pose B = layout.X_WO.at("cubeB");
  Eigen::Vector3d d = B.q * (face % 2 == 0 ? Eigen::Vector3d::UnitX() : Eigen::Vector3d::UnitY());
  if (face >= 2) d = -d;
  d.z() = 0;
  d.normalize();
  const Eigen::Vector3d k = Eigen::Vector3d::UnitZ().cross(d);
  const double a = 0.02, extent = a * (std::cos(tilt_rad) + std::sin(tilt_rad));
  Pose C;
  C.q = (Eigen::Quaterniond(Eigen::AngleAxisd(tilt_rad, k)) * B.q).normalized();
  C.p = B.p + d * (0.025 + extent + 0.001);
  C.p.z() = sim::kTableTop_m + extent + 0.001;
  layout.X_WO["cubeC"] = C;
  Pose& A = layout.X_WO.at("cubeA");
  if (std::hypot(A.p.x() - C.p.x(), A.p.y() - C.p.y()) < 0.08 || std::hypot(A.p.x() - B.p.x(), A.p.y() - B.p.y()) < 0.07) {
    A.p = B.p - 0.10 * d;
    A.p.z() = sim::kTableTop_m + 0.022;
  }
  if (std::abs(C.p.x()) > 0.35 || std::abs(C.p.y()) > 0.35 || std::abs(A.p.x()) > 0.35 || std::abs(A.p.y()) > 0.35) {
    return absl::OutOfRangeError("staged cubes would leave the table");
  }
  return env.ResetToLayout(seed, layout);
}

bool PlanFor(const std::string& skill, FaultPlan* p) {
  if (skill == "coffee_pod") *p = {"", sim::FaultKind::kToppleObject, "coffee_pod", false};
  else if (skill == "coffee_machine_lid") {
    // The seated pod nudged 2.8 cm onto the holder's rim just before the lid is pushed shut on it.
    // The task expert then pushes the lid over; it stops before pressing the lid down, so the lid
    // comes to rest on the pod.
    *p = {"lid_over", sim::FaultKind::kDisplaceObject, "coffee_pod", true, 0.028, "lid_press"};
  }
  else if (skill == "cubeC") {
    *p = FaultPlan{};
    p->object = "cubeC";
    p->lean_on_cube_b = true;
  }
  else if (skill == "tripod") *p = {"", sim::FaultKind::kToppleObject, "tripod", false};
  else if (skill == "piece_1") *p = {"release_piece_1", sim::FaultKind::kToppleObject, "piece_1", false};
  else if (skill == "piece_2") *p = {"release_piece_2", sim::FaultKind::kToppleObject, "piece_2", false};
  else return false;
  return true;
}

}  // namespace

absl::StatusOr<std::vector<MinedFailure>> ReadMinedFailures(const std::string& path, const sim::TaskSpec& spec) {
  const fs::path dir = fs::path(path).parent_path();
  arbiter::AnalysisConstraints c;
  for (const auto& s : spec.reset_skills) c.resettable_objects.push_back(s.object);
  std::vector<MinedFailure> out;
  const absl::Status read = ForEachJsonLine(path, [&](const json& j, const std::string& where) -> absl::Status {
    for (const char* key : {"episode_id", "task_id", "dataset", "demo"}) {
      if (!j.contains(key) || !j[key].is_string()) return Bad(where, absl::StrCat("field '", key, "' must be a string"));
    }
    if (!j.contains("analysis") || !j["analysis"].is_object()) return Bad(where, "field 'analysis' must be an object");
    MinedFailure f;
    f.episode_id = j["episode_id"];
    f.task_id = j["task_id"];
    f.dataset_path = (dir / j["dataset"].get<std::string>()).string();
    f.demo = j["demo"];
    auto a = arbiter::ParseFailureAnalysis(j["analysis"].dump(), c);
    if (!a.ok()) return Bad(where, absl::StrCat("field 'analysis': ", a.status().message()));
    f.analysis = *std::move(a);
    // Provenance the arbiter's parser does not read: which backend made the analysis.
    if (j["analysis"].contains("backend") && j["analysis"]["backend"].is_string()) f.analysis.backend = j["analysis"]["backend"];
    if (j.contains("fault")) f.fault_json = j["fault"].dump();
    out.push_back(std::move(f));
    return absl::OkStatus();
  });
  if (!read.ok()) return read;
  return out;
}

absl::Status WriteMinedFailures(const std::string& path, const std::vector<MinedFailure>& failures) {
  const fs::path dir = fs::path(path).parent_path();
  std::string text;
  for (const auto& f : failures) {
    json line = {{"episode_id", f.episode_id},
                 {"task_id", f.task_id},
                 {"dataset", fs::relative(f.dataset_path, dir.empty() ? fs::path(".") : dir).string()},
                 {"demo", f.demo},
                 {"analysis", AnalysisJson(f.analysis)},
                 {"fault", json::parse(f.fault_json, nullptr, false)}};
    absl::StrAppend(&text, line.dump(), "\n");
  }
  return arbiter::WriteFileAtomically(path, text);
}

std::vector<std::string> ErrorGroupBodies(const sim::TaskSpec& spec, const std::string& skill,
                                          const std::vector<std::string>& analysis_group, const sim::Env& env) {
  const std::vector<std::string> bodies = env.ObjectNames();
  std::vector<std::string> group;
  auto add = [&](const std::string& name) {
    if (std::find(bodies.begin(), bodies.end(), name) != bodies.end() &&
        std::find(group.begin(), group.end(), name) == group.end())
      group.push_back(name);
  };
  if (const sim::ResetSkill* s = sim::FindResetSkill(spec, skill)) {
    for (const auto& g : s->error_group) add(g);
  }
  for (const auto& g : analysis_group) add(g);
  for (size_t i = 0; i < group.size(); ++i) {  // grows while touching objects are found
    for (const auto& b : bodies) {
      if (env.InContact(group[i], b)) add(b);
    }
  }
  // An anchor held off the table by a member it touches (a pod jammed on the machine's holder)
  // gives the lead to that support: stage 4 then places the group where the support goes (for a
  // "task_range" skill, the machine in its own range) and the anchor keeps its place on it.
  if (!group.empty()) {
    const Pose X_WA = env.ObjectPose_W(group[0]);
    if (X_WA.p.z() > sim::kTableTop_m + env.RestHeight_m(group[0]) + 0.02) {
      for (size_t i = 1; i < group.size(); ++i) {
        if (env.InContact(group[0], group[i]) && env.ObjectPose_W(group[i]).p.z() < X_WA.p.z()) {
          std::rotate(group.begin(), group.begin() + static_cast<long>(i), group.begin() + static_cast<long>(i) + 1);
          break;
        }
      }
    }
  }
  return group;
}

namespace {

using Readers = std::map<std::string, std::unique_ptr<data::DatasetReader>>;

// The recorded state [time, qpos, qvel] at the failure's timestep (its last step when -1), and
// that step; each dataset is opened once.
absl::StatusOr<std::pair<std::vector<double>, int>> StateAtFailure(const MinedFailure& f, Readers& readers) {
  auto& reader = readers[f.dataset_path];
  if (!reader) {
    ASSIGN_OR_RETURN(reader, data::DatasetReader::Open(f.dataset_path));
  }
  ASSIGN_OR_RETURN(data::EpisodeRecord rec, reader->ReadDemo(f.demo));
  if (rec.states.empty()) return absl::InvalidArgumentError(absl::StrCat(f.dataset_path, " ", f.demo, " has no states"));
  const int last = static_cast<int>(rec.states.size()) - 1;
  const int t = std::clamp(f.analysis.failure_timestep < 0 ? last : f.analysis.failure_timestep, 0, last);
  return std::make_pair(std::move(rec.states[t]), t);
}

}  // namespace

absl::StatusOr<std::vector<std::vector<double>>> FailureStates(const std::vector<MinedFailure>& failures,
                                                               const std::string& skill) {
  Readers readers;
  std::vector<std::vector<double>> states;
  for (const MinedFailure& f : failures) {
    if (f.analysis.recovery_strategy != arbiter::RecoveryStrategy::kReset) continue;
    if (!skill.empty() && f.analysis.reset_object != skill) continue;
    ASSIGN_OR_RETURN(auto state, StateAtFailure(f, readers));
    states.push_back(std::move(state.first));
  }
  return states;
}

absl::StatusOr<ExtractSummary> ExtractAssets(const sim::TaskSpec& spec, const std::vector<MinedFailure>& failures,
                                             const std::string& out_dir, const std::string& skill_filter) {
  std::error_code ec;
  fs::create_directories(out_dir, ec);
  if (ec) return absl::PermissionDeniedError(absl::StrCat(out_dir, ": ", ec.message()));
  ASSIGN_OR_RETURN(auto env, sim::Env::Create(spec));
  Readers readers;
  ExtractSummary sum;
  for (const MinedFailure& f : failures) {
    const arbiter::FailureAnalysis& a = f.analysis;
    if (f.task_id != spec.id) {
      ++sum.skipped["other task"];
      continue;
    }
    if (a.recovery_strategy != arbiter::RecoveryStrategy::kReset) {
      ++sum.skipped["not a reset failure"];
      continue;
    }
    if (!skill_filter.empty() && a.reset_object != skill_filter) {
      ++sum.skipped["other skill"];
      continue;
    }
    ASSIGN_OR_RETURN(auto state_and_step, StateAtFailure(f, readers));
    const int t = state_and_step.second;
    if (auto s = env->SetFlatState(state_and_step.first); !s.ok()) {
      return absl::InvalidArgumentError(absl::StrCat(f.dataset_path, " ", f.demo, " step ", t, ": ", s.message()));
    }
    // Where the failure left the hand (kept in the asset, relative to the group once at rest).
    const Pose X_WE_failure = env->EefPose_W();
    const bool gripper_closed = env->GripperOpening_m() < 0.07;  // not fully open (0.08 m)
    // Settle: hold the arm, open the hand, step until no object moves.
    ASSIGN_OR_RETURN(const int settle_steps, sim::SettleWithArmHeld(*env));
    // A failure that undid itself while settling (a cube tumbling flat) is no failure to reset.
    if (const sim::ResetSkill* skill = sim::FindResetSkill(spec, a.reset_object)) {
      const auto preds = env->OodPredicates();
      bool holds = skill->ood_predicates.empty();
      for (const auto& p : skill->ood_predicates) holds = holds || (preds.count(p) && preds.at(p));
      if (!holds) {
        ++sum.skipped["no longer a failure once at rest"];
        continue;
      }
    }
    const std::vector<std::string> group = ErrorGroupBodies(spec, a.reset_object, a.error_group, *env);
    const json source = {{"episode_id", f.episode_id}, {"dataset", f.dataset_path}, {"demo", f.demo},
                         {"failure_timestep", t},      {"settle_steps", settle_steps},
                         {"backend", a.backend},      {"fault", json::parse(f.fault_json, nullptr, false)}};
    auto asset = sim::ExtractFailureAsset(*env, a.reset_object, group, source.dump());
    if (!asset.ok()) {
      if (asset.status().code() != absl::StatusCode::kFailedPrecondition) return asset.status();
      ++sum.skipped[absl::StrCat("not resting: ", asset.status().message().substr(0, 40))];
      continue;
    }
    asset->hand = sim::FailureAssetHand{Compose(Inverse(*asset->X_WG_failure), X_WE_failure), gripper_closed};
    const std::string file = (fs::path(out_dir) / absl::StrCat(spec.id, "_", a.reset_object, "_", f.episode_id, ".json")).string();
    RETURN_IF_ERROR(arbiter::WriteFileAtomically(file, sim::FailureAssetToJson(*asset) + "\n"));
    ++sum.assets_per_skill[a.reset_object];
    sum.files.push_back(file);
  }
  return sum;
}

absl::StatusOr<std::vector<MinedFailure>> MakeSyntheticFailures(const sim::TaskSpec& spec, const SyntheticOptions& o,
                                                                const std::string& out_dir) {
  std::error_code ec;
  fs::create_directories(out_dir, ec);
  if (ec) return absl::PermissionDeniedError(absl::StrCat(out_dir, ": ", ec.message()));
  ASSIGN_OR_RETURN(auto env, sim::Env::Create(spec));
  const std::string dataset = (fs::path(out_dir) / "rollouts.hdf5").string();
  data::DatasetWriterOptions wo;
  wo.env_name = augment::EnvNameFromTaskId(spec.id);
  wo.task_id = spec.id;
  wo.env_kwargs_json = sim::EnvKwargsJson(spec);
  wo.overwrite = true;
  wo.store_images = false;
  ASSIGN_OR_RETURN(auto writer, data::DatasetWriter::Create(dataset, wo));
  std::vector<MinedFailure> out;
  int episode = 0;
  for (const sim::ResetSkill& skill : spec.reset_skills) {
    if (!o.skill_filter.empty() && skill.object != o.skill_filter) continue;
    FaultPlan plan;
    if (!PlanFor(skill.object, &plan)) continue;
    for (int i = 0; i < o.episodes_per_skill; ++i, ++episode) {
      const uint64_t seed = o.seed + static_cast<uint64_t>(episode);
      RETURN_IF_ERROR(env->Reset(seed));
      ASSIGN_OR_RETURN(auto expert, sim::ScriptedExpert::Create(spec, seed));
      std::mt19937_64 rng(seed ^ 0x5EED5EEDULL);
      if (plan.lean_on_cube_b) {
        const double tilt = (33.0 + static_cast<double>(rng() % 8)) * M_PI / 180.0;
        const absl::Status staged = LeanCubeCOnB(*env, seed, tilt, static_cast<int>(rng() % 4));
        if (absl::IsOutOfRange(staged)) continue;
        RETURN_IF_ERROR(staged);
      }
      const int early_step = 3 + static_cast<int>(rng() % 15);
      sim::Fault fault{plan.kind, plan.object, plan.magnitude, seed};
      EpisodeRecorder recorder(*env);
      std::vector<bool> predicate_held;
      int fault_step = -1, hold_left = 30, phase_since = -1;
      sim::Action hold{};
      const int max_steps = spec.horizon_steps;
      for (int t = 0; t < max_steps; ++t) {
        if (fault_step < 0 && plan.lean_on_cube_b) {
          fault_step = 0;
        } else if (fault_step < 0) {
          if (!plan.trigger_phase.empty() && phase_since < 0 && expert->PhaseName() == plan.trigger_phase) phase_since = t;
          const bool trigger = plan.trigger_phase.empty() ? t == early_step
                                                          : phase_since >= 0 && t == phase_since + plan.delay_steps;
          if (trigger) {
            RETURN_IF_ERROR(env->InjectFault(fault));
            fault_step = t;
          }
        }
        const bool expert_turn = fault_step < 0 || (plan.expert_continues && !expert->Finished() &&
                                                     expert->PhaseName() != plan.stop_phase);
        if (!expert_turn && hold_left-- <= 0) break;
        recorder.Before(*env);
        const auto preds = env->OodPredicates();
        bool held = false;
        for (const auto& p : skill.ood_predicates) held = held || (preds.count(p) && preds.at(p));
        predicate_held.push_back(held);
        sim::Action a = hold;  // after the fault: a stalled policy
        if (expert_turn) {
          a = expert->Act(*env);
          hold = {0, 0, 0, 0, 0, 0, a[6]};
        }
        ASSIGN_OR_RETURN(sim::StepResult r, env->Step(a));
        recorder.After(a, r);
      }
      // Keep it when the skill's predicates hold at the end; the failure begins where they last began.
      if (fault_step < 0 || predicate_held.empty() || !predicate_held.back() || env->Success()) continue;
      int t_fail = static_cast<int>(predicate_held.size()) - 1;
      while (t_fail > 0 && predicate_held[t_fail - 1]) --t_fail;
      MinedFailure f;
      f.episode_id = absl::StrFormat("%s-%s-%04d", spec.id, skill.object, i);
      f.task_id = spec.id;
      f.dataset_path = dataset;
      f.demo = absl::StrCat("demo_", writer->NumDemos());
      f.analysis.failure_reason = plan.lean_on_cube_b ? "cube C leaning against cube B"
                                                      : absl::StrCat(sim::FaultKindName(plan.kind), " of ", plan.object);
      f.analysis.recovery_strategy = arbiter::RecoveryStrategy::kReset;
      f.analysis.reset_object = skill.object;
      // The arbiter's form: the skill's own name leads the group (it may be a part, such as the lid).
      f.analysis.error_group = {skill.object};
      for (const auto& g : skill.error_group)
        if (g != skill.object) f.analysis.error_group.push_back(g);
      f.analysis.failure_timestep = t_fail;
      f.analysis.failure_description = "synthetic failure staged by fault injection";
      f.analysis.confidence = 1.0;
      f.analysis.backend = "synthetic_fault";
      f.analysis.from_privileged_state = true;
      f.fault_json = json{{"kind", plan.lean_on_cube_b ? "staged_lean_on_cubeB" : sim::FaultKindName(plan.kind)}, {"object", plan.object}, {"step", fault_step},
                          {"seed", seed}}.dump();
      RETURN_IF_ERROR(writer->AppendDemo(recorder.Finish(*env, false)));
      out.push_back(std::move(f));
    }
  }
  if (writer->NumDemos() == 0) {
    return absl::FailedPreconditionError(absl::StrCat("no synthetic failure of task ", spec.id,
                                                      " showed its skill's predicates (try more episodes)"));
  }
  RETURN_IF_ERROR(writer->Finalize());
  RETURN_IF_ERROR(WriteMinedFailures((fs::path(out_dir) / "failures.jsonl").string(), out));
  return out;
}

}  // namespace flare::reset
