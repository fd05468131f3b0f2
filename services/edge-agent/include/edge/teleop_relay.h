// The teleop relay's decisions, without any I/O: which TeleopCommand samples to take, what to
// send to POST /control on each 10 Hz tick, when the dead-man stops the rover and when a session
// (and so an episode) begins and ends. The agent feeds it commands and ticks and does the I/O.
//
// Rules (times are the agent's monotonic clock in seconds):
//   - A command of the active session is taken only when its seq is greater than the last one
//     taken (stale or reordered samples are ignored).
//   - The first command of another session begins a new session; the one it replaces is closed,
//     and later commands of a closed session are ignored. A session that ended by silence may
//     come back (a new session, hence a new episode) with a greater seq.
//   - Each tick repeats the latest command while one arrived within `deadman_s`; after that it
//     says stop (0/0), and the first such tick reports the dead-man trip.
//   - After `session_end_s` without a command the session ends (the tick says stop once more).
//
// Not thread-safe: one owner (the agent's control thread).
#pragma once

#include <cstdint>
#include <deque>
#include <map>
#include <optional>
#include <string>

namespace erz::edge {

// One teleop command as the agent relays it (the fields of erz_fleet_TeleopCommand).
struct TeleopValue {
  std::string session_id;
  uint32_t seq = 0;
  double sent_unix_s = 0;
  double linear = 0;   // -1..1, forward positive
  double angular = 0;  // -1..1, left (counter-clockwise) positive
  bool lamp = false;
};

struct RelayOptions {
  double deadman_s = 0.5;      // silence after which the rover is stopped
  double session_end_s = 5.0;  // silence after which the session (episode) ends
};

class TeleopRelay {
 public:
  enum class Verdict {
    kAccepted,       // the active session's next command
    kNewSession,     // began a session (ending the active one, if any)
    kOutOfOrder,     // seq not greater than the last one of its session: ignored
    kClosedSession,  // a session replaced by another: ignored
  };

  struct Step {
    enum class Kind { kNone, kDrive, kStop } kind = Kind::kNone;
    TeleopValue command;           // for kDrive: the latest command; for kStop: its session and seq
    bool deadman_tripped = false;  // first stop after the latest command went silent
    bool session_ended = false;    // the session ended by silence on this tick
  };

  explicit TeleopRelay(RelayOptions options = {}) : options_(options) {}

  // Offers a command received at `now_s`.
  Verdict Offer(const TeleopValue& command, double now_s);
  // What to send now (called every control period, and after an accepted command).
  Step Tick(double now_s);
  // Ends the active session at once (shutdown); returns whether one was active.
  bool EndSession();

  bool active() const { return active_; }
  const std::string& session_id() const { return latest_.session_id; }
  const RelayOptions& options() const { return options_; }

 private:
  RelayOptions options_;
  bool active_ = false;
  bool stopped_ = false;
  double last_rx_s_ = 0;
  TeleopValue latest_;
  std::map<std::string, uint32_t> ended_last_seq_;  // sessions that ended by silence
  std::deque<std::string> closed_;                  // sessions replaced by another (bounded)
};

}  // namespace erz::edge
