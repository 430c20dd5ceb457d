// Test doubles for the orchestrator's links: a scripted-expert policy over the in-process
// simulator, a simulator that dies, a monitor that follows a script or hangs, a policy that fails.
#pragma once

#include <atomic>
#include <chrono>
#include <condition_variable>
#include <memory>
#include <mutex>
#include <string>
#include <thread>
#include <vector>

#include "core/orchestrator/inprocess.h"
#include "core/orchestrator/links.h"
#include "core/sim/expert.h"

namespace flare::orch::testing {

// Acts with the task's scripted expert (privileged state of `sim`'s environment); a new expert
// starts whenever the runner clears the history. Records the adapter of every query.
class ExpertPolicy : public PolicyLink {
 public:
  explicit ExpertPolicy(InProcessSim* sim) : sim_(sim) {}
  absl::StatusOr<std::vector<sim::Action>> Infer(const PolicyQuery& q) override {
    if (sim_->env() == nullptr) return absl::FailedPreconditionError("no episode");
    if (q.reset_history || expert_ == nullptr) {
      auto e = sim::ScriptedExpert::Create(sim_->env()->spec(), 7);
      if (!e.ok()) return e.status();
      expert_ = std::move(*e);
    }
    std::lock_guard<std::mutex> l(mu_);
    adapters.push_back(q.adapter_id);
    return std::vector<sim::Action>{expert_->Act(*sim_->env())};
  }
  std::mutex mu_;
  std::vector<std::string> adapters;

 private:
  InProcessSim* sim_;
  std::unique_ptr<sim::ScriptedExpert> expert_;
};

// Forwards to an in-process simulator and fails with `code` on step `die_at_step` of every episode.
class DyingSim : public SimLink {
 public:
  DyingSim(std::unique_ptr<InProcessSim> inner, int die_at_step, absl::StatusCode code = absl::StatusCode::kUnavailable)
      : inner_(std::move(inner)), die_at_(die_at_step), code_(code) {}
  absl::StatusOr<sim::Observation> Reset(const std::string& t, uint64_t s) override {
    steps_ = 0;
    return inner_->Reset(t, s);
  }
  absl::StatusOr<SimStepOut> Step(const sim::Action& a) override {
    if (die_at_ >= 0 && steps_++ == die_at_) return absl::Status(code_, "connection to sim lost");
    return inner_->Step(a);
  }
  absl::Status InjectFault(const sim::Fault& f) override {
    faults.push_back(inner_->env()->step_count());
    return inner_->InjectFault(f);
  }
  absl::StatusOr<MonitorFrame> Frame(bool img) override { return inner_->Frame(img); }
  absl::StatusOr<sim::Image> Render(const std::string& c, int w, int h) override { return inner_->Render(c, w, h); }
  std::string Name() const override { return "dying"; }
  InProcessSim* inner() { return inner_.get(); }
  std::vector<int> faults;  // env step at which each fault arrived

 private:
  std::unique_ptr<InProcessSim> inner_;
  int die_at_;
  absl::StatusCode code_;
  int steps_ = 0;
};

// Answers the i-th judged frame with script[i] (the last entry repeats).
class ScriptedMonitor : public MonitorLink {
 public:
  // Each verdict takes `delay_s` to come back (0: at once).
  explicit ScriptedMonitor(std::vector<MonitorVerdict> script, double delay_s = 0)
      : script_(std::move(script)), delay_s_(delay_s) {}
  absl::StatusOr<MonitorVerdict> Judge(const MonitorQuery& q) override {
    if (delay_s_ > 0) std::this_thread::sleep_for(std::chrono::duration<double>(delay_s_));
    std::lock_guard<std::mutex> l(mu_);
    resetting_seen.push_back(q.resetting);
    const size_t i = std::min(calls_++, script_.size() - 1);
    return script_[i];
  }
  bool NeedsImages() const override { return false; }
  std::string BackendName() const override { return "scripted"; }
  std::mutex mu_;
  std::vector<bool> resetting_seen;

 private:
  std::vector<MonitorVerdict> script_;
  double delay_s_ = 0;
  size_t calls_ = 0;
};

// An arbiter that hangs: every Judge blocks until the episode ends (EndEpisode releases it).
class HangingMonitor : public MonitorLink {
 public:
  absl::StatusOr<MonitorVerdict> Judge(const MonitorQuery&) override {
    std::unique_lock<std::mutex> l(mu_);
    ++calls;
    cv_.wait(l, [this] { return released_; });
    return absl::DeadlineExceededError("the arbiter did not answer");
  }
  void EndEpisode() override {
    std::lock_guard<std::mutex> l(mu_);
    released_ = true;
    cv_.notify_all();
  }
  bool NeedsImages() const override { return false; }
  std::string BackendName() const override { return "hanging"; }
  int calls = 0;

 private:
  std::mutex mu_;
  std::condition_variable cv_;
  bool released_ = false;
};

class FailingPolicy : public PolicyLink {
 public:
  explicit FailingPolicy(absl::Status s) : s_(std::move(s)) {}
  absl::StatusOr<std::vector<sim::Action>> Infer(const PolicyQuery&) override { return s_; }

 private:
  absl::Status s_;
};

inline MonitorVerdict Verdict(MonitorVerdict::Kind k, const std::string& object = "") {
  MonitorVerdict v;
  v.kind = k;
  v.reset_object = object;
  v.confidence = 0.9;
  return v;
}

}  // namespace flare::orch::testing
