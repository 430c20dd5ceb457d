#include "core/arbiter/arbiter.h"

#include <algorithm>
#include <chrono>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"
#include "absl/strings/strip.h"
#include "core/arbiter/decision.h"
#include "core/arbiter/parse.h"

namespace flare::arbiter {
namespace {

double NowMs() {
  return std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now().time_since_epoch()).count();
}

// The request's task context, completed from the catalog when the caller left reset skills out.
TaskContext CompleteContext(const TaskCatalog::Entry& entry, const TaskContext& given) {
  TaskContext t = ContextFromSpec(entry.spec);
  if (!given.instruction.empty()) t.instruction = given.instruction;
  if (!given.reset_skills.empty()) t.reset_skills = given.reset_skills;
  return t;
}

int NumSteps(const Episode& e) {
  if (e.num_steps > 0) return e.num_steps;
  return e.frames.empty() ? 0 : e.frames.back().step + 1;
}

absl::Status CheckFrames(const std::vector<Frame>& frames) {
  for (size_t i = 1; i < frames.size(); ++i) {
    if (frames[i].step < frames[i - 1].step) {
      return absl::InvalidArgumentError(absl::StrCat("frames are not in step order: frame ", i, " has step ",
                                                     frames[i].step, " after step ", frames[i - 1].step));
    }
  }
  return absl::OkStatus();
}

// The images of `frames[indices]` for the configured cameras, as labelled JPEG parts.
absl::StatusOr<std::vector<MediaPart>> FrameParts(const std::vector<Frame>& frames, const std::vector<int>& indices,
                                                  const KeyframeOptions& options) {
  std::vector<MediaPart> parts;
  for (int i : indices) {
    const Frame& f = frames[i];
    int sent = 0;
    for (const std::string& camera : options.cameras) {
      auto it = std::find_if(f.images.begin(), f.images.end(), [&](const FrameImage& im) { return im.name == camera; });
      if (it == f.images.end()) continue;
      absl::StatusOr<std::string> jpeg = FrameJpeg(*it, options.jpeg_quality);
      if (!jpeg.ok()) {
        return absl::InvalidArgumentError(absl::StrCat("frame at step ", f.step, ", image ", camera, ": ",
                                                       jpeg.status().message()));
      }
      parts.push_back({"image/jpeg", *std::move(jpeg),
                       absl::StrCat("Frame at step ", f.step, " (", camera, ", t = ", f.time_s, " s):")});
      ++sent;
    }
    if (sent == 0) {
      std::vector<std::string> names;
      for (const auto& im : f.images) names.push_back(im.name);
      return absl::InvalidArgumentError(absl::StrCat("frame at step ", f.step, " has none of the cameras ",
                                                     absl::StrJoin(options.cameras, ", "), " (it has: ",
                                                     names.empty() ? "no images" : absl::StrJoin(names, ", "), ")"));
    }
  }
  return parts;
}

std::string ReaskText(const absl::Status& error, bool monitor) {
  return monitor ? absl::StrCat("Your reply could not be used: ", error.message(),
                                ". Answer again, ending with the answer sentence and one option letter.")
                 : absl::StrCat("Your reply could not be used: ", error.message(),
                                ". Reply again with only the corrected JSON object.");
}

class OracleAnalyst final : public Analyst {
 public:
  explicit OracleAnalyst(std::shared_ptr<const TaskCatalog> catalog) : catalog_(std::move(catalog)) {}
  std::string backend() const override { return kOracleBackend; }
  bool from_privileged_state() const override { return true; }

  absl::StatusOr<FailureAnalysis> Analyze(const Episode& episode, const CallOptions&) override {
    absl::StatusOr<const TaskCatalog::Entry*> entry = catalog_->Find(episode.task.task_id);
    if (!entry.ok()) return entry.status();
    if (episode.frames.empty()) return absl::InvalidArgumentError("the episode has no frames");
    if (auto st = CheckFrames(episode.frames); !st.ok()) return st;
    return (*entry)->oracle.Analyze(episode.frames);
  }

  absl::StatusOr<Verdict> Judge(const MonitorWindow& window, const CallOptions&) override {
    absl::StatusOr<const TaskCatalog::Entry*> entry = catalog_->Find(window.task.task_id);
    if (!entry.ok()) return entry.status();
    if (window.frames.empty()) return absl::InvalidArgumentError("the monitor window has no frames");
    const Frame& last = window.frames.back();
    if (!last.privileged.has_value()) {
      return absl::InvalidArgumentError(absl::StrCat("the oracle needs privileged state, and the frame at step ",
                                                     last.step, " carries none"));
    }
    return (*entry)->oracle.VerdictFromPredicates(last.privileged->ood_predicates, last.step, window.active_reset_skill,
                                                 last.privileged->grasped_objects, last.privileged->eef_pose_W);
  }

 private:
  std::shared_ptr<const TaskCatalog> catalog_;
};

class ModelAnalyst final : public Analyst {
 public:
  ModelAnalyst(std::shared_ptr<const TaskCatalog> catalog, std::unique_ptr<ModelClient> client,
               ModelAnalystOptions options)
      : catalog_(std::move(catalog)), client_(std::move(client)), options_(std::move(options)) {}
  std::string backend() const override { return client_->name(); }
  bool from_privileged_state() const override { return false; }

  absl::StatusOr<FailureAnalysis> Analyze(const Episode& episode, const CallOptions& call) override {
    const double start = NowMs();
    absl::StatusOr<const TaskCatalog::Entry*> entry_or = catalog_->Find(episode.task.task_id);
    if (!entry_or.ok()) return entry_or.status();
    const TaskCatalog::Entry& entry = **entry_or;
    if (auto st = ValidateKeyframeOptions(options_.analysis_frames); !st.ok()) return st;
    if (auto st = CheckCall(call); !st.ok()) return st;
    const bool use_video = !episode.video_mp4.empty() && client_->accepts_video() && options_.send_video_when_available;
    if (episode.frames.empty() && !use_video) {
      if (episode.video_mp4.empty()) return absl::InvalidArgumentError("the episode has no frames");
      // A backend that takes frames gets the video's frames (one per control step).
      absl::StatusOr<std::vector<Frame>> decoded = DecodeMp4Frames(episode.video_mp4);
      if (!decoded.ok()) {
        return absl::InvalidArgumentError(absl::StrCat("the episode has only an mp4, which backend ", backend(),
                                                       " needs as frames: ", decoded.status().message()));
      }
      Episode with_frames = episode;
      with_frames.frames = *std::move(decoded);
      with_frames.video_mp4.clear();
      return Analyze(with_frames, call);
    }
    if (auto st = CheckFrames(episode.frames); !st.ok()) return st;
    const TaskContext task = CompleteContext(entry, episode.task);
    const int num_steps = NumSteps(episode);

    ModelTurn user{"user", "", {}};
    AnalysisPromptInputs inputs;
    inputs.num_steps = num_steps;
    if (use_video) {
      user.media.push_back({"video/mp4", episode.video_mp4, "The episode video:"});
      inputs.fps = 1.0 / sim::kControlPeriod_s;
      inputs.num_frames = num_steps;
    } else {
      const std::vector<int> picked = SampleKeyframes(episode.frames, options_.analysis_frames);
      absl::StatusOr<std::vector<MediaPart>> parts = FrameParts(episode.frames, picked, options_.analysis_frames);
      if (!parts.ok()) return parts.status();
      user.media = *std::move(parts);
      inputs.num_frames = static_cast<int>(picked.size());
      for (int i : picked) inputs.frame_steps.push_back(episode.frames[i].step);
      if (picked.size() >= 2) {
        const double span_s = episode.frames[picked.back()].time_s - episode.frames[picked.front()].time_s;
        if (span_s > 0) inputs.fps = (picked.size() - 1) / span_s;
      }
    }
    absl::StatusOr<std::string> prompt = RenderAnalysisPrompt(entry.prompts, task, inputs);
    if (!prompt.ok()) return absl::InternalError(absl::StrCat(entry.prompts.source_path, ": ", prompt.status().message()));
    user.text = *prompt;

    ModelRequest request;
    request.turns.push_back(user);
    request.json_schema = AnalysisJsonSchema(task, false);
    request.gemini_schema = AnalysisJsonSchema(task, true);
    request.schema_name = "failure_analysis";
    request.max_output_tokens = options_.max_output_tokens;
    request.deadline = call.deadline;
    request.replay_key = episode.episode_id;
    request.replay_kind = "analysis";
    const AnalysisConstraints constraints = ConstraintsFor(entry, task, num_steps);

    const int samples = std::max(1, call.samples);
    request.temperature = samples > 1 ? call.sample_temperature : call.temperature;
    std::vector<FailureAnalysis> results;
    absl::Status first_error;
    for (int k = 0; k < samples; ++k) {
      absl::StatusOr<FailureAnalysis> one = AnalyzeOnce(request, constraints);
      if (!one.ok()) {
        if (samples == 1) return one.status();
        if (first_error.ok()) first_error = one.status();
        continue;
      }
      results.push_back(*std::move(one));
    }
    if (results.empty()) return first_error;
    FailureAnalysis out = samples == 1 ? results[0] : VoteAnalyses(results);
    out.backend = backend();
    out.from_privileged_state = false;
    out.latency_ms = NowMs() - start;
    return out;
  }

  absl::StatusOr<Verdict> Judge(const MonitorWindow& window, const CallOptions& call) override {
    const double start = NowMs();
    absl::StatusOr<const TaskCatalog::Entry*> entry_or = catalog_->Find(window.task.task_id);
    if (!entry_or.ok()) return entry_or.status();
    const TaskCatalog::Entry& entry = **entry_or;
    if (auto st = ValidateKeyframeOptions(options_.monitor_frames); !st.ok()) return st;
    if (auto st = CheckCall(call); !st.ok()) return st;
    if (window.frames.empty()) return absl::InvalidArgumentError("the monitor window has no frames");
    if (auto st = CheckFrames(window.frames); !st.ok()) return st;
    MonitorWindow w = window;
    w.task = CompleteContext(entry, window.task);
    if (w.options.empty()) w.options = MonitorOptions(entry.prompts, w.task, w.active_reset_skill);
    std::vector<std::string> letters;
    for (const auto& o : w.options) letters.push_back(o.letter);

    const std::vector<int> picked = SampleKeyframes(w.frames, options_.monitor_frames);
    absl::StatusOr<std::vector<MediaPart>> parts = FrameParts(w.frames, picked, options_.monitor_frames);
    if (!parts.ok()) return parts.status();
    absl::StatusOr<std::string> prompt = RenderMonitorPrompt(entry.prompts, w, w.options);
    if (!prompt.ok()) return absl::InternalError(absl::StrCat(entry.prompts.source_path, ": ", prompt.status().message()));

    ModelRequest request;
    request.turns.push_back({"user", *prompt, *std::move(parts)});
    request.max_output_tokens = options_.max_output_tokens;
    request.deadline = call.deadline;
    request.replay_key = "";
    request.replay_kind = "monitor";
    const int samples = std::max(1, call.samples);
    request.temperature = samples > 1 ? call.sample_temperature : call.temperature;

    std::vector<Verdict> results;
    absl::Status first_error;
    for (int k = 0; k < samples; ++k) {
      absl::StatusOr<Verdict> one = JudgeOnce(request, letters, w);
      if (!one.ok()) {
        if (samples == 1) return one.status();
        if (first_error.ok()) first_error = one.status();
        continue;
      }
      results.push_back(*std::move(one));
    }
    if (results.empty()) return first_error;
    Verdict out = samples == 1 ? results[0] : VoteVerdicts(results);
    out.step = w.frames.back().step;
    out.backend = backend();
    out.latency_ms = NowMs() - start;
    return out;
  }

 private:
  static absl::Status CheckCall(const CallOptions& call) {
    if (call.samples < 1 || call.samples > 16) {
      return absl::InvalidArgumentError(absl::StrCat("samples ", call.samples, " is outside [1, 16]"));
    }
    if (!(call.temperature >= 0 && call.temperature <= 2) || !(call.sample_temperature >= 0 && call.sample_temperature <= 2)) {
      return absl::InvalidArgumentError("temperature is outside [0, 2]");
    }
    return absl::OkStatus();
  }

  // One answer: ask, validate, and on a validation error ask once more with the error attached.
  absl::StatusOr<FailureAnalysis> AnalyzeOnce(ModelRequest request, const AnalysisConstraints& constraints) {
    FailureAnalysis out;
    absl::Status error;
    for (int attempt = 0; attempt < 2; ++attempt) {
      absl::StatusOr<ModelReply> reply = client_->Generate(request);
      ++out.model_calls;
      if (!reply.ok()) return reply.status();
      out.http_retries += reply->http_retries;
      out.raw_response = reply->text;
      absl::StatusOr<FailureAnalysis> parsed = ParseAnalysisReply(reply->text, constraints);
      if (parsed.ok()) {
        parsed->model_calls = out.model_calls;
        parsed->http_retries = out.http_retries;
        parsed->parse_failures = out.parse_failures;
        parsed->raw_response = reply->text;
        return parsed;
      }
      ++out.parse_failures;
      error = parsed.status();
      request.turns.push_back({"assistant", reply->text, {}});
      request.turns.push_back({"user", ReaskText(error, false), {}});
    }
    out.recovery_strategy = RecoveryStrategy::kUndecided;
    out.undecided_reason = absl::StrCat("no valid reply after a re-ask: ", error.message());
    return out;
  }

  absl::StatusOr<Verdict> JudgeOnce(ModelRequest request, const std::vector<std::string>& letters,
                                    const MonitorWindow& w) {
    Verdict out;
    out.step = w.frames.back().step;
    absl::Status error;
    for (int attempt = 0; attempt < 2; ++attempt) {
      absl::StatusOr<ModelReply> reply = client_->Generate(request);
      ++out.model_calls;
      if (!reply.ok()) return reply.status();
      out.http_retries += reply->http_retries;
      out.raw_response = reply->text;
      absl::StatusOr<std::string> letter = ParseChoice(reply->text, letters);
      if (letter.ok()) {
        out.option = *letter;
        for (const auto& o : w.options) {
          if (o.letter == *letter) out.reset_skill = o.reset_skill;
        }
        out.scene_valid = out.reset_skill.empty();
        out.confidence = 1.0;
        std::string rationale(absl::StripAsciiWhitespace(reply->text));
        out.rationale = rationale.substr(0, 600);
        return out;
      }
      ++out.parse_failures;
      error = letter.status();
      request.turns.push_back({"assistant", reply->text, {}});
      request.turns.push_back({"user", ReaskText(error, true), {}});
    }
    out.undecided = true;
    out.rationale = absl::StrCat("no valid answer after a re-ask: ", error.message());
    return out;
  }

  std::shared_ptr<const TaskCatalog> catalog_;
  std::unique_ptr<ModelClient> client_;
  ModelAnalystOptions options_;
};

}  // namespace

absl::StatusOr<std::shared_ptr<const TaskCatalog>> TaskCatalog::Load(const std::string& task_dir_in,
                                                                       const std::string& prompt_dir_in) {
  const std::string task_dir = task_dir_in.empty() ? sim::DefaultTaskConfigDir() : task_dir_in;
  const std::string prompt_dir = prompt_dir_in.empty() ? DefaultPromptDir() : prompt_dir_in;
  absl::StatusOr<std::vector<std::string>> ids = sim::ListTaskIds(task_dir);
  if (!ids.ok()) return ids.status();
  auto catalog = std::make_shared<TaskCatalog>();
  for (const std::string& id : *ids) {
    absl::StatusOr<sim::TaskSpec> spec = sim::LoadTaskSpec(task_dir, id);
    if (!spec.ok()) return spec.status();
    absl::StatusOr<PromptConfig> prompts = LoadPromptConfig(prompt_dir, *spec);
    if (!prompts.ok()) return prompts.status();
    absl::StatusOr<OracleTask> oracle = OracleTask::Create(*spec, *prompts);
    if (!oracle.ok()) return oracle.status();
    catalog->entries_.emplace(id, Entry{*std::move(spec), *std::move(prompts), *std::move(oracle)});
  }
  return std::shared_ptr<const TaskCatalog>(std::move(catalog));
}

absl::StatusOr<const TaskCatalog::Entry*> TaskCatalog::Find(const std::string& task_id) const {
  auto it = entries_.find(task_id);
  if (it == entries_.end()) {
    return absl::NotFoundError(absl::StrCat("unknown task \"", task_id, "\" (known: ", absl::StrJoin(task_ids(), ", "), ")"));
  }
  return &it->second;
}

std::vector<std::string> TaskCatalog::task_ids() const {
  std::vector<std::string> ids;
  for (const auto& [id, entry] : entries_) ids.push_back(id);
  return ids;
}

AnalysisConstraints ConstraintsFor(const TaskCatalog::Entry& entry, const TaskContext& task, int num_steps) {
  AnalysisConstraints c;
  for (const auto& s : task.reset_skills) c.resettable_objects.push_back(s.object);
  c.known_objects = entry.prompts.KnownObjects();
  for (const auto& o : c.resettable_objects) {
    if (std::find(c.known_objects.begin(), c.known_objects.end(), o) == c.known_objects.end()) c.known_objects.push_back(o);
  }
  c.num_steps = num_steps;
  return c;
}

std::unique_ptr<Analyst> CreateOracleAnalyst(std::shared_ptr<const TaskCatalog> catalog) {
  return std::make_unique<OracleAnalyst>(std::move(catalog));
}

std::unique_ptr<Analyst> CreateModelAnalyst(std::shared_ptr<const TaskCatalog> catalog,
                                            std::unique_ptr<ModelClient> client, ModelAnalystOptions options) {
  return std::make_unique<ModelAnalyst>(std::move(catalog), std::move(client), std::move(options));
}

const char* RecoveryStrategyName(RecoveryStrategy s) {
  switch (s) {
    case RecoveryStrategy::kUnspecified: return "unspecified";
    case RecoveryStrategy::kRetry: return "retry";
    case RecoveryStrategy::kReset: return "reset";
    case RecoveryStrategy::kUndecided: return "undecided";
  }
  return "unspecified";
}

}  // namespace flare::arbiter
