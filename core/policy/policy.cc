#include "core/policy/policy.h"
#include "core/common/clock.h"

#include <algorithm>
#include <chrono>
#include <filesystem>
#include <random>

#include "absl/strings/str_cat.h"
#include "absl/synchronization/mutex.h"
#include "core/policy/adapter.h"
#include "core/policy/rgb_obs.h"
#include "core/policy/safetensors.h"
#include "core/policy/torchscript_model.h"
#include "core/policy/vla_net.h"
#include "core/sim/still.h"

namespace flare::policy {
namespace {

namespace fs = std::filesystem;

// The flow head's starting noise for one request: standard normal values from a generator seeded by
// the request's features and instruction, so the same observation always gives the same chunk (a
// rollout is reproducible from its seed, as with the regression head) whatever batch it shares.
void FlowNoiseForRequest(const std::vector<float>& features, const std::string& instruction, float* out, int64_t n) {
  uint64_t h = 1469598103934665603ull;
  auto mix = [&h](const void* data, size_t bytes) {
    const auto* p = static_cast<const unsigned char*>(data);
    for (size_t i = 0; i < bytes; ++i) h = (h ^ p[i]) * 1099511628211ull;
  };
  mix(features.data(), features.size() * sizeof(float));
  mix(instruction.data(), instruction.size());
  std::mt19937_64 rng(h);
  std::normal_distribution<float> normal(0.0f, 1.0f);
  for (int64_t i = 0; i < n; ++i) out[i] = normal(rng);
}
using internal::AdapterRows;
using internal::TorchAdapter;
using internal::VlaNet;

using ::flare::NowS;

struct Entry {
  TorchAdapter adapter;                                                  // VlaNet models
  std::shared_ptr<const internal::TorchScriptAdapter> ts_adapter;        // TorchScript models
  torch::Tensor act_mean, act_std;  // [1, K * A]: the adapter's own action normalisation, or undefined
  AdapterInfo info;
};

}  // namespace

struct Policy::Impl {
  // Exactly one of the two backends: FLARE's own network, or a user's TorchScript module.
  std::unique_ptr<VlaNet> net;
  std::unique_ptr<internal::TorchScriptModel> ts;
  std::string adapter_root;
  torch::Tensor obs_mean, obs_std, act_mean, act_std;

  mutable absl::Mutex registry_mu;
  std::map<std::string, std::shared_ptr<const Entry>> registry ABSL_GUARDED_BY(registry_mu);

  // Readers run forward passes; Merge/Unmerge take it exclusively.
  mutable absl::Mutex net_mu;
  std::shared_ptr<const Entry> merged ABSL_GUARDED_BY(net_mu);

  mutable absl::Mutex lang_mu;
  std::map<std::string, torch::Tensor> lang_cache ABSL_GUARDED_BY(lang_mu);

  torch::Tensor Lang(const std::string& instruction) {
    {
      absl::MutexLock l(&lang_mu);
      auto it = lang_cache.find(instruction);
      if (it != lang_cache.end()) return it->second;
    }
    const ModelConfig& c = net->config();
    std::vector<int64_t> tok = Tokenize(instruction, c.vocab_size, c.max_tokens);
    torch::Tensor t = torch::from_blob(tok.data(), {1, static_cast<int64_t>(tok.size())}, torch::kLong).clone();
    torch::Tensor emb;
    {
      torch::NoGradGuard g;
      absl::ReaderMutexLock l(&net_mu);
      emb = net->EncodeInstruction(t);
    }
    absl::MutexLock l(&lang_mu);
    lang_cache[instruction] = emb;
    return emb;
  }
};

Policy::Policy(std::unique_ptr<Impl> impl) : impl_(std::move(impl)) {}
Policy::~Policy() = default;

absl::StatusOr<std::unique_ptr<Policy>> Policy::Load(const std::string& model_dir, const PolicyOptions& options) {
  if (options.num_threads > 0) torch::set_num_threads(options.num_threads);
  const std::string config_path = (fs::path(model_dir) / kModelConfigFile).string();
  auto text = ReadFileToString(config_path);
  if (!text.ok()) return text.status();
  auto impl = std::make_unique<Impl>();
  if (internal::IsTorchScriptConfig(*text)) {
    auto spec = internal::ParseTorchScriptConfig(*text, config_path);
    if (!spec.ok()) return spec.status();
    auto ts = internal::TorchScriptModel::Load(model_dir, *spec);
    if (!ts.ok()) return ts.status();
    impl->ts = std::move(*ts);
  } else {
    auto config = ParseModelConfig(*text, config_path);
    if (!config.ok()) return config.status();
    auto weights = ReadSafetensors((fs::path(model_dir) / kModelWeightsFile).string());
    if (!weights.ok()) return weights.status();
    try {
      impl->net = std::make_unique<VlaNet>(*config);
      if (auto s = impl->net->FromSafetensors(*weights); !s.ok()) {
        return absl::InvalidArgumentError(absl::StrCat(model_dir, ": ", s.message()));
      }
      const Normalizer& n = config->norm;
      auto vec = [](const std::vector<float>& v) {
        return torch::from_blob(const_cast<float*>(v.data()), {1, static_cast<int64_t>(v.size())}, torch::kFloat).clone();
      };
      impl->obs_mean = vec(n.obs_mean);
      impl->obs_std = vec(n.obs_std);
      impl->act_mean = vec(n.act_mean).repeat({1, config->chunk});
      impl->act_std = vec(n.act_std).repeat({1, config->chunk});
    } catch (const c10::Error& e) {
      return absl::InternalError(absl::StrCat("libtorch: ", e.what_without_backtrace()));
    }
  }
  impl->adapter_root = options.adapter_root.empty() ? (fs::path(model_dir) / "adapters").string() : options.adapter_root;
  std::unique_ptr<Policy> policy(new Policy(std::move(impl)));
  std::error_code ec;
  if (options.load_all_adapters && fs::is_directory(policy->impl_->adapter_root, ec)) {
    std::vector<std::string> names;
    for (const auto& e : fs::directory_iterator(policy->impl_->adapter_root)) {
      if (e.is_directory() && fs::exists(e.path() / kAdapterConfigFile)) names.push_back(e.path().filename().string());
    }
    std::sort(names.begin(), names.end());
    for (const auto& name : names) {
      auto info = policy->LoadAdapter(name, name);
      if (!info.ok()) return info.status();
    }
  }
  return policy;
}

absl::StatusOr<AdapterInfo> Policy::LoadAdapter(const std::string& adapter_id, const std::string& path, bool replace) {
  if (adapter_id.empty()) return absl::InvalidArgumentError("adapter_id is empty");
  if (adapter_id == kBaseAdapterId) {
    return absl::InvalidArgumentError(absl::StrCat("adapter_id '", kBaseAdapterId, "' is reserved for the bare backbone"));
  }
  const double t0 = NowS();
  auto dir = ResolveInsideRoot(impl_->adapter_root, path);
  if (!dir.ok()) return dir.status();
  if (!replace) {
    absl::MutexLock l(&impl_->registry_mu);
    if (impl_->registry.count(adapter_id)) {
      return absl::AlreadyExistsError(absl::StrCat("adapter '", adapter_id, "' is already loaded (set replace)"));
    }
  }
  auto adapter = ReadPeftAdapter(*dir);
  if (!adapter.ok()) return adapter.status();
  auto entry = std::make_shared<Entry>();
  try {
    if (impl_->ts) {
      auto t = impl_->ts->MakeAdapter(*adapter);
      if (!t.ok()) return t.status();
      entry->ts_adapter = std::move(*t);
    } else {
      auto t = internal::FromLoraAdapter(*adapter, *impl_->net);
      if (!t.ok()) return t.status();
      entry->adapter = std::move(*t);
    }
    const LoraConfig& lc = adapter->config;
    if (!lc.action_mean.empty()) {
      const ModelConfig& c = config();
      if (impl_->ts) {
        return absl::FailedPreconditionError(absl::StrCat(
            "adapter '", adapter_id, "' carries its own action normalisation, which TorchScript models do not apply"));
      }
      if (static_cast<int>(lc.action_mean.size()) != c.action_dim) {
        return absl::FailedPreconditionError(absl::StrCat("adapter '", adapter_id, "' normalises ", lc.action_mean.size(),
                                                          " action dimensions but the model has ", c.action_dim));
      }
      auto row = [&](const std::vector<float>& v) {
        return torch::from_blob(const_cast<float*>(v.data()), {1, static_cast<int64_t>(v.size())}, torch::kFloat)
            .repeat({1, c.chunk});
      };
      entry->act_mean = row(lc.action_mean);
      entry->act_std = row(lc.action_std);
    }
  } catch (const c10::Error& e) {
    return absl::InternalError(absl::StrCat("libtorch: ", e.what_without_backtrace()));
  }
  AdapterInfo& info = entry->info;
  info.adapter_id = adapter_id;
  info.path = *dir;
  info.rank = adapter->config.r;
  info.alpha = adapter->config.lora_alpha;
  info.target_modules = adapter->config.target_modules;
  info.task_id = adapter->config.task_id;
  info.reset_object = adapter->config.reset_object;
  info.instruction = adapter->config.instruction;
  info.parameter_count = adapter->ParameterCount();
  info.memory_bytes = entry->ts_adapter ? internal::TorchScriptModel::MemoryBytes(*entry->ts_adapter)
                                        : entry->adapter.MemoryBytes();
  info.load_s = NowS() - t0;
  if (!info.instruction.empty() && impl_->net) impl_->Lang(info.instruction);  // warm the cache off the request path
  absl::MutexLock l(&impl_->registry_mu);
  if (!replace && impl_->registry.count(adapter_id)) {
    return absl::AlreadyExistsError(absl::StrCat("adapter '", adapter_id, "' is already loaded (set replace)"));
  }
  impl_->registry[adapter_id] = entry;
  return info;
}

absl::Status Policy::UnloadAdapter(const std::string& adapter_id) {
  std::shared_ptr<const Entry> removed;
  {
    absl::MutexLock l(&impl_->registry_mu);
    auto it = impl_->registry.find(adapter_id);
    if (it == impl_->registry.end()) return absl::NotFoundError(absl::StrCat("adapter '", adapter_id, "' is not loaded"));
    removed = it->second;
    impl_->registry.erase(it);
  }
  absl::MutexLock l(&impl_->net_mu);
  if (impl_->net && impl_->merged == removed) {
    impl_->net->Unmerge();
    impl_->merged.reset();
  }
  return absl::OkStatus();
}

std::vector<AdapterInfo> Policy::ListAdapters() const {
  absl::MutexLock l(&impl_->registry_mu);
  std::vector<AdapterInfo> out;
  for (const auto& [id, e] : impl_->registry) out.push_back(e->info);
  return out;
}

absl::StatusOr<AdapterInfo> Policy::GetAdapter(const std::string& adapter_id) const {
  absl::MutexLock l(&impl_->registry_mu);
  auto it = impl_->registry.find(adapter_id);
  if (it == impl_->registry.end()) return absl::NotFoundError(absl::StrCat("adapter '", adapter_id, "' is not loaded"));
  return it->second->info;
}

std::vector<absl::StatusOr<InferResult>> Policy::InferBatch(const std::vector<InferRequest>& requests) {
  const ModelConfig& c = config();
  std::vector<absl::StatusOr<InferResult>> results(requests.size(), absl::UnknownError("not run"));
  // Validate each row and snapshot its adapter.
  std::vector<int> rows;
  std::vector<std::vector<float>> feats;
  std::vector<std::shared_ptr<const Entry>> entries;
  std::vector<std::string> instructions;
  const bool rgb = !impl_->ts && c.obs_mode == "rgb";
  std::vector<uint8_t> pixels;  // rgb: [rows, cameras, S, S, 3]
  for (size_t i = 0; i < requests.size(); ++i) {
    const InferRequest& r = requests[i];
    std::shared_ptr<const Entry> entry;
    if (r.adapter_id != kBaseAdapterId) {
      absl::MutexLock l(&impl_->registry_mu);
      auto it = impl_->registry.find(r.adapter_id);
      if (it == impl_->registry.end()) {
        results[i] = absl::NotFoundError(
            r.adapter_id.empty() ? std::string("request names no adapter (use \"base\" for the bare backbone)")
                                 : absl::StrCat("adapter '", r.adapter_id, "' is not loaded"));
        continue;
      }
      entry = it->second;
    }
    auto f = impl_->ts ? impl_->ts->Features(r.low_dim)
             : rgb     ? ProprioFeatures(r.low_dim)
                       : LowDimFeatures(r.low_dim, c.max_objects, c.near_field_m, c.object_axes, c.still_cap_steps);
    if (!f.ok()) {
      results[i] = f.status();
      continue;
    }
    if (rgb) {
      std::vector<uint8_t> row;
      if (auto s = AppendCameraImages(r.images, c, &row); !s.ok()) {
        results[i] = s;
        continue;
      }
      pixels.insert(pixels.end(), row.begin(), row.end());
    }
    rows.push_back(static_cast<int>(i));
    feats.push_back(std::move(*f));
    instructions.push_back(!r.instruction.empty() || !entry ? r.instruction : entry->info.instruction);
    entries.push_back(std::move(entry));
  }
  if (rows.empty()) return results;
  if (impl_->ts) {
    std::vector<const internal::TorchScriptAdapter*> ts_adapters;
    for (const auto& e : entries) ts_adapters.push_back(e ? e->ts_adapter.get() : nullptr);
    const double t0 = NowS();
    auto y = impl_->ts->Run(feats, instructions, ts_adapters);
    const double dt = NowS() - t0;
    const int K = c.chunk, A = c.action_dim;
    for (size_t i = 0; i < rows.size(); ++i) {
      if (!y.ok()) {
        results[rows[i]] = y.status();
        continue;
      }
      InferResult res;
      res.batch_size = static_cast<int>(rows.size());
      res.inference_s = dt;
      res.chunk.resize(K);
      for (int k = 0; k < K; ++k)
        for (int d = 0; d < A; ++d) res.chunk[k][d] = (*y)[i * K * A + k * A + d];
      results[rows[i]] = std::move(res);
    }
    return results;
  }
  try {
    torch::NoGradGuard no_grad;
    const int64_t n = static_cast<int64_t>(rows.size()), F = c.FeatureDim();
    torch::Tensor x = torch::empty({n, F}, torch::kFloat);
    for (int64_t i = 0; i < n; ++i) std::memcpy(x.data_ptr<float>() + i * F, feats[i].data(), F * sizeof(float));
    x = (x - impl_->obs_mean) / impl_->obs_std;
    std::vector<torch::Tensor> langs;
    for (const auto& s : instructions) langs.push_back(impl_->Lang(s));
    torch::Tensor lang = torch::cat(langs, 0);
    // Group rows by adapter: one group for a uniform batch (no gather), else index lists.
    std::map<const TorchAdapter*, std::vector<int64_t>> groups;
    for (int64_t i = 0; i < n; ++i) groups[entries[i] ? &entries[i]->adapter : nullptr].push_back(i);
    std::vector<AdapterRows> adapter_rows;
    for (auto& [a, idx] : groups) {
      if (a == nullptr) continue;
      AdapterRows g;
      g.adapter = a;
      if (static_cast<int64_t>(idx.size()) != n) g.rows = torch::tensor(idx, torch::kLong);
      adapter_rows.push_back(g);
    }
    const double t0 = NowS();
    torch::Tensor y;
    {
      absl::ReaderMutexLock l(&impl_->net_mu);
      const torch::Tensor images = rgb ? internal::ImagesToTensor(pixels.data(), n, c) : torch::Tensor();
      torch::Tensor noise;
      if (c.head == "flow") {
        const int64_t KA = static_cast<int64_t>(c.chunk) * c.action_dim;
        noise = torch::empty({n, KA}, torch::kFloat);
        for (int64_t i = 0; i < n; ++i) FlowNoiseForRequest(feats[i], instructions[i], noise.data_ptr<float>() + i * KA, KA);
      }
      y = impl_->net->Forward(x, images, lang, adapter_rows, false, noise);
    }
    // Each row is decoded with its adapter's action normalisation when it has one, else the backbone's.
    torch::Tensor act_mean = impl_->act_mean, act_std = impl_->act_std;
    if (std::any_of(entries.begin(), entries.end(), [](const auto& e) { return e && e->act_mean.defined(); })) {
      act_mean = act_mean.repeat({n, 1});
      act_std = act_std.repeat({n, 1});
      for (int64_t i = 0; i < n; ++i) {
        if (!entries[i] || !entries[i]->act_mean.defined()) continue;
        act_mean[i].copy_(entries[i]->act_mean[0]);
        act_std[i].copy_(entries[i]->act_std[0]);
      }
    }
    y = (y * act_std + act_mean).clamp(-1.0, 1.0).contiguous();
    const double dt = NowS() - t0;
    const float* p = y.data_ptr<float>();
    const int K = c.chunk, A = c.action_dim;
    for (int64_t i = 0; i < n; ++i) {
      InferResult res;
      res.batch_size = static_cast<int>(n);
      res.inference_s = dt;
      res.chunk.resize(K);
      for (int k = 0; k < K; ++k)
        for (int d = 0; d < A; ++d) res.chunk[k][d] = p[i * K * A + k * A + d];
      results[rows[i]] = std::move(res);
    }
  } catch (const c10::Error& e) {
    for (int i : rows) results[i] = absl::InternalError(absl::StrCat("libtorch: ", e.what_without_backtrace()));
  }
  return results;
}

absl::StatusOr<InferResult> Policy::Infer(const InferRequest& request) {
  return std::move(InferBatch({request})[0]);
}

absl::Status Policy::Merge(const std::string& adapter_id) {
  std::shared_ptr<const Entry> entry;
  {
    absl::MutexLock l(&impl_->registry_mu);
    auto it = impl_->registry.find(adapter_id);
    if (it == impl_->registry.end()) return absl::NotFoundError(absl::StrCat("adapter '", adapter_id, "' is not loaded"));
    entry = it->second;
  }
  if (impl_->ts) return absl::OkStatus();  // TorchScript adapters are always merged (own module copy)
  absl::MutexLock l(&impl_->net_mu);
  impl_->net->Merge(&entry->adapter);
  impl_->merged = entry;
  return absl::OkStatus();
}

void Policy::Unmerge() {
  if (impl_->ts) return;
  absl::MutexLock l(&impl_->net_mu);
  impl_->net->Unmerge();
  impl_->merged.reset();
}

const ModelConfig& Policy::config() const { return impl_->ts ? impl_->ts->spec().model : impl_->net->config(); }
std::vector<std::string> Policy::RequiredLowDimKeys() const {
  if (impl_->ts) return impl_->ts->RequiredLowDimKeys();
  if (config().obs_mode == "rgb") return {"robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos"};
  std::vector<std::string> keys = {"robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos", "object"};
  if (config().still_cap_steps > 0) keys.push_back(sim::kStillStepsKey);
  return keys;
}
bool Policy::is_torchscript() const { return impl_->ts != nullptr; }
const std::string& Policy::adapter_root() const { return impl_->adapter_root; }
int Policy::CachedInstructions() const {
  absl::MutexLock l(&impl_->lang_mu);
  return static_cast<int>(impl_->lang_cache.size());
}

}  // namespace flare::policy
