// Who drives which rover: fleetd's teleop sessions, without I/O or threads (fleetd calls it
// under its lock and publishes what it returns as TeleopCommand).
//
// Rules (times in seconds on the caller's clock):
//   - one session per rover; Open by someone else while it is driven answers busy with the
//     driver and the caller's place in that rover's queue (1 = next). A queued caller keeps its
//     place while it asks again within queue_ttl_s; when the rover is free, only the first in the
//     queue may open (so a waiting gamer is not overtaken). Open by the driver itself returns
//     its session;
//   - Command takes a session's drive command (its driver only, |linear|, |angular| <= 1) and
//     gives it the session's next seq;
//   - Step: a session silent for deadman_s gets one stop (0/0) — fleetd's dead-man, ahead of
//     the agent's own; a session older than max_session_s is closed (with a stop);
//   - Close (the driver, an operator revoking, or the socket closing) ends the session and
//     returns its stop command.
// Not thread-safe.
#pragma once

#include <cstdint>
#include <deque>
#include <map>
#include <optional>
#include <string>
#include <variant>
#include <vector>

namespace erz::fleetd {

struct TeleopOptions {
  double deadman_s = 0.5;
  double max_session_s = 600;
  double queue_ttl_s = 30;
};

struct TeleopSession {
  std::string id, robot, driver;
  double began_s = 0;
  double last_command_s = 0;
  std::uint32_t seq = 0;  // of the last command given out
  bool stopped = true;    // the last command given out was a stop (or none was)
};

// A command to publish as TeleopCommand.
struct TeleopDrive {
  std::string robot, session;
  std::uint32_t seq = 0;
  double linear = 0, angular = 0;
};

class TeleopBook {
 public:
  explicit TeleopBook(TeleopOptions options = {}) : options_(options) {}

  struct Opened {
    std::optional<TeleopSession> session;  // set when the caller drives
    std::string busy_driver;               // else: who drives now ("" when only the queue waits)
    int queue_position = 0;                // and the caller's place in the queue, 1 = next
  };
  // Opens a session `id` (fresh, chosen by the caller) for `driver` on `robot`.
  Opened Open(const std::string& robot, const std::string& driver, const std::string& id,
              double now_s);

  std::optional<TeleopSession> Get(const std::string& id) const;
  std::optional<TeleopSession> OnRobot(const std::string& robot) const;
  std::vector<TeleopSession> List() const;

  // The session's next drive command, or why it is refused (unknown session, another driver,
  // out of range).
  std::variant<TeleopDrive, std::string> Command(const std::string& id, const std::string& driver,
                                                 double linear, double angular, double now_s);

  // Ends a session; its stop command, or nullopt when there was no such session.
  std::optional<TeleopDrive> Close(const std::string& id);

  struct Tick {
    std::vector<TeleopDrive> stops;       // dead-man stops and the stops of expired sessions
    std::vector<TeleopSession> expired;   // sessions closed for running past max_session_s
  };
  Tick Step(double now_s);

 private:
  TeleopDrive StopOf(TeleopSession& s);

  struct Waiter {
    std::string driver;
    double last_ask_s = 0;
  };
  TeleopOptions options_;
  std::map<std::string, TeleopSession> sessions_;       // by id
  std::map<std::string, std::deque<Waiter>> queues_;    // by robot
};

}  // namespace erz::fleetd
