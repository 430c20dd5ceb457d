// Test tool: prints what FLARE's PEFT reader sees in an adapter directory (for the independent-writer
// pytest), or writes a small sample adapter with --write-sample DIR.
#include <cmath>
#include <cstdio>
#include <string>

#include "core/policy/adapter.h"

int main(int argc, char** argv) {
  using namespace flare::policy;
  if (argc == 3 && std::string(argv[1]) == "--write-sample") {
    LoraAdapter a;
    a.config.r = 2;
    a.config.lora_alpha = 4;
    a.config.target_modules = {"fc0"};
    a.modules["trunk.fc0"] = LoraFactors{3, 4, {1, 2, 3, 4, 5, 6}, {1, 0, 0, 1, 1, 1, 0, 0}};
    auto s = WritePeftAdapter(argv[2], a);
    if (!s.ok()) std::fprintf(stderr, "%s\n", s.ToString().c_str());
    return s.ok() ? 0 : 1;
  }
  if (argc != 2) {
    std::fprintf(stderr, "usage: flare_adapter_inspect DIR | --write-sample DIR\n");
    return 2;
  }
  auto a = ReadPeftAdapter(argv[1]);
  if (!a.ok()) {
    std::fprintf(stderr, "%s\n", a.status().ToString().c_str());
    return 1;
  }
  std::printf("r %d\nscaling %g\ntask_id %s\n", a->config.r, a->config.scaling(), a->config.task_id.c_str());
  for (const auto& [name, f] : a->modules) {
    double sa = 0, sb = 0;
    for (float v : f.A) sa += std::fabs(v);
    for (float v : f.B) sb += std::fabs(v);
    std::printf("%s %dx%lld %lldx%d %.6f %.6f\n", name.c_str(), a->config.r, static_cast<long long>(f.in),
                static_cast<long long>(f.out), a->config.r, sa, sb);
  }
  return 0;
}
