#include "core/policy/trainer.h"
#include "core/common/clock.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <deque>
#include <filesystem>
#include <limits>
#include <random>

#include "absl/strings/str_cat.h"
#include "core/data/hdf5_writer.h"
#include "core/policy/adapter.h"
#include "core/policy/rgb_obs.h"
#include "core/policy/safetensors.h"
#include "core/policy/vla_net.h"
#include "core/sim/still.h"
#include "core/sim/task_spec.h"
#include "nlohmann/json.hpp"

namespace flare::policy {
namespace {

namespace fs = std::filesystem;
using json = nlohmann::json;
using internal::AdapterRows;
using internal::TorchAdapter;
using internal::VlaNet;

using ::flare::NowS;

// Every step of every demo, flattened; samples are the steps that are training targets.
struct Split {
  std::vector<float> feats;    // [steps, F]
  std::vector<float> actions;  // [steps, 7]
  std::vector<int> mask;       // [steps]
  std::vector<int64_t> end;    // [steps]: one past the demo's last step
  std::vector<int> task;       // [steps]: index into instructions
  std::vector<int64_t> samples;
  int demos = 0;
  std::vector<uint8_t> images;  // rgb mode: [steps, cameras, S, S, 3]
};

struct Data {
  Split train, valid;
  std::vector<std::string> instructions;
  std::vector<std::string> task_ids;
};

absl::Status LoadData(const TrainOptions& o, const ModelConfig& config, Data* d) {
  if (o.data_paths.empty()) return absl::InvalidArgumentError("no --data files");
  for (const std::string& path : o.data_paths) {
    auto reader = data::DatasetReader::Open(path);
    if (!reader.ok()) return reader.status();
    const std::string task_id = (*reader)->TaskId();
    std::string instruction = o.instruction;
    if (instruction.empty()) {
      if (task_id.empty()) {
        return absl::InvalidArgumentError(absl::StrCat(path, " has no task_id attribute; pass an instruction"));
      }
      auto spec = sim::LoadTaskSpec(sim::DefaultTaskConfigDir(), task_id);
      if (!spec.ok()) return spec.status();
      instruction = spec->instruction;
    }
    int task = static_cast<int>(std::find(d->instructions.begin(), d->instructions.end(), instruction) -
                                d->instructions.begin());
    if (task == static_cast<int>(d->instructions.size())) {
      d->instructions.push_back(instruction);
      d->task_ids.push_back(task_id);
    }
    std::vector<std::string> valid_names;
    if (auto m = (*reader)->Mask("valid"); m.ok()) valid_names = *m;
    const auto& names = (*reader)->DemoNames();
    const int n_demos = o.max_demos > 0 ? std::min<int>(o.max_demos, names.size()) : static_cast<int>(names.size());
    for (int i = 0; i < n_demos; ++i) {
      auto rec = (*reader)->ReadDemo(names[i]);
      if (!rec.ok()) return rec.status();
      const bool is_valid = valid_names.empty()
                                ? (i % 10 == 9)
                                : std::find(valid_names.begin(), valid_names.end(), names[i]) != valid_names.end();
      Split& s = is_valid ? d->valid : d->train;
      s.demos++;
      const int64_t start = static_cast<int64_t>(s.mask.size());
      const int64_t n = static_cast<int64_t>(rec->actions.size());
      // The held-still count, from the recorded hand positions by the simulator's rule, put in
      // each observation (data recorded before the key existed lacks it; where it has it, the
      // two agree).
      if (config.still_cap_steps > 0) {
        std::vector<std::array<double, 3>> eef_pos_m;
        for (int64_t t = 0; t < n; ++t) {
          auto it = rec->observations[t].low_dim.find("robot0_eef_pos");
          if (it == rec->observations[t].low_dim.end() || it->second.size() != 3) {
            return absl::InvalidArgumentError(absl::StrCat(path, " ", names[i], " step ", t, ": no robot0_eef_pos (3 values) to count held-still steps from"));
          }
          eef_pos_m.push_back({it->second[0], it->second[1], it->second[2]});
        }
        const std::vector<int> still = StillStepsOfTrajectory(eef_pos_m);
        for (int64_t t = 0; t < n; ++t) rec->observations[t].low_dim[sim::kStillStepsKey] = {static_cast<double>(still[t])};
      }
      for (int64_t t = 0; t < n; ++t) {
        const sim::Observation& obs = rec->observations[t];
        auto f = config.obs_mode == "rgb" ? ProprioFeatures(obs.low_dim)
                                          : LowDimFeatures(obs.low_dim, config.max_objects, config.near_field_m,
                                                           config.object_axes, config.still_cap_steps);
        if (!f.ok()) return absl::InvalidArgumentError(absl::StrCat(path, " ", names[i], " step ", t, ": ", f.status().message()));
        if (config.obs_mode == "rgb") {
          if (auto st = AppendCameraImages(obs.images, config, &s.images); !st.ok()) {
            return absl::InvalidArgumentError(absl::StrCat(path, " ", names[i], " step ", t, ": ", st.message(),
                                                           " (record the data with `flare demos --images`)"));
          }
        }
        s.feats.insert(s.feats.end(), f->begin(), f->end());
        for (double a : rec->actions[t]) s.actions.push_back(static_cast<float>(a));
        const int m = rec->train_mask.empty() ? 1 : rec->train_mask[t];
        s.mask.push_back(m);
        s.end.push_back(start + n);
        s.task.push_back(task);
        if (m) s.samples.push_back(start + t);
      }
    }
  }
  if (d->train.samples.empty()) return absl::InvalidArgumentError("the data holds no training targets");
  if (d->valid.samples.empty()) {
    // Tiny datasets: validate on the training split rather than not at all.
    d->valid = d->train;
  }
  return absl::OkStatus();
}

Normalizer ComputeNormalizer(const Split& s, int F, int A) {
  Normalizer n;
  auto stats = [&](const std::vector<float>& v, int dim, std::vector<float>* mean, std::vector<float>* std) {
    std::vector<double> sum(dim, 0), sq(dim, 0);
    for (int64_t i : s.samples) {
      for (int k = 0; k < dim; ++k) {
        const double x = v[i * dim + k];
        sum[k] += x;
        sq[k] += x * x;
      }
    }
    const double cnt = static_cast<double>(s.samples.size());
    for (int k = 0; k < dim; ++k) {
      const double m = sum[k] / cnt;
      const double var = std::max(0.0, sq[k] / cnt - m * m);
      mean->push_back(static_cast<float>(m));
      // Near-constant dimensions (unused object slots, a fixed orientation) are left unscaled.
      std->push_back(static_cast<float>(std::sqrt(var) < 1e-3 ? 1.0 : std::sqrt(var)));
    }
  };
  stats(s.feats, F, &n.obs_mean, &n.obs_std);
  stats(s.actions, A, &n.act_mean, &n.act_std);
  return n;
}

struct Batch {
  torch::Tensor x, y, w, task;
  torch::Tensor img;  // rgb mode: [B, cameras, 3, S, S]; undefined in low_dim mode
};

// rgb mode: the batch's camera images (BatchImages(...).defined() only when the split holds images).
torch::Tensor BatchImages(const Split& s, const std::vector<int64_t>& idx, const ModelConfig& c) {
  if (s.images.empty()) return torch::Tensor();
  const size_t per_step = c.cameras.size() * c.image_size * c.image_size * 3;
  std::vector<uint8_t> pixels(idx.size() * per_step);
  for (size_t b = 0; b < idx.size(); ++b) {
    std::copy_n(s.images.begin() + idx[b] * per_step, per_step, pixels.begin() + b * per_step);
  }
  return internal::ImagesToTensor(pixels.data(), static_cast<int64_t>(idx.size()), c);
}

Batch MakeBatch(const Split& s, const std::vector<int64_t>& idx, int F, int K, int A, const torch::Tensor& obs_mean,
                const torch::Tensor& obs_std, const torch::Tensor& act_mean, const torch::Tensor& act_std) {
  const int64_t B = static_cast<int64_t>(idx.size());
  torch::Tensor x = torch::empty({B, F}), y = torch::zeros({B, K * A}), w = torch::zeros({B, K * A});
  torch::Tensor task = torch::empty({B}, torch::kLong);
  float *px = x.data_ptr<float>(), *py = y.data_ptr<float>(), *pw = w.data_ptr<float>();
  int64_t* pt = task.data_ptr<int64_t>();
  for (int64_t b = 0; b < B; ++b) {
    const int64_t g = idx[b];
    std::copy(s.feats.begin() + g * F, s.feats.begin() + (g + 1) * F, px + b * F);
    pt[b] = s.task[g];
    for (int k = 0; k < K; ++k) {
      // Past the demo's end the chunk repeats the last action (the expert's final release, which
      // is otherwise a step or two per demo); a step that is not a target gets weight 0.
      const int64_t t = std::min(g + k, s.end[g] - 1);
      if (!s.mask[t]) continue;
      for (int a = 0; a < A; ++a) {
        py[b * K * A + k * A + a] = s.actions[t * A + a];
        pw[b * K * A + k * A + a] = 1.0f;
      }
    }
  }
  x = (x - obs_mean) / obs_std;
  y = ((y - act_mean) / act_std) * w;
  return {x, y, w, task};
}

}  // namespace

absl::StatusOr<TrainReport> Train(const TrainOptions& o) {
  if (o.out_dir.empty()) return absl::InvalidArgumentError("no --out directory");
  if (o.steps < 1 || o.batch_size < 1 || !(o.lr > 0)) return absl::InvalidArgumentError("steps, batch size and lr must be positive");
  const bool adapter_mode = !o.backbone_dir.empty();
  if (adapter_mode && o.adapter_name.empty()) return absl::InvalidArgumentError("--adapter NAME is required with --backbone");
  if (o.own_action_norm && !adapter_mode) {
    return absl::InvalidArgumentError("own action normalisation is for adapters (--backbone); a backbone always has its own");
  }
  if (adapter_mode && !o.init_dir.empty()) {
    return absl::InvalidArgumentError("--init is for a backbone; an adapter starts from zero on the --backbone it adapts");
  }
  const bool fine_tune = !o.init_dir.empty();
  if (adapter_mode && (o.rank < 1 || !(o.alpha > 0))) return absl::InvalidArgumentError("--rank and alpha must be positive");
  if (o.lr_schedule != "constant" && o.lr_schedule != "cosine") {
    return absl::InvalidArgumentError(absl::StrCat("lr schedule must be \"constant\" or \"cosine\", got \"", o.lr_schedule, "\""));
  }
  if (!adapter_mode && o.model.head != "regression" && o.model.head != "flow") {
    return absl::InvalidArgumentError(absl::StrCat("head must be \"regression\" or \"flow\", got \"", o.model.head, "\""));
  }
  if (!adapter_mode && o.model.head == "flow" && (o.model.flow_steps < 1 || o.model.flow_steps > 1000)) {
    return absl::InvalidArgumentError(absl::StrCat("flow_steps must be in [1, 1000], got ", o.model.flow_steps));
  }
  if (!(o.model.near_field_m >= 0) || o.model.near_field_m > 1) {
    return absl::InvalidArgumentError(absl::StrCat("near_field_m must be in [0, 1] metres, got ", o.model.near_field_m));
  }
  if (o.model.near_field_m > 0 && o.model.obs_mode == "rgb") {
    return absl::InvalidArgumentError("near_field_m needs object poses (obs_mode low_dim)");
  }
  if (o.model.still_cap_steps < 0 || o.model.still_cap_steps > 1000) {
    return absl::InvalidArgumentError(absl::StrCat("still_cap_steps must be in [0, 1000] control steps, got ", o.model.still_cap_steps));
  }
  if (o.model.still_cap_steps > 0 && o.model.obs_mode == "rgb") {
    return absl::InvalidArgumentError("still_cap_steps is a low_dim feature (obs_mode low_dim)");
  }
  if (o.model.object_axes && o.model.obs_mode == "rgb") {
    return absl::InvalidArgumentError("object_axes needs object poses (obs_mode low_dim)");
  }
  torch::set_num_threads(std::max(1, o.num_threads));
  const double t_start = NowS();
  TrainReport report;
  try {
    // The network: a new backbone, a stored one to fine-tune whole (--init), or a stored one
    // (frozen) with a fresh adapter.
    ModelConfig config = o.model;
    std::unique_ptr<VlaNet> net;
    const std::string stored_dir = adapter_mode ? o.backbone_dir : o.init_dir;
    if (!stored_dir.empty()) {
      auto text = ReadFileToString((fs::path(stored_dir) / kModelConfigFile).string());
      if (!text.ok()) return text.status();
      auto c = ParseModelConfig(*text, stored_dir);
      if (!c.ok()) return c.status();
      config = *c;
    }
    Data data;
    if (auto s = PrepareRgbConfig(&config); !s.ok()) return s;
    if (auto s = LoadData(o, config, &data); !s.ok()) return s;
    const int F = config.FeatureDim(), K = config.chunk, A = config.action_dim;
    // A fine-tuned backbone keeps its normalisation: its weights were fitted in those units, and
    // new statistics would shift every input and target under them.
    if (!adapter_mode && !fine_tune) config.norm = ComputeNormalizer(data.train, F, A);
    torch::manual_seed(o.seed);
    net = std::make_unique<VlaNet>(config);
    if (!stored_dir.empty()) {
      auto w = ReadSafetensors((fs::path(stored_dir) / kModelWeightsFile).string());
      if (!w.ok()) return w.status();
      if (auto s = net->FromSafetensors(*w); !s.ok()) return s;
    }
    Normalizer nz = config.norm;
    if (adapter_mode && o.own_action_norm) {
      const Normalizer own = ComputeNormalizer(data.train, F, A);
      nz.act_mean = own.act_mean;
      nz.act_std = own.act_std;
    }
    auto row = [](const std::vector<float>& v) {
      return torch::from_blob(const_cast<float*>(v.data()), {1, static_cast<int64_t>(v.size())}, torch::kFloat).clone();
    };
    const torch::Tensor obs_mean = row(nz.obs_mean), obs_std = row(nz.obs_std);
    const torch::Tensor act_mean = row(nz.act_mean).repeat({1, K}), act_std = row(nz.act_std).repeat({1, K});

    TorchAdapter adapter;
    std::vector<torch::Tensor> trainable;
    std::map<std::string, torch::Tensor*> named;  // checkpointed tensors
    if (adapter_mode) {
      adapter = internal::NewTrainableAdapter(*net, ModelConfig::LoraTargets(), o.rank, o.alpha, o.lora_dropout);
      for (auto& [m, w] : adapter.modules) {
        trainable.push_back(w.A);
        trainable.push_back(w.B);
        named[m + ".lora_A.weight"] = &w.A;
        named[m + ".lora_B.weight"] = &w.B;
      }
    } else {
      for (auto& [n, t] : net->params()) {
        t.set_requires_grad(true);
        trainable.push_back(t);
        named[n] = &t;
      }
    }
    for (const auto& t : trainable) report.trainable_parameters += t.numel();
    std::vector<AdapterRows> rows;
    if (adapter_mode) rows.push_back({&adapter, torch::Tensor()});

    // Instruction tokens per task.
    std::vector<int64_t> tok;
    for (const auto& s : data.instructions) {
      auto t = Tokenize(s, config.vocab_size, config.max_tokens);
      tok.insert(tok.end(), t.begin(), t.end());
    }
    const torch::Tensor tokens =
        torch::from_blob(tok.data(), {static_cast<int64_t>(data.instructions.size()), config.max_tokens}, torch::kLong).clone();

    torch::optim::Adam optimizer(trainable, torch::optim::AdamOptions(o.lr));
    fs::create_directories(o.out_dir);
    const fs::path ckpt = fs::path(o.out_dir) / "checkpoint";
    int start_step = 0;
    // The run's loss figures: the first and the last kLossWindow training losses of the whole run,
    // kept in the checkpoint so that a resumed run (even one with no steps left) reports the run's.
    constexpr size_t kLossWindow = 100;
    std::vector<double> head_losses;
    std::deque<double> tail_losses;
    if (o.resume && fs::exists(ckpt / "state.json")) {
      auto st = ReadFileToString((ckpt / "state.json").string());
      if (!st.ok()) return st.status();
      const json j = json::parse(*st);
      start_step = j.at("step").get<int>();
      head_losses = j.value("head_losses", std::vector<double>{});
      const auto tail = j.value("tail_losses", std::vector<double>{});
      tail_losses.assign(tail.begin(), tail.end());
      auto params = ReadSafetensors((ckpt / "trainable.safetensors").string());
      if (!params.ok()) return params.status();
      torch::NoGradGuard g;
      for (auto& [n, t] : named) {
        auto it = params->tensors.find(n);
        if (it == params->tensors.end()) return absl::InvalidArgumentError(absl::StrCat("checkpoint lacks ", n));
        auto v = internal::FromRaw(it->second);
        if (!v.ok()) return v.status();
        t->copy_(*v);
      }
      torch::load(optimizer, (ckpt / "optimizer.pt").string());
      report.resumed_from = start_step;
    }

    auto loss_of = [&](const Batch& b, bool training) {
      torch::Tensor lang_all = net->EncodeInstruction(tokens);
      torch::Tensor lang = lang_all.index_select(0, b.task);
      return net->Loss(b.x, b.img, lang, b.y, b.w, rows, training);
    };
    auto valid_loss = [&]() {
      torch::NoGradGuard g;
      torch::manual_seed(o.seed + 0x5EED);  // the flow head's noise and times: the same at every evaluation
      const auto& vs = data.valid.samples;
      const int64_t n = std::min<int64_t>(vs.size(), 8192);
      double total = 0;
      int64_t count = 0;
      for (int64_t i0 = 0; i0 < n; i0 += 1024) {
        std::vector<int64_t> idx;
        for (int64_t i = i0; i < std::min(n, i0 + 1024); ++i) idx.push_back(vs[i * vs.size() / n]);
        Batch b = MakeBatch(data.valid, idx, F, K, A, obs_mean, obs_std, act_mean, act_std);
        b.img = BatchImages(data.valid, idx, config);
        total += loss_of(b, false).item<double>() * idx.size();
        count += idx.size();
      }
      return total / count;
    };
    // The trained weights (a model directory, or an adapter's PEFT files) into DIR.
    auto write_weights = [&](const fs::path& dir) -> absl::Status {
      torch::NoGradGuard g;
      if (adapter_mode) {
        LoraConfig lc;
        lc.r = o.rank;
        lc.lora_alpha = o.alpha;
        lc.lora_dropout = o.lora_dropout;
        lc.target_modules = ModelConfig::LoraTargets();
        lc.base_model_name_or_path = fs::weakly_canonical(o.backbone_dir).filename().string();
        lc.task_id = data.task_ids.size() == 1 ? data.task_ids[0] : "";
        lc.reset_object = o.reset_object;
        lc.instruction = data.instructions.size() == 1 ? data.instructions[0] : "";
        if (o.own_action_norm) {
          lc.action_mean = nz.act_mean;
          lc.action_std = nz.act_std;
        }
        return WritePeftAdapter(dir.string(), internal::ToLoraAdapter(adapter, lc));
      }
      if (auto s = WriteSafetensors((dir / kModelWeightsFile).string(), net->ToSafetensors()); !s.ok()) return s;
      return WriteFileAtomically((dir / kModelConfigFile).string(), ModelConfigToJson(config));
    };
    // A checkpoint: what a resume needs (the trainable tensors, Adam's state, the step and the loss
    // windows), plus the weights of that step in a loadable form, so a run can be looked at mid-way
    // (--model DIR/checkpoint, or the adapter's files copied). The output directory itself gets
    // weights only when the run finishes, beside its training_log.json: a run stopped mid-way never
    // leaves half-trained weights where a finished model is looked for.
    auto save_checkpoint = [&](int step) -> absl::Status {
      torch::NoGradGuard g;
      fs::create_directories(ckpt);
      if (auto s = write_weights(ckpt); !s.ok()) return s;
      SafetensorsFile f;
      for (auto& [n, t] : named) f.tensors[n] = internal::ToRaw(*t);
      if (auto s = WriteSafetensors((ckpt / "trainable.safetensors").string(), f); !s.ok()) return s;
      const std::string opt_tmp = (ckpt / "optimizer.pt.tmp").string();
      torch::save(optimizer, opt_tmp);
      fs::rename(opt_tmp, ckpt / "optimizer.pt");
      const json state = {{"step", step},
                          {"seed", o.seed},
                          {"head_losses", head_losses},
                          {"tail_losses", std::vector<double>(tail_losses.begin(), tail_losses.end())}};
      return WriteFileAtomically((ckpt / "state.json").string(), state.dump() + "\n");
    };

    report.train_samples = data.train.samples.size();
    report.valid_samples = data.valid.samples.size();
    report.train_demos = data.train.demos;
    report.valid_demos = data.valid.demos;
    double last_valid = std::numeric_limits<double>::quiet_NaN();
    const auto& ts = data.train.samples;
    for (int step = start_step; step < o.steps; ++step) {
      // Batches and dropout depend only on (seed, step), so a resumed run continues exactly.
      std::mt19937_64 rng(o.seed * 0x9E3779B97F4A7C15ull + static_cast<uint64_t>(step) + 1);
      torch::manual_seed(o.seed * 1000003ull + static_cast<uint64_t>(step));
      std::uniform_int_distribution<int64_t> pick(0, static_cast<int64_t>(ts.size()) - 1);
      std::vector<int64_t> idx(o.batch_size);
      for (auto& i : idx) i = ts[pick(rng)];
      Batch b = MakeBatch(data.train, idx, F, K, A, obs_mean, obs_std, act_mean, act_std);
      b.img = BatchImages(data.train, idx, config);
      // The rate depends on the step alone, so a resumed run follows the same schedule.
      const double lr_now = o.lr_schedule == "cosine" ? o.lr * 0.5 * (1.0 + std::cos(M_PI * step / o.steps)) : o.lr;
      for (auto& group : optimizer.param_groups()) {
        static_cast<torch::optim::AdamOptions&>(group.options()).lr(lr_now);
      }
      optimizer.zero_grad();
      torch::Tensor loss = loss_of(b, true);
      loss.backward();
      optimizer.step();
      const double lv = loss.item<double>();
      if (head_losses.size() < kLossWindow) head_losses.push_back(lv);
      tail_losses.push_back(lv);
      if (tail_losses.size() > kLossWindow) tail_losses.pop_front();
      if ((step + 1) % o.eval_every == 0 || step + 1 == o.steps) last_valid = valid_loss();
      if (o.on_step) o.on_step(step + 1, o.steps, lv, last_valid);
      if ((step + 1) % o.checkpoint_every == 0 || step + 1 == o.steps) {
        if (auto s = save_checkpoint(step + 1); !s.ok()) return s;
      }
    }
    auto mean_of = [](auto begin, auto end) {
      double s = 0;
      for (auto it = begin; it != end; ++it) s += *it;
      return end > begin ? s / (end - begin) : std::numeric_limits<double>::quiet_NaN();
    };
    report.steps = o.steps;
    report.first_loss = mean_of(head_losses.begin(), head_losses.end());
    report.final_loss = mean_of(tail_losses.begin(), tail_losses.end());
    report.valid_loss = std::isnan(last_valid) ? valid_loss() : last_valid;
    report.seconds = NowS() - t_start;
    // Also after a resume with no steps left: the weights are the checkpoint's, loaded above.
    if (auto s = write_weights(o.out_dir); !s.ok()) return s;
    const json log = {{"steps", report.steps},           {"resumed_from", report.resumed_from},
                      {"train_demos", report.train_demos}, {"valid_demos", report.valid_demos},
                      {"train_samples", report.train_samples}, {"valid_samples", report.valid_samples},
                      {"first_loss", report.first_loss}, {"final_loss", report.final_loss},
                      {"valid_loss", report.valid_loss}, {"seconds", report.seconds},
                      {"batch_size", o.batch_size},      {"lr", o.lr}, {"lr_schedule", o.lr_schedule}, {"seed", o.seed},
                      {"data", o.data_paths},            {"trainable_parameters", report.trainable_parameters},
                      {"rank", adapter_mode ? o.rank : 0}, {"threads", o.num_threads},
                      {"own_action_norm", adapter_mode && o.own_action_norm},
                      {"init", o.init_dir}};
    if (auto s = WriteFileAtomically((fs::path(o.out_dir) / "training_log.json").string(), log.dump(1) + "\n"); !s.ok()) return s;
  } catch (const c10::Error& e) {
    return absl::InternalError(absl::StrCat("libtorch: ", e.what_without_backtrace()));
  } catch (const json::exception& e) {
    return absl::InvalidArgumentError(absl::StrCat("checkpoint state: ", e.what()));
  }
  return report;
}

}  // namespace flare::policy
