#include "core/policy/adapter.h"

#include <cmath>
#include <filesystem>
#include <set>

#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "core/policy/safetensors.h"
#include "nlohmann/json.hpp"

namespace flare::policy {
namespace {

using json = nlohmann::json;
namespace fs = std::filesystem;

constexpr char kKeyPrefix[] = "base_model.model.";
constexpr char kSuffixA[] = ".lora_A.weight";
constexpr char kSuffixB[] = ".lora_B.weight";
constexpr char kActionMeanKey[] = "flare_action_mean";
constexpr char kActionStdKey[] = "flare_action_std";

// A metadata value holding a JSON array of finite numbers; `what` names it in errors.
absl::StatusOr<std::vector<float>> ParseFloatArray(const std::string& text, const std::string& what) {
  json j;
  try {
    j = json::parse(text);
  } catch (const json::exception& e) {
    return absl::InvalidArgumentError(absl::StrCat(what, " is not valid JSON: ", e.what()));
  }
  if (!j.is_array() || j.empty()) return absl::InvalidArgumentError(absl::StrCat(what, " must be a non-empty array of numbers"));
  std::vector<float> out;
  for (const json& v : j) {
    if (!v.is_number() || !std::isfinite(v.get<double>())) {
      return absl::InvalidArgumentError(absl::StrCat(what, " holds ", v.dump(), ", not a finite number"));
    }
    out.push_back(v.get<float>());
  }
  return out;
}

}  // namespace

bool LoraConfig::Targets(const std::string& module_path) const {
  for (const auto& t : target_modules) {
    if (module_path == t || absl::EndsWith(module_path, absl::StrCat(".", t))) return true;
  }
  return false;
}

int64_t LoraAdapter::ParameterCount() const {
  int64_t n = 0;
  for (const auto& [name, f] : modules) n += static_cast<int64_t>(f.A.size() + f.B.size());
  return n;
}

absl::StatusOr<LoraConfig> ParseLoraConfig(const std::string& json_text, const std::string& source) {
  auto bad = [&](const std::string& what) { return absl::InvalidArgumentError(absl::StrCat(source, ": ", what)); };
  json j;
  try {
    j = json::parse(json_text);
  } catch (const json::exception& e) {
    return bad(absl::StrCat("not valid JSON: ", e.what()));
  }
  if (!j.is_object()) return bad("not a JSON object");
  LoraConfig c;
  if (j.contains("peft_type") && !(j["peft_type"].is_string() && j["peft_type"].get<std::string>() == "LORA")) {
    return bad(absl::StrCat("peft_type is ", j["peft_type"].dump(), ", expected \"LORA\""));
  }
  if (!j.contains("r") || !j["r"].is_number_integer() || j["r"].get<int64_t>() <= 0 || j["r"].get<int64_t>() > 4096) {
    return bad(absl::StrCat("r must be a positive integer (got ", j.contains("r") ? j["r"].dump() : "nothing", ")"));
  }
  c.r = j["r"].get<int>();
  if (!j.contains("lora_alpha") || !j["lora_alpha"].is_number() || j["lora_alpha"].get<double>() <= 0) {
    return bad(absl::StrCat("lora_alpha must be a positive number (got ",
                            j.contains("lora_alpha") ? j["lora_alpha"].dump() : "nothing", ")"));
  }
  c.lora_alpha = j["lora_alpha"].get<double>();
  if (j.contains("lora_dropout") && !j["lora_dropout"].is_null()) {
    if (!j["lora_dropout"].is_number() || j["lora_dropout"].get<double>() < 0 || j["lora_dropout"].get<double>() >= 1) {
      return bad(absl::StrCat("lora_dropout must lie in [0, 1) (got ", j["lora_dropout"].dump(), ")"));
    }
    c.lora_dropout = j["lora_dropout"].get<double>();
  }
  if (!j.contains("target_modules") || !j["target_modules"].is_array() || j["target_modules"].empty()) {
    return bad("target_modules must be a non-empty list of module names");
  }
  for (const json& t : j["target_modules"]) {
    if (!t.is_string() || t.get<std::string>().empty()) return bad(absl::StrCat("target_modules entry ", t.dump(), " is not a name"));
    c.target_modules.push_back(t.get<std::string>());
  }
  if (j.contains("bias") && !(j["bias"].is_string() && j["bias"].get<std::string>() == "none")) {
    return bad(absl::StrCat("bias is ", j["bias"].dump(), "; only \"none\" is supported"));
  }
  if (j.contains("fan_in_fan_out") && !(j["fan_in_fan_out"].is_boolean() && !j["fan_in_fan_out"].get<bool>())) {
    return bad("fan_in_fan_out must be false (weights stored [out, in])");
  }
  if (j.contains("use_dora") && j["use_dora"].is_boolean() && j["use_dora"].get<bool>()) {
    return bad("use_dora is not supported");
  }
  if (j.contains("base_model_name_or_path") && j["base_model_name_or_path"].is_string()) {
    c.base_model_name_or_path = j["base_model_name_or_path"].get<std::string>();
  }
  return c;
}

std::string LoraConfigToJson(const LoraConfig& c) {
  json j = {{"peft_type", "LORA"},
            {"r", c.r},
            {"lora_alpha", c.lora_alpha},
            {"lora_dropout", c.lora_dropout},
            {"target_modules", c.target_modules},
            {"bias", "none"},
            {"fan_in_fan_out", false},
            {"inference_mode", true},
            {"init_lora_weights", true},
            {"modules_to_save", nullptr},
            {"task_type", nullptr},
            {"base_model_name_or_path", c.base_model_name_or_path}};
  return j.dump(2) + "\n";
}

absl::StatusOr<LoraAdapter> ReadPeftAdapter(const std::string& dir) {
  std::error_code ec;
  if (!fs::is_directory(dir, ec)) return absl::NotFoundError(absl::StrCat("no adapter directory at ", dir));
  const std::string config_path = (fs::path(dir) / kAdapterConfigFile).string();
  const std::string weights_path = (fs::path(dir) / kAdapterWeightsFile).string();
  auto config_text = ReadFileToString(config_path);
  if (!config_text.ok()) return config_text.status();
  LoraAdapter adapter;
  {
    auto c = ParseLoraConfig(*config_text, config_path);
    if (!c.ok()) return c.status();
    adapter.config = *c;
  }
  auto file = ReadSafetensors(weights_path);
  if (!file.ok()) return file.status();
  auto meta = [&](const char* k) {
    auto it = file->metadata.find(k);
    return it == file->metadata.end() ? std::string() : it->second;
  };
  adapter.config.task_id = meta("flare_task_id");
  adapter.config.reset_object = meta("flare_reset_object");
  adapter.config.instruction = meta("flare_instruction");

  auto bad = [&](const std::string& what) { return absl::InvalidArgumentError(absl::StrCat(weights_path, ": ", what)); };
  {
    const bool has_mean = file->metadata.count(kActionMeanKey), has_std = file->metadata.count(kActionStdKey);
    if (has_mean != has_std) {
      return bad(absl::StrCat("metadata has ", has_mean ? kActionMeanKey : kActionStdKey, " without ",
                              has_mean ? kActionStdKey : kActionMeanKey));
    }
    if (has_mean) {
      auto mean = ParseFloatArray(meta(kActionMeanKey), kActionMeanKey);
      if (!mean.ok()) return bad(std::string(mean.status().message()));
      auto sd = ParseFloatArray(meta(kActionStdKey), kActionStdKey);
      if (!sd.ok()) return bad(std::string(sd.status().message()));
      if (mean->size() != sd->size()) {
        return bad(absl::StrCat(kActionMeanKey, " has ", mean->size(), " values but ", kActionStdKey, " has ", sd->size()));
      }
      for (float v : *sd) {
        if (!(v > 0)) return bad(absl::StrCat(kActionStdKey, " holds ", v, "; every std must be > 0"));
      }
      adapter.config.action_mean = std::move(*mean);
      adapter.config.action_std = std::move(*sd);
    }
  }
  std::map<std::string, const RawTensor*> a_of, b_of;
  for (const auto& [key, t] : file->tensors) {
    if (!absl::StartsWith(key, kKeyPrefix)) return bad(absl::StrCat("key '", key, "' does not start with '", kKeyPrefix, "'"));
    std::string rest = key.substr(sizeof(kKeyPrefix) - 1);
    bool is_a = absl::EndsWith(rest, kSuffixA), is_b = absl::EndsWith(rest, kSuffixB);
    if (!is_a && !is_b) return bad(absl::StrCat("key '", key, "' ends neither in lora_A.weight nor lora_B.weight"));
    const std::string module = rest.substr(0, rest.size() - (sizeof(kSuffixA) - 1));
    if (module.empty()) return bad(absl::StrCat("key '", key, "' names no module"));
    (is_a ? a_of : b_of)[module] = &t;
  }
  for (const auto& [module, a] : a_of) {
    if (!b_of.count(module)) return bad(absl::StrCat("module '", module, "' has lora_A but no lora_B"));
  }
  for (const auto& [module, b] : b_of) {
    if (!a_of.count(module)) return bad(absl::StrCat("module '", module, "' has lora_B but no lora_A"));
  }
  if (a_of.empty()) return bad("no LoRA tensors");
  const int r = adapter.config.r;
  for (const auto& [module, a] : a_of) {
    const RawTensor* b = b_of[module];
    if (a->shape.size() != 2 || b->shape.size() != 2) return bad(absl::StrCat("module '", module, "': factors must be 2-D"));
    if (a->shape[0] != r) {
      return bad(absl::StrCat("module '", module, "': lora_A has rank ", a->shape[0], " but config r is ", r));
    }
    if (b->shape[1] != r) {
      return bad(absl::StrCat("module '", module, "': lora_B has rank ", b->shape[1], " but config r is ", r));
    }
    if (!adapter.config.Targets(module)) {
      return bad(absl::StrCat("module '", module, "' is not named by target_modules"));
    }
    LoraFactors f;
    f.in = a->shape[1];
    f.out = b->shape[0];
    auto av = a->ToF32();
    if (!av.ok()) return bad(absl::StrCat("module '", module, "' lora_A: ", av.status().message()));
    auto bv = b->ToF32();
    if (!bv.ok()) return bad(absl::StrCat("module '", module, "' lora_B: ", bv.status().message()));
    for (float v : *av) if (!std::isfinite(v)) return bad(absl::StrCat("module '", module, "' lora_A holds a non-finite value"));
    for (float v : *bv) if (!std::isfinite(v)) return bad(absl::StrCat("module '", module, "' lora_B holds a non-finite value"));
    f.A = std::move(*av);
    f.B = std::move(*bv);
    adapter.modules.emplace(module, std::move(f));
  }
  return adapter;
}

absl::Status WritePeftAdapter(const std::string& dir, const LoraAdapter& adapter) {
  SafetensorsFile file;
  file.metadata["format"] = "pt";
  if (!adapter.config.task_id.empty()) file.metadata["flare_task_id"] = adapter.config.task_id;
  if (!adapter.config.reset_object.empty()) file.metadata["flare_reset_object"] = adapter.config.reset_object;
  if (!adapter.config.instruction.empty()) file.metadata["flare_instruction"] = adapter.config.instruction;
  if (adapter.config.action_mean.size() != adapter.config.action_std.size()) {
    return absl::InvalidArgumentError(absl::StrCat("action normalisation: ", adapter.config.action_mean.size(),
                                                   " means but ", adapter.config.action_std.size(), " stds"));
  }
  if (!adapter.config.action_mean.empty()) {
    file.metadata[kActionMeanKey] = json(adapter.config.action_mean).dump();
    file.metadata[kActionStdKey] = json(adapter.config.action_std).dump();
  }
  const int r = adapter.config.r;
  for (const auto& [module, f] : adapter.modules) {
    if (static_cast<int64_t>(f.A.size()) != r * f.in || static_cast<int64_t>(f.B.size()) != f.out * r) {
      return absl::InvalidArgumentError(absl::StrCat("module '", module, "': factor sizes ", f.A.size(), " and ",
                                                     f.B.size(), " do not match r=", r, " in=", f.in, " out=", f.out));
    }
    auto a = RawTensor::FromF32({r, f.in}, f.A);
    auto b = RawTensor::FromF32({f.out, r}, f.B);
    if (!a.ok()) return a.status();
    if (!b.ok()) return b.status();
    file.tensors[absl::StrCat(kKeyPrefix, module, kSuffixA)] = std::move(*a);
    file.tensors[absl::StrCat(kKeyPrefix, module, kSuffixB)] = std::move(*b);
  }
  std::error_code ec;
  fs::create_directories(dir, ec);
  if (ec) return absl::InternalError(absl::StrCat("cannot create ", dir, ": ", ec.message()));
  if (auto s = WriteSafetensors((fs::path(dir) / kAdapterWeightsFile).string(), file); !s.ok()) return s;
  return WriteFileAtomically((fs::path(dir) / kAdapterConfigFile).string(), LoraConfigToJson(adapter.config));
}

absl::Status CheckAdapterFits(const LoraAdapter& adapter,
                              const std::map<std::string, std::pair<int64_t, int64_t>>& linear_shapes) {
  for (const auto& [module, f] : adapter.modules) {
    auto it = linear_shapes.find(module);
    if (it == linear_shapes.end()) {
      return absl::FailedPreconditionError(absl::StrCat("adapter module '", module, "' is not a linear layer of the model"));
    }
    if (it->second.first != f.out || it->second.second != f.in) {
      return absl::FailedPreconditionError(absl::StrCat("adapter module '", module, "' is [out=", f.out, ", in=", f.in,
                                                        "] but the model's layer is [out=", it->second.first,
                                                        ", in=", it->second.second, "]"));
    }
  }
  return absl::OkStatus();
}

absl::StatusOr<std::string> ResolveInsideRoot(const std::string& root, const std::string& path) {
  std::error_code ec;
  const fs::path root_c = fs::weakly_canonical(root, ec);
  if (ec) return absl::NotFoundError(absl::StrCat("adapter root ", root, ": ", ec.message()));
  fs::path p(path);
  if (p.is_relative()) p = root_c / p;
  const fs::path p_c = fs::weakly_canonical(p, ec);
  if (ec) return absl::NotFoundError(absl::StrCat("adapter path ", path, ": ", ec.message()));
  // Inside the root when the root is a prefix of the canonical path, component by component.
  auto r = root_c.begin(), q = p_c.begin();
  for (; r != root_c.end(); ++r, ++q) {
    if (r->empty() && std::next(r) == root_c.end()) break;  // trailing slash
    if (q == p_c.end() || *q != *r) {
      return absl::PermissionDeniedError(absl::StrCat("adapter path '", path, "' lies outside the adapter root ",
                                                      root_c.string()));
    }
  }
  if (!fs::exists(p_c, ec)) return absl::NotFoundError(absl::StrCat("no adapter at ", p_c.string()));
  return p_c.string();
}

}  // namespace flare::policy
