// The agent's mission ledger, <spool>/missions.json: the mission commands it acted on (so that
// each is acted on once, also across restarts; the newest kHandledCommandsKept are kept), the
// e-stop latch and the mission that was queued or underway. No threads: the agent's control
// thread owns it.
#pragma once

#include <cstddef>
#include <deque>
#include <filesystem>
#include <string>

namespace erz::edge {

inline constexpr std::size_t kHandledCommandsKept = 256;

struct MissionLedger {
  // A mission command, as the fleet sent it: the same key is the same command.
  struct Key {
    std::string mission_id;
    int op = 0;
    double sent_unix_s = 0;
    bool operator==(const Key&) const = default;
  };
  std::deque<Key> handled;  // oldest first
  bool estop = false;
  std::string running;  // id of the mission queued or underway, "" when none

  bool Handled(const Key& k) const;
  void Add(Key k);  // forgets the oldest beyond kHandledCommandsKept

  // A missing file is an empty ledger. An unreadable one fails safe: the ledger comes back
  // empty with the e-stop latched and `*error` saying why (the file may have held a latched
  // e-stop, and the commands it held may be acted on again), so that an operator looks first.
  static MissionLedger Load(const std::filesystem::path& path, std::string* error);
  // Atomically (temp file, fsync, rename). Throws std::runtime_error naming the path.
  void Save(const std::filesystem::path& path) const;
};

}  // namespace erz::edge
