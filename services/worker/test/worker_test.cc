// Tests of the worker pool (worker.h) in-process over a temporary store: every job runs once
// and never twice at a time, failures are retried then dead, a lost lease's result is refused,
// and a stop releases the jobs still held.
#include "worker/worker.h"

#include <gtest/gtest.h>
#include <spdlog/spdlog.h>
#include <unistd.h>

#include <chrono>
#include <filesystem>
#include <map>
#include <mutex>
#include <random>
#include <set>
#include <thread>
#include <vector>

#include "common/clock.h"
#include "pg_test_server.h"
#include "storage/store.h"

namespace erz::worker {
namespace {

namespace fs = std::filesystem;
using namespace std::chrono_literals;
using Clock = std::chrono::steady_clock;

template <typename Pred>
bool WaitUntil(Pred pred, double timeout_s) {
  const auto end = Clock::now() + std::chrono::duration<double>(timeout_s);
  while (Clock::now() < end) {
    if (pred()) return true;
    std::this_thread::sleep_for(10ms);
  }
  return pred();
}

class WorkerPoolTest : public ::testing::Test {
 protected:
  void SetUp() override {
    spdlog::set_level(spdlog::level::warn);
    dir_ = fs::temp_directory_path() / ("worker_test_" + std::to_string(::getpid()) + "_" +
                                        std::to_string(std::random_device{}()));
    store_ = storage::OpenStore(dir_);
  }
  void TearDown() override {
    store_.reset();
    std::error_code ec;
    fs::remove_all(dir_, ec);
  }
  PoolOptions Options(int concurrency = 1) {
    PoolOptions o;
    o.data_dir = dir_;
    o.concurrency = concurrency;
    o.poll_s = 0.02;
    o.lease_s = 5;
    o.name = "test";
    return o;
  }
  std::int64_t Enqueue(const std::string& kind, nlohmann::json payload = nlohmann::json::object(),
                       int max_attempts = 3) {
    if (payload.is_null()) payload = nlohmann::json::object();  // `{}` reads as null
    return store_
        ->EnqueueJob(
            {.kind = kind, .payload = payload, .max_attempts = max_attempts, .backoff_s = 0})
        .id;
  }
  std::string State(std::int64_t id) { return store_->GetJob(id)->state; }

  fs::path dir_;
  std::unique_ptr<storage::Store> store_;
};

TEST_F(WorkerPoolTest, EveryJobRunsExactlyOnceNeverTwiceAtATime) {
  std::mutex mu;
  std::set<std::int64_t> running;
  std::map<std::int64_t, int> runs;
  std::vector<std::string> overlaps;
  int concurrent = 0, max_concurrent = 0;
  HandlerRegistry handlers;
  handlers["test"].run = [&](JobContext& ctx) -> JobOutcome {
    const std::int64_t id = ctx.job().id;
    {
      std::lock_guard lk(mu);
      if (!running.insert(id).second) overlaps.push_back(std::to_string(id));
      ++runs[id];
      max_concurrent = std::max(max_concurrent, ++concurrent);
    }
    std::this_thread::sleep_for(20ms);
    {
      std::lock_guard lk(mu);
      running.erase(id);
      --concurrent;
    }
    // The commit lands with the "done": a follow-up job for every tenth.
    JobOutcome out{.result = {{"n", ctx.job().payload["n"]}}};
    if (ctx.job().payload["n"].get<int>() % 10 == 0) {
      storage::Store* s = &ctx.store();
      const int n = ctx.job().payload["n"].get<int>();
      out.commit = [s, n] {
        s->EnqueueJob({.kind = "follow",
                       .payload = {{"of", n}},
                       .dedupe_key = "follow:" + std::to_string(n)});
      };
    }
    return out;
  };
  std::vector<std::int64_t> ids;
  for (int i = 0; i < 60; ++i) ids.push_back(Enqueue("test", {{"n", i}}));

  PoolOptions o = Options(3);
  o.exit_when_idle = true;
  o.kinds = {"test"};
  WorkerPool pool(o, handlers);
  pool.Start();
  pool.Wait();
  EXPECT_TRUE(pool.stopped_idle());

  EXPECT_TRUE(overlaps.empty()) << "jobs run twice at once: " << overlaps.size();
  ASSERT_EQ(runs.size(), 60u);
  for (std::int64_t id : ids) {
    EXPECT_EQ(runs[id], 1) << "job " << id;
    const auto job = store_->GetJob(id);
    EXPECT_EQ(job->state, "done");
    EXPECT_EQ(job->attempts, 1);
    EXPECT_EQ(job->result["n"], job->payload["n"]);
    EXPECT_EQ(job->worker.rfind("test/", 0), 0u) << job->worker;
  }
  EXPECT_GE(max_concurrent, 2);  // the three threads really ran side by side
  EXPECT_LE(max_concurrent, 3);
  EXPECT_EQ(pool.stats().completed, 60);
  EXPECT_EQ(pool.stats().claimed, 60);
  // The follow-ups were committed, and left alone (not among the pool's kinds).
  const auto follow = store_->ListJobs({.kind = "follow"});
  ASSERT_EQ(follow.size(), 6u);
  for (const auto& j : follow) EXPECT_EQ(j.state, "queued");
}

TEST_F(WorkerPoolTest, ThrowingHandlerIsRetriedThenDead) {
  std::mutex mu;
  std::vector<std::string> unfinished;
  HandlerRegistry handlers;
  handlers["flaky"].run = [](JobContext&) -> JobOutcome {
    throw std::runtime_error("disk on fire");
  };
  handlers["flaky"].on_unfinished = [&](storage::Store&, const storage::Job& job) {
    std::lock_guard lk(mu);
    unfinished.push_back(job.state);
  };
  handlers["bad"].run = [](JobContext&) -> JobOutcome {
    throw std::invalid_argument("payload lacks 'x'");
  };
  handlers["commit_fails"].run = [](JobContext&) -> JobOutcome {
    return {.commit = [] { throw std::runtime_error("commit refused"); }};
  };
  const std::int64_t flaky = Enqueue("flaky", {}, 3);
  const std::int64_t bad = Enqueue("bad", {}, 3);
  const std::int64_t commit_fails = Enqueue("commit_fails", {}, 2);
  PoolOptions o = Options(2);
  o.exit_when_idle = true;
  WorkerPool pool(o, handlers);
  pool.Start();
  pool.Wait();

  auto j = store_->GetJob(flaky);
  EXPECT_EQ(j->state, "dead");
  EXPECT_EQ(j->attempts, 3);
  EXPECT_NE(j->error.find("disk on fire"), std::string::npos) << j->error;
  EXPECT_EQ(unfinished, (std::vector<std::string>{"failed", "failed", "dead"}));
  j = store_->GetJob(bad);
  EXPECT_EQ(j->state, "dead");  // permanent: no second attempt
  EXPECT_EQ(j->attempts, 1);
  EXPECT_NE(j->error.find("payload lacks"), std::string::npos);
  j = store_->GetJob(commit_fails);
  EXPECT_EQ(j->state, "dead");
  EXPECT_EQ(j->attempts, 2);
  EXPECT_TRUE(j->result.is_null());  // the failed commit left no "done" behind
  EXPECT_EQ(pool.stats().dead, 3);
  EXPECT_EQ(pool.stats().failed, 3);  // flaky twice, commit_fails once
  EXPECT_EQ(pool.stats().completed, 0);
}

// Pool A holds the job under a short lease that it does not renew; pool B takes the job over
// once the lease has passed and completes it. A's handler ends later, and its result is
// refused.
TEST_F(WorkerPoolTest, LostLeaseResultIsRefused) {
  const std::int64_t id = Enqueue("work");
  HandlerRegistry slow, fast;
  slow["work"].run = [](JobContext&) -> JobOutcome {
    std::this_thread::sleep_for(800ms);  // ignores cancellation on purpose
    return {.result = {{"by", "A"}}};
  };
  fast["work"].run = [](JobContext&) -> JobOutcome { return {.result = {{"by", "B"}}}; };
  PoolOptions oa = Options();
  oa.lease_s = 0.2;
  oa.heartbeat = false;
  oa.name = "A";
  WorkerPool a(oa, slow);
  a.Start();
  ASSERT_TRUE(WaitUntil([&] { return State(id) == "running"; }, 5));
  PoolOptions ob = Options();
  ob.name = "B";
  WorkerPool b(ob, fast);
  b.Start();
  ASSERT_TRUE(WaitUntil([&] { return State(id) == "done"; }, 5));
  ASSERT_TRUE(WaitUntil([&] { return a.stats().lost == 1; }, 5));
  const auto job = store_->GetJob(id);
  EXPECT_EQ(job->result["by"], "B");
  EXPECT_EQ(job->attempts, 2);
  EXPECT_EQ(job->worker, "B/0");
  EXPECT_EQ(a.stats().completed, 0);
  EXPECT_EQ(b.stats().completed, 1);
}

// The heartbeat renews slower than the lease runs out: the lease is lost between two beats, the
// next beat flags it, and the (cooperative) sleep handler gives up early.
TEST_F(WorkerPoolTest, HeartbeatFlagsALostLease) {
  const std::int64_t id = Enqueue("sleep", {{"seconds", 30}});
  HandlerRegistry fast;
  fast["sleep"].run = [](JobContext&) -> JobOutcome { return {.result = {{"by", "B"}}}; };
  PoolOptions oa = Options();
  oa.lease_s = 0.2;
  oa.heartbeat_s = 0.5;
  WorkerPool a(oa, {{"sleep", SleepHandler()}});
  a.Start();
  ASSERT_TRUE(WaitUntil([&] { return State(id) == "running"; }, 5));
  // A's lease passes (its heartbeat comes later).
  const double lease_until = store_->GetJob(id)->lease_until_unix_s;
  ASSERT_TRUE(WaitUntil([&] { return NowUnixS() > lease_until; }, 5));
  WorkerPool b(Options(), fast);
  b.Start();
  ASSERT_TRUE(WaitUntil([&] { return State(id) == "done"; }, 5));
  // A notices at its next beat and stops sleeping long before its 30 s.
  ASSERT_TRUE(WaitUntil([&] { return a.stats().lost == 1; }, 3));
  EXPECT_EQ(store_->GetJob(id)->result["by"], "B");
}

// With heartbeats a short lease is kept for as long as the job runs: nobody else gets it.
TEST_F(WorkerPoolTest, HeartbeatKeepsTheLease) {
  const std::int64_t id = Enqueue("sleep", {{"seconds", 2.5}});
  PoolOptions oa = Options();
  oa.lease_s = 1.0;      // the job outlives two leases...
  oa.heartbeat_s = 0.2;  // ...renewed often, so slow sanitizer runs keep 0.8 s of slack
  WorkerPool a(oa, {{"sleep", SleepHandler()}});
  a.Start();
  ASSERT_TRUE(WaitUntil([&] { return State(id) == "running"; }, 5));
  std::atomic<int> b_runs{0};
  HandlerRegistry b_handlers;
  b_handlers["sleep"].run = [&](JobContext&) -> JobOutcome {
    ++b_runs;
    return {};
  };
  WorkerPool b(Options(), b_handlers);
  b.Start();
  ASSERT_TRUE(WaitUntil([&] { return State(id) == "done"; }, 5));
  EXPECT_EQ(b_runs, 0);
  EXPECT_EQ(store_->GetJob(id)->attempts, 1);
  EXPECT_EQ(store_->GetJob(id)->result["slept_s"], 2.5);
  EXPECT_EQ(a.stats().lost, 0);
}

TEST_F(WorkerPoolTest, StopReleasesHeldJobs) {
  const std::int64_t long_job = Enqueue("sleep", {{"seconds", 30}});
  PoolOptions o = Options();
  o.grace_s = 0.2;
  WorkerPool pool(o, {{"sleep", SleepHandler()}});
  pool.Start();
  ASSERT_TRUE(WaitUntil([&] { return State(long_job) == "running"; }, 5));
  const auto t0 = Clock::now();
  pool.Stop();
  pool.Wait();
  EXPECT_LT(std::chrono::duration<double>(Clock::now() - t0).count(), 2.0);
  const auto job = store_->GetJob(long_job);
  EXPECT_EQ(job->state, "queued");
  EXPECT_EQ(job->attempts, 0);  // a released claim is not an attempt
  EXPECT_EQ(pool.stats().released, 1);
}

TEST_F(WorkerPoolTest, StopLetsAShortJobFinishWithinGrace) {
  const std::int64_t id = Enqueue("sleep", {{"seconds", 0.3}});
  PoolOptions o = Options();
  o.grace_s = 5;
  WorkerPool pool(o, {{"sleep", SleepHandler()}});
  pool.Start();
  ASSERT_TRUE(WaitUntil([&] { return State(id) == "running"; }, 5));
  pool.Stop();
  pool.Wait();
  EXPECT_EQ(State(id), "done");
  EXPECT_EQ(pool.stats().released, 0);
}

// A handler that ignores cancellation still has its job released at the deadline; its late
// result is dropped.
TEST_F(WorkerPoolTest, UncooperativeHandlerIsReleasedAtTheDeadline) {
  const std::int64_t id = Enqueue("stubborn");
  HandlerRegistry handlers;
  handlers["stubborn"].run = [](JobContext&) -> JobOutcome {
    std::this_thread::sleep_for(1s);
    return {.result = {{"late", true}}};
  };
  PoolOptions o = Options();
  o.grace_s = 0.1;
  WorkerPool pool(o, handlers);
  pool.Start();
  ASSERT_TRUE(WaitUntil([&] { return State(id) == "running"; }, 5));
  pool.Stop();
  EXPECT_TRUE(WaitUntil([&] { return State(id) == "queued"; }, 0.8));  // before it returns
  pool.Wait();
  EXPECT_EQ(State(id), "queued");
  EXPECT_EQ(pool.stats().released, 1);
  EXPECT_EQ(pool.stats().completed, 0);
}

TEST_F(WorkerPoolTest, SleepJobWithABadPayloadIsDead) {
  const std::int64_t id = Enqueue("sleep", {{"seconds", "soon"}});
  const std::int64_t neg = Enqueue("sleep", {{"seconds", -1}});
  PoolOptions o = Options();
  o.exit_when_idle = true;
  WorkerPool pool(o, {{"sleep", SleepHandler()}});
  pool.Start();
  pool.Wait();
  EXPECT_EQ(State(id), "dead");
  EXPECT_EQ(State(neg), "dead");
  EXPECT_NE(store_->GetJob(id)->error.find("seconds"), std::string::npos);
}

// The real stage handlers on jobs that cannot run: a missing episode and a payload without one
// fail permanently (retrying cannot make the episode appear).
TEST_F(WorkerPoolTest, StageJobsForMissingEpisodesAreDead) {
  const std::int64_t missing = Enqueue("filter", {{"episode", "no_such_episode"}});
  const std::int64_t no_episode = Enqueue("smooth", {{"ride", 1}});
  PoolOptions o = Options();
  o.exit_when_idle = true;
  WorkerPool pool(o, DefaultHandlers());
  pool.Start();
  pool.Wait();
  auto j = store_->GetJob(missing);
  EXPECT_EQ(j->state, "dead");
  EXPECT_EQ(j->attempts, 1);
  EXPECT_NE(j->error.find("no_such_episode"), std::string::npos) << j->error;
  j = store_->GetJob(no_episode);
  EXPECT_EQ(j->state, "dead");
  EXPECT_NE(j->error.find("episode"), std::string::npos) << j->error;
}

TEST_F(WorkerPoolTest, ExitWhenIdleWaitsForAJobAwaitingRetry) {
  // Fails once, then succeeds: the pool must not exit while the retry is pending.
  const std::int64_t id =
      store_->EnqueueJob({.kind = "once", .max_attempts = 3, .backoff_s = 0.3}).id;
  std::atomic<int> calls{0};
  HandlerRegistry handlers;
  handlers["once"].run = [&](JobContext&) -> JobOutcome {
    if (calls++ == 0) throw std::runtime_error("first try fails");
    return {};
  };
  PoolOptions o = Options();
  o.exit_when_idle = true;
  WorkerPool pool(o, handlers);
  pool.Start();
  pool.Wait();
  EXPECT_EQ(State(id), "done");
  EXPECT_EQ(calls, 2);
}

// Idle threads archive done jobs once they are archive_after_s old; the jobs stay answerable.
TEST_F(WorkerPoolTest, IdleWorkersArchiveDoneJobs) {
  std::vector<std::int64_t> ids;
  for (int i = 0; i < 3; ++i) ids.push_back(Enqueue("sleep", {{"seconds", 0}}));
  HandlerRegistry handlers{{"sleep", SleepHandler()}};
  PoolOptions o = Options(2);
  o.archive_after_s = 0.05;
  o.archive_every_s = 0.05;
  WorkerPool pool(o, handlers);
  pool.Start();
  // Archived: out of the live table, in the archive, still done and listed.
  const fs::path db = dir_ / "fleet.db";
  ASSERT_TRUE(WaitUntil(
      [&] { return storage::testing::CountRowsDirect(db, "jobs_archive") == 3; }, 10));
  EXPECT_EQ(storage::testing::CountRowsDirect(db, "jobs"), 0);
  EXPECT_EQ(store_->CountJobs().done, 3);
  EXPECT_EQ(store_->ListJobs({.state = "done"}).size(), ids.size());
  for (std::int64_t id : ids) EXPECT_EQ(State(id), "done");
  pool.Stop();
  o.archive_every_s = 0;
  EXPECT_THROW(WorkerPool(o, handlers), std::invalid_argument);
}

TEST_F(WorkerPoolTest, BadOptions) {
  HandlerRegistry handlers{{"sleep", SleepHandler()}};
  PoolOptions o = Options(0);
  EXPECT_THROW(WorkerPool(o, handlers), std::invalid_argument);
  o = Options();
  o.kinds = {"train"};
  EXPECT_THROW(WorkerPool(o, handlers), std::invalid_argument);
  o = Options();
  o.lease_s = 0;
  EXPECT_THROW(WorkerPool(o, handlers), std::invalid_argument);
  EXPECT_THROW(WorkerPool(Options(), {}), std::invalid_argument);
  o = Options();
  o.data_dir.clear();
  EXPECT_THROW(WorkerPool(o, handlers), std::invalid_argument);
  const HandlerRegistry all = DefaultHandlers();
  for (const char* kind : {"filter", "smooth", "labels", "sleep"}) EXPECT_EQ(all.count(kind), 1u);
}

// On PostgreSQL an idle worker wakes on the enqueue's NOTIFY: with a poll interval of 120 s the
// job is still done within the (generous) 60 s deadline, and a Stop ends the wait at once
// (InterruptWaitForJobs), not after the poll interval.
TEST(WorkerPoolPostgresTest, AnEnqueueWakesAnIdleWorkerLongBeforeThePollInterval) {
  spdlog::set_level(spdlog::level::warn);
  const storage::testing::StoreHarness db(storage::testing::Backend::kPostgres);
  auto store = db.Open();
  PoolOptions o;
  o.data_dir = db.dir() / "worker";
  o.store_location = db.location();
  o.poll_s = 120;
  o.lease_s = 30;
  o.name = "test";
  o.concurrency = 2;
  WorkerPool pool(o, {{"sleep", SleepHandler()}});
  pool.Start();
  // The first job may meet a thread's first claim; the next ones come while both threads
  // wait (one that finishes a job claims again, finds nothing and waits).
  const auto t0 = Clock::now();
  for (int i = 0; i < 3; ++i) {
    const std::int64_t id = store->EnqueueJob({.kind = "sleep", .payload = {{"seconds", 0}}}).id;
    ASSERT_TRUE(WaitUntil([&] { return store->GetJob(id)->state == "done"; }, 60))
        << "job " << id << " was not picked up: is the worker still waiting out poll_s?";
  }
  const double woke_s = std::chrono::duration<double>(Clock::now() - t0).count();
  EXPECT_LT(woke_s, o.poll_s / 2);
  pool.Stop();
  pool.Wait();
  EXPECT_LT(std::chrono::duration<double>(Clock::now() - t0).count(), o.poll_s / 2);
  EXPECT_EQ(pool.stats().completed, 3);
}

}  // namespace
}  // namespace erz::worker
