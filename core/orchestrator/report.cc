#include "core/orchestrator/report.h"

#include <unistd.h>

#include <algorithm>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <map>
#include <tuple>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "absl/strings/str_cat.h"
#include "core/common/file_io.h"
#include "absl/strings/str_format.h"
#include "core/common/stats.h"
#include "core/orchestrator/recovery_fsm.h"
#include "nlohmann/json.hpp"

namespace flare::orch {
namespace {

template <typename T>
void AddUnique(std::vector<T>& v, const T& x) {
  if (std::find(v.begin(), v.end(), x) == v.end()) v.push_back(x);
}

std::string Cell(const CellSummary& c) {
  if (c.episodes == 0) return "n/a";
  return absl::StrFormat("%.0f [%.0f, %.0f]", 100 * c.rate, 100 * c.wilson_lo, 100 * c.wilson_hi);
}

}  // namespace

std::vector<CellSummary> Summarize(const std::vector<EpisodeRow>& rows) {
  std::vector<std::pair<std::string, std::string>> order;
  std::map<std::pair<std::string, std::string>, CellSummary> cells;
  std::map<std::pair<std::string, std::string>, double> steps_sum;
  for (const EpisodeRow& r : rows) {
    const auto key = std::make_pair(r.task_id, r.method);
    AddUnique(order, key);
    CellSummary& c = cells[key];
    c.task_id = r.task_id;
    c.method = r.method;
    c.infra_retries += r.infra_retries;
    if (r.outcome == "error") {
      ++c.errors;
      continue;
    }
    ++c.episodes;
    const bool ok = r.outcome == "success";
    c.successes += ok;
    steps_sum[key] += r.steps;
    c.resets_started += r.resets_started;
    c.resets_succeeded += r.resets_succeeded;
    c.monitor_unavailable += r.monitor_unavailable;
    if (ok && r.had_fault && r.resets_started == 0) ++c.recoveries_without_reset;
  }
  std::vector<CellSummary> out;
  for (const auto& key : order) {
    CellSummary c = cells[key];
    if (c.episodes > 0) {
      c.rate = static_cast<double>(c.successes) / c.episodes;
      const Interval w = WilsonInterval(c.successes, c.episodes);
      c.wilson_lo = w.lo;
      c.wilson_hi = w.hi;
      c.mean_steps = steps_sum[key] / c.episodes;
    }
    out.push_back(c);
  }
  return out;
}

std::vector<PairedComparison> ComparePaired(const std::vector<EpisodeRow>& rows) {
  std::vector<std::string> tasks;
  std::map<std::string, std::vector<std::string>> methods;            // task -> methods in order
  std::map<std::tuple<std::string, std::string, int>, bool> success;  // (task, method, trial) -> won
  for (const EpisodeRow& r : rows) {
    if (r.outcome == "error") continue;
    AddUnique(tasks, r.task_id);
    AddUnique(methods[r.task_id], r.method);
    success[{r.task_id, r.method, r.trial}] = r.outcome == "success";
  }
  std::vector<PairedComparison> out;
  for (const std::string& t : tasks) {
    const std::vector<std::string>& ms = methods[t];
    for (size_t i = 0; i < ms.size(); ++i) {
      for (size_t j = i + 1; j < ms.size(); ++j) {
        PairedComparison c;
        c.task_id = t;
        c.method_a = ms[i];
        c.method_b = ms[j];
        for (const auto& [key, won_a] : success) {
          if (std::get<0>(key) != t || std::get<1>(key) != ms[i]) continue;
          auto b = success.find({t, ms[j], std::get<2>(key)});
          if (b == success.end()) continue;
          ++c.trials;
          c.only_a += won_a && !b->second;
          c.only_b += !won_a && b->second;
        }
        c.p_value = McNemarExactP(c.only_a, c.only_b);
        out.push_back(c);
      }
    }
  }
  return out;
}

std::string MarkdownPaired(const std::vector<PairedComparison>& pairs) {
  std::string md =
      "| task | A | B | paired trials | won only by A | won only by B | exact McNemar p |\n"
      "|---|---|---|---|---|---|---|\n";
  for (const PairedComparison& c : pairs) {
    md += absl::StrFormat("| %s | %s | %s | %d | %d | %d | %s |\n", c.task_id, c.method_a, c.method_b, c.trials,
                          c.only_a, c.only_b, c.only_a + c.only_b == 0 ? "-" : absl::StrFormat("%.3g", c.p_value));
  }
  return md;
}

absl::StatusOr<std::vector<ResetSummary>> SummarizeResets(const std::vector<EpisodeRow>& rows) {
  using Key = std::tuple<std::string, std::string, std::string>;  // task, method, object
  std::vector<Key> order;
  std::map<Key, ResetSummary> at;
  const std::string to_reset = ModeName(Mode::kSwapToReset), in_reset = ModeName(Mode::kReset),
                    to_task = ModeName(Mode::kSwapToTask), success = TriggerName(Trigger::kSceneValid),
                    budget = TriggerName(Trigger::kResetBudgetSpent);
  for (const EpisodeRow& r : rows) {
    if (r.outcome == "error" || r.events_json.empty()) continue;
    auto bad = [&](const std::string& what) {
      return absl::InvalidArgumentError(absl::StrCat("episode ", r.task_id, " ", r.method, " trial ", r.trial,
                                                     ": its events ", what));
    };
    const nlohmann::json events = nlohmann::json::parse(r.events_json, nullptr, /*allow_exceptions=*/false);
    if (events.is_discarded()) return bad("are not JSON");
    if (!events.is_array()) return bad("are not a JSON array");
    std::vector<std::string> seen;  // the objects reset in this episode
    std::string current;            // the object of the reset under way
    for (size_t i = 0; i < events.size(); ++i) {
      const nlohmann::json& e = events[i];
      for (const char* field : {"from", "to", "trigger", "object"}) {
        if (!e.is_object() || !e.contains(field) || !e[field].is_string()) {
          return bad(absl::StrCat("hold no string \"", field, "\" in transition ", i));
        }
      }
      const std::string from = e["from"], to = e["to"], trigger = e["trigger"];
      if (to == to_reset) {
        current = e["object"];
        const Key key{r.task_id, r.method, current};
        AddUnique(order, key);
        ResetSummary& s = at[key];
        std::tie(s.task_id, s.method, s.object) = key;
        ++s.started;
        AddUnique(seen, current);
      } else if (from == in_reset && to == to_task) {
        ResetSummary& s = at[{r.task_id, r.method, current}];
        s.ended_by_success += trigger == success;
        s.ended_by_budget += trigger == budget;
      }
    }
    for (const std::string& object : seen) {
      ResetSummary& s = at[{r.task_id, r.method, object}];
      ++s.episodes;
      s.episodes_won += r.outcome == "success";
    }
  }
  std::vector<ResetSummary> out;
  for (const Key& key : order) out.push_back(at[key]);
  return out;
}

std::string MarkdownResets(const std::vector<ResetSummary>& resets) {
  std::string md =
      "| task | method | reset object | resets started | ended by the skill's success | ran out the budget | "
      "episodes with one | of them won |\n"
      "|---|---|---|---|---|---|---|---|\n";
  for (const ResetSummary& s : resets) {
    md += absl::StrFormat("| %s | %s | %s | %d | %d | %d | %d | %d |\n", s.task_id, s.method, s.object, s.started,
                          s.ended_by_success, s.ended_by_budget, s.episodes, s.episodes_won);
  }
  return md;
}

std::string MarkdownTable(const std::vector<CellSummary>& cells) {
  std::vector<std::string> tasks, methods;
  std::map<std::pair<std::string, std::string>, const CellSummary*> at;
  for (const CellSummary& c : cells) {
    AddUnique(tasks, c.task_id);
    AddUnique(methods, c.method);
    at[{c.task_id, c.method}] = &c;
  }
  std::string md = "| method |";
  for (const auto& t : tasks) absl::StrAppend(&md, " ", t, " |");
  absl::StrAppend(&md, " mean |\n|---|");
  for (size_t i = 0; i <= tasks.size(); ++i) absl::StrAppend(&md, "---|");
  md += "\n";
  for (const auto& m : methods) {
    absl::StrAppend(&md, "| ", m, " |");
    double sum = 0;
    int n = 0;
    for (const auto& t : tasks) {
      auto it = at.find({t, m});
      if (it == at.end()) {
        md += " n/a |";
        continue;
      }
      absl::StrAppend(&md, " ", Cell(*it->second), " |");
      if (it->second->episodes > 0) {
        sum += it->second->rate;
        ++n;
      }
    }
    absl::StrAppend(&md, n > 0 ? absl::StrFormat(" %.1f |", 100 * sum / n) : std::string(" n/a |"), "\n");
  }
  return md;
}

std::string MarkdownDetail(const std::vector<CellSummary>& cells) {
  std::string md =
      "| task | method | episodes | successes | success % [Wilson 95%] | mean steps | resets started | resets "
      "succeeded | recoveries without reset | errors | infra retries | monitor unavailable |\n"
      "|---|---|---|---|---|---|---|---|---|---|---|---|\n";
  for (const CellSummary& c : cells) {
    absl::StrAppend(&md, absl::StrFormat("| %s | %s | %d | %d | %s | %.1f | %d | %d | %d | %d | %d | %d |\n", c.task_id,
                                         c.method, c.episodes, c.successes, Cell(c), c.mean_steps, c.resets_started,
                                         c.resets_succeeded, c.recoveries_without_reset, c.errors, c.infra_retries,
                                         c.monitor_unavailable));
  }
  return md;
}

std::string SummaryJson(const std::vector<CellSummary>& cells) {
  nlohmann::json a = nlohmann::json::array();
  for (const CellSummary& c : cells) {
    a.push_back({{"task", c.task_id},
                 {"method", c.method},
                 {"episodes", c.episodes},
                 {"successes", c.successes},
                 {"success_rate", c.rate},
                 {"wilson95", {c.wilson_lo, c.wilson_hi}},
                 {"mean_steps", c.mean_steps},
                 {"resets_started", c.resets_started},
                 {"resets_succeeded", c.resets_succeeded},
                 {"recoveries_without_reset", c.recoveries_without_reset},
                 {"errors", c.errors},
                 {"infra_retries", c.infra_retries},
                 {"monitor_unavailable", c.monitor_unavailable}});
  }
  return a.dump(2) + "\n";
}

std::string SummaryCsv(const std::vector<CellSummary>& cells) {
  std::string csv =
      "task,method,episodes,successes,success_rate,wilson_lo,wilson_hi,mean_steps,resets_started,resets_succeeded,"
      "recoveries_without_reset,errors,infra_retries,monitor_unavailable\n";
  for (const CellSummary& c : cells) {
    absl::StrAppend(&csv, absl::StrFormat("%s,%s,%d,%d,%.4f,%.4f,%.4f,%.2f,%d,%d,%d,%d,%d,%d\n", c.task_id, c.method,
                                          c.episodes, c.successes, c.rate, c.wilson_lo, c.wilson_hi, c.mean_steps,
                                          c.resets_started, c.resets_succeeded, c.recoveries_without_reset, c.errors,
                                          c.infra_retries, c.monitor_unavailable));
  }
  return csv;
}


absl::Status WriteBarChartPng(const std::vector<CellSummary>& cells, const std::string& title,
                              const std::string& path) {
  std::vector<std::string> tasks, methods;
  std::map<std::pair<std::string, std::string>, const CellSummary*> at;
  for (const CellSummary& c : cells) {
    AddUnique(tasks, c.task_id);
    AddUnique(methods, c.method);
    at[{c.task_id, c.method}] = &c;
  }
  if (tasks.empty()) return absl::InvalidArgumentError("no results to plot");
  const int left = 70, right = 20, top = 50, bottom = 110;
  const int group_w = std::max(60, 28 * static_cast<int>(methods.size()) + 24);
  int legend_w = 0;
  for (const auto& m : methods) legend_w += 24 + 9 * static_cast<int>(m.size());
  const int W = std::max({left + right + group_w * static_cast<int>(tasks.size()), left + right + legend_w, 560});
  const int H = 460;
  const int plot_h = H - top - bottom;
  cv::Mat img(H, W, CV_8UC3, cv::Scalar(255, 255, 255));
  const cv::Scalar palette[] = {{180, 119, 31}, {14, 127, 255}, {44, 160, 44}, {40, 39, 214}, {189, 103, 148},
                                {75, 86, 140},  {194, 119, 227}};
  auto y_of = [&](double rate) { return top + static_cast<int>((1.0 - rate) * plot_h); };
  for (int pct = 0; pct <= 100; pct += 20) {
    const int y = y_of(pct / 100.0);
    cv::line(img, {left, y}, {W - right, y}, cv::Scalar(225, 225, 225), 1);
    cv::putText(img, std::to_string(pct) + "%", {8, y + 5}, cv::FONT_HERSHEY_SIMPLEX, 0.45, cv::Scalar(60, 60, 60), 1,
                cv::LINE_AA);
  }
  cv::putText(img, title, {left, 24}, cv::FONT_HERSHEY_SIMPLEX, 0.55, cv::Scalar(0, 0, 0), 1, cv::LINE_AA);
  const int bar_w = 22;
  for (size_t ti = 0; ti < tasks.size(); ++ti) {
    const int gx = left + static_cast<int>(ti) * group_w + 12;
    for (size_t mi = 0; mi < methods.size(); ++mi) {
      auto it = at.find({tasks[ti], methods[mi]});
      if (it == at.end() || it->second->episodes == 0) continue;
      const CellSummary& c = *it->second;
      const int x = gx + static_cast<int>(mi) * (bar_w + 6);
      cv::rectangle(img, {x, y_of(c.rate)}, {x + bar_w, y_of(0)}, palette[mi % 7], cv::FILLED);
      const int cx = x + bar_w / 2;
      cv::line(img, {cx, y_of(c.wilson_lo)}, {cx, y_of(c.wilson_hi)}, cv::Scalar(0, 0, 0), 1, cv::LINE_AA);
      cv::line(img, {cx - 4, y_of(c.wilson_lo)}, {cx + 4, y_of(c.wilson_lo)}, cv::Scalar(0, 0, 0), 1);
      cv::line(img, {cx - 4, y_of(c.wilson_hi)}, {cx + 4, y_of(c.wilson_hi)}, cv::Scalar(0, 0, 0), 1);
    }
    // Task label, turned to fit: drawn on a strip rotated by 90 degrees.
    cv::Mat label(24, bottom - 10, CV_8UC3, cv::Scalar(255, 255, 255));
    cv::putText(label, tasks[ti], {2, 17}, cv::FONT_HERSHEY_SIMPLEX, 0.45, cv::Scalar(0, 0, 0), 1, cv::LINE_AA);
    cv::Mat turned;
    cv::rotate(label, turned, cv::ROTATE_90_COUNTERCLOCKWISE);
    const int lx = std::min(gx + group_w / 2 - 12, W - 24);
    turned.copyTo(img(cv::Rect(lx, H - bottom + 5, turned.cols, turned.rows)));
  }
  int lx = left;
  for (size_t mi = 0; mi < methods.size(); ++mi) {
    cv::rectangle(img, {lx, 38}, {lx + 12, 48}, palette[mi % 7], cv::FILLED);
    cv::putText(img, methods[mi], {lx + 16, 48}, cv::FONT_HERSHEY_SIMPLEX, 0.45, cv::Scalar(0, 0, 0), 1, cv::LINE_AA);
    lx += 24 + 9 * static_cast<int>(methods[mi].size());
  }
  const std::string tmp = absl::StrCat(path, ".tmp-", getpid(), ".png");
  if (!cv::imwrite(tmp, img)) return absl::UnavailableError(absl::StrCat("cannot write ", tmp));
  std::error_code ec;
  std::filesystem::rename(tmp, path, ec);
  if (ec) return absl::UnavailableError(absl::StrCat("cannot rename ", tmp, " to ", path, ": ", ec.message()));
  return absl::OkStatus();
}

}  // namespace flare::orch
