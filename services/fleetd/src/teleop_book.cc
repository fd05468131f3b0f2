// fleetd's teleop sessions (teleop_book.h).
#include "teleop_book.h"

#include <algorithm>
#include <cmath>

namespace erz::fleetd {

TeleopBook::Opened TeleopBook::Open(const std::string& robot, const std::string& driver,
                                    const std::string& id, double now_s) {
  auto& queue = queues_[robot];
  // Waiters that stopped asking lose their place.
  std::erase_if(queue,
                [&](const Waiter& w) { return now_s - w.last_ask_s > options_.queue_ttl_s; });
  const auto current = OnRobot(robot);
  if (current && current->driver == driver) return {current, "", 0};

  auto me = std::find_if(queue.begin(), queue.end(),
                         [&](const Waiter& w) { return w.driver == driver; });
  if (!current && (queue.empty() || me == queue.begin())) {
    if (me != queue.end()) queue.erase(me);
    TeleopSession s{id, robot, driver, now_s, now_s, 0, true};
    sessions_[id] = s;
    return {s, "", 0};
  }
  if (me == queue.end()) {
    queue.push_back({driver, now_s});
    me = std::prev(queue.end());
  } else {
    me->last_ask_s = now_s;
  }
  return {std::nullopt, current ? current->driver : "",
          static_cast<int>(std::distance(queue.begin(), me)) + 1};
}

std::optional<TeleopSession> TeleopBook::Get(const std::string& id) const {
  const auto it = sessions_.find(id);
  if (it == sessions_.end()) return std::nullopt;
  return it->second;
}

std::optional<TeleopSession> TeleopBook::OnRobot(const std::string& robot) const {
  for (const auto& [id, s] : sessions_) {
    if (s.robot == robot) return s;
  }
  return std::nullopt;
}

std::vector<TeleopSession> TeleopBook::List() const {
  std::vector<TeleopSession> out;
  for (const auto& [id, s] : sessions_) out.push_back(s);
  return out;
}

std::variant<TeleopDrive, std::string> TeleopBook::Command(const std::string& id,
                                                           const std::string& driver,
                                                           double linear, double angular,
                                                           double now_s) {
  const auto it = sessions_.find(id);
  if (it == sessions_.end()) return std::string("no teleop session '" + id + "' (ended?)");
  TeleopSession& s = it->second;
  if (s.driver != driver) return std::string("session '" + id + "' belongs to another driver");
  if (!std::isfinite(linear) || !std::isfinite(angular) || std::abs(linear) > 1 ||
      std::abs(angular) > 1) {
    return std::string("linear and angular must be numbers within [-1, 1]");
  }
  s.last_command_s = now_s;
  s.stopped = linear == 0 && angular == 0;
  return TeleopDrive{s.robot, s.id, ++s.seq, linear, angular};
}

TeleopDrive TeleopBook::StopOf(TeleopSession& s) {
  s.stopped = true;
  return TeleopDrive{s.robot, s.id, ++s.seq, 0, 0};
}

std::optional<TeleopDrive> TeleopBook::Close(const std::string& id) {
  const auto it = sessions_.find(id);
  if (it == sessions_.end()) return std::nullopt;
  const TeleopDrive stop = StopOf(it->second);
  sessions_.erase(it);
  return stop;
}

TeleopBook::Tick TeleopBook::Step(double now_s) {
  Tick tick;
  for (auto it = sessions_.begin(); it != sessions_.end();) {
    TeleopSession& s = it->second;
    if (now_s - s.began_s >= options_.max_session_s) {
      tick.stops.push_back(StopOf(s));
      tick.expired.push_back(s);
      it = sessions_.erase(it);
      continue;
    }
    if (!s.stopped && now_s - s.last_command_s >= options_.deadman_s) {
      tick.stops.push_back(StopOf(s));
    }
    ++it;
  }
  return tick;
}

}  // namespace erz::fleetd
