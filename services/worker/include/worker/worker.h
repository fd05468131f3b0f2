// The worker pool: K threads that claim jobs from the store's queue (storage/store.h) and run
// them through handlers registered by kind.
//
//   erz::worker::HandlerRegistry handlers = erz::worker::DefaultHandlers();  // stages + "sleep"
//   erz::worker::WorkerPool pool({.data_dir = "var", .concurrency = 4}, std::move(handlers));
//   pool.Start();
//   ...                     // e.g. wait for SIGTERM
//   pool.Stop();            // no new claims; running jobs get grace_s, then are released
//   pool.Wait();
//
// Each worker thread opens its own Store on data_dir, so threads (and other worker processes on
// the same directory) take turns only in the database, never behind one Store's lock. A claim
// holds a lease of lease_s; a heartbeat thread (with its own Store) renews the leases of the
// running jobs every heartbeat_s (lease_s / 3). When a renewal is refused the job's lease is lost
// (it expired, another worker took the job over): the job's context reports cancelled(), and
// whatever the handler returns is refused by the store (CompleteJob throws LeaseLostError),
// so a result is committed at most once, by the current lease holder.
//
// What happens to a job after its handler:
//  - returns an outcome: CompleteJob(lease, outcome.result, outcome.commit) — the handler's
//    writes (outcome.commit) land in the same transaction as the "done";
//  - throws PermanentJobError, std::invalid_argument or storage::NotFoundError (the input is
//    bad or gone: trying again cannot help): FailJob(permanent) -> "dead";
//  - throws JobCancelled while the pool is stopping: ReleaseJob (queued again, the attempt not
//    counted); after a lost lease: nothing (the job belongs to someone else now);
//  - throws anything else: FailJob -> "failed" (retried after the job's backoff) or "dead"
//    when its attempts are used up.
// Handlers run outside any transaction and must leave the store unchanged apart from
// outcome.commit (and marks for display, like the pipeline work's "underway").
//
// Thread safety: Start, Stop and Wait may be called from any thread; Stop is idempotent.
#pragma once

#include <atomic>
#include <chrono>
#include <condition_variable>
#include <filesystem>
#include <functional>
#include <map>
#include <memory>
#include <mutex>
#include <nlohmann/json.hpp>
#include <stdexcept>
#include <string>
#include <thread>
#include <vector>

#include "storage/records.h"
#include "storage/store.h"

namespace erz::worker {

// A failure that retrying cannot fix (bad payload, missing input).
class PermanentJobError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

// Thrown by a handler (JobContext::ThrowIfCancelled) that gives up because its job was
// cancelled: the pool is out of grace, or the lease was lost.
class JobCancelled : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

// What a running handler sees. Lives for the handler call only.
class JobContext {
 public:
  JobContext(storage::Store& store, const storage::Job& job, const std::atomic<bool>& lease_lost,
             const std::atomic<bool>& cancel, std::filesystem::path data_dir = {})
      : store_(store),
        job_(job),
        lease_lost_(lease_lost),
        cancel_(cancel),
        data_dir_(std::move(data_dir)) {}

  // The calling thread's own Store.
  storage::Store& store() const { return store_; }
  // The pool's data directory (where models and caches live beside the store).
  const std::filesystem::path& data_dir() const { return data_dir_; }
  const storage::Job& job() const { return job_; }
  storage::JobLease lease() const { return {job_.id, job_.lease_token}; }
  // The lease was lost: the result will be refused, stop when convenient.
  bool lease_lost() const { return lease_lost_.load(); }
  // The job should stop now: the lease was lost, or the pool is stopping and out of grace.
  bool cancelled() const { return lease_lost_.load() || cancel_.load(); }
  // Throws JobCancelled when cancelled().
  void ThrowIfCancelled() const;
  // Sleeps `seconds` in small steps; returns false (early) when cancelled() became true.
  bool SleepFor(double seconds) const;

 private:
  storage::Store& store_;
  const storage::Job& job_;
  const std::atomic<bool>& lease_lost_;
  const std::atomic<bool>& cancel_;
  std::filesystem::path data_dir_;
};

// What a handler gives back on success.
struct JobOutcome {
  nlohmann::json result = nlohmann::json::object();  // stored with the job (Job::result)
  // Writes that must land with the "done" (stage outputs, follow-up jobs), run by CompleteJob
  // inside its transaction on the thread's Store; may be empty.
  std::function<void()> commit;
};

struct JobHandler {
  std::function<JobOutcome(JobContext&)> run;
  // Optional: called after an attempt ended without completing, with the job as it is now:
  // state "failed" (to be retried), "dead", or "queued" (released at shutdown). Not called when
  // the lease was lost. Exceptions from it are logged and otherwise ignored.
  std::function<void(storage::Store&, const storage::Job&)> on_unfinished;
};

// Handlers by job kind.
using HandlerRegistry = std::map<std::string, JobHandler>;

// The pipeline stages ("filter", "smooth", "labels": pipeline::RunStage, committed with
// pipeline::CommitStage; the episode's pipeline work is marked "underway" on claim and "failed"
// when the job goes dead) and the diagnostic kind "sleep".
//
// "sleep" (payload {"seconds": S}, 0 <= S <= 86400) sleeps S seconds in small steps and
// completes with {"slept_s": S}; it honours cancellation, so it exists to exercise the pool
// (leases, crashes, shutdown), not to do work.
//
// Where libtorch was found (ERZ_HAVE_TORCH) also the learning jobs (nav/learning.h):
//  - "train-mbra", "train-logonav": payload = nav::TrainRequest JSON (kind taken from the job
//    kind); result {"model": ID, "steps", "resumed", "metrics"}. A cancelled or interrupted run
//    keeps its checkpoint, and the retry resumes from it.
//  - "relabel": payload {"model": MBRA id, "episode": ID[, "device"]}; commits the labeling as
//    stage output "mbra/<model>" with the job. A missing model or episode is permanent.
HandlerRegistry DefaultHandlers();
// Adds the learning handlers above to `r` (nothing without libtorch); true when added.
bool AddLearningHandlers(HandlerRegistry& r);
// The sleep handler alone (DefaultHandlers includes it).
JobHandler SleepHandler();

struct PoolOptions {
  std::filesystem::path data_dir;  // every thread opens its own Store here (models/ too)
  // The Store elsewhere than data_dir (--store, --blobs: a PostgreSQL URI with its blob
  // directory); empty .store: data_dir's.
  storage::StoreLocation store_location;
  int concurrency = 1;     // worker threads, >= 1
  double lease_s = 30;     // > 0
  double heartbeat_s = 0;  // 0: lease_s / 3
  bool heartbeat = true;   // false: never renew (tests losing leases on purpose)
  // > 0: the longest an idle thread waits before claiming again. It waits in
  // Store::WaitForJobs, so on PostgreSQL an enqueue (NOTIFY) wakes it at once and poll_s only
  // bounds what sends no notification (a retry's backoff running out, an expired lease); on
  // SQLite it is the polling interval.
  double poll_s = 0.5;
  // Archiving (Store::ArchiveJobs): an idle thread, at most once per archive_every_s across the
  // pool, moves done jobs finished more than archive_after_s ago out of the live queue, up to
  // 10000 at a time. archive_after_s 0: never.
  double archive_after_s = 86400;
  double archive_every_s = 300;
  std::vector<std::string> kinds;  // kinds to claim (empty: every kind with a handler); each
                                   // must have a handler
  std::string name;                // worker name; empty: "<hostname>:<pid>". Threads claim as
                                   // "<name>/<i>".
  // Stop by itself once no job of its kinds is queued, running or failed-awaiting-retry and no
  // thread of the pool holds a job.
  bool exit_when_idle = false;
  double grace_s = 10;  // >= 0: how long Stop lets running jobs finish before cancelling them
  storage::StoreOptions store_options;
  // Called on the worker thread after each attempt with the job's kind, what became of it
  // ("done", "failed", "released" or "lost") and how long it ran (metrics). May be empty.
  std::function<void(const std::string& kind, const char* outcome, double seconds)> on_finished;
};

struct PoolStats {
  std::int64_t claimed = 0;
  std::int64_t completed = 0;
  std::int64_t failed = 0;    // attempts that failed and will be retried
  std::int64_t dead = 0;      // attempts after which the job went dead
  std::int64_t released = 0;  // given back at shutdown
  std::int64_t lost = 0;      // leases lost (results refused)
  std::int64_t errors = 0;    // store errors while claiming or recording
};

class WorkerPool {
 public:
  // Throws std::invalid_argument on bad options (naming the option) or a kind without a
  // handler.
  WorkerPool(PoolOptions options, HandlerRegistry handlers);
  // Stops (as Stop) and waits.
  ~WorkerPool();
  WorkerPool(const WorkerPool&) = delete;
  WorkerPool& operator=(const WorkerPool&) = delete;

  // Opens the stores and starts the threads. Throws StorageError when the store cannot be
  // opened, std::logic_error when started twice.
  void Start();
  // Stops claiming; running jobs may finish within grace_s, then their handlers are cancelled
  // and their jobs released (queued again, the attempt not counted). Returns at once.
  void Stop();
  // Blocks until every thread has ended: after Stop, or by itself with exit_when_idle. A handler
  // that ignores cancellation delays this until it returns (its job is released at the grace
  // deadline all the same, and its result refused).
  void Wait();
  // True once the pool has stopped by itself because it was idle (exit_when_idle).
  bool stopped_idle() const { return stopped_idle_.load(); }

  PoolStats stats() const;
  const PoolOptions& options() const { return options_; }

 private:
  struct Held;  // a job a worker thread holds, shared with the heartbeat thread
  void WorkerLoop(int index, storage::Store& store);
  void HeartbeatLoop(storage::Store& store);
  // Store::ArchiveJobs when archiving is on and no thread of the pool did it within
  // archive_every_s (PoolOptions).
  void ArchiveIfDue(storage::Store& store, const std::string& worker);
  void RunJob(storage::Store& store, const std::string& worker, storage::Job job);
  bool Idle(storage::Store& store);
  void StopInternal(bool idle);
  void Release(storage::Store& store, Held& held);
  void Fail(storage::Store& store, const storage::Job& job, const std::string& error,
            bool permanent);

  PoolOptions options_;
  HandlerRegistry handlers_;
  std::vector<std::string> kinds_;

  std::atomic<bool> started_{false};
  std::atomic<bool> stopping_{false};  // no more claims
  std::atomic<bool> cancel_{false};    // grace is over: handlers are cancelled
  std::atomic<bool> stopped_idle_{false};
  std::atomic<double> last_archive_s_{0};  // steady seconds of the last ArchiveJobs
  std::chrono::steady_clock::time_point grace_deadline_{};
  bool graceful_ = false;  // a Stop (with a deadline), not an idle stop

  std::vector<std::unique_ptr<storage::Store>> stores_;  // one per worker thread, + heartbeat
  std::vector<std::thread> threads_;

  mutable std::mutex mu_;
  std::mutex wait_mu_;          // serializes Wait()
  std::condition_variable cv_;  // wakes the heartbeat on Stop (idle workers: InterruptWaitForJobs)
  std::map<std::int64_t, std::shared_ptr<Held>> held_;  // by job id
  int live_workers_ = 0;                                // worker threads not yet ended

  std::atomic<std::int64_t> claimed_{0}, completed_{0}, failed_{0}, dead_{0}, released_{0},
      lost_{0}, errors_{0};
};

}  // namespace erz::worker
