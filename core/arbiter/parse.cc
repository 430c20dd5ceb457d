#include "core/arbiter/parse.h"

#include <algorithm>
#include <cctype>
#include <cmath>

#include <nlohmann/json.hpp>

#include "absl/strings/ascii.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"

namespace flare::arbiter {
namespace {

// The text between the first fence line and the next one (or the end, for a truncated reply).
// Fences count only at the start of a line, so "```" inside a JSON string or prose is ignored.
bool FencedBlock(std::string_view text, std::string_view* block) {
  size_t line = 0;
  while (line < text.size()) {
    size_t end = text.find('\n', line);
    if (end == std::string_view::npos) end = text.size();
    std::string_view l = text.substr(line, end - line);
    if (l.substr(0, 3) == "```") {
      const size_t start = std::min(end + 1, text.size());
      size_t p = start;
      while (p < text.size()) {
        size_t e = text.find('\n', p);
        if (e == std::string_view::npos) e = text.size();
        if (text.substr(p, 3) == "```") {
          *block = text.substr(start, p - start);
          return true;
        }
        p = e + 1;
      }
      *block = text.substr(start);
      return true;
    }
    line = end + 1;
  }
  return false;
}

// The first balanced {...} of `text`, or an error.
absl::StatusOr<std::string> FirstObject(std::string_view text) {
  const size_t open = text.find('{');
  if (open == std::string_view::npos) return absl::InvalidArgumentError("the reply holds no JSON object (no '{')");
  int depth = 0;
  bool in_string = false, escaped = false;
  for (size_t i = open; i < text.size(); ++i) {
    const char c = text[i];
    if (in_string) {
      if (escaped) escaped = false;
      else if (c == '\\') escaped = true;
      else if (c == '"') in_string = false;
      continue;
    }
    if (c == '"') in_string = true;
    else if (c == '{') ++depth;
    else if (c == '}' && --depth == 0) return std::string(text.substr(open, i - open + 1));
  }
  return absl::InvalidArgumentError(absl::StrCat("the reply ends inside a JSON object (", depth,
                                                 in_string ? " open braces, inside a string" : " open braces",
                                                 "): truncated output"));
}

std::string Lower(std::string_view s) {
  return absl::AsciiStrToLower(absl::StripAsciiWhitespace(absl::string_view(s.data(), s.size())));
}

// The canonical spelling of `name` in `list` (case- and space-insensitive), or empty.
std::string Canonical(const std::string& name, const std::vector<std::string>& list) {
  const std::string key = Lower(name);
  for (const std::string& item : list) {
    if (Lower(item) == key) return item;
  }
  return "";
}

std::string Quoted(const std::vector<std::string>& list) {
  std::vector<std::string> q;
  for (const auto& s : list) q.push_back(absl::StrCat("\"", s, "\""));
  return q.empty() ? "(none)" : absl::StrJoin(q, ", ");
}

bool IsNullName(const nlohmann::json& v) {
  if (v.is_null()) return true;
  if (!v.is_string()) return false;
  const std::string s = Lower(v.get<std::string>());
  return s.empty() || s == "none" || s == "null";
}

absl::StatusOr<std::string> StringField(const nlohmann::json& j, const char* key, bool required) {
  if (!j.contains(key) || j[key].is_null()) {
    if (required) return absl::InvalidArgumentError(absl::StrCat("field \"", key, "\" is missing"));
    return std::string();
  }
  if (!j[key].is_string()) {
    return absl::InvalidArgumentError(absl::StrCat("field \"", key, "\" must be a string, got ", j[key].dump()));
  }
  return j[key].get<std::string>();
}

}  // namespace

absl::StatusOr<std::string> ExtractJsonObject(std::string_view reply) {
  std::string_view block;
  if (FencedBlock(reply, &block) && block.find('{') != std::string_view::npos) return FirstObject(block);
  return FirstObject(reply);
}

absl::StatusOr<FailureAnalysis> ParseFailureAnalysis(std::string_view json_text, const AnalysisConstraints& c) {
  const nlohmann::json j = nlohmann::json::parse(json_text.begin(), json_text.end(), nullptr, false);
  if (j.is_discarded()) return absl::InvalidArgumentError("the JSON object does not parse");
  if (!j.is_object()) return absl::InvalidArgumentError("the JSON value is not an object");
  FailureAnalysis a;

  auto reason = StringField(j, "failure_reason", false);
  if (!reason.ok()) return reason.status();
  a.failure_reason = *reason;
  auto description = StringField(j, "failure_description", false);
  if (!description.ok()) return description.status();
  a.failure_description = *description;

  auto strategy = StringField(j, "recovery_strategy", true);
  if (!strategy.ok()) return strategy.status();
  const std::string s = Lower(*strategy);
  if (s == "retry") a.recovery_strategy = RecoveryStrategy::kRetry;
  else if (s == "reset") a.recovery_strategy = RecoveryStrategy::kReset;
  else {
    return absl::InvalidArgumentError(
        absl::StrCat("recovery_strategy is \"", *strategy, "\"; it must be \"retry\" or \"reset\""));
  }

  // error_group: a list of object names.
  if (j.contains("error_group") && !j["error_group"].is_null()) {
    if (!j["error_group"].is_array()) {
      return absl::InvalidArgumentError(absl::StrCat("error_group must be a list of object names, got ",
                                                     j["error_group"].dump()));
    }
    for (const auto& item : j["error_group"]) {
      if (!item.is_string()) {
        return absl::InvalidArgumentError(absl::StrCat("error_group holds a non-string ", item.dump()));
      }
      std::string name = item.get<std::string>();
      if (!c.known_objects.empty()) {
        const std::string canon = Canonical(name, c.known_objects);
        if (canon.empty()) {
          return absl::InvalidArgumentError(absl::StrCat("error_group names \"", name,
                                                         "\", which is not an object of this task (objects: ",
                                                         Quoted(c.known_objects), ")"));
        }
        name = canon;
      }
      if (std::find(a.error_group.begin(), a.error_group.end(), name) == a.error_group.end()) {
        a.error_group.push_back(name);
      }
    }
  }

  // reset_object: one of the resettable objects with reset; null with retry.
  const nlohmann::json object = j.contains("reset_object") ? j["reset_object"] : nlohmann::json();
  if (a.recovery_strategy == RecoveryStrategy::kRetry) {
    if (!IsNullName(object)) {
      return absl::InvalidArgumentError(
          absl::StrCat("reset_object is ", object.dump(), " but recovery_strategy is \"retry\"; it must be null"));
    }
  } else {
    if (IsNullName(object)) {
      return absl::InvalidArgumentError("recovery_strategy is \"reset\" but reset_object is null or missing");
    }
    if (!object.is_string()) {
      return absl::InvalidArgumentError(absl::StrCat("reset_object must be a string, got ", object.dump()));
    }
    const std::string canon = Canonical(object.get<std::string>(), c.resettable_objects);
    if (canon.empty()) {
      return absl::InvalidArgumentError(absl::StrCat("reset_object \"", object.get<std::string>(),
                                                     "\" is not a resettable object (choose one of ",
                                                     Quoted(c.resettable_objects), ")"));
    }
    a.reset_object = canon;
    if (a.error_group.empty()) a.error_group.push_back(canon);
    if (std::find(a.error_group.begin(), a.error_group.end(), canon) == a.error_group.end()) {
      return absl::InvalidArgumentError(absl::StrCat("reset_object \"", canon, "\" is not in error_group (",
                                                     Quoted(a.error_group), ")"));
    }
  }

  // failure_timestep: an integer step inside the episode.
  if (!j.contains("failure_timestep") || j["failure_timestep"].is_null()) {
    return absl::InvalidArgumentError("field \"failure_timestep\" is missing");
  }
  const nlohmann::json& t = j["failure_timestep"];
  if (!t.is_number()) {
    return absl::InvalidArgumentError(absl::StrCat("failure_timestep must be an integer, got ", t.dump()));
  }
  const double t_value = t.get<double>();
  if (!std::isfinite(t_value) || t_value != std::floor(t_value)) {
    return absl::InvalidArgumentError(absl::StrCat("failure_timestep must be an integer, got ", t.dump()));
  }
  if (t_value < 0 || (c.num_steps > 0 && t_value >= c.num_steps)) {
    return absl::InvalidArgumentError(absl::StrCat("failure_timestep ", t.dump(), " is outside the episode [0, ",
                                                   c.num_steps > 0 ? c.num_steps - 1 : 0, "]"));
  }
  a.failure_timestep = static_cast<int>(t_value);

  // confidence: a number in [0, 1].
  if (!j.contains("confidence") || !j["confidence"].is_number()) {
    return absl::InvalidArgumentError(absl::StrCat("confidence must be a number in [0, 1], got ",
                                                   j.contains("confidence") ? j["confidence"].dump() : "nothing"));
  }
  a.confidence = j["confidence"].get<double>();
  if (!(a.confidence >= 0 && a.confidence <= 1)) {
    return absl::InvalidArgumentError(absl::StrCat("confidence ", j["confidence"].dump(), " is outside [0, 1]"));
  }
  return a;
}

absl::StatusOr<FailureAnalysis> ParseAnalysisReply(std::string_view reply, const AnalysisConstraints& c) {
  absl::StatusOr<std::string> object = ExtractJsonObject(reply);
  if (!object.ok()) return object.status();
  return ParseFailureAnalysis(*object, c);
}

absl::StatusOr<std::string> ParseChoice(std::string_view reply, const std::vector<std::string>& letters) {
  const std::string lower = absl::AsciiStrToLower(std::string(reply));
  auto is_markup = [](char ch) {
    return std::isspace(static_cast<unsigned char>(ch)) || ch == '*' || ch == '_' || ch == '[' || ch == ']' ||
           ch == '(' || ch == ')' || ch == '"' || ch == '\'' || ch == '`' || ch == ':' || ch == '-' || ch == '=';
  };
  // The letter starting at `pos` after markup and an optional "is" / "option"; 0 when none.
  auto letter_at = [&](size_t pos) -> char {
    for (int round = 0; round < 3; ++round) {
      while (pos < lower.size() && is_markup(lower[pos])) ++pos;
      bool skipped = false;
      for (const char* word : {"is", "option", "choice"}) {
        const size_t n = std::string_view(word).size();
        if (lower.compare(pos, n, word) == 0 &&
            (pos + n >= lower.size() || !std::isalpha(static_cast<unsigned char>(lower[pos + n])))) {
          pos += n;
          skipped = true;
          break;
        }
      }
      if (!skipped) break;
    }
    if (pos >= lower.size() || !std::isalpha(static_cast<unsigned char>(lower[pos]))) return 0;
    if (pos + 1 < lower.size() && std::isalpha(static_cast<unsigned char>(lower[pos + 1]))) return 0;
    return lower[pos];
  };

  char found = 0;
  size_t at = lower.rfind("answer");
  while (at != std::string::npos && found == 0) {
    found = letter_at(at + 6);
    if (found == 0 && at == 0) break;
    if (found == 0) at = lower.rfind("answer", at - 1);
  }
  if (found == 0) {
    // The whole reply is one letter, possibly wrapped in markup.
    std::string stripped;
    for (char ch : lower) {
      if (!is_markup(ch) && ch != '.') stripped.push_back(ch);
    }
    if (stripped.size() == 1 && std::isalpha(static_cast<unsigned char>(stripped[0]))) found = stripped[0];
  }
  if (found == 0) {
    return absl::InvalidArgumentError("the reply has no answer letter (expected a sentence like \"The answer is B.\")");
  }
  const std::string letter(1, static_cast<char>(std::toupper(static_cast<unsigned char>(found))));
  if (std::find(letters.begin(), letters.end(), letter) == letters.end()) {
    return absl::InvalidArgumentError(
        absl::StrCat("the reply answers \"", letter, "\", which is not an option (", absl::StrJoin(letters, ", "), ")"));
  }
  return letter;
}

}  // namespace flare::arbiter
