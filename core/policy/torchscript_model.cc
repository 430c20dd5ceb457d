#include "core/policy/torchscript_model.h"

#include <torch/script.h>

#include <cmath>
#include <cstring>
#include <filesystem>
#include <set>
#include <sstream>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"
#include "absl/strings/str_split.h"
#include "core/policy/safetensors.h"
#include "core/sim/still.h"
#include "nlohmann/json.hpp"

namespace flare::policy::internal {
namespace {

using json = nlohmann::json;
namespace fs = std::filesystem;

// Replaces the tensor at a dotted path ("head.fc.weight") of a module: parameters and buffers alike.
void SetTensorAt(torch::jit::Module module, const std::string& path, const torch::Tensor& t) {
  std::vector<std::string> parts = absl::StrSplit(path, '.');
  for (size_t i = 0; i + 1 < parts.size(); ++i) module = module.attr(parts[i]).toModule();
  module.setattr(parts.back(), t);
}

}  // namespace

class TorchScriptAdapter {
 public:
  torch::jit::Module module;  // the base module's tensors, except the merged adapted weights
  int64_t merged_bytes = 0;
};

struct TorchScriptModel::Impl {
  torch::jit::Module base;
  torch::Tensor obs_mean, obs_std;  // [1, F]
  torch::Tensor act_mean, act_std;  // [1, 1, A]

  // One group of rows through one module; INTERNAL-worthy failures come back as a message.
  absl::StatusOr<torch::Tensor> Forward(torch::jit::Module module, const torch::Tensor& x, const torch::Tensor& tokens,
                                        int chunk, int action_dim) const {
    torch::jit::IValue out = module.forward({x, tokens});
    if (!out.isTensor()) {
      return absl::InternalError(absl::StrCat("forward returned a ", out.tagKind(), ", expected a Tensor [B, K, 7]"));
    }
    torch::Tensor y = out.toTensor();
    const std::vector<int64_t> want = {x.size(0), chunk, action_dim};
    if (std::vector<int64_t>(y.sizes().begin(), y.sizes().end()) != want || !y.is_floating_point()) {
      std::ostringstream got;
      got << y.sizes() << " " << y.dtype();
      return absl::InternalError(absl::StrCat("forward returned ", got.str(), ", expected [", want[0], ", ", chunk,
                                              ", ", action_dim, "] floating point"));
    }
    return y.to(torch::kFloat);
  }
};

bool IsTorchScriptConfig(const std::string& json_text) {
  try {
    json j = json::parse(json_text);
    return j.is_object() && j.contains("format") && j["format"] == kTorchScriptFormat;
  } catch (const json::exception&) {
    return false;
  }
}

absl::StatusOr<TorchScriptConfig> ParseTorchScriptConfig(const std::string& json_text, const std::string& source) {
  auto bad = [&](const std::string& what) { return absl::InvalidArgumentError(absl::StrCat(source, ": ", what)); };
  json j;
  try {
    j = json::parse(json_text);
  } catch (const json::exception& e) {
    return bad(absl::StrCat("not valid JSON: ", e.what()));
  }
  if (!j.is_object()) return bad("not a JSON object");
  static const std::set<std::string> kKnown = {"format",       "module_file", "chunk",        "action_dim",
                                               "features",     "max_objects", "near_field_m", "object_axes", "still_cap_steps",
                                               "low_dim_keys", "vocab_size",  "max_tokens",   "normalization",
                                               "description"};
  for (const auto& [k, v] : j.items()) {
    if (!kKnown.count(k)) return bad(absl::StrCat("unknown field '", k, "' (known: ", absl::StrJoin(kKnown, ", "), ")"));
  }
  if (!j.contains("format") || j["format"] != kTorchScriptFormat) return bad("format must be \"torchscript\"");
  TorchScriptConfig c;
  ModelConfig& m = c.model;
  m.head = "torchscript";
  m.hidden = 0;
  m.obs_mode = "low_dim";
  auto get_int = [&](const char* key, int lo, int hi, bool required, int* out) -> absl::Status {
    if (!j.contains(key)) {
      return required ? bad(absl::StrCat(key, " is required (an integer in [", lo, ", ", hi, "])")) : absl::OkStatus();
    }
    if (!j[key].is_number_integer() || j[key].get<int64_t>() < lo || j[key].get<int64_t>() > hi) {
      return bad(absl::StrCat(key, " must be an integer in [", lo, ", ", hi, "] (got ", j[key].dump(), ")"));
    }
    *out = j[key].get<int>();
    return absl::OkStatus();
  };
  if (auto s = get_int("chunk", 1, 128, true, &m.chunk); !s.ok()) return s;
  if (auto s = get_int("action_dim", 7, 7, false, &m.action_dim); !s.ok()) return s;
  if (auto s = get_int("vocab_size", 4, 1 << 20, false, &m.vocab_size); !s.ok()) return s;
  if (auto s = get_int("max_tokens", 2, 256, false, &m.max_tokens); !s.ok()) return s;
  if (j.contains("module_file")) {
    if (!j["module_file"].is_string()) return bad("module_file must be a file name");
    c.module_file = j["module_file"].get<std::string>();
    const fs::path p(c.module_file);
    if (c.module_file.empty() || p.has_parent_path() || c.module_file == "." || c.module_file == "..") {
      return bad(absl::StrCat("module_file '", c.module_file, "' must be a plain file name inside the model directory"));
    }
  }
  if (j.contains("features")) {
    if (!j["features"].is_string() || (j["features"] != "flare_low_dim" && j["features"] != "concat")) {
      return bad(absl::StrCat("features must be \"flare_low_dim\" or \"concat\" (got ", j["features"].dump(), ")"));
    }
    c.features = j["features"].get<std::string>();
  }
  if (c.features == "flare_low_dim") {
    if (j.contains("low_dim_keys")) return bad("low_dim_keys is only for features \"concat\"");
    if (auto s = get_int("max_objects", 1, 16, false, &m.max_objects); !s.ok()) return s;
    // The same near-field and tilt features as the native models'.
    if (auto s = ParseLowDimFeatureOptions(j, source, &m); !s.ok()) return s;
    c.feature_dim = m.FeatureDim();
  } else {
    for (const char* key : {"max_objects", "near_field_m", "object_axes", "still_cap_steps"}) {
      if (j.contains(key)) return bad(absl::StrCat(key, " is only for features \"flare_low_dim\""));
    }
    if (!j.contains("low_dim_keys") || !j["low_dim_keys"].is_array() || j["low_dim_keys"].empty()) {
      return bad("features \"concat\" needs low_dim_keys: a non-empty list of {\"key\", \"size\"[, \"pad\"]}");
    }
    std::set<std::string> seen;
    for (const json& e : j["low_dim_keys"]) {
      if (!e.is_object() || !e.contains("key") || !e["key"].is_string() || e["key"].get<std::string>().empty() ||
          !e.contains("size") || !e["size"].is_number_integer() || e["size"].get<int64_t>() < 1 ||
          e["size"].get<int64_t>() > 4096 || (e.contains("pad") && !e["pad"].is_boolean())) {
        return bad(absl::StrCat("low_dim_keys entry ", e.dump(),
                                " must be {\"key\": name, \"size\": 1..4096[, \"pad\": bool]}"));
      }
      LowDimKeySpec k{e["key"].get<std::string>(), e["size"].get<int>(), e.value("pad", false)};
      if (!seen.insert(k.key).second) return bad(absl::StrCat("low_dim_keys names '", k.key, "' twice"));
      c.feature_dim += k.size;
      c.keys.push_back(k);
    }
    m.max_objects = 0;
  }
  if (j.contains("normalization")) {
    const json& n = j["normalization"];
    if (!n.is_object()) return bad("normalization must be an object");
    auto vec = [&](const char* key, size_t size, bool positive, std::vector<float>* out) -> absl::Status {
      if (!n.contains(key) || !n[key].is_array() || n[key].size() != size) {
        return bad(absl::StrCat("normalization.", key, " must be a list of ", size, " numbers"));
      }
      for (const json& v : n[key]) {
        if (!v.is_number() || !std::isfinite(v.get<double>()) || (positive && v.get<double>() <= 0)) {
          return bad(absl::StrCat("normalization.", key, " holds ", v.dump(), positive ? " (must be > 0)" : ""));
        }
        out->push_back(v.get<float>());
      }
      return absl::OkStatus();
    };
    const size_t f = c.feature_dim, a = m.action_dim;
    if (auto s = vec("obs_mean", f, false, &m.norm.obs_mean); !s.ok()) return s;
    if (auto s = vec("obs_std", f, true, &m.norm.obs_std); !s.ok()) return s;
    if (auto s = vec("act_mean", a, false, &m.norm.act_mean); !s.ok()) return s;
    if (auto s = vec("act_std", a, true, &m.norm.act_std); !s.ok()) return s;
    c.normalize = true;
  }
  return c;
}

TorchScriptModel::TorchScriptModel(TorchScriptConfig spec, std::unique_ptr<Impl> impl)
    : spec_(std::move(spec)), impl_(std::move(impl)) {}
TorchScriptModel::~TorchScriptModel() = default;

absl::StatusOr<std::unique_ptr<TorchScriptModel>> TorchScriptModel::Load(const std::string& model_dir,
                                                                         const TorchScriptConfig& config) {
  const std::string path = (fs::path(model_dir) / config.module_file).string();
  std::error_code ec;
  if (!fs::is_regular_file(path, ec)) return absl::NotFoundError(absl::StrCat("no TorchScript module at ", path));
  auto impl = std::make_unique<Impl>();
  try {
    impl->base = torch::jit::load(path, torch::kCPU);
  } catch (const c10::Error& e) {
    return absl::InvalidArgumentError(absl::StrCat(path, ": not a loadable TorchScript archive: ", e.what_without_backtrace()));
  } catch (const std::exception& e) {
    return absl::InvalidArgumentError(absl::StrCat(path, ": not a loadable TorchScript archive: ", e.what()));
  }
  const char* kSignature = "forward(self, features: Tensor[B, F] float32, tokens: Tensor[B, T] int64) -> Tensor[B, K, 7]";
  try {
    impl->base.eval();
    auto method = impl->base.find_method("forward");
    if (!method) return absl::InvalidArgumentError(absl::StrCat(path, ": the module has no forward method; expected ", kSignature));
    const c10::FunctionSchema& schema = method->function().getSchema();
    std::ostringstream got;
    got << schema;
    const auto& args = schema.arguments();
    bool ok = args.size() == 3 && schema.returns().size() == 1 &&
              schema.returns()[0].type()->kind() == c10::TypeKind::TensorType;
    for (size_t i = 1; ok && i < args.size(); ++i) ok = args[i].type()->kind() == c10::TypeKind::TensorType;
    if (!ok) {
      return absl::InvalidArgumentError(
          absl::StrCat(path, ": forward has the signature ", got.str(), "; expected ", kSignature));
    }
    auto vec = [](const std::vector<float>& v) {
      return torch::from_blob(const_cast<float*>(v.data()), {1, static_cast<int64_t>(v.size())}, torch::kFloat).clone();
    };
    if (config.normalize) {
      const Normalizer& n = config.model.norm;
      impl->obs_mean = vec(n.obs_mean);
      impl->obs_std = vec(n.obs_std);
      impl->act_mean = vec(n.act_mean).view({1, 1, -1});
      impl->act_std = vec(n.act_std).view({1, 1, -1});
    }
  } catch (const c10::Error& e) {
    return absl::InvalidArgumentError(absl::StrCat(path, ": ", e.what_without_backtrace()));
  }
  std::unique_ptr<TorchScriptModel> model(new TorchScriptModel(config, std::move(impl)));
  // A probe batch of two rows checks what forward returns before anything is served.
  std::vector<std::vector<float>> probe(2, std::vector<float>(config.feature_dim, 0.0f));
  if (config.normalize) probe.assign(2, config.model.norm.obs_mean);
  auto out = model->Run(probe, {"", ""}, {nullptr, nullptr});
  if (!out.ok()) {
    return absl::InvalidArgumentError(absl::StrCat(path, ": a probe batch of 2 rows (F = ", config.feature_dim,
                                                   ", T = ", config.model.max_tokens, ") failed: ", out.status().message(),
                                                   "; expected ", kSignature));
  }
  return model;
}

std::vector<std::string> TorchScriptModel::RequiredLowDimKeys() const {
  if (spec_.features == "flare_low_dim") {
    std::vector<std::string> keys = {"robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos", "object"};
    if (spec_.model.still_cap_steps > 0) keys.push_back(sim::kStillStepsKey);
    return keys;
  }
  std::vector<std::string> out;
  for (const auto& k : spec_.keys) out.push_back(k.key);
  return out;
}

std::map<std::string, std::pair<int64_t, int64_t>> TorchScriptModel::LinearShapes() const {
  std::map<std::string, std::pair<int64_t, int64_t>> out;
  constexpr char kSuffix[] = ".weight";
  constexpr size_t kLen = sizeof(kSuffix) - 1;
  for (const auto& p : impl_->base.named_parameters(/*recurse=*/true)) {
    if (p.name.size() > kLen && p.name.compare(p.name.size() - kLen, kLen, kSuffix) == 0 && p.value.dim() == 2) {
      out[p.name.substr(0, p.name.size() - kLen)] = {p.value.size(0), p.value.size(1)};
    }
  }
  return out;
}

absl::StatusOr<std::vector<float>> TorchScriptModel::Features(
    const std::map<std::string, std::vector<double>>& low_dim) const {
  if (spec_.features == "flare_low_dim") {
    return LowDimFeatures(low_dim, spec_.model.max_objects, spec_.model.near_field_m, spec_.model.object_axes,
                          spec_.model.still_cap_steps);
  }
  std::vector<float> f;
  f.reserve(spec_.feature_dim);
  for (const LowDimKeySpec& k : spec_.keys) {
    auto it = low_dim.find(k.key);
    if (it == low_dim.end()) return absl::InvalidArgumentError(absl::StrCat("observation lacks low_dim key '", k.key, "'"));
    const auto& v = it->second;
    if (k.pad ? v.size() > static_cast<size_t>(k.size) : v.size() != static_cast<size_t>(k.size)) {
      return absl::InvalidArgumentError(absl::StrCat("observation key '", k.key, "' has ", v.size(), " values, expected ",
                                                     k.pad ? "at most " : "", k.size));
    }
    for (double x : v) {
      if (!std::isfinite(x)) return absl::InvalidArgumentError(absl::StrCat("observation key '", k.key, "' holds a non-finite value"));
      f.push_back(static_cast<float>(x));
    }
    for (size_t i = v.size(); i < static_cast<size_t>(k.size); ++i) f.push_back(0.0f);
  }
  return f;
}

absl::StatusOr<std::shared_ptr<const TorchScriptAdapter>> TorchScriptModel::MakeAdapter(const LoraAdapter& adapter) const {
  const auto shapes = LinearShapes();
  for (const auto& [module, f] : adapter.modules) {
    if (!shapes.count(module)) {
      return absl::FailedPreconditionError(absl::StrCat("adapter module '", module,
                                                        "': the TorchScript module has no 2-D parameter '", module,
                                                        ".weight'"));
    }
  }
  if (auto s = CheckAdapterFits(adapter, shapes); !s.ok()) return s;
  auto out = std::make_shared<TorchScriptAdapter>();
  try {
    torch::NoGradGuard no_grad;
    out->module = impl_->base.deepcopy();
    out->module.eval();
    // Share every tensor with the base module, then give the adapted weights their merged copies.
    for (const auto& p : impl_->base.named_parameters(true)) SetTensorAt(out->module, p.name, p.value);
    for (const auto& b : impl_->base.named_buffers(true)) SetTensorAt(out->module, b.name, b.value);
    std::map<std::string, torch::Tensor> base_params;
    for (const auto& p : impl_->base.named_parameters(true)) base_params[p.name] = p.value;
    const double scaling = adapter.config.scaling();
    for (const auto& [module, f] : adapter.modules) {
      const torch::Tensor& W = base_params.at(module + ".weight");
      torch::Tensor A = torch::from_blob(const_cast<float*>(f.A.data()), {adapter.config.r, f.in}, torch::kFloat);
      torch::Tensor B = torch::from_blob(const_cast<float*>(f.B.data()), {f.out, adapter.config.r}, torch::kFloat);
      torch::Tensor merged = (W.detach().to(torch::kFloat) + scaling * torch::matmul(B, A)).to(W.dtype()).contiguous();
      SetTensorAt(out->module, module + ".weight", merged);
      out->merged_bytes += merged.numel() * static_cast<int64_t>(merged.element_size());
    }
  } catch (const c10::Error& e) {
    return absl::InternalError(absl::StrCat("libtorch: ", e.what_without_backtrace()));
  }
  return std::shared_ptr<const TorchScriptAdapter>(std::move(out));
}

int64_t TorchScriptModel::MemoryBytes(const TorchScriptAdapter& adapter) { return adapter.merged_bytes; }

absl::StatusOr<std::vector<float>> TorchScriptModel::Run(const std::vector<std::vector<float>>& features,
                                                         const std::vector<std::string>& instructions,
                                                         const std::vector<const TorchScriptAdapter*>& adapters) const {
  const int64_t n = static_cast<int64_t>(features.size());
  const int64_t F = spec_.feature_dim, T = spec_.model.max_tokens;
  const int K = spec_.model.chunk, A = spec_.model.action_dim;
  if (instructions.size() != features.size() || adapters.size() != features.size()) {
    return absl::InternalError("Run: features, instructions and adapters differ in length");
  }
  if (n == 0) return std::vector<float>();
  try {
    torch::NoGradGuard no_grad;
    torch::Tensor x = torch::empty({n, F}, torch::kFloat);
    torch::Tensor tokens = torch::empty({n, T}, torch::kLong);
    for (int64_t i = 0; i < n; ++i) {
      if (static_cast<int64_t>(features[i].size()) != F) return absl::InternalError("Run: a feature row has the wrong size");
      std::memcpy(x.data_ptr<float>() + i * F, features[i].data(), F * sizeof(float));
      const std::vector<int64_t> tok = Tokenize(instructions[i], spec_.model.vocab_size, spec_.model.max_tokens);
      std::memcpy(tokens.data_ptr<int64_t>() + i * T, tok.data(), T * sizeof(int64_t));
    }
    if (spec_.normalize) x = (x - impl_->obs_mean) / impl_->obs_std;
    // Group rows by adapter: each group runs through its adapter's module.
    std::map<const TorchScriptAdapter*, std::vector<int64_t>> groups;
    for (int64_t i = 0; i < n; ++i) groups[adapters[i]].push_back(i);
    torch::Tensor y;
    if (groups.size() == 1) {
      const TorchScriptAdapter* a = groups.begin()->first;
      auto out = impl_->Forward(a ? a->module : impl_->base, x, tokens, K, A);
      if (!out.ok()) return out.status();
      y = *out;
    } else {
      y = torch::empty({n, K, A}, torch::kFloat);
      for (const auto& [a, idx] : groups) {
        torch::Tensor rows = torch::tensor(idx, torch::kLong);
        auto out = impl_->Forward(a ? a->module : impl_->base, x.index_select(0, rows), tokens.index_select(0, rows), K, A);
        if (!out.ok()) return out.status();
        y.index_copy_(0, rows, *out);
      }
    }
    if (spec_.normalize) y = y * impl_->act_std + impl_->act_mean;
    y = y.clamp(-1.0, 1.0).contiguous();
    return std::vector<float>(y.data_ptr<float>(), y.data_ptr<float>() + n * K * A);
  } catch (const c10::Error& e) {
    return absl::InternalError(absl::StrCat("TorchScript forward: ", e.what_without_backtrace()));
  } catch (const std::exception& e) {
    return absl::InternalError(absl::StrCat("TorchScript forward: ", e.what()));
  }
}

}  // namespace flare::policy::internal
