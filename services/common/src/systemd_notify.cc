// sd_notify behind common/systemd_notify.h: the one file that includes libsystemd's header.
#include "common/systemd_notify.h"

#include <spdlog/spdlog.h>
#include <systemd/sd-daemon.h>

#include <cstdlib>
#include <cstring>
#include <string>

namespace erz::systemd {
namespace {

bool Send(const std::string& state) {
  // sd_notify returns 0 without NOTIFY_SOCKET, > 0 when sent, -errno on failure.
  const int rc = sd_notify(/*unset_environment=*/0, state.c_str());
  if (rc < 0) {
    spdlog::warn("sd_notify({}): {}", state.substr(0, state.find('\n')), std::strerror(-rc));
    return false;
  }
  return rc > 0;
}

std::int64_t SteadyNs() {
  return std::chrono::duration_cast<std::chrono::nanoseconds>(
             std::chrono::steady_clock::now().time_since_epoch())
      .count();
}

}  // namespace

bool NotifyReady(std::string_view status) {
  std::string state = "READY=1";
  if (!status.empty()) {
    state += "\nSTATUS=";
    state += status;
  }
  return Send(state);
}

bool NotifyStopping() { return Send("STOPPING=1"); }

Watchdog::Watchdog() {
  std::uint64_t usec = 0;
  // > 0: enabled for this process (WATCHDOG_PID, when set, is ours); 0: not asked; < 0: a
  // malformed WATCHDOG_USEC or WATCHDOG_PID, which is systemd's or an operator's mistake.
  const int rc = sd_watchdog_enabled(/*unset_environment=*/0, &usec);
  if (rc < 0) {
    spdlog::warn("WATCHDOG_USEC/WATCHDOG_PID: {}: the watchdog is off", std::strerror(-rc));
  } else if (rc > 0) {
    timeout_ = std::chrono::microseconds(usec);
  }
}

bool Watchdog::Ping() {
  if (!enabled()) return false;
  const std::int64_t now_ns = SteadyNs();
  const std::int64_t quarter_ns = timeout_.count() * 1000 / 4;
  std::int64_t last = last_ping_ns_.load();
  if (last != INT64_MIN && now_ns - last < quarter_ns) return false;
  // One of the threads that race here sends; the others see the new time.
  if (!last_ping_ns_.compare_exchange_strong(last, now_ns)) return false;
  return Send("WATCHDOG=1");
}

}  // namespace erz::systemd
