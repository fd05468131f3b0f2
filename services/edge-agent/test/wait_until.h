// WaitUntil: the one wait-for-condition of the edge agent's tests (agent, missions, model sync).
// They wait for what they check, with a deadline, never for a fixed time; what they time runs
// on a ManualClock (common/clock.h) that they advance.
#pragma once

#include <chrono>
#include <thread>

namespace erz::edge::test_support {

// Polls `pred` until it holds or `timeout` (real time) passes; returns whether it held.
template <typename Pred>
bool WaitUntil(Pred pred, std::chrono::milliseconds timeout) {
  const auto deadline = std::chrono::steady_clock::now() + timeout;
  while (!pred()) {
    if (std::chrono::steady_clock::now() >= deadline) return false;
    std::this_thread::sleep_for(std::chrono::milliseconds(5));  // the poll period only
  }
  return true;
}

}  // namespace erz::edge::test_support
