// The agent's mission ledger (edge/mission_ledger.h).
#include "edge/mission_ledger.h"

#include <algorithm>
#include <exception>
#include <nlohmann/json.hpp>
#include <system_error>
#include <utility>

#include "common/files.h"

namespace erz::edge {

using Json = nlohmann::json;

bool MissionLedger::Handled(const Key& k) const {
  return std::find(handled.begin(), handled.end(), k) != handled.end();
}

void MissionLedger::Add(Key k) {
  handled.push_back(std::move(k));
  while (handled.size() > kHandledCommandsKept) handled.pop_front();
}

MissionLedger MissionLedger::Load(const std::filesystem::path& path, std::string* error) {
  MissionLedger l;
  error->clear();
  std::error_code ec;
  if (!std::filesystem::exists(path, ec) && !ec) return l;
  try {
    const Json j = Json::parse(ReadFile(path));
    l.estop = j.value("estop", false);
    l.running = j.value("running", std::string());
    for (const Json& h : j.value("handled", Json::array())) {
      l.Add({h.at(0).get<std::string>(), h.at(1).get<int>(), h.at(2).get<double>()});
    }
  } catch (const std::exception& e) {
    *error = path.string() + " is unreadable (" + e.what() + ")";
    MissionLedger safe;
    safe.estop = true;
    return safe;
  }
  return l;
}

void MissionLedger::Save(const std::filesystem::path& path) const {
  Json h = Json::array();
  for (const Key& k : handled) h.push_back(Json::array({k.mission_id, k.op, k.sent_unix_s}));
  WriteFileAtomic(path, Json{{"handled", h}, {"estop", estop}, {"running", running}}.dump());
}

}  // namespace erz::edge
