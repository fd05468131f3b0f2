// How a service started by systemd (Type=notify) says that it is ready, that it is stopping, and
// that its main work loop still runs (the watchdog), without including systemd's headers.
//
//   erz::systemd::Watchdog watchdog;        // reads WATCHDOG_USEC once
//   service.Start();                        // store, DDS, HTTP up
//   erz::systemd::NotifyReady("serving");   // READY=1: `systemctl start` returns now
//   while (running) { DoOnePass(); watchdog.Ping(); }   // WATCHDOG=1, from the work loop itself
//   erz::systemd::NotifyStopping();         // STOPPING=1
//
// Every call does nothing when the process was not started with NOTIFY_SOCKET (outside systemd,
// in tests, under scripts/run), so services call them unconditionally. A failure to send is
// logged as a warning and never thrown: the service goes on, and systemd's own timeouts
// (TimeoutStartSec, WatchdogSec) decide what a missing message means. Thread-safe.
#pragma once

#include <atomic>
#include <chrono>
#include <cstdint>
#include <string_view>

namespace erz::systemd {

// Sends READY=1 (and STATUS=`status` when not empty) to $NOTIFY_SOCKET. Returns true when sent,
// false when NOTIFY_SOCKET is unset or sending failed (logged).
bool NotifyReady(std::string_view status = {});

// Sends STOPPING=1 when shutdown begins. Returns as NotifyReady.
bool NotifyStopping();

// The service watchdog: systemd sets WATCHDOG_USEC (and WATCHDOG_PID) when the unit has
// WatchdogSec=, and restarts the service when no WATCHDOG=1 arrives within it.
class Watchdog {
 public:
  // Reads WATCHDOG_USEC and WATCHDOG_PID: enabled when they ask this process for pings.
  Watchdog();

  bool enabled() const { return timeout_.count() > 0; }
  // The timeout systemd enforces (0 when disabled).
  std::chrono::microseconds timeout() const { return timeout_; }

  // Sends WATCHDOG=1 when enabled and a quarter of the timeout has passed since the last ping
  // (the first call always sends), so a loop may call it on every pass, however fast. Call it
  // from the loop whose progress it vouches for, never from a thread of its own. Returns true
  // when a ping was sent.
  bool Ping();

 private:
  std::chrono::microseconds timeout_{0};
  std::atomic<std::int64_t> last_ping_ns_{INT64_MIN};
};

}  // namespace erz::systemd
