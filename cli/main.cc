// flare: the command line front end over the core libraries.
#include <cstdio>
#include <string>
#include <vector>

#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_split.h"
#include "cli/cli.h"

namespace flare::cli {

absl::StatusOr<int> Args::GetInt(const std::string& k, int def) const {
  if (!Has(k)) return def;
  int v;
  if (!absl::SimpleAtoi(Get(k), &v)) return absl::InvalidArgumentError(absl::StrCat("--", k, ": not an integer: '", Get(k), "'"));
  return v;
}

absl::StatusOr<double> Args::GetDouble(const std::string& k, double def) const {
  if (!Has(k)) return def;
  double v;
  if (!absl::SimpleAtod(Get(k), &v)) return absl::InvalidArgumentError(absl::StrCat("--", k, ": not a number: '", Get(k), "'"));
  return v;
}

absl::StatusOr<Args> ParseArgs(const std::vector<std::string>& argv, const std::vector<std::string>& with_value,
                               const std::vector<std::string>& flags) {
  Args a;
  auto known = [](const std::vector<std::string>& v, const std::string& k) {
    for (const auto& s : v)
      if (s == k) return true;
    return false;
  };
  for (size_t i = 0; i < argv.size(); ++i) {
    const std::string& s = argv[i];
    if (s.rfind("--", 0) != 0) return absl::InvalidArgumentError(absl::StrCat("unexpected argument '", s, "'"));
    std::string key = s.substr(2), value;
    const size_t eq = key.find('=');
    if (eq != std::string::npos) {
      value = key.substr(eq + 1);
      key = key.substr(0, eq);
    }
    if (known(flags, key)) {
      a.values[key] = "1";
    } else if (known(with_value, key)) {
      if (eq == std::string::npos) {
        if (i + 1 >= argv.size()) return absl::InvalidArgumentError(absl::StrCat("--", key, " needs a value"));
        value = argv[++i];
      }
      a.values[key] = value;
    } else {
      return absl::InvalidArgumentError(absl::StrCat("unknown option --", key));
    }
  }
  return a;
}

absl::StatusOr<std::pair<int, sim::Fault>> ParseFaultFlag(const std::string& text) {
  std::vector<std::string> f = absl::StrSplit(text, ':');
  if (f.size() < 2 || f.size() > 4) {
    return absl::InvalidArgumentError(absl::StrCat("--fault '", text, "': expected kind:step[:object[:magnitude_m]]"));
  }
  std::pair<int, sim::Fault> out;
  sim::Fault& fault = out.second;
  if (f[0] == "displace") fault.kind = sim::FaultKind::kDisplaceObject;
  else if (f[0] == "topple") fault.kind = sim::FaultKind::kToppleObject;
  else if (f[0] == "drop") fault.kind = sim::FaultKind::kDropObject;
  else if (f[0] == "push_arm") fault.kind = sim::FaultKind::kPushArm;
  else return absl::InvalidArgumentError(absl::StrCat("--fault '", text, "': unknown kind '", f[0],
                                                      "' (displace, topple, drop, push_arm)"));
  if (!absl::SimpleAtoi(f[1], &out.first) || out.first < 0) {
    return absl::InvalidArgumentError(absl::StrCat("--fault '", text, "': step must be an integer >= 0"));
  }
  if (f.size() > 2 && f[2] != "-") fault.object = f[2];
  if (f.size() > 3 && (!absl::SimpleAtod(f[3], &fault.magnitude) || !(fault.magnitude >= 0))) {
    return absl::InvalidArgumentError(absl::StrCat("--fault '", text, "': magnitude must be a number >= 0"));
  }
  return out;
}

absl::StatusOr<std::vector<std::pair<int, sim::Fault>>> ParseFaultList(const std::string& text) {
  std::vector<std::pair<int, sim::Fault>> out;
  for (absl::string_view part : absl::StrSplit(text, ',', absl::SkipEmpty())) {
    auto f = ParseFaultFlag(std::string(part));
    if (!f.ok()) return f.status();
    out.push_back(*f);
  }
  return out;
}

std::vector<Command>& CommandTable() {
  static std::vector<Command> table;
  return table;
}

}  // namespace flare::cli

namespace {
void Usage() {
  std::fprintf(stderr,
               "usage: flare <command> [options]\n"
               "  tasks                          list the task ids\n"
               "  demos --task T --n N [--out F.hdf5] [--video DIR] [--seed S] [--images] [--overwrite]\n"
               "                                 record N successful scripted demos\n"
               "  demos --all --n N              run the experts on every task and print the success table\n"
               "  bench sim [--steps N] [--tasks T1,T2]   simulator benchmark (see docs/benchmarks.md)\n");
  for (const auto& c : flare::cli::CommandTable()) std::fprintf(stderr, "  %s\n", c.usage.c_str());
}
}  // namespace

int main(int argc, char** argv) {
  if (argc < 2) {
    Usage();
    return 2;
  }
  const std::string cmd = argv[1];
  std::vector<std::string> rest(argv + 2, argv + argc);
  if (cmd == "tasks") return flare::cli::RunTasks(rest);
  if (cmd == "demos") return flare::cli::RunDemos(rest);
  if (cmd == "bench") return flare::cli::RunBench(rest);
  for (const auto& c : flare::cli::CommandTable())
    if (c.name == cmd) return c.fn(rest);
  if (cmd == "-h" || cmd == "--help" || cmd == "help") {
    Usage();
    return 0;
  }
  std::fprintf(stderr, "flare: unknown command '%s'\n", cmd.c_str());
  Usage();
  return 2;
}
