// flare tasks / flare demos: list the tasks, record scripted demonstrations.
#include <algorithm>
#include <atomic>
#include <chrono>
#include <cstdio>
#include <filesystem>
#include <mutex>
#include <thread>

#include "absl/strings/str_cat.h"
#include "core/augment/source.h"
#include "core/common/clock.h"
#include "absl/strings/str_format.h"
#include "absl/strings/str_split.h"
#include "cli/cli.h"
#include "core/common/stats.h"
#include "core/data/episode.h"
#include "core/data/hdf5_writer.h"
#include "core/data/video_writer.h"
#include "core/sim/env.h"
#include "core/sim/expert.h"

namespace flare::cli {
namespace {

using ::flare::NowS;


// Records one expert episode into `rec`; returns whether it succeeded.
absl::StatusOr<bool> RecordEpisode(sim::Env& env, uint64_t seed, bool images, data::EpisodeRecord* rec,
                                   const std::string& video_path) {
  if (auto s = env.Reset(seed); !s.ok()) return s;
  auto expert = sim::ScriptedExpert::Create(env.spec(), seed);
  if (!expert.ok()) return expert.status();
  *rec = data::EpisodeRecord{};
  rec->model_xml = env.model_xml();
  std::unique_ptr<data::VideoWriter> video;
  auto add_datagen = [&](const sim::Observation&) {
    rec->states.push_back(env.GetFlatState());
    rec->eef_pose_W.push_back(env.EefPose_W());
    for (const auto& name : env.ObjectNames()) rec->object_poses_W[name].push_back(env.ObjectPose_W(name));
    for (const auto& [sig, v] : env.SubtaskSignals()) rec->subtask_term_signals[sig].push_back(v);
  };
  bool success = false;
  for (int t = 0; t < env.spec().horizon_steps; ++t) {
    sim::Observation obs = env.Observe(images || !video_path.empty());
    if (!video_path.empty()) {
      auto tile = data::TileSideBySide(obs.images.at("agentview_image"), obs.images.at("robot0_eye_in_hand_image"));
      if (!tile.ok()) return tile.status();
      if (!video) {
        auto v = data::VideoWriter::Create(video_path, tile->width_px, tile->height_px, 20.0);
        if (!v.ok()) return v.status();
        video = std::move(*v);
      }
      if (auto s = video->AddFrame(*tile, {env.spec().id, absl::StrCat("step ", t), expert.value()->PhaseName()});
          !s.ok())
        return s;
    }
    if (!images) obs.images.clear();
    add_datagen(obs);
    rec->observations.push_back(std::move(obs));
    const sim::Action a = (*expert)->Act(env);
    auto r = env.Step(a);
    if (!r.ok()) return r.status();
    rec->actions.push_back(a);
    rec->target_pose_W.push_back(r->target_pose_W);
    rec->gripper_action.push_back(a[6]);
    rec->rewards.push_back(r->reward);
    rec->dones.push_back(r->success ? 1 : 0);
    rec->segment_kind.push_back(static_cast<int>(data::SegmentKind::kTask));
    rec->train_mask.push_back(1);
    if (r->success) {
      success = true;
      break;
    }
  }
  sim::Observation last = env.Observe(images);
  rec->observations.push_back(std::move(last));
  if (!rec->dones.empty()) rec->dones.back() = 1;
  rec->success = success;
  if (video) {
    if (auto s = video->Close(); !s.ok()) return s;
  }
  return success;
}

int Fail(const absl::Status& s) {
  std::fprintf(stderr, "flare: %s\n", s.ToString().c_str());
  return 1;
}

// Writer options for a task's demo file in the robomimic layout.
data::DatasetWriterOptions WriterOptions(const sim::TaskSpec& spec, bool images, bool overwrite) {
  data::DatasetWriterOptions wo;
  wo.env_name = augment::EnvNameFromTaskId(spec.id);
  wo.task_id = spec.id;
  wo.env_kwargs_json = absl::StrCat("{\"task_id\": \"", spec.id, "\", \"control_freq\": 20, \"horizon\": ",
                                    spec.horizon_steps, ", \"controller\": \"OSC_POSE\"}");
  wo.overwrite = overwrite;
  wo.store_images = images;
  return wo;
}

// `flare demos --all`: n expert trials (seeds seed0 .. seed0 + n - 1) on every task, in parallel
// over tasks; successful demos go to <out_dir>/<task>.hdf5 when out_dir is set, the first trial's
// video to <video_dir>/<task>_seed<S>.mp4; prints the success table.
int RunAllTable(int n, uint64_t seed0, int workers, const std::string& out_dir, const std::string& video_dir,
                bool overwrite) {
  auto ids = sim::ListTaskIds(sim::DefaultTaskConfigDir());
  if (!ids.ok()) return Fail(ids.status());
  if (!out_dir.empty()) std::filesystem::create_directories(out_dir);
  if (!video_dir.empty()) std::filesystem::create_directories(video_dir);
  struct Row {
    int done = 0, ok = 0, steps = 0;
    std::string error;
  };
  std::vector<Row> rows(ids->size());
  std::atomic<int> next{0}, total_done{0}, total_ok{0};
  const int total = n * static_cast<int>(ids->size());
  Progress progress("expert demos", total);
  std::mutex mu;
  auto run_task = [&](size_t ti) {
    Row& row = rows[ti];
    const std::string& id = (*ids)[ti];
    auto spec = sim::LoadTaskSpec(sim::DefaultTaskConfigDir(), id);
    if (!spec.ok()) return void(row.error = spec.status().ToString());
    auto env = sim::Env::Create(*spec);
    if (!env.ok()) return void(row.error = env.status().ToString());
    std::unique_ptr<data::DatasetWriter> writer;
    if (!out_dir.empty()) {
      auto w = data::DatasetWriter::Create(out_dir + "/" + id + ".hdf5", WriterOptions(*spec, false, overwrite));
      if (!w.ok()) return void(row.error = w.status().ToString());
      writer = std::move(*w);
    }
    for (int trial = 0; trial < n; ++trial) {
      const uint64_t seed = seed0 + trial;
      const std::string video = (trial == 0 && !video_dir.empty())
                                    ? absl::StrFormat("%s/%s_seed%llu.mp4", video_dir, id, (unsigned long long)seed)
                                    : "";
      data::EpisodeRecord rec;
      auto ok = RecordEpisode(**env, seed, false, &rec, video);
      if (!ok.ok()) return void(row.error = ok.status().ToString());
      ++row.done;
      row.steps += static_cast<int>(rec.actions.size());
      if (*ok) {
        ++row.ok;
        ++total_ok;
        if (writer) {
          if (auto s = writer->AppendDemo(rec); !s.ok()) return void(row.error = s.ToString());
        }
      }
      const int d = ++total_done;
      std::lock_guard<std::mutex> l(mu);
      progress.Update(d, absl::StrFormat("success %.0f%%  %s", 100.0 * total_ok / d, id));
    }
    if (writer && row.ok > 0) {
      if (auto s = writer->Finalize(); !s.ok()) row.error = s.ToString();
    }
  };
  std::vector<std::thread> pool;
  for (int w = 0; w < workers; ++w) {
    pool.emplace_back([&]() {
      for (int k; (k = next.fetch_add(1)) < static_cast<int>(ids->size());) run_task(k);
    });
  }
  for (auto& t : pool) t.join();
  progress.Finish();
  for (size_t i = 0; i < ids->size(); ++i) {
    if (!rows[i].error.empty()) {
      std::fprintf(stderr, "flare: %s: %s\n", (*ids)[i].c_str(), rows[i].error.c_str());
      return 1;
    }
  }
  std::printf("\nScripted expert success (seeds %llu..%llu, %d trials per task)\n\n",
              static_cast<unsigned long long>(seed0), static_cast<unsigned long long>(seed0 + n - 1), n);
  std::printf("| task | trials | successes | success rate | Wilson 95%% | mean steps |\n|---|---|---|---|---|---|\n");
  int all_ok = 0, all_n = 0;
  for (size_t i = 0; i < ids->size(); ++i) {
    const int d = rows[i].done, ok = rows[i].ok;
    const Interval ci = WilsonInterval(ok, d);
    std::printf("| %s | %d | %d | %.1f%% | [%.1f, %.1f] | %.0f |\n", (*ids)[i].c_str(), d, ok,
                100.0 * ok / std::max(1, d), 100 * ci.lo, 100 * ci.hi,
                static_cast<double>(rows[i].steps) / std::max(1, d));
    all_ok += ok;
    all_n += d;
  }
  std::printf("| **all** | %d | %d | %.1f%% | | |\n", all_n, all_ok, 100.0 * all_ok / std::max(1, all_n));
  if (!out_dir.empty()) std::printf("\nDemo datasets: %s/<task>.hdf5\n", out_dir.c_str());
  if (!video_dir.empty()) std::printf("Videos of the first trial per task: %s/\n", video_dir.c_str());
  return 0;
}

}  // namespace

Progress::Progress(std::string label, int total) : label_(std::move(label)), total_(total), start_s_(NowS()) {}

void Progress::Update(int done, const std::string& extra) {
  const double now = NowS();
  if (done < total_ && now - last_print_s_ < 0.5) return;
  last_print_s_ = now;
  const double el = now - start_s_;
  const double rate = el > 0 ? done / el : 0;
  const double eta = rate > 0 ? (total_ - done) / rate : 0;
  const int width = 30;
  const int filled = total_ > 0 ? width * done / total_ : width;
  std::string bar(filled, '#');
  bar += std::string(width - filled, '.');
  std::fprintf(stderr, "\r%s [%s] %d/%d  %.2f/s  elapsed %.0fs  ETA %.0fs  %s   ", label_.c_str(), bar.c_str(), done,
               total_, rate, el, eta, extra.c_str());
  std::fflush(stderr);
}

void Progress::Finish() { std::fprintf(stderr, "\n"); }

int RunTasks(const std::vector<std::string>& argv) {
  auto args = ParseArgs(argv, {"config_dir"}, {"verbose"});
  if (!args.ok()) return Fail(args.status());
  const std::string dir = args->Get("config_dir", sim::DefaultTaskConfigDir());
  auto ids = sim::ListTaskIds(dir);
  if (!ids.ok()) return Fail(ids.status());
  for (const auto& id : *ids) {
    if (args->Has("verbose")) {
      auto spec = sim::LoadTaskSpec(dir, id);
      if (!spec.ok()) return Fail(spec.status());
      std::printf("%-26s %s\n", id.c_str(), spec->instruction.c_str());
    } else {
      std::printf("%s\n", id.c_str());
    }
  }
  return 0;
}

int RunDemos(const std::vector<std::string>& argv) {
  auto args = ParseArgs(argv, {"task", "n", "out", "video", "seed", "max_attempts", "workers"},
                        {"images", "overwrite", "all"});
  if (!args.ok()) return Fail(args.status());
  auto n = args->GetInt("n", 10);
  auto seed = args->GetInt("seed", 0);
  auto workers = args->GetInt("workers", std::max(1u, std::thread::hardware_concurrency()));
  if (!n.ok()) return Fail(n.status());
  if (!seed.ok()) return Fail(seed.status());
  if (!workers.ok()) return Fail(workers.status());
  if (*n < 1) return Fail(absl::InvalidArgumentError(absl::StrCat("--n must be >= 1, got ", *n)));
  if (args->Has("all")) {
    return RunAllTable(*n, *seed, std::max(1, *workers), args->Get("out"), args->Get("video"), args->Has("overwrite"));
  }
  if (!args->Has("task")) return Fail(absl::InvalidArgumentError("--task is required (see `flare tasks`)"));
  auto spec = sim::LoadTaskSpec(sim::DefaultTaskConfigDir(), args->Get("task"));
  if (!spec.ok()) return Fail(spec.status());
  const bool images = args->Has("images");
  sim::EnvOptions opts;
  auto env = sim::Env::Create(*spec, opts);
  if (!env.ok()) return Fail(env.status());
  std::unique_ptr<data::DatasetWriter> writer;
  if (args->Has("out")) {
    auto w = data::DatasetWriter::Create(args->Get("out"), WriterOptions(*spec, images, args->Has("overwrite")));
    if (!w.ok()) return Fail(w.status());
    writer = std::move(*w);
  }
  const std::string video_dir = args->Get("video");
  if (!video_dir.empty()) std::filesystem::create_directories(video_dir);
  auto max_attempts = args->GetInt("max_attempts", 3 * *n + 10);
  if (!max_attempts.ok()) return Fail(max_attempts.status());
  int successes = 0, attempts = 0;
  Progress progress(absl::StrCat("demos ", spec->id), *n);
  while (successes < *n && attempts < *max_attempts) {
    data::EpisodeRecord rec;
    const uint64_t ep_seed = static_cast<uint64_t>(*seed) + attempts;
    const std::string video =
        video_dir.empty() ? "" : absl::StrFormat("%s/%s_seed%llu.mp4", video_dir, spec->id, (unsigned long long)ep_seed);
    auto ok = RecordEpisode(**env, ep_seed, images, &rec, video);
    ++attempts;
    if (!ok.ok()) return Fail(ok.status());
    if (*ok) {
      ++successes;
      if (writer) {
        if (auto s = writer->AppendDemo(rec); !s.ok()) return Fail(s);
      }
    }
    progress.Update(successes, absl::StrFormat("attempts %d", attempts));
  }
  progress.Finish();
  if (writer) {
    if (auto s = writer->Finalize(); !s.ok()) return Fail(s);
  }
  const Interval ci = WilsonInterval(successes, attempts);
  std::printf("task %s: %d successful demos in %d attempts, success rate %.1f%% (Wilson 95%% [%.1f, %.1f])%s%s\n",
              spec->id.c_str(), successes, attempts, 100.0 * successes / std::max(1, attempts), 100 * ci.lo, 100 * ci.hi,
              writer ? ", written to " : "", writer ? args->Get("out").c_str() : "");
  return successes == *n ? 0 : 3;
}

}  // namespace flare::cli
