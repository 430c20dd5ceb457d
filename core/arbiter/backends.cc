#include "core/arbiter/backends.h"

#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"

namespace flare::arbiter {

const std::vector<std::string>& BackendNames() {
  static const std::vector<std::string> kNames = {"oracle", "openai", "gemini", "replay"};
  return kNames;
}

absl::StatusOr<std::unique_ptr<Analyst>> CreateAnalyst(const std::string& backend, const BackendSettings& s,
                                                       std::shared_ptr<const TaskCatalog> catalog) {
  if (backend == "oracle") return CreateOracleAnalyst(std::move(catalog));
  absl::StatusOr<std::unique_ptr<ModelClient>> client;
  if (backend == "openai") {
    client = CreateOpenAiClient(s.openai);
  } else if (backend == "gemini") {
    client = CreateGeminiClient(s.gemini);
  } else if (backend == "replay") {
    if (s.replay_file.empty()) return absl::InvalidArgumentError("the replay backend needs a replay file");
    client = CreateReplayClient(s.replay_file);
  } else {
    return absl::NotFoundError(absl::StrCat("unknown backend \"", backend, "\" (known: ", absl::StrJoin(BackendNames(), ", "), ")"));
  }
  if (!client.ok()) return client.status();
  return CreateModelAnalyst(std::move(catalog), *std::move(client), s.analyst);
}

}  // namespace flare::arbiter
