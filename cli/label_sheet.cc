// `flare label-sheet`: contact sheets of recorded episodes (the arbiter's episode files, as
// `flare mine --episodes` and `flare arbiter-labels` write them), one PNG per episode with every
// tile marked with its control step, for labelling failures by eye (docs/arbiter.md, "Hand labels").
#include <algorithm>
#include <cstdio>
#include <filesystem>
#include <string>
#include <vector>

#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "cli/cli.h"
#include "core/arbiter/contact_sheet.h"
#include "core/arbiter/episode_io.h"

namespace flare::cli {
namespace {

namespace fs = std::filesystem;

int Fail(const absl::Status& s) {
  std::fprintf(stderr, "flare label-sheet: %s\n", s.ToString().c_str());
  return s.code() == absl::StatusCode::kInvalidArgument || s.code() == absl::StatusCode::kNotFound ? 2 : 1;
}

int RunLabelSheet(const std::vector<std::string>& argv) {
  auto args = ParseArgs(argv, {"episode", "episodes", "out", "every", "columns", "scale", "from", "to", "camera"}, {});
  if (!args.ok()) return Fail(args.status());
  if (args->Has("episode") == args->Has("episodes") || !args->Has("out")) {
    return Fail(absl::InvalidArgumentError(
        "label-sheet needs --out and one of --episode E.json (then --out is the PNG) or --episodes DIR (then --out is "
        "a folder)"));
  }
  arbiter::ContactSheetOptions o;
  auto every = args->GetInt("every", o.every);
  auto columns = args->GetInt("columns", o.columns);
  auto scale = args->GetInt("scale", o.scale);
  auto from = args->GetInt("from", o.first_step);
  auto to = args->GetInt("to", o.last_step);
  for (const absl::Status& s : {every.status(), columns.status(), scale.status(), from.status(), to.status()}) {
    if (!s.ok()) return Fail(s);
  }
  o.every = *every;
  o.columns = *columns;
  o.scale = *scale;
  o.first_step = *from;
  o.last_step = *to;
  o.camera = args->Get("camera", o.camera);
  if (auto s = arbiter::ValidateContactSheetOptions(o); !s.ok()) return Fail(s);

  // (episode file, PNG) pairs.
  std::vector<std::pair<fs::path, fs::path>> jobs;
  if (args->Has("episode")) {
    jobs.push_back({args->Get("episode"), args->Get("out")});
  } else {
    const fs::path dir = args->Get("episodes");
    std::error_code ec;
    if (!fs::is_directory(dir, ec)) {
      return Fail(absl::NotFoundError(absl::StrCat("--episodes ", dir.string(), " is not a folder")));
    }
    const fs::path out = args->Get("out");
    fs::create_directories(out, ec);
    if (ec) return Fail(absl::PermissionDeniedError(absl::StrCat(out.string(), ": ", ec.message())));
    std::vector<fs::path> files;
    for (const auto& e : fs::directory_iterator(dir)) {
      if (e.is_regular_file() && absl::EndsWith(e.path().filename().string(), ".json")) files.push_back(e.path());
    }
    std::sort(files.begin(), files.end());
    if (files.empty()) return Fail(absl::NotFoundError(absl::StrCat("no episode files (*.json) in ", dir.string())));
    for (const auto& f : files) jobs.push_back({f, out / (f.stem().string() + ".png")});
  }
  for (const auto& [episode_path, png] : jobs) {
    auto episode = arbiter::ReadEpisodeFile(episode_path.string());
    if (!episode.ok()) return Fail(episode.status());
    auto sheet = arbiter::ContactSheet(*episode, o);
    if (!sheet.ok()) return Fail(absl::Status(sheet.status().code(), absl::StrCat(episode_path.string(), ": ",
                                                                                 sheet.status().message())));
    if (auto s = arbiter::WritePng(*sheet, png.string()); !s.ok()) return Fail(s);
    std::printf("%s: %d x %d\n", png.string().c_str(), sheet->width_px, sheet->height_px);
  }
  return 0;
}

const CommandRegistrar kLabelSheet(
    "label-sheet",
    "label-sheet (--episode E.json --out E.png | --episodes DIR --out DIR) [--every K] [--columns C] [--scale S] "
    "[--from STEP] [--to STEP]   contact sheets of episodes, each frame marked with its step, for hand labels",
    &RunLabelSheet);

}  // namespace
}  // namespace flare::cli
