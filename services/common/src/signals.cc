// Stop signals taken by sigwait (common/signals.h).
#include "common/signals.h"

#include <pthread.h>

#include <cerrno>
#include <cstring>
#include <stdexcept>
#include <string>
#include <utility>

namespace erz {

StopSignals::StopSignals() {
  sigemptyset(&set_);
  sigaddset(&set_, SIGINT);
  sigaddset(&set_, SIGTERM);
  const int rc = pthread_sigmask(SIG_BLOCK, &set_, nullptr);
  if (rc != 0) throw std::runtime_error(std::string("pthread_sigmask: ") + std::strerror(rc));
}

int StopSignals::Wait() const {
  int sig = 0;
  sigwait(&set_, &sig);
  return sig;
}

StopSignalWatcher::StopSignalWatcher(const StopSignals& signals, std::function<void(int)> on_signal)
    : thread_([this, set = signals.set(), on_signal = std::move(on_signal)] {
        for (;;) {
          int sig = 0;
          sigwait(&set, &sig);
          if (done_) return;
          on_signal(sig);
        }
      }) {}

StopSignalWatcher::~StopSignalWatcher() {
  done_ = true;
  pthread_kill(thread_.native_handle(), SIGTERM);
  thread_.join();
}

}  // namespace erz
