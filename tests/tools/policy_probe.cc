// Developer tool: prints a demo's expert actions next to the policy's first predicted action, step by
// step, to see where a trained policy departs from its data.
// Usage: flare_policy_probe MODEL_DIR ADAPTER DATA.hdf5 DEMO_NAME [INSTRUCTION]
#include <cstdio>
#include <string>

#include "core/data/hdf5_writer.h"
#include "core/policy/policy.h"

int main(int argc, char** argv) {
  if (argc < 5) {
    std::fprintf(stderr, "usage: flare_policy_probe MODEL_DIR ADAPTER DATA.hdf5 DEMO [INSTRUCTION]\n");
    return 2;
  }
  auto policy = flare::policy::Policy::Load(argv[1]);
  if (!policy.ok()) return std::fprintf(stderr, "%s\n", policy.status().ToString().c_str()), 1;
  auto reader = flare::data::DatasetReader::Open(argv[3]);
  if (!reader.ok()) return std::fprintf(stderr, "%s\n", reader.status().ToString().c_str()), 1;
  auto rec = (*reader)->ReadDemo(argv[4]);
  if (!rec.ok()) return std::fprintf(stderr, "%s\n", rec.status().ToString().c_str()), 1;
  for (size_t t = 0; t < rec->actions.size(); ++t) {
    flare::policy::InferRequest r;
    r.adapter_id = argv[2];
    r.low_dim = rec->observations[t].low_dim;
    if (argc > 5) r.instruction = argv[5];
    auto res = (*policy)->Infer(r);
    if (!res.ok()) return std::fprintf(stderr, "%s\n", res.status().ToString().c_str()), 1;
    const auto& a = rec->actions[t];
    const auto& p = res->chunk[0];
    std::printf("%3zu mask %d  expert % .2f % .2f % .2f | % .2f % .2f % .2f | % .2f   policy % .2f % .2f % .2f | % .2f % .2f % .2f | % .2f\n",
                t, rec->train_mask.empty() ? 1 : rec->train_mask[t], a[0], a[1], a[2], a[3], a[4], a[5], a[6], p[0], p[1],
                p[2], p[3], p[4], p[5], p[6]);
  }
  return 0;
}
