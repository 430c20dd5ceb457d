// flare train: backbone pre-training on every task's data, or one LoRA adapter on one skill's data.
#include <cmath>
#include <cstdio>

#include "absl/strings/str_format.h"
#include "absl/strings/str_split.h"
#include "cli/cli.h"
#include "core/policy/trainer.h"

namespace flare::cli {
namespace {

int RunTrain(const std::vector<std::string>& argv) {
  auto args = ParseArgs(argv,
                        {"data", "out", "backbone", "init", "adapter", "rank", "alpha", "dropout", "steps", "batch", "lr",
                         "seed", "threads", "checkpoint_every", "eval_every", "hidden", "chunk", "max_demos",
                         "instruction", "reset_object", "lr_schedule", "obs_mode", "cameras", "image_size", "near_field_m", "head", "flow_steps", "still_cap_steps"},
                        {"no_resume", "own_action_norm", "object_axes"});
  if (!args.ok()) {
    std::fprintf(stderr, "flare train: %s\n", args.status().ToString().c_str());
    return 2;
  }
  policy::TrainOptions o;
  for (absl::string_view p : absl::StrSplit(args->Get("data"), ',', absl::SkipEmpty())) o.data_paths.emplace_back(p);
  o.out_dir = args->Get("out");
  o.backbone_dir = args->Get("backbone");
  o.init_dir = args->Get("init");
  o.adapter_name = args->Get("adapter");
  o.instruction = args->Get("instruction");
  o.reset_object = args->Get("reset_object");
  o.lr_schedule = args->Get("lr_schedule", "constant");
  // rgb: a small CNN per camera + proprio (the data must hold images: `flare demos --images`).
  o.model.obs_mode = args->Get("obs_mode", "low_dim");
  o.model.head = args->Get("head", o.model.head);
  for (absl::string_view c : absl::StrSplit(args->Get("cameras"), ',', absl::SkipEmpty())) o.model.cameras.emplace_back(c);
  o.resume = !args->Has("no_resume");
  o.own_action_norm = args->Has("own_action_norm");
  o.model.object_axes = args->Has("object_axes");  // a new backbone only; an adapter takes its backbone's
  struct IntOpt {
    const char* key;
    int* out;
  };
  for (IntOpt io : {IntOpt{"rank", &o.rank}, IntOpt{"steps", &o.steps}, IntOpt{"batch", &o.batch_size},
                    IntOpt{"threads", &o.num_threads}, IntOpt{"checkpoint_every", &o.checkpoint_every},
                    IntOpt{"eval_every", &o.eval_every}, IntOpt{"hidden", &o.model.hidden},
                    IntOpt{"chunk", &o.model.chunk}, IntOpt{"max_demos", &o.max_demos},
                    IntOpt{"image_size", &o.model.image_size}, IntOpt{"flow_steps", &o.model.flow_steps},
                    IntOpt{"still_cap_steps", &o.model.still_cap_steps}}) {
    auto v = args->GetInt(io.key, *io.out);
    if (!v.ok()) {
      std::fprintf(stderr, "flare train: %s\n", v.status().ToString().c_str());
      return 2;
    }
    *io.out = *v;
  }
  auto seed = args->GetInt("seed", 0);
  auto lr = args->GetDouble("lr", o.lr);
  auto alpha = args->GetDouble("alpha", 2.0 * o.rank);
  auto dropout = args->GetDouble("dropout", o.lora_dropout);
  auto near_field = args->GetDouble("near_field_m", o.model.near_field_m);
  for (const absl::Status& s : {seed.status(), lr.status(), alpha.status(), dropout.status(), near_field.status()}) {
    if (!s.ok()) {
      std::fprintf(stderr, "flare train: %s\n", s.ToString().c_str());
      return 2;
    }
  }
  o.seed = static_cast<uint64_t>(*seed);
  o.lr = *lr;
  o.alpha = *alpha;
  o.lora_dropout = *dropout;
  o.model.near_field_m = *near_field;
  if (o.model.obs_mode != "low_dim" && o.model.obs_mode != "rgb") {
    std::fprintf(stderr, "flare train: --obs_mode must be low_dim or rgb\n");
    return 2;
  }
  if (o.data_paths.empty() || o.out_dir.empty()) {
    std::fprintf(stderr, "flare train: --data A.hdf5[,B.hdf5] and --out DIR are required\n");
    return 2;
  }
  Progress progress(!o.backbone_dir.empty() ? "train adapter " + o.adapter_name
                    : o.init_dir.empty()      ? std::string("train backbone")
                                              : "fine-tune backbone " + o.init_dir,
                    o.steps);
  o.on_step = [&](int step, int total, double loss, double valid) {
    progress.Update(step, std::isnan(valid) ? absl::StrFormat("loss %.4f", loss)
                                            : absl::StrFormat("loss %.4f valid %.4f", loss, valid));
  };
  auto r = policy::Train(o);
  progress.Finish();
  if (!r.ok()) {
    std::fprintf(stderr, "flare train: %s\n", r.status().ToString().c_str());
    return 1;
  }
  std::printf(
      "trained %d steps (resumed from %d) in %.1f s: %lld train samples from %d demos, %lld validation samples "
      "from %d demos; loss %.4f -> %.4f, validation %.4f; %lld trainable parameters; written to %s\n",
      r->steps, r->resumed_from, r->seconds, static_cast<long long>(r->train_samples), r->train_demos,
      static_cast<long long>(r->valid_samples), r->valid_demos, r->first_loss, r->final_loss, r->valid_loss,
      static_cast<long long>(r->trainable_parameters), o.out_dir.c_str());
  return 0;
}

const CommandRegistrar kReg("train",
                            "train --data A.hdf5[,B.hdf5] --out DIR [--backbone DIR --adapter NAME --rank R | --init DIR] [--steps N] [--lr R --lr_schedule constant|cosine]\n"
                            "                                 [--obs_mode low_dim|rgb --cameras A,B --image_size 84] [--near_field_m 0.02] [--object_axes] [--still_cap_steps 10]\n"
                            "                                 [--head regression|flow --flow_steps 10] [--own_action_norm]\n"
                            "                                 train the policy backbone (--init: fine-tune a stored one whole), or a LoRA adapter on a frozen backbone",
                            &RunTrain);

}  // namespace
}  // namespace flare::cli
