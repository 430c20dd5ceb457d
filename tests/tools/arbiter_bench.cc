// Arbiter benchmark (numbers for docs/benchmarks.md):
//  1. the oracle's verdict latency, from a predicate map and from a live Env (Env::OodPredicates
//     included), next to one control step on the same scene;
//  2. the HTTP client's own overhead against a local fake OpenAI server: bare libcurl with a reused
//     handle versus HttpClient::Post (retry loop, header parsing, handle pool) on the same body, and
//     a whole ModelAnalyst::Analyze (16 keyframes, JPEG, base64, JSON, extraction, validation).
// Usage: flare_arbiter_bench [--n N]
#include <curl/curl.h>

#include <chrono>
#include <cstdio>
#include <cstring>
#include <string>
#include <vector>

#include "core/arbiter/arbiter.h"
#include "core/arbiter/media.h"
#include "core/common/stats.h"
#include "core/sim/env.h"
#include "tests/arbiter_fake_model_server.h"

namespace {

using flare::Quantile;
namespace arb = flare::arbiter;

double NowUs() {
  return std::chrono::duration<double, std::micro>(std::chrono::steady_clock::now().time_since_epoch()).count();
}

void Report(const char* what, const std::vector<double>& us) {
  std::printf("  %-52s p50 %9.2f us  p99 %9.2f us  max %9.2f us  (n=%zu)\n", what, Quantile(us, 0.5), Quantile(us, 0.99),
              Quantile(us, 1.0), us.size());
}

size_t Discard(char*, size_t size, size_t count, void*) { return size * count; }

}  // namespace

int main(int argc, char** argv) {
  int n = 2000;
  for (int i = 1; i + 1 < argc; ++i) {
    if (std::strcmp(argv[i], "--n") == 0) n = std::atoi(argv[i + 1]);
  }
  auto catalog = arb::TaskCatalog::Load();
  if (!catalog.ok()) {
    std::fprintf(stderr, "%s\n", catalog.status().ToString().c_str());
    return 1;
  }

  std::printf("oracle verdict latency (goal < 1 ms, i.e. every 50 ms control step)\n");
  for (const char* task : {"coffee_d0", "three_piece_assembly_d0", "threading_d0"}) {
    const auto& entry = **(*catalog)->Find(task);
    auto env = flare::sim::Env::Create(entry.spec).value();
    (void)env->Reset(1);
    const std::string object = entry.spec.reset_skills[0].object == "coffee_machine_lid" ? "coffee_pod"
                                                                                          : entry.spec.reset_skills[0].object;
    (void)env->InjectFault({flare::sim::FaultKind::kToppleObject, object, 0.1, 3});
    const auto predicates = env->OodPredicates();
    std::vector<double> from_map, from_env, step;
    int resets = 0;
    for (int i = 0; i < n; ++i) {
      double t0 = NowUs();
      const arb::Verdict v = entry.oracle.VerdictFromPredicates(predicates, i);
      from_map.push_back(NowUs() - t0);
      resets += v.reset_skill.empty() ? 0 : 1;
      t0 = NowUs();
      const arb::Verdict w = entry.oracle.VerdictFromEnv(*env);
      from_env.push_back(NowUs() - t0);
      resets += w.reset_skill.empty() ? 0 : 1;
    }
    for (int i = 0; i < std::min(n, 200); ++i) {
      const double t0 = NowUs();
      (void)env->Step({0, 0, 0, 0, 0, 0, -1});
      step.push_back(NowUs() - t0);
    }
    std::printf(" %s (toppled %s; %d of %d verdicts name a reset)\n", task, object.c_str(), resets, 2 * n);
    Report("VerdictFromPredicates (predicate map in hand)", from_map);
    Report("VerdictFromEnv (Env::OodPredicates + decision)", from_env);
    Report("one control step, for scale (Env::Step)", step);
  }

  std::printf("\nHTTP client overhead against a local fake OpenAI server (loopback, keep-alive)\n");
  flare::arbiter::testing::FakeModelServer server;
  server.set_record(false);
  flare::arbiter::testing::ScriptedReply reply;
  reply.text = R"({"failure_reason": "pod toppled", "recovery_strategy": "reset", "reset_object": "coffee_pod",
                   "error_group": ["coffee_pod"], "failure_timestep": 42, "failure_description": "x", "confidence": 0.9})";
  server.SetDefault(reply);
  const std::string url = server.openai_base_url() + "/chat/completions";
  const std::string body = R"({"model": "m", "messages": [{"role": "user", "content": "hello"}]})";
  const int m = std::max(50, n / 4);

  std::vector<double> bare, client, analyze;
  {
    CURL* curl = curl_easy_init();
    curl_slist* headers = curl_slist_append(nullptr, "Content-Type: application/json");
    for (int i = 0; i < m; ++i) {
      const double t0 = NowUs();
      curl_easy_setopt(curl, CURLOPT_URL, url.c_str());
      curl_easy_setopt(curl, CURLOPT_POSTFIELDS, body.c_str());
      curl_easy_setopt(curl, CURLOPT_HTTPHEADER, headers);
      curl_easy_setopt(curl, CURLOPT_WRITEFUNCTION, &Discard);
      curl_easy_perform(curl);
      bare.push_back(NowUs() - t0);
    }
    curl_slist_free_all(headers);
    curl_easy_cleanup(curl);
  }
  arb::HttpClient http{arb::HttpClientOptions{}};
  for (int i = 0; i < m; ++i) {
    arb::HttpRequest r;
    r.url = url;
    r.body = body;
    r.headers.push_back({"Authorization", "Bearer bench"});
    const double t0 = NowUs();
    auto resp = http.Post(r);
    client.push_back(NowUs() - t0);
    if (!resp.ok()) {
      std::fprintf(stderr, "%s\n", resp.status().ToString().c_str());
      return 1;
    }
  }
  {
    arb::OpenAiOptions o;
    o.base_url = server.openai_base_url();
    o.api_key_env = "";
    auto analyst = arb::CreateModelAnalyst(*catalog, arb::CreateOpenAiClient(o).value());
    arb::Episode e;
    e.task.task_id = "coffee_d0";
    auto env = flare::sim::Env::Create((*(*catalog)->Find("coffee_d0"))->spec).value();
    (void)env->Reset(2);
    const flare::sim::Image image = env->Render("agentview", 84, 84).value();
    for (int t = 0; t < 160; t += 2) {
      arb::Frame f;
      f.step = t;
      f.time_s = t * 0.05;
      f.images.push_back({"agentview_image", image, ""});
      e.frames.push_back(f);
    }
    for (int i = 0; i < m / 2; ++i) {
      const double t0 = NowUs();
      auto a = analyst->Analyze(e, {});
      analyze.push_back(NowUs() - t0);
      if (!a.ok() || a->reset_object != "coffee_pod") {
        std::fprintf(stderr, "analyze failed: %s\n", a.ok() ? "wrong answer" : a.status().ToString().c_str());
        return 1;
      }
    }
  }
  Report("bare libcurl POST, reused handle", bare);
  Report("HttpClient::Post, same body", client);
  Report("ModelAnalyst::Analyze, 16 keyframes 84x84 (openai)", analyze);
  std::printf("  HttpClient / bare libcurl at p50: %.2fx, at p99: %.2fx\n", Quantile(client, 0.5) / Quantile(bare, 0.5),
              Quantile(client, 0.99) / Quantile(bare, 0.99));
  return 0;
}
