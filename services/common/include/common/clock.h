// Time as the services read it. NowUnixS(): wall-clock time as the store and the wire use it,
// Unix seconds, a double. Clock: the seam through which a service reads time when its tests
// must control it (dead-man and ack timeouts, backoff, staleness, rates): RealClock in
// production, ManualClock in tests, which set and advance it by hand instead of sleeping.
//
// Thread safety: every Clock here may be read from any thread; ManualClock may also be set and
// advanced from any thread.
#pragma once

#include <chrono>
#include <memory>
#include <mutex>
#include <stdexcept>

namespace erz {

inline double NowUnixS() {
  return std::chrono::duration<double>(std::chrono::system_clock::now().time_since_epoch()).count();
}

class Clock {
 public:
  virtual ~Clock() = default;
  // Monotonic seconds from an arbitrary origin: for durations and deadlines.
  virtual double SteadyS() const = 0;
  // Wall-clock Unix seconds: for times that other machines compare (a command's sent time).
  virtual double UnixS() const = 0;
};

// The machine's clocks: std::chrono::steady_clock and system_clock.
class RealClock final : public Clock {
 public:
  double SteadyS() const override {
    return std::chrono::duration<double>(std::chrono::steady_clock::now().time_since_epoch())
        .count();
  }
  double UnixS() const override { return NowUnixS(); }
};

// A new RealClock, for an options struct's default.
inline std::shared_ptr<const Clock> MakeRealClock() { return std::make_shared<RealClock>(); }

// A clock that moves only when told to. Both readings move together: Advance(d) adds d to the
// steady and the wall reading alike; SetUnixS() moves the wall reading alone (a wall clock may
// jump, a steady one may not).
class ManualClock final : public Clock {
 public:
  // The wall reading starts at the real time (so that times compared with other parts of a test
  // that use the real clock are close), the steady one at `steady_s`.
  explicit ManualClock(double steady_s = 1000.0) : steady_s_(steady_s), unix_s_(NowUnixS()) {}

  double SteadyS() const override {
    std::lock_guard<std::mutex> lock(mu_);
    return steady_s_;
  }
  double UnixS() const override {
    std::lock_guard<std::mutex> lock(mu_);
    return unix_s_;
  }
  // Moves both readings forward by `seconds`; throws std::invalid_argument when it is negative.
  void Advance(double seconds) {
    if (!(seconds >= 0)) throw std::invalid_argument("ManualClock::Advance: negative time");
    std::lock_guard<std::mutex> lock(mu_);
    steady_s_ += seconds;
    unix_s_ += seconds;
  }
  // Sets the steady reading; throws std::invalid_argument when it would go back.
  void SetSteadyS(double steady_s) {
    std::lock_guard<std::mutex> lock(mu_);
    if (!(steady_s >= steady_s_)) {
      throw std::invalid_argument("ManualClock::SetSteadyS: a steady clock does not go back");
    }
    unix_s_ += steady_s - steady_s_;
    steady_s_ = steady_s;
  }
  void SetUnixS(double unix_s) {
    std::lock_guard<std::mutex> lock(mu_);
    unix_s_ = unix_s;
  }

 private:
  mutable std::mutex mu_;
  double steady_s_;
  double unix_s_;
};

}  // namespace erz
