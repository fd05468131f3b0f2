// Stop signals taken by sigwait (common/signals.h).
#include "common/signals.h"

#include <gtest/gtest.h>
#include <pthread.h>
#include <signal.h>

#include <atomic>
#include <chrono>
#include <thread>
#include <vector>

namespace erz {
namespace {

using namespace std::chrono_literals;

// The test binary's own mask is restored after each test, so other tests see signals as before.
class SignalsTest : public ::testing::Test {
 protected:
  void SetUp() override { pthread_sigmask(SIG_BLOCK, nullptr, &saved_); }
  void TearDown() override { pthread_sigmask(SIG_SETMASK, &saved_, nullptr); }
  sigset_t saved_;
};

TEST_F(SignalsTest, WaitReturnsTheSignalSentToTheThread) {
  StopSignals stop;
  sigset_t now;
  pthread_sigmask(SIG_BLOCK, nullptr, &now);
  EXPECT_EQ(sigismember(&now, SIGINT), 1);
  EXPECT_EQ(sigismember(&now, SIGTERM), 1);
  pthread_kill(pthread_self(), SIGINT);
  EXPECT_EQ(stop.Wait(), SIGINT);
}

TEST_F(SignalsTest, WatcherCallsBackForEachSignalUntilDestroyed) {
  StopSignals stop;
  std::atomic<int> seen{0};
  std::vector<int> numbers;
  {
    StopSignalWatcher watcher(stop, [&](int sig) {
      numbers.push_back(sig);
      ++seen;
    });
    ::kill(::getpid(), SIGTERM);
    for (int i = 0; i < 500 && seen < 1; ++i) std::this_thread::sleep_for(2ms);
    ::kill(::getpid(), SIGINT);
    for (int i = 0; i < 500 && seen < 2; ++i) std::this_thread::sleep_for(2ms);
  }  // joins without a third signal from outside
  ASSERT_EQ(seen.load(), 2);
  EXPECT_EQ(numbers, (std::vector<int>{SIGTERM, SIGINT}));
}

TEST_F(SignalsTest, WatcherWithNoSignalStopsAtOnce) {
  StopSignals stop;
  bool called = false;
  {
    StopSignalWatcher watcher(stop, [&](int) { called = true; });
  }
  EXPECT_FALSE(called);
}

}  // namespace
}  // namespace erz
