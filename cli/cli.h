// Subcommands of the `flare` CLI. Each takes the arguments after its name and returns an exit code.
#pragma once

#include <map>
#include <utility>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "core/sim/types.h"

namespace flare::cli {

// Minimal --key value / --flag parser: every argument must be a known option.
struct Args {
  std::map<std::string, std::string> values;
  bool Has(const std::string& k) const { return values.count(k) > 0; }
  std::string Get(const std::string& k, const std::string& def = "") const {
    auto it = values.find(k);
    return it == values.end() ? def : it->second;
  }
  absl::StatusOr<int> GetInt(const std::string& k, int def) const;
  absl::StatusOr<double> GetDouble(const std::string& k, double def) const;
};
absl::StatusOr<Args> ParseArgs(const std::vector<std::string>& argv, const std::vector<std::string>& with_value,
                               const std::vector<std::string>& flags);

// Subcommands register themselves from their own .cc file (compiled straight into the flare binary):
//   static const CommandRegistrar kReg("augment", "augment --src S --out O ...  one-line summary", &RunAugment);
// so adding a subcommand never touches main.cc.
using CommandFn = int (*)(const std::vector<std::string>& argv);
struct Command {
  std::string name;
  std::string usage;
  CommandFn fn;
};
std::vector<Command>& CommandTable();
struct CommandRegistrar {
  CommandRegistrar(std::string name, std::string usage, CommandFn fn) {
    CommandTable().push_back({std::move(name), std::move(usage), fn});
  }
};

// A --fault value, kind:step[:object[:magnitude]] (kind displace, topple, drop or push_arm; object
// "-" for none; magnitude in metres), e.g. push_arm:60:-:0.15 or topple:80:coffee_pod, as the
// control step it is injected at and the fault; INVALID_ARGUMENT naming the bad part.
absl::StatusOr<std::pair<int, sim::Fault>> ParseFaultFlag(const std::string& text);
// A comma-separated --fault list.
absl::StatusOr<std::vector<std::pair<int, sim::Fault>>> ParseFaultList(const std::string& text);

int RunTasks(const std::vector<std::string>& argv);
int RunDemos(const std::vector<std::string>& argv);
int RunBench(const std::vector<std::string>& argv);

// A one-line progress bar with rate and ETA on stderr.
class Progress {
 public:
  Progress(std::string label, int total);
  void Update(int done, const std::string& extra = "");
  void Finish();

 private:
  std::string label_;
  int total_;
  double start_s_;
  double last_print_s_ = -1;
};

}  // namespace flare::cli
