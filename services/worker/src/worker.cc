// The worker pool (worker.h): claiming, leases and heartbeats, failure handling, shutdown.
#include "worker/worker.h"

#include <spdlog/spdlog.h>
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <set>

#include "common/clock.h"

namespace erz::worker {

namespace {

using Clock = std::chrono::steady_clock;

std::string DefaultName() {
  char host[256] = {};
  if (::gethostname(host, sizeof host - 1) != 0) host[0] = '\0';
  return std::string(host[0] ? host : "worker") + ":" + std::to_string(::getpid());
}

Clock::duration Seconds(double s) {
  s = std::clamp(s, 0.0, 86400.0 * 365);  // options are validated; this keeps the cast defined
  return std::chrono::duration_cast<Clock::duration>(std::chrono::duration<double>(s));
}

double MsSince(Clock::time_point t0) {
  return std::chrono::duration<double, std::milli>(Clock::now() - t0).count();
}

}  // namespace

void JobContext::ThrowIfCancelled() const {
  if (lease_lost()) throw JobCancelled("job " + std::to_string(job_.id) + ": lease lost");
  if (cancel_.load()) throw JobCancelled("job " + std::to_string(job_.id) + ": worker stopping");
}

bool JobContext::SleepFor(double seconds) const {
  const auto end = Clock::now() + Seconds(std::max(0.0, seconds));
  while (!cancelled()) {
    const auto now = Clock::now();
    if (now >= end) return true;
    std::this_thread::sleep_for(
        std::min<Clock::duration>(end - now, std::chrono::milliseconds(20)));
  }
  return false;
}

// A job a worker thread holds. The heartbeat thread renews its lease, flags a lost lease, and
// releases it when the grace runs out; `released` makes sure only one of the two threads does.
struct WorkerPool::Held {
  storage::Job job;
  storage::JobLease lease;
  std::atomic<bool> lost{false};
  std::atomic<bool> released{false};
  std::atomic<bool> finished{false};
};

WorkerPool::WorkerPool(PoolOptions options, HandlerRegistry handlers)
    : options_(std::move(options)), handlers_(std::move(handlers)) {
  if (options_.data_dir.empty()) throw std::invalid_argument("worker: data_dir must be set");
  if (options_.concurrency < 1) {
    throw std::invalid_argument("worker: concurrency must be at least 1, got " +
                                std::to_string(options_.concurrency));
  }
  if (!std::isfinite(options_.lease_s) || options_.lease_s <= 0) {
    throw std::invalid_argument("worker: lease_s must be positive");
  }
  if (!std::isfinite(options_.poll_s) || options_.poll_s <= 0) {
    throw std::invalid_argument("worker: poll_s must be positive");
  }
  if (!std::isfinite(options_.archive_after_s) || options_.archive_after_s < 0 ||
      !std::isfinite(options_.archive_every_s) || options_.archive_every_s <= 0) {
    throw std::invalid_argument("worker: archive_after_s must be >= 0, archive_every_s > 0");
  }
  if (!std::isfinite(options_.grace_s) || options_.grace_s < 0) {
    throw std::invalid_argument("worker: grace_s must be >= 0");
  }
  if (!std::isfinite(options_.heartbeat_s) || options_.heartbeat_s < 0) {
    throw std::invalid_argument("worker: heartbeat_s must be >= 0");
  }
  if (options_.heartbeat_s == 0) options_.heartbeat_s = options_.lease_s / 3;
  if (options_.name.empty()) options_.name = DefaultName();
  for (auto it = handlers_.begin(); it != handlers_.end();) {
    it = it->second.run ? std::next(it) : handlers_.erase(it);
  }
  if (options_.kinds.empty()) {
    for (const auto& [kind, h] : handlers_) kinds_.push_back(kind);
  } else {
    std::set<std::string> seen;
    for (const std::string& k : options_.kinds) {
      if (handlers_.count(k) == 0) {
        std::string known;
        for (const auto& [kind, h] : handlers_) known += (known.empty() ? "" : ", ") + kind;
        throw std::invalid_argument("worker: no handler for job kind '" + k +
                                    "' (known kinds: " + known + ")");
      }
      if (seen.insert(k).second) kinds_.push_back(k);
    }
  }
  if (kinds_.empty()) throw std::invalid_argument("worker: no job handlers");
}

WorkerPool::~WorkerPool() {
  Stop();
  Wait();
}

void WorkerPool::Start() {
  if (started_.exchange(true)) throw std::logic_error("WorkerPool::Start called twice");
  // All stores first: a directory that cannot be opened fails here, before any thread runs.
  for (int i = 0; i <= options_.concurrency; ++i) {
    stores_.push_back(options_.store_location.store.empty()
                          ? storage::OpenStore(options_.data_dir, options_.store_options)
                          : storage::OpenStore(options_.store_location, options_.store_options));
  }
  std::string kinds;
  for (const std::string& k : kinds_) kinds += (kinds.empty() ? "" : ",") + k;
  spdlog::info("worker {}: {} thread(s), kinds {}, lease {} s", options_.name, options_.concurrency,
               kinds, options_.lease_s);
  {
    std::lock_guard lk(mu_);
    live_workers_ = options_.concurrency;
  }
  for (int i = 0; i < options_.concurrency; ++i) {
    threads_.emplace_back([this, i] { WorkerLoop(i, *stores_[i]); });
  }
  threads_.emplace_back([this] { HeartbeatLoop(*stores_.back()); });
}

void WorkerPool::Stop() { StopInternal(false); }

void WorkerPool::StopInternal(bool idle) {
  {
    std::lock_guard lk(mu_);
    if (!idle && !graceful_) {
      graceful_ = true;
      grace_deadline_ = Clock::now() + Seconds(options_.grace_s);
    }
    if (idle && !stopping_) stopped_idle_ = true;
    stopping_ = true;
  }
  cv_.notify_all();
  // Idle workers wait in their stores (stores_ is filled before any thread starts).
  for (const auto& store : stores_) store->InterruptWaitForJobs();
}

void WorkerPool::Wait() {
  std::lock_guard lk(wait_mu_);
  for (std::thread& t : threads_) {
    if (t.joinable()) t.join();
  }
}

PoolStats WorkerPool::stats() const {
  return {claimed_.load(),  completed_.load(), failed_.load(), dead_.load(),
          released_.load(), lost_.load(),      errors_.load()};
}

bool WorkerPool::Idle(storage::Store& store) {
  // One transaction, so a job finishing meanwhile (its "done" and its follow-up job commit
  // together) is seen either before or after, never half.
  bool idle = true;
  store.WithTransaction([&] {
    for (const std::string& kind : kinds_) {
      for (const char* state : {"running", "queued", "failed"}) {
        if (!store.ListJobs({.state = state, .kind = kind, .limit = 1}).empty()) {
          idle = false;
          return;
        }
      }
    }
  });
  return idle;
}

void WorkerPool::WorkerLoop(int index, storage::Store& store) {
  const std::string worker = options_.name + "/" + std::to_string(index);
  const storage::ClaimRequest request{
      .worker = worker, .kinds = kinds_, .lease_s = options_.lease_s};
  while (!stopping_) {
    std::optional<storage::Job> job;
    try {
      job = store.ClaimJob(request);
    } catch (const std::exception& e) {
      ++errors_;
      spdlog::warn("{}: claiming failed: {}", worker, e.what());
    }
    if (job) {
      ++claimed_;
      RunJob(store, worker, *std::move(job));
      continue;
    }
    if (options_.exit_when_idle) {
      try {
        if (Idle(store)) {
          spdlog::info("{}: no job left to do", worker);
          StopInternal(true);
          break;
        }
      } catch (const std::exception& e) {
        ++errors_;
        spdlog::warn("{}: checking for work failed: {}", worker, e.what());
      }
    }
    if (stopping_) break;
    ArchiveIfDue(store, worker);
    try {
      // Returns early on a notification (PostgreSQL) or a Stop; poll_s bounds the rest.
      store.WaitForJobs(kinds_, options_.poll_s);
    } catch (const std::exception& e) {
      ++errors_;
      spdlog::warn("{}: waiting for work failed: {}", worker, e.what());
      std::unique_lock lk(mu_);
      cv_.wait_for(lk, Seconds(options_.poll_s), [this] { return stopping_.load(); });
    }
  }
  {
    std::lock_guard lk(mu_);
    --live_workers_;
  }
  cv_.notify_all();
}

void WorkerPool::ArchiveIfDue(storage::Store& store, const std::string& worker) {
  if (options_.archive_after_s == 0) return;
  const double now = std::chrono::duration<double>(Clock::now().time_since_epoch()).count();
  double last = last_archive_s_.load();
  // One thread of the pool wins the turn; the others go on waiting for work.
  if ((last != 0 && now - last < options_.archive_every_s) ||
      !last_archive_s_.compare_exchange_strong(last, now)) {
    return;
  }
  const auto& clock = options_.store_options.clock;
  const double store_now = clock ? clock() : erz::NowUnixS();
  try {
    const std::int64_t n = store.ArchiveJobs(store_now - options_.archive_after_s, 10000);
    if (n > 0) spdlog::info("{}: archived {} done jobs", worker, n);
  } catch (const std::exception& e) {
    ++errors_;
    spdlog::warn("{}: archiving done jobs failed: {}", worker, e.what());
  }
}

void WorkerPool::RunJob(storage::Store& store, const std::string& worker, storage::Job job) {
  auto held = std::make_shared<Held>();
  held->job = job;
  held->lease = {job.id, job.lease_token};
  {
    std::lock_guard lk(mu_);
    held_[job.id] = held;
  }
  const std::string what = "job " + std::to_string(job.id) + " (" + job.kind + ")";
  spdlog::info("{}: claimed {}, attempt {}/{}", worker, what, job.attempts, job.max_attempts);
  const auto t0 = Clock::now();
  const JobHandler& handler = handlers_.at(job.kind);
  const char* finished_as = "failed";
  try {
    JobContext ctx(store, held->job, held->lost, cancel_, options_.data_dir);
    JobOutcome outcome = handler.run(ctx);
    store.CompleteJob(held->lease, outcome.result, outcome.commit);
    finished_as = "done";
    ++completed_;
    spdlog::info("{}: {} done in {:.0f} ms", worker, what, MsSince(t0));
  } catch (const storage::LeaseLostError&) {
    finished_as = held->released ? "released" : "lost";
    if (held->released) {
      spdlog::info("{}: {} finished after it was released at shutdown; result dropped", worker,
                   what);
    } else {
      ++lost_;
      spdlog::warn("{}: {} lost its lease after {:.0f} ms; result refused", worker, what,
                   MsSince(t0));
    }
  } catch (const JobCancelled& e) {
    if (held->lost || cancel_) finished_as = held->lost ? "lost" : "released";
    if (held->lost) {
      ++lost_;
      spdlog::warn("{}: {} gave up: lease lost", worker, what);
    } else if (cancel_) {
      Release(store, *held);
    } else {
      Fail(store, held->job, e.what(), false);
    }
  } catch (const PermanentJobError& e) {
    Fail(store, held->job, e.what(), true);
  } catch (const std::invalid_argument& e) {
    Fail(store, held->job, e.what(), true);
  } catch (const storage::NotFoundError& e) {
    Fail(store, held->job, e.what(), true);
  } catch (const std::exception& e) {
    Fail(store, held->job, e.what(), false);
  } catch (...) {
    Fail(store, held->job, "unknown exception", false);
  }
  held->finished = true;
  if (options_.on_finished) {
    options_.on_finished(job.kind, finished_as, MsSince(t0) / 1000.0);
  }
  std::lock_guard lk(mu_);
  // Only our own entry: after a lost lease another thread of this pool may hold the job now.
  if (auto it = held_.find(job.id); it != held_.end() && it->second == held) held_.erase(it);
}

void WorkerPool::Fail(storage::Store& store, const storage::Job& job, const std::string& error,
                      bool permanent) {
  const std::string what = "job " + std::to_string(job.id) + " (" + job.kind + ")";
  std::optional<storage::Job> now;
  try {
    now = store.FailJob({job.id, job.lease_token}, error, permanent);
  } catch (const std::exception& e) {
    // The lease runs out and the job is claimed again: the failure is only not recorded.
    ++errors_;
    spdlog::error("{} failed ({}), and recording that failed too: {}", what, error, e.what());
    return;
  }
  if (!now) {
    ++lost_;
    spdlog::warn("{} failed after its lease was lost: {}", what, error);
    return;
  }
  if (now->state == "dead") {
    ++dead_;
    spdlog::error("{} failed{}, dead after {} attempt(s): {}", what,
                  permanent ? " permanently" : "", now->attempts, error);
  } else {
    ++failed_;
    spdlog::warn("{} failed (attempt {}/{}), to be retried: {}", what, now->attempts,
                 now->max_attempts, error);
  }
  const JobHandler& handler = handlers_.at(job.kind);
  if (!handler.on_unfinished) return;
  try {
    handler.on_unfinished(store, *now);
  } catch (const std::exception& e) {
    spdlog::warn("{}: after the failure: {}", what, e.what());
  }
}

void WorkerPool::Release(storage::Store& store, Held& held) {
  if (held.released.exchange(true)) return;
  const std::string what = "job " + std::to_string(held.job.id) + " (" + held.job.kind + ")";
  bool ok = false;
  try {
    ok = store.ReleaseJob(held.lease);
  } catch (const std::exception& e) {
    ++errors_;
    spdlog::error("releasing {} failed: {}", what, e.what());
    return;
  }
  if (!ok) {
    if (!held.finished) {
      ++lost_;
      spdlog::warn("{} could not be released: its lease was lost", what);
    }
    return;
  }
  ++released_;
  spdlog::info("{} released (still running at shutdown)", what);
  const JobHandler& handler = handlers_.at(held.job.kind);
  if (!handler.on_unfinished) return;
  try {
    if (std::optional<storage::Job> now = store.GetJob(held.job.id)) {
      handler.on_unfinished(store, *now);
    }
  } catch (const std::exception& e) {
    spdlog::warn("{}: after the release: {}", what, e.what());
  }
}

void WorkerPool::HeartbeatLoop(storage::Store& store) {
  auto next_beat = Clock::now() + Seconds(options_.heartbeat_s);
  while (true) {
    std::vector<std::shared_ptr<Held>> to_beat, to_release;
    {
      std::unique_lock lk(mu_);
      if (live_workers_ == 0) break;
      auto wake = next_beat;
      if (graceful_ && !cancel_) wake = std::min(wake, grace_deadline_);
      cv_.wait_until(lk, wake);
      if (live_workers_ == 0) break;
      const auto now = Clock::now();
      if (graceful_ && !cancel_ && now >= grace_deadline_) {
        cancel_ = true;
        for (const auto& [id, h] : held_) to_release.push_back(h);
        if (!to_release.empty()) {
          spdlog::info("grace of {} s over: cancelling {} running job(s)", options_.grace_s,
                       to_release.size());
        }
      }
      if (now >= next_beat) {
        if (options_.heartbeat) {
          for (const auto& [id, h] : held_) to_beat.push_back(h);
        }
        next_beat = now + Seconds(options_.heartbeat_s);
      }
    }
    for (const auto& h : to_release) Release(store, *h);
    for (const auto& h : to_beat) {
      if (h->released || h->finished || h->lost) continue;
      try {
        if (!store.HeartbeatJob(h->lease, options_.lease_s) && !h->finished) {
          h->lost = true;
          spdlog::warn("job {} ({}): lease lost; its result will be refused", h->job.id,
                       h->job.kind);
        }
      } catch (const std::exception& e) {
        ++errors_;
        spdlog::warn("job {}: heartbeat failed: {}", h->job.id, e.what());
      }
    }
  }
}

}  // namespace erz::worker
