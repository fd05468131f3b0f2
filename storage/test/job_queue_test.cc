// Tests for the job queue on both backends (SQLite, PostgreSQL): enqueue, claims, leases and
// fencing, failures with backoff, the dead-letter state, retries, and exactly-once claims across
// threads and processes.
#include <gtest/gtest.h>
#include <sqlite3.h>
#include <sys/wait.h>
#include <unistd.h>

#include <atomic>
#include <chrono>
#include <cmath>
#include <map>
#include <mutex>
#include <set>
#include <string>
#include <thread>
#include <vector>

#include "pg_test_server.h"
#include "storage/store.h"
#include "test_dir.h"

namespace erz::storage {
namespace {

namespace fs = std::filesystem;
using testing::Backend;
using testing::StoreHarness;

JobLease LeaseOf(const Job& job) { return {job.id, job.lease_token}; }

class JobQueueTest : public ::testing::TestWithParam<Backend> {
 protected:
  void SetUp() override {
    // The store's clock is this test's: leases expire and backoffs pass when the test says so.
    store_ = db_.Open(Options());
    store_->UpsertRobot({.id = "erz-1"});
    Episode e;
    e.id = "ride_1";
    e.robot_id = "erz-1";
    e.source = "sim";
    e.status = "complete";
    e.started_unix_s = 1700000000.0;
    store_->CreateEpisode(e);
  }

  std::int64_t Enqueue(const std::string& kind, int priority = 0, const std::string& key = "") {
    auto r = store_->EnqueueJob(
        {.kind = kind, .payload = {{"n", priority}}, .priority = priority, .dedupe_key = key});
    EXPECT_TRUE(r.created);
    return r.id;
  }

  Job Claim(double lease_s = 30, std::vector<std::string> kinds = {}) {
    auto job = store_->ClaimJob({.worker = "w1", .kinds = std::move(kinds), .lease_s = lease_s});
    EXPECT_TRUE(job.has_value());
    return job.value_or(Job{});
  }

  bool sqlite() const { return GetParam() == Backend::kSqlite; }
  // Every store of a test shares its clock.
  StoreOptions Options() {
    return {.clock = [this] { return now_s_.load(); }};
  }
  void SleepS(double s) { now_s_ = now_s_.load() + s; }  // advances the stores' clock

  std::atomic<double> now_s_{1.75e9};

  StoreHarness db_{GetParam()};
  std::unique_ptr<Store> store_;
};

INSTANTIATE_TEST_SUITE_P(Backends, JobQueueTest,
                         ::testing::Values(Backend::kSqlite, Backend::kPostgres),
                         testing::BackendName);

// ---- Enqueue ----

TEST_P(JobQueueTest, EnqueueStoresEveryFieldAndDedupes) {
  auto r = store_->EnqueueJob({.kind = "filter",
                               .payload = {{"episode", "ride_1"}, {"n", 3}},
                               .priority = 7,
                               .dedupe_key = "filter:ride_1",
                               .max_attempts = 5,
                               .backoff_s = 0.5});
  ASSERT_TRUE(r.created);
  auto job = store_->GetJob(r.id);
  ASSERT_TRUE(job);
  EXPECT_EQ(job->id, r.id);
  EXPECT_EQ(job->kind, "filter");
  EXPECT_EQ(job->payload, (nlohmann::json{{"episode", "ride_1"}, {"n", 3}}));
  EXPECT_EQ(job->priority, 7);
  EXPECT_EQ(job->dedupe_key, "filter:ride_1");
  EXPECT_EQ(job->state, "queued");
  EXPECT_EQ(job->attempts, 0);
  EXPECT_EQ(job->max_attempts, 5);
  EXPECT_EQ(job->backoff_s, 0.5);
  EXPECT_EQ(job->created_unix_s, now_s_.load());          // the store's clock
  EXPECT_EQ(job->run_after_unix_s, job->created_unix_s);  // 0 means now
  EXPECT_EQ(job->worker, "");
  EXPECT_EQ(job->lease_token, 0);
  EXPECT_TRUE(std::isnan(job->lease_until_unix_s));
  EXPECT_TRUE(std::isnan(job->heartbeat_unix_s));
  EXPECT_EQ(job->error, "");
  EXPECT_TRUE(job->result.is_null());

  // Same key: nothing added, the first job is returned unchanged, whatever its state.
  auto again = store_->EnqueueJob({.kind = "other", .priority = 1, .dedupe_key = "filter:ride_1"});
  EXPECT_FALSE(again.created);
  EXPECT_EQ(again.id, r.id);
  EXPECT_EQ(store_->GetJob(r.id)->kind, "filter");
  Job claimed = Claim();
  store_->CompleteJob(LeaseOf(claimed), {{"ok", true}});
  again = store_->EnqueueJob({.kind = "filter", .dedupe_key = "filter:ride_1"});
  EXPECT_FALSE(again.created);
  EXPECT_EQ(again.id, r.id);
  // Empty keys never collide.
  auto a = store_->EnqueueJob({.kind = "x"});
  auto b = store_->EnqueueJob({.kind = "x"});
  EXPECT_TRUE(a.created && b.created);
  EXPECT_NE(a.id, b.id);
  EXPECT_EQ(store_->ListJobs().size(), 3u);
  EXPECT_FALSE(store_->GetJob(9999));
}

TEST_P(JobQueueTest, EnqueueAndClaimValidateArguments) {
  auto expect_invalid = [](auto fn, const std::string& field) {
    try {
      fn();
      ADD_FAILURE() << "expected std::invalid_argument naming " << field;
    } catch (const std::invalid_argument& e) {
      EXPECT_NE(std::string(e.what()).find(field), std::string::npos) << e.what();
    }
  };
  expect_invalid([&] { store_->EnqueueJob({.kind = ""}); }, "kind");
  expect_invalid([&] { store_->EnqueueJob({.kind = "k", .payload = nlohmann::json::array()}); },
                 "payload");
  expect_invalid([&] { store_->EnqueueJob({.kind = "k", .payload = 3}); }, "payload");
  expect_invalid([&] { store_->EnqueueJob({.kind = "k", .max_attempts = 0}); }, "max_attempts");
  expect_invalid([&] { store_->EnqueueJob({.kind = "k", .backoff_s = -1}); }, "backoff_s");
  expect_invalid([&] { store_->EnqueueJob({.kind = "k", .backoff_s = NAN}); }, "backoff_s");
  expect_invalid([&] { store_->EnqueueJob({.kind = "k", .run_after_unix_s = INFINITY}); },
                 "run_after_unix_s");
  expect_invalid(
      [&] {
        store_->EnqueueJob({.kind = "k", .payload = {{"s", "\xff\xfe"}}});
      },
      "payload");
  EXPECT_TRUE(store_->ListJobs().empty());  // nothing was written

  expect_invalid([&] { store_->ClaimJob({.worker = ""}); }, "worker");
  expect_invalid([&] { store_->ClaimJob({.worker = "w", .lease_s = 0}); }, "lease_s");
  expect_invalid([&] { store_->ClaimJob({.worker = "w", .lease_s = NAN}); }, "lease_s");
  expect_invalid([&] { store_->ClaimJob({.worker = "w", .kinds = {"a", ""}}); }, "kinds[1]");
  expect_invalid([&] { store_->ListJobs({.state = "sleeping"}); }, "state");
  expect_invalid([&] { store_->ListJobs({.limit = -1}); }, "limit");

  Enqueue("k");
  Job job = Claim();
  expect_invalid([&] { store_->HeartbeatJob(LeaseOf(job), -1); }, "lease_s");
  expect_invalid([&] { store_->CompleteJob(LeaseOf(job), {{"s", "\xff"}}); }, "result");
  EXPECT_EQ(store_->GetJob(job.id)->state, "running");
}

// ---- Claim order ----

TEST_P(JobQueueTest, ClaimsByPriorityThenOldestAndHonoursRunAfterAndKinds) {
  const std::int64_t low = Enqueue("a", 0);
  const std::int64_t high1 = Enqueue("a", 5);
  const std::int64_t mid = Enqueue("b", 2);
  const std::int64_t high2 = Enqueue("b", 5);
  // Highest priority of all, but not before its time.
  store_->EnqueueJob({.kind = "a", .priority = 100, .run_after_unix_s = 4e9});
  // An older run_after goes first among equal priorities even when enqueued later.
  auto early = store_->EnqueueJob({.kind = "a", .priority = 2, .run_after_unix_s = 1.0});

  EXPECT_EQ(Claim(30, {"b"}).id, high2);  // only kind b: high1 is skipped
  EXPECT_EQ(Claim().id, high1);
  EXPECT_EQ(Claim().id, early.id);
  EXPECT_EQ(Claim(30, {"a", "b"}).id, mid);
  EXPECT_FALSE(store_->ClaimJob({.worker = "w1", .kinds = {"b"}}));
  EXPECT_FALSE(store_->ClaimJob({.worker = "w1", .kinds = {"nope"}}));
  EXPECT_EQ(Claim().id, low);
  EXPECT_FALSE(store_->ClaimJob({.worker = "w1"}));  // the future one stays queued
  EXPECT_EQ(store_->CountJobs().queued, 1);
  EXPECT_EQ(store_->CountJobs().running, 5);
}

TEST_P(JobQueueTest, ClaimQueryUsesTheIndex) {
  // The claim's inner SELECT must not scan the whole table (done jobs pile up over time).
  if (!sqlite()) {
    // The partial index holds only claimable states; with seq scans priced out (the table is
    // tiny) the planner must be able to serve the claim from it.
    const std::string plan = db_.QueryLines(
        "SET enable_seqscan = off; EXPLAIN (COSTS OFF) SELECT id FROM jobs WHERE "
        "((state IN ('queued', 'failed') AND run_after_unix_s <= 5) "
        "OR (state = 'running' AND lease_until_unix_s < 5)) "
        "ORDER BY priority DESC, run_after_unix_s, id FOR UPDATE SKIP LOCKED LIMIT 1");
    EXPECT_NE(plan.find("jobs_claimable"), std::string::npos) << plan;
    EXPECT_EQ(plan.find("Seq Scan"), std::string::npos) << plan;
    // Done and dead jobs are not in it.
    EXPECT_NE(db_.Query("SELECT pg_get_indexdef('jobs_claimable'::regclass)")
                  .find("WHERE (state = ANY (ARRAY['queued'::text, 'failed'::text, "
                        "'running'::text]))"),
              std::string::npos);
    return;
  }
  sqlite3* db = nullptr;
  ASSERT_EQ(sqlite3_open_v2((db_.dir() / "fleet.db").c_str(), &db, SQLITE_OPEN_READONLY, nullptr),
            SQLITE_OK);
  sqlite3_stmt* s = nullptr;
  ASSERT_EQ(sqlite3_prepare_v2(db,
                               "EXPLAIN QUERY PLAN SELECT id FROM jobs WHERE "
                               "((state IN ('queued', 'failed') AND run_after_unix_s <= 5) "
                               "OR (state = 'running' AND lease_until_unix_s < 5)) "
                               "ORDER BY priority DESC, run_after_unix_s, id LIMIT 1",
                               -1, &s, nullptr),
            SQLITE_OK);
  std::string plan;
  while (sqlite3_step(s) == SQLITE_ROW) {
    plan += reinterpret_cast<const char*>(sqlite3_column_text(s, 3));
    plan += "\n";
  }
  sqlite3_finalize(s);
  sqlite3_close(db);
  EXPECT_NE(plan.find("jobs_claimable"), std::string::npos) << plan;
  EXPECT_EQ(plan.find("SCAN jobs\n"), std::string::npos) << plan;
}

// ---- Leases ----

TEST_P(JobQueueTest, ClaimHeartbeatCompleteWithCommit) {
  const std::int64_t id = Enqueue("filter");
  Job job = Claim(30);
  EXPECT_EQ(job.id, id);
  EXPECT_EQ(job.state, "running");
  EXPECT_EQ(job.attempts, 1);
  EXPECT_EQ(job.worker, "w1");
  EXPECT_GT(job.lease_token, 0);
  EXPECT_DOUBLE_EQ(job.lease_until_unix_s, job.heartbeat_unix_s + 30);
  EXPECT_FALSE(store_->ClaimJob({.worker = "w2"}));  // held

  SleepS(0.01);
  ASSERT_TRUE(store_->HeartbeatJob(LeaseOf(job), 60));
  Job beat = *store_->GetJob(id);
  EXPECT_GT(beat.heartbeat_unix_s, job.heartbeat_unix_s);
  EXPECT_DOUBLE_EQ(beat.lease_until_unix_s, beat.heartbeat_unix_s + 60);
  EXPECT_EQ(beat.lease_token, job.lease_token);

  store_->CompleteJob(LeaseOf(job), {{"rows", 42}}, [&] {
    // The commit runs inside the same transaction, calling the same Store.
    store_->PutStageOutput({.episode_id = "ride_1", .stage = "filter", .data = {1, 2, 3}});
    store_->RecordPipelineWork({"ride_1", "filter", "completed", 1.0});
    store_->EnqueueJob({.kind = "smooth", .dedupe_key = "smooth:ride_1"});
  });
  Job done = *store_->GetJob(id);
  EXPECT_EQ(done.state, "done");
  EXPECT_EQ(done.result, (nlohmann::json{{"rows", 42}}));
  EXPECT_GE(done.updated_unix_s, beat.updated_unix_s);
  EXPECT_TRUE(store_->GetStageOutput("ride_1", "filter"));
  EXPECT_EQ(store_->ListPipelineWork("ride_1", "completed").size(), 1u);
  EXPECT_EQ(store_->ListJobs({.kind = "smooth"}).size(), 1u);

  // Done: every lease operation is refused now.
  EXPECT_FALSE(store_->HeartbeatJob(LeaseOf(job), 30));
  EXPECT_FALSE(store_->FailJob(LeaseOf(job), "late"));
  EXPECT_FALSE(store_->ReleaseJob(LeaseOf(job)));
  try {
    store_->CompleteJob(LeaseOf(job), {});
    FAIL() << "expected LeaseLostError";
  } catch (const LeaseLostError& e) {
    EXPECT_NE(std::string(e.what()).find("job is done"), std::string::npos) << e.what();
    EXPECT_NE(std::string(e.what()).find("job " + std::to_string(id)), std::string::npos);
  }
  EXPECT_EQ(store_->GetJob(id)->result, (nlohmann::json{{"rows", 42}}));
  // Unknown jobs are lost leases too, not errors.
  EXPECT_FALSE(store_->HeartbeatJob({9999, 1}, 30));
  EXPECT_THROW(store_->CompleteJob({9999, 1}, {}), LeaseLostError);
}

TEST_P(JobQueueTest, ExpiredLeaseIsReclaimedAndTheOldHolderIsFenced) {
  const std::int64_t id = Enqueue("filter");
  Job first = Claim(30);
  // Shorten the lease through a heartbeat, then let it pass.
  ASSERT_TRUE(store_->HeartbeatJob(LeaseOf(first), 0.02));
  SleepS(0.05);
  // Expired but not yet reclaimed: already lost.
  EXPECT_FALSE(store_->HeartbeatJob(LeaseOf(first), 30));
  try {
    store_->CompleteJob(LeaseOf(first), {});
    FAIL() << "expected LeaseLostError";
  } catch (const LeaseLostError& e) {
    EXPECT_NE(std::string(e.what()).find("expired"), std::string::npos) << e.what();
  }

  Job second = *store_->ClaimJob({.worker = "w2", .lease_s = 30});
  EXPECT_EQ(second.id, id);
  EXPECT_EQ(second.worker, "w2");
  EXPECT_EQ(second.attempts, 2);
  EXPECT_GT(second.lease_token, first.lease_token);

  EXPECT_FALSE(store_->HeartbeatJob(LeaseOf(first), 30));
  EXPECT_FALSE(store_->FailJob(LeaseOf(first), "old holder"));
  EXPECT_FALSE(store_->ReleaseJob(LeaseOf(first)));
  bool commit_ran = false;
  try {
    store_->CompleteJob(LeaseOf(first), {{"from", "old"}}, [&] {
      commit_ran = true;
      store_->EnqueueJob({.kind = "smooth", .dedupe_key = "from-old"});
      store_->PutStageOutput({.episode_id = "ride_1", .stage = "filter"});
    });
    FAIL() << "expected LeaseLostError";
  } catch (const LeaseLostError& e) {
    const std::string msg = e.what();
    EXPECT_NE(
        msg.find("claimed by another worker (token " + std::to_string(second.lease_token) + ")"),
        std::string::npos)
        << msg;
  }
  EXPECT_FALSE(commit_ran);
  EXPECT_TRUE(store_->ListJobs({.kind = "smooth"}).empty());
  EXPECT_FALSE(store_->GetStageOutput("ride_1", "filter"));
  Job now = *store_->GetJob(id);
  EXPECT_EQ(now.state, "running");
  EXPECT_EQ(now.worker, "w2");
  EXPECT_EQ(now.error, "");  // the old holder's FailJob left nothing

  // The new holder is unaffected.
  EXPECT_TRUE(store_->HeartbeatJob(LeaseOf(second), 30));
  store_->CompleteJob(LeaseOf(second), {{"from", "new"}});
  EXPECT_EQ(store_->GetJob(id)->result, (nlohmann::json{{"from", "new"}}));
}

TEST_P(JobQueueTest, TokensIncreaseAcrossJobsAndStores) {
  for (int i = 0; i < 3; ++i) Enqueue("k");
  auto other = db_.Open(Options());
  std::int64_t last = 0;
  for (int i = 0; i < 3; ++i) {
    Store& s = i % 2 ? *other : *store_;
    auto job = s.ClaimJob({.worker = "w"});
    ASSERT_TRUE(job);
    EXPECT_GT(job->lease_token, last);
    last = job->lease_token;
    ASSERT_TRUE(s.ReleaseJob(LeaseOf(*job)));
  }
  // A released job's next claim gets a new token as well.
  auto again = store_->ClaimJob({.worker = "w"});
  ASSERT_TRUE(again);
  EXPECT_GT(again->lease_token, last);
}

TEST_P(JobQueueTest, CommitThatThrowsRollsBackEverythingAndJobStaysRunning) {
  const std::int64_t id = Enqueue("filter");
  Job job = Claim(30);
  EXPECT_THROW(
      store_->CompleteJob(LeaseOf(job), {{"x", 1}},
                          [&] {
                            store_->PutStageOutput({.episode_id = "ride_1", .stage = "filter"});
                            store_->RecordPipelineWork({"ride_1", "filter", "completed", 1.0});
                            store_->EnqueueJob({.kind = "smooth"});
                            throw std::runtime_error("stage commit failed");
                          }),
      std::runtime_error);
  EXPECT_FALSE(store_->GetStageOutput("ride_1", "filter"));
  EXPECT_TRUE(store_->ListPipelineWork().empty());
  EXPECT_TRUE(store_->ListJobs({.kind = "smooth"}).empty());
  Job still = *store_->GetJob(id);
  EXPECT_EQ(still.state, "running");
  EXPECT_EQ(still.lease_token, job.lease_token);
  EXPECT_TRUE(still.result.is_null());
  // A commit that fails inside itself (a bad argument) rolls back the same way.
  EXPECT_THROW(store_->CompleteJob(LeaseOf(job), {},
                                   [&] {
                                     store_->EnqueueJob({.kind = "smooth"});
                                     store_->PutStageOutput({.episode_id = "ghost", .stage = "f"});
                                   }),
               NotFoundError);
  EXPECT_TRUE(store_->ListJobs({.kind = "smooth"}).empty());
  // The lease still holds: it can complete now.
  store_->CompleteJob(LeaseOf(job), {{"x", 2}});
  EXPECT_EQ(store_->GetJob(id)->state, "done");
}

TEST_P(JobQueueTest, CompleteInsideAnOuterTransactionRollsBackWithIt) {
  const std::int64_t id = Enqueue("filter");
  Job job = Claim(30);
  EXPECT_THROW(store_->WithTransaction([&] {
    store_->CompleteJob(LeaseOf(job), {}, [&] { store_->EnqueueJob({.kind = "smooth"}); });
    EXPECT_EQ(store_->GetJob(id)->state, "done");  // visible inside
    throw std::runtime_error("outer");
  }),
               std::runtime_error);
  EXPECT_EQ(store_->GetJob(id)->state, "running");
  EXPECT_TRUE(store_->ListJobs({.kind = "smooth"}).empty());
}

// ---- Failures, backoff, dead letters ----

TEST_P(JobQueueTest, FailBacksOffExponentiallyThenGoesDead) {
  auto r = store_->EnqueueJob({.kind = "k", .max_attempts = 4, .backoff_s = 0.05});
  auto job = store_->ClaimJob({.worker = "w"});
  for (int attempt = 1; attempt <= 3; ++attempt) {
    ASSERT_TRUE(job) << "attempt " << attempt;
    EXPECT_EQ(job->attempts, attempt);
    auto failed = store_->FailJob(LeaseOf(*job), "boom " + std::to_string(attempt));
    ASSERT_TRUE(failed);
    EXPECT_EQ(failed->state, "failed");
    EXPECT_EQ(failed->error, "boom " + std::to_string(attempt));
    const double delay = 0.05 * std::pow(2.0, attempt - 1);
    EXPECT_NEAR(failed->run_after_unix_s - failed->updated_unix_s, delay, 1e-6);
    EXPECT_EQ(store_->CountJobs().failed, 1);
    // Not claimable before run_after, claimable once it passed (the test's clock).
    SleepS(delay - 0.001);
    EXPECT_FALSE(store_->ClaimJob({.worker = "w"})) << "claimed early";
    SleepS(0.002);
    job = store_->ClaimJob({.worker = "w"});
  }
  ASSERT_TRUE(job);
  EXPECT_EQ(job->attempts, 4);
  auto dead = store_->FailJob(LeaseOf(*job), "last");
  ASSERT_TRUE(dead);
  EXPECT_EQ(dead->state, "dead");
  EXPECT_EQ(dead->error, "last");
  EXPECT_FALSE(store_->ClaimJob({.worker = "w"}));
  EXPECT_EQ(store_->GetJob(r.id)->state, "dead");
  EXPECT_EQ(store_->CountJobs().dead, 1);
}

TEST_P(JobQueueTest, BackoffIsCappedAndPermanentFailureIsDead) {
  auto r = store_->EnqueueJob({.kind = "k", .max_attempts = 5, .backoff_s = 400});
  auto job = store_->ClaimJob({.worker = "w"});
  auto failed = store_->FailJob(LeaseOf(*job), "e1");
  EXPECT_NEAR(failed->run_after_unix_s - failed->updated_unix_s, 400, 1e-6);
  // Skip the wait by moving run_after into the past.
  ASSERT_EQ(db_.Exec("UPDATE jobs SET run_after_unix_s = 0 WHERE id = " + std::to_string(r.id)),
            "");
  job = store_->ClaimJob({.worker = "w"});
  ASSERT_TRUE(job);
  failed = store_->FailJob(LeaseOf(*job), "e2");
  EXPECT_NEAR(failed->run_after_unix_s - failed->updated_unix_s, 600, 1e-6);  // not 800

  auto p = store_->EnqueueJob({.kind = "k", .priority = 1, .max_attempts = 5});
  job = store_->ClaimJob({.worker = "w"});
  ASSERT_EQ(job->id, p.id);
  auto dead = store_->FailJob(LeaseOf(*job), "bad input", /*permanent=*/true);
  EXPECT_EQ(dead->state, "dead");
  EXPECT_EQ(dead->attempts, 1);
}

TEST_P(JobQueueTest, ExpiredLeasesCountAsAttemptsUntilDead) {
  auto r = store_->EnqueueJob({.kind = "k", .max_attempts = 2});
  for (int attempt = 1; attempt <= 2; ++attempt) {
    auto job = store_->ClaimJob({.worker = "crashy", .lease_s = 0.02});
    ASSERT_TRUE(job) << attempt;
    EXPECT_EQ(job->attempts, attempt);
    SleepS(0.05);  // the worker "crashed": no heartbeat, no result
  }
  EXPECT_EQ(store_->GetJob(r.id)->state, "running");  // nobody looked yet
  EXPECT_FALSE(store_->ClaimJob({.worker = "w"}));
  Job dead = *store_->GetJob(r.id);
  EXPECT_EQ(dead.state, "dead");
  EXPECT_EQ(dead.attempts, 2);
  EXPECT_EQ(dead.error, "lease expired after 2 attempts");
  EXPECT_EQ(store_->CountJobs().dead, 1);
}

TEST_P(JobQueueTest, ReleaseDoesNotCountAnAttempt) {
  auto r = store_->EnqueueJob({.kind = "k", .max_attempts = 1});
  for (int i = 0; i < 3; ++i) {
    Job job = Claim(30);
    EXPECT_EQ(job.attempts, 1);
    ASSERT_TRUE(store_->ReleaseJob(LeaseOf(job)));
    Job released = *store_->GetJob(r.id);
    EXPECT_EQ(released.state, "queued");
    EXPECT_EQ(released.attempts, 0);
    EXPECT_TRUE(std::isnan(released.lease_until_unix_s));
    EXPECT_FALSE(store_->ReleaseJob(LeaseOf(job)));  // once
    EXPECT_FALSE(store_->HeartbeatJob(LeaseOf(job), 30));
  }
  Job job = Claim(30);
  store_->CompleteJob(LeaseOf(job), "ok");
  EXPECT_EQ(store_->GetJob(r.id)->result, "ok");
}

TEST_P(JobQueueTest, RetryRequeuesFinishedJobsOnly) {
  const std::int64_t id = Enqueue("k");
  EXPECT_THROW(store_->RetryJob(id), std::invalid_argument);  // queued
  Job job = Claim(30);
  try {
    store_->RetryJob(id);
    FAIL() << "expected std::invalid_argument";
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("running"), std::string::npos) << e.what();
  }
  store_->FailJob(LeaseOf(job), "no disk", /*permanent=*/true);
  EXPECT_EQ(store_->GetJob(id)->state, "dead");
  ASSERT_TRUE(store_->RetryJob(id));
  Job retried = *store_->GetJob(id);
  EXPECT_EQ(retried.state, "queued");
  EXPECT_EQ(retried.attempts, 0);
  EXPECT_EQ(retried.error, "");
  EXPECT_FALSE(store_->ReleaseJob(LeaseOf(job)));  // the dead lease stays dead

  job = Claim(30);
  EXPECT_EQ(job.attempts, 1);
  store_->CompleteJob(LeaseOf(job), {{"v", 1}});
  ASSERT_TRUE(store_->RetryJob(id));  // done jobs can be rerun too
  EXPECT_TRUE(store_->GetJob(id)->result.is_null());
  EXPECT_EQ(Claim(30).id, id);

  // A failed job (waiting for its backoff) can be retried now.
  auto f = store_->EnqueueJob({.kind = "k", .backoff_s = 500});
  job = Claim(30);
  ASSERT_EQ(job.id, f.id);
  store_->FailJob(LeaseOf(job), "later");
  EXPECT_FALSE(store_->ClaimJob({.worker = "w"}));
  ASSERT_TRUE(store_->RetryJob(f.id));
  EXPECT_EQ(Claim(30).id, f.id);

  EXPECT_FALSE(store_->RetryJob(9999));
}

// ---- Listing ----

TEST_P(JobQueueTest, ListJobsFiltersAndCountJobsCounts) {
  const std::int64_t a1 = Enqueue("a");
  const std::int64_t b1 = Enqueue("b");
  const std::int64_t a2 = Enqueue("a");
  const std::int64_t a3 = Enqueue("a");
  Job j = Claim(30, {"b"});
  ASSERT_EQ(j.id, b1);
  store_->CompleteJob(LeaseOf(j), {});
  j = Claim(30);
  ASSERT_EQ(j.id, a1);
  store_->FailJob(LeaseOf(j), "x", true);
  Claim(30);  // a2 running

  auto ids = [](const std::vector<Job>& jobs) {
    std::vector<std::int64_t> out;
    for (const Job& job : jobs) out.push_back(job.id);
    return out;
  };
  EXPECT_EQ(ids(store_->ListJobs()), (std::vector<std::int64_t>{a1, b1, a2, a3}));
  EXPECT_EQ(ids(store_->ListJobs({.kind = "a"})), (std::vector<std::int64_t>{a1, a2, a3}));
  EXPECT_EQ(ids(store_->ListJobs({.state = "running"})), (std::vector<std::int64_t>{a2}));
  EXPECT_EQ(ids(store_->ListJobs({.state = "queued", .kind = "a"})),
            (std::vector<std::int64_t>{a3}));
  EXPECT_EQ(ids(store_->ListJobs({.state = "done", .kind = "a"})), std::vector<std::int64_t>{});
  EXPECT_EQ(ids(store_->ListJobs({.limit = 2})), (std::vector<std::int64_t>{a1, b1}));
  const EnqueueResult keyed = store_->EnqueueJob({.kind = "a", .dedupe_key = "a:ep-7"});
  EXPECT_EQ(ids(store_->ListJobs({.dedupe_key = "a:ep-7"})), std::vector<std::int64_t>{keyed.id});
  EXPECT_EQ(ids(store_->ListJobs({.dedupe_key = "a:ep-8"})), std::vector<std::int64_t>{});
  store_->FailJob(LeaseOf(Claim(30, {"a"})), "y", true);  // a3 dead; the keyed job stays queued

  JobCounts c = store_->CountJobs();
  EXPECT_EQ(c.queued, 1);
  EXPECT_EQ(c.running, 1);
  EXPECT_EQ(c.done, 1);
  EXPECT_EQ(c.failed, 0);
  EXPECT_EQ(c.dead, 2);

  const std::map<std::string, JobCounts> by_kind = store_->CountJobsByKind();
  ASSERT_EQ(by_kind.size(), 2u);
  EXPECT_EQ(by_kind.at("a").queued, 1);
  EXPECT_EQ(by_kind.at("a").running, 1);
  EXPECT_EQ(by_kind.at("a").done, 0);
  EXPECT_EQ(by_kind.at("a").dead, 2);
  EXPECT_EQ(by_kind.at("b").done, 1);
  EXPECT_EQ(by_kind.at("b").queued + by_kind.at("b").running + by_kind.at("b").dead, 0);
}

// ---- Archive ----

TEST_P(JobQueueTest, ArchivedJobsLeaveTheLiveTableAndStayAnswerable) {
  auto finish = [&](const std::string& kind, const std::string& key) {
    const std::int64_t id = Enqueue(kind, 0, key);
    Job job = Claim(30, {kind});
    EXPECT_EQ(job.id, id);
    store_->CompleteJob(LeaseOf(job), {{"out", id}});
    return id;
  };
  const std::int64_t a = finish("filter", "filter:ep-1");
  const std::int64_t b = finish("smooth", "");
  const std::int64_t dead = Enqueue("filter");
  store_->FailJob(LeaseOf(Claim(30)), "broken", /*permanent=*/true);
  const std::int64_t queued = Enqueue("smooth");
  SleepS(100);
  const std::int64_t recent = finish("filter", "filter:ep-2");
  const Job a_before = *store_->GetJob(a);

  // Done jobs finished before the cutoff go; the recent one, the dead and the queued stay.
  EXPECT_EQ(store_->ArchiveJobs(now_s_.load() - 50), 2);
  EXPECT_EQ(db_.Count("jobs"), 3);
  EXPECT_EQ(db_.Count("jobs_archive"), 2);
  EXPECT_EQ(store_->ArchiveJobs(now_s_.load() - 50), 0);  // rerun: nothing more

  // Still answerable, every field kept.
  const Job a_after = *store_->GetJob(a);
  EXPECT_EQ(a_after.state, "done");
  EXPECT_EQ(a_after.result, a_before.result);
  EXPECT_EQ(a_after.dedupe_key, "filter:ep-1");
  EXPECT_EQ(a_after.attempts, a_before.attempts);
  EXPECT_EQ(a_after.lease_token, a_before.lease_token);
  EXPECT_DOUBLE_EQ(a_after.updated_unix_s, a_before.updated_unix_s);
  auto ids = [](const std::vector<Job>& jobs) {
    std::vector<std::int64_t> out;
    for (const Job& job : jobs) out.push_back(job.id);
    return out;
  };
  EXPECT_EQ(ids(store_->ListJobs()), (std::vector<std::int64_t>{a, b, dead, queued, recent}));
  EXPECT_EQ(ids(store_->ListJobs({.state = "done", .kind = "filter"})),
            (std::vector<std::int64_t>{a, recent}));
  EXPECT_EQ(ids(store_->ListJobs({.limit = 2})), (std::vector<std::int64_t>{a, b}));
  EXPECT_EQ(ids(store_->ListJobs({.dedupe_key = "filter:ep-1"})), std::vector<std::int64_t>{a});
  const JobCounts c = store_->CountJobs();
  EXPECT_EQ(c.done, 3);
  EXPECT_EQ(c.dead, 1);
  EXPECT_EQ(c.queued, 1);
  const auto by_kind = store_->CountJobsByKind();
  EXPECT_EQ(by_kind.at("filter").done, 2);
  EXPECT_EQ(by_kind.at("filter").dead, 1);
  EXPECT_EQ(by_kind.at("smooth").done, 1);
  EXPECT_EQ(by_kind.at("smooth").queued, 1);

  // An archived job's dedupe key still dedupes.
  const EnqueueResult again = store_->EnqueueJob({.kind = "filter", .dedupe_key = "filter:ep-1"});
  EXPECT_FALSE(again.created);
  EXPECT_EQ(again.id, a);

  // With the largest id archived too, a new job's id is past it (never an archived job's).
  EXPECT_EQ(store_->ArchiveJobs(now_s_.load() + 1, /*limit=*/1), 1);  // `recent`, the newest id
  EXPECT_EQ(db_.Count("jobs_archive"), 3);
  EXPECT_EQ(store_->ArchiveJobs(now_s_.load() + 1), 0);
  EXPECT_EQ(store_->GetJob(recent)->state, "done");
  const std::int64_t fresh = Enqueue("smooth");
  EXPECT_GT(fresh, recent);

  // A retry moves an archived job back into the queue.
  ASSERT_TRUE(store_->RetryJob(a));
  EXPECT_EQ(db_.Count("jobs_archive"), 2);
  const Job back = *store_->GetJob(a);
  EXPECT_EQ(back.state, "queued");
  EXPECT_EQ(back.dedupe_key, "filter:ep-1");
  EXPECT_EQ(store_->CountJobs().done, 2);
  EXPECT_EQ(Claim(30, {"filter"}).id, a);

  EXPECT_THROW(store_->ArchiveJobs(std::nan("")), std::invalid_argument);
  EXPECT_THROW(store_->ArchiveJobs(0, -1), std::invalid_argument);
}

TEST_P(JobQueueTest, UnreadableRowIsAStorageErrorAndDoesNotBlockClaims) {
  const std::int64_t bad = Enqueue("k", 9);
  const std::int64_t good = Enqueue("k", 1);
  ASSERT_EQ(db_.Exec("UPDATE jobs SET payload = 'not json' WHERE id = " + std::to_string(bad)), "");
  EXPECT_THROW(store_->GetJob(bad), StorageError);
  EXPECT_THROW(store_->ListJobs(), StorageError);
  auto claimed = store_->ClaimJob({.worker = "w"});
  ASSERT_TRUE(claimed);
  EXPECT_EQ(claimed->id, good);
  EXPECT_EQ(store_->CountJobs().dead, 1);
}

// ---- Concurrency ----

// What the worker threads saw, to check that no job is held by two at once or done twice.
struct ClaimLog {
  std::mutex mu;
  std::set<std::int64_t> held;            // jobs some worker holds right now
  std::map<std::int64_t, int> completed;  // job id -> completions
  std::vector<std::string> problems;
};

TEST_P(JobQueueTest, ThreadsWithTheirOwnStoresClaimEachJobExactlyOnce) {
  constexpr int kJobs = 200;
  constexpr int kThreads = 4;
  std::set<std::int64_t> all;
  store_->WithTransaction([&] {
    for (int i = 0; i < kJobs; ++i) all.insert(Enqueue("work", i % 3));
  });
  ClaimLog log;
  auto worker = [&](int w) {
    auto store = db_.Open(Options());
    const std::string name = "t" + std::to_string(w);
    while (auto job = store->ClaimJob({.worker = name, .kinds = {"work"}, .lease_s = 30})) {
      {
        std::lock_guard<std::mutex> lock(log.mu);
        if (!log.held.insert(job->id).second) {
          log.problems.push_back("job " + std::to_string(job->id) + " held twice");
        }
      }
      // Hold the job across another write, so other workers get the lock while it is held.
      const bool beat = store->HeartbeatJob(LeaseOf(*job), 30);
      bool completed = true;
      try {
        store->CompleteJob(LeaseOf(*job), {{"by", name}}, [&] {
          store->EnqueueJob({.kind = "after", .dedupe_key = "after:" + std::to_string(job->id)});
        });
      } catch (const std::exception& e) {
        completed = false;
        std::lock_guard<std::mutex> lock(log.mu);
        log.problems.push_back(e.what());
      }
      std::lock_guard<std::mutex> lock(log.mu);
      if (!beat) log.problems.push_back("heartbeat of job " + std::to_string(job->id) + " lost");
      log.held.erase(job->id);
      if (completed) ++log.completed[job->id];
    }
  };
  std::vector<std::thread> threads;
  for (int w = 0; w < kThreads; ++w) threads.emplace_back(worker, w);
  for (auto& t : threads) t.join();

  EXPECT_TRUE(log.problems.empty()) << log.problems.front();
  EXPECT_EQ(log.completed.size(), static_cast<std::size_t>(kJobs));
  for (auto [id, n] : log.completed) {
    EXPECT_TRUE(all.count(id)) << id;
    EXPECT_EQ(n, 1) << "job " << id;
  }
  for (const Job& job : store_->ListJobs({.kind = "work"})) {
    EXPECT_EQ(job.state, "done") << job.id;
    EXPECT_EQ(job.attempts, 1) << job.id;
  }
  EXPECT_EQ(store_->CountJobs().done, kJobs);
  EXPECT_EQ(store_->ListJobs({.state = "queued", .kind = "after"}).size(),
            static_cast<std::size_t>(kJobs));
}

TEST_P(JobQueueTest, ProcessesClaimEachJobExactlyOnce) {
  constexpr int kJobs = 120;
  constexpr int kChildren = 3;
  store_->WithTransaction([&] {
    for (int i = 0; i < kJobs; ++i) Enqueue("work");
  });
  store_.reset();  // no connection crosses the fork

  int fds[2];
  int go[2];  // a start line: children begin together once all are forked
  ASSERT_EQ(pipe(fds), 0);
  ASSERT_EQ(pipe(go), 0);
  std::vector<pid_t> pids;
  for (int c = 0; c < kChildren; ++c) {
    pid_t pid = fork();
    ASSERT_GE(pid, 0);
    if (pid == 0) {
      ::close(fds[0]);
      ::close(go[1]);
      int code = 0;
      try {
        auto store = db_.Open(Options());
        char byte = 0;
        if (::read(go[0], &byte, 1) != 0) code = 5;  // EOF once the parent closes its end
        const std::string name = "p" + std::to_string(c);
        while (auto job = store->ClaimJob({.worker = name, .kinds = {"work"}})) {
          if (!store->HeartbeatJob(LeaseOf(*job), 30)) code = 4;
          store->CompleteJob(LeaseOf(*job), {{"by", name}}, [&] {
            store->EnqueueJob({.kind = "after", .dedupe_key = "after:" + std::to_string(job->id)});
          });
          // One id per write: writes up to PIPE_BUF are atomic, so children never interleave.
          std::int64_t id = job->id;
          if (::write(fds[1], &id, sizeof id) != sizeof id) code = 2;
        }
      } catch (...) {
        code = 3;
      }
      ::_exit(code);
    }
    pids.push_back(pid);
  }
  ::close(fds[1]);
  ::close(go[0]);
  ::close(go[1]);
  std::map<std::int64_t, int> claimed;
  std::int64_t id = 0;
  while (::read(fds[0], &id, sizeof id) == sizeof id) ++claimed[id];
  ::close(fds[0]);
  for (pid_t pid : pids) {
    int status = 0;
    ASSERT_EQ(waitpid(pid, &status, 0), pid);
    ASSERT_TRUE(WIFEXITED(status));
    EXPECT_EQ(WEXITSTATUS(status), 0);
  }

  store_ = db_.Open(Options());
  EXPECT_EQ(claimed.size(), static_cast<std::size_t>(kJobs));
  for (auto [job_id, n] : claimed) EXPECT_EQ(n, 1) << "job " << job_id;
  auto work = store_->ListJobs({.kind = "work"});
  ASSERT_EQ(work.size(), static_cast<std::size_t>(kJobs));
  for (const Job& job : work) {
    EXPECT_EQ(job.state, "done") << job.id;
    EXPECT_EQ(job.attempts, 1) << job.id;
    EXPECT_EQ(claimed.count(job.id), 1u) << job.id;
  }
  EXPECT_EQ(store_->ListJobs({.kind = "after"}).size(), static_cast<std::size_t>(kJobs));
}

// ---- Waiting for work ----

// PostgreSQL: an enqueue through another Store (another connection, as another process would)
// wakes the waiter long before its timeout; only the kinds it waits for do. SQLite: the wait
// runs out (polling stays). The timeouts are generous: a wait that did not wake would end as
// kTimedOut after them, which the test refuses.
TEST_P(JobQueueTest, WaitForJobsWakesOnAnEnqueueOfItsKinds) {
  using JobWait = Store::JobWait;
  auto waiter = db_.Open(Options());
  const std::vector<std::string> kinds = {"filter"};
  if (sqlite()) {
    Enqueue("filter");
    EXPECT_EQ(waiter->WaitForJobs(kinds, 0.05), JobWait::kTimedOut);
    return;
  }
  // The first wait starts listening and answers at once: jobs from before went unheard.
  EXPECT_EQ(waiter->WaitForJobs(kinds, 0), JobWait::kNotified);
  EXPECT_EQ(waiter->WaitForJobs(kinds, 0), JobWait::kTimedOut);
  Enqueue("smooth");  // not a kind it waits for
  EXPECT_EQ(waiter->WaitForJobs(kinds, 0.2), JobWait::kTimedOut);
  std::atomic<bool> woke{false};
  std::thread t([&] { woke = waiter->WaitForJobs(kinds, 60) == JobWait::kNotified; });
  Enqueue("filter");
  t.join();
  EXPECT_TRUE(woke);
  // Sent while nobody waited: queued on the listening connection, seen by the next wait.
  Enqueue("filter");
  EXPECT_EQ(waiter->WaitForJobs(kinds, 60), JobWait::kNotified);
  // Any kind when none is named.
  Enqueue("smooth");
  EXPECT_EQ(waiter->WaitForJobs({}, 60), JobWait::kNotified);
}

TEST_P(JobQueueTest, InterruptWaitForJobsEndsTheWaitOrTheNextOne) {
  using JobWait = Store::JobWait;
  const std::vector<std::string> kinds = {"filter"};
  if (!sqlite()) store_->WaitForJobs(kinds, 0);  // listening
  store_->InterruptWaitForJobs();                // before the wait: not lost
  EXPECT_EQ(store_->WaitForJobs(kinds, 60), JobWait::kInterrupted);
  EXPECT_EQ(store_->WaitForJobs(kinds, 0), JobWait::kTimedOut);  // consumed
  std::atomic<int> result{-1};
  std::thread t([&] { result = static_cast<int>(store_->WaitForJobs(kinds, 60)); });
  // Whether it lands before the thread waits or during the wait, it ends that wait.
  store_->InterruptWaitForJobs();
  t.join();
  EXPECT_EQ(result, static_cast<int>(JobWait::kInterrupted));
  EXPECT_THROW(store_->WaitForJobs(kinds, -1), std::invalid_argument);
  EXPECT_THROW(store_->WaitForJobs(kinds, std::nan("")), std::invalid_argument);
}

// PostgreSQL only: what has no SQLite counterpart.
class PgJobQueueTest : public JobQueueTest {};
INSTANTIATE_TEST_SUITE_P(Postgres, PgJobQueueTest, ::testing::Values(Backend::kPostgres),
                         testing::BackendName);

// A listening connection the server drops (a restart, a failover) ends the wait as kNotified,
// not as a silent wait until the timeout, and the next wait listens again.
TEST_P(PgJobQueueTest, WaitForJobsListensAgainAfterLosingItsConnection) {
  using JobWait = Store::JobWait;
  const std::vector<std::string> kinds = {"filter"};
  auto waiter = db_.Open(Options());
  ASSERT_EQ(waiter->WaitForJobs(kinds, 0), JobWait::kNotified);  // listening now
  ASSERT_EQ(db_.Query("SELECT COUNT(pg_terminate_backend(pid)) FROM pg_stat_activity "
                      "WHERE query LIKE '%LISTEN erz_jobs%' AND pid != pg_backend_pid()"),
            "1");
  EXPECT_EQ(waiter->WaitForJobs(kinds, 60), JobWait::kNotified);  // lost: may have missed one
  EXPECT_EQ(waiter->WaitForJobs(kinds, 0), JobWait::kNotified);   // listening again
  Enqueue("filter");
  EXPECT_EQ(waiter->WaitForJobs(kinds, 60), JobWait::kNotified);
}

}  // namespace
}  // namespace erz::storage
