// How a service's main waits for SIGINT and SIGTERM, its stop signals.
//
// The stop signals are blocked in every thread and taken by sigwait, never by a handler, so
// stopping runs as ordinary code (log, join, flush) on a thread the main chooses:
//
//   erz::StopSignals stop;     // first, before any thread starts (threads inherit the mask)
//   Service service(options);  // its threads, Cyclone's and the HTTP loop's never see a signal
//   service.Start();
//   const int sig = stop.Wait();
//   spdlog::info("signal {}: stopping", sig);
//   service.Stop();
//
// or, when the main thread runs the service itself, a StopSignalWatcher calls back on a thread
// of its own for each signal until it is destroyed.
#pragma once

#include <signal.h>

#include <atomic>
#include <functional>
#include <thread>

namespace erz {

class StopSignals {
 public:
  // Blocks SIGINT and SIGTERM in the calling thread, and so in every thread it starts after
  // this. Construct it in main before any thread starts. The mask stays when it is destroyed.
  StopSignals();

  // Waits until SIGINT or SIGTERM is pending and returns its number (taking it).
  int Wait() const;

  const sigset_t& set() const { return set_; }

 private:
  sigset_t set_;
};

class StopSignalWatcher {
 public:
  // Starts a thread that waits for `signals` and calls on_signal(signal number) for each one,
  // in order, until the watcher is destroyed (`signals` need not outlive it). on_signal runs on
  // that thread; it may call std::_Exit but must not throw.
  StopSignalWatcher(const StopSignals& signals, std::function<void(int)> on_signal);
  // Stops the thread (it is woken with a SIGTERM sent to it alone, which is not passed on) and
  // joins it; waits for an on_signal call that runs.
  ~StopSignalWatcher();
  StopSignalWatcher(const StopSignalWatcher&) = delete;
  StopSignalWatcher& operator=(const StopSignalWatcher&) = delete;

 private:
  std::atomic<bool> done_{false};
  std::thread thread_;
};

}  // namespace erz
