// queue_bench: the job queue and the worker pipeline on SQLite and on PostgreSQL, with 1, 2 and
// 4 worker processes (issue 16 item 1's measurements). scripts/bench queue runs it.
//
//   queue_bench --worker BIN/worker [--workers 1,2,4] [--backends sqlite,postgresql]
//               [--claim-jobs 2000] [--sleep-jobs 500] [--episodes 8] [--episode-s 120]
//               [--wake-samples 5] [--poll-s 1] [--pg-synchronous-commit on|off]
//
// For each backend and worker count, on a fresh store each time:
//   claims/s      N zero-work jobs, claimed and completed (ClaimJob + CompleteJob, nothing
//                 else) by K forked processes with a Store each: the queue's own ceiling.
//   sleep jobs/s  N "sleep" jobs of 0 s through K `worker` processes (--concurrency 1
//                 --exit-when-idle): the queue plus the worker's own overhead, process start
//                 and store opening included.
//   pipeline      E synthetic episodes (a rover driving loops: control 10 Hz, GPS 1 Hz,
//                 accelerometer 50 Hz, gyro and compass 10 Hz, front frames 3 Hz) through
//                 filter -> smooth -> labels by K `worker` processes: stage jobs/s and
//                 episodes/s, the real smallest pipeline jobs.
//   ingest rows/s while those episodes are stored, by this one process, each episode's rows in
//                 one transaction as ingest and the importer write them (the store's side of
//                 ingest; not the DDS path, which ingest_bench measures). The worker count
//                 does not apply: it is the same measurement again on a fresh store.
// and per backend once: wake-up, the time from an enqueue to its job being done by one idle
// `worker` polling every --poll-s (the median of --wake-samples): PostgreSQL wakes on NOTIFY,
// SQLite finds it at its next poll.
//
// PostgreSQL is a private server (storage's test server, initdb in a temporary folder, a Unix
// socket) with fsync and full_page_writes turned back on, and synchronous_commit as
// --pg-synchronous-commit says: "on" (PostgreSQL's default, what a deployment gets: every commit
// flushed before it returns) or "off" (commits flushed within a fraction of a second, a machine
// crash may lose the last ones, never corrupts: what SQLite's synchronous=NORMAL in WAL mode
// gives the store's job commits). Every count is checked (all jobs done, none dead): a run that
// loses or fails a job prints an error and exits 1 instead of a figure.
#include <fcntl.h>
#include <spawn.h>
#include <sys/wait.h>
#include <unistd.h>

#include <CLI/CLI.hpp>
#include <algorithm>
#include <chrono>
#include <cmath>
#include <csignal>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <numbers>
#include <sstream>
#include <stdexcept>
#include <string>
#include <thread>
#include <vector>

#include "pg_test_server.h"
#include "pipeline/stages.h"
#include "storage/store.h"

extern char** environ;

namespace {

namespace fs = std::filesystem;
using erz::storage::StoreLocation;
using Clock = std::chrono::steady_clock;

double SecondsSince(Clock::time_point t0) {
  return std::chrono::duration<double>(Clock::now() - t0).count();
}

std::vector<int> ParseInts(const std::string& s) {
  std::vector<int> out;
  std::stringstream in(s);
  for (std::string item; std::getline(in, item, ',');) out.push_back(std::stoi(item));
  return out;
}

std::vector<std::string> Split(const std::string& s) {
  std::vector<std::string> out;
  std::stringstream in(s);
  for (std::string item; std::getline(in, item, ',');) out.push_back(item);
  return out;
}

// A fresh store for one measurement, and the flags that name it to `worker`.
struct Place {
  StoreLocation location;
  std::vector<std::string> flags;
};

class Places {
 public:
  explicit Places(fs::path root) : root_(std::move(root)) {}
  Place Fresh(const std::string& backend) {
    const fs::path dir = root_ / ("run" + std::to_string(++n_));
    fs::create_directories(dir);
    if (backend == "sqlite") return {{.store = dir.string()}, {"--data", dir.string()}};
    const std::string uri = erz::storage::testing::PgTestServer::Get().NewSchemaUri();
    return {
        {.store = uri, .blobs = dir / "blobs"},
        {"--data", (dir / "worker").string(), "--store", uri, "--blobs", (dir / "blobs").string()}};
  }

 private:
  fs::path root_;
  int n_ = 0;
};

// Starts `argv` with stdout/stderr to `log`; returns its pid.
pid_t Spawn(const std::vector<std::string>& argv, const fs::path& log) {
  std::vector<char*> args;
  for (const std::string& a : argv) args.push_back(const_cast<char*>(a.c_str()));
  args.push_back(nullptr);
  posix_spawn_file_actions_t fa;
  posix_spawn_file_actions_init(&fa);
  posix_spawn_file_actions_addopen(&fa, 1, log.c_str(), O_WRONLY | O_CREAT | O_APPEND, 0644);
  posix_spawn_file_actions_adddup2(&fa, 1, 2);
  pid_t pid = 0;
  const int rc = posix_spawn(&pid, args[0], &fa, nullptr, args.data(), environ);
  posix_spawn_file_actions_destroy(&fa);
  if (rc != 0) throw std::runtime_error("cannot start " + argv[0] + ": " + std::strerror(rc));
  return pid;
}

void WaitOk(pid_t pid, const std::string& what, const fs::path& log) {
  int status = 0;
  if (::waitpid(pid, &status, 0) != pid || !WIFEXITED(status) || WEXITSTATUS(status) != 0) {
    throw std::runtime_error(what + " failed (status " + std::to_string(status) + "); see " +
                             log.string());
  }
}

void EnqueueMany(erz::storage::Store& store, const std::string& kind, int n,
                 const nlohmann::json& payload) {
  store.WithTransaction([&] {
    for (int i = 0; i < n; ++i) store.EnqueueJob({.kind = kind, .payload = payload});
  });
}

void RequireAllDone(erz::storage::Store& store, std::int64_t expected, const std::string& what) {
  const erz::storage::JobCounts c = store.CountJobs();
  if (c.done != expected || c.queued + c.running + c.failed + c.dead != 0) {
    throw std::runtime_error(what + ": expected " + std::to_string(expected) + " jobs done, got " +
                             std::to_string(c.done) + " done, " + std::to_string(c.queued) +
                             " queued, " + std::to_string(c.running) + " running, " +
                             std::to_string(c.failed) + " failed, " + std::to_string(c.dead) +
                             " dead");
  }
}

// N zero-work jobs claimed and completed by K forked processes; claims per second.
double MeasureClaims(const Place& place, int workers, int jobs) {
  {
    auto store = erz::storage::OpenStore(place.location);
    EnqueueMany(*store, "noop", jobs, nlohmann::json::object());
  }
  int ready[2], go[2], done[2];
  if (::pipe(ready) != 0 || ::pipe(go) != 0 || ::pipe(done) != 0) {
    throw std::runtime_error("pipe failed");
  }
  std::vector<pid_t> pids;
  for (int k = 0; k < workers; ++k) {
    const pid_t pid = ::fork();
    if (pid < 0) throw std::runtime_error("fork failed");
    if (pid == 0) {
      // The child: never returns, never runs the parent's exit handlers (_exit).
      std::int64_t n = -1;
      try {
        auto store = erz::storage::OpenStore(place.location);
        char byte = 1;
        (void)!::write(ready[1], &byte, 1);
        (void)!::read(go[0], &byte, 1);
        n = 0;
        const erz::storage::ClaimRequest req{
            .worker = "bench/" + std::to_string(k), .kinds = {"noop"}, .lease_s = 60};
        while (auto job = store->ClaimJob(req)) {
          store->CompleteJob({job->id, job->lease_token}, nlohmann::json::object());
          ++n;
        }
      } catch (const std::exception& e) {
        std::fprintf(stderr, "queue_bench: claimer %d: %s\n", k, e.what());
        n = -1;
      }
      (void)!::write(done[1], &n, sizeof n);
      ::_exit(n < 0 ? 1 : 0);
    }
    pids.push_back(pid);
  }
  for (int k = 0; k < workers; ++k) {
    char byte = 0;
    if (::read(ready[0], &byte, 1) != 1) throw std::runtime_error("a claimer did not start");
  }
  const auto t0 = Clock::now();
  const std::string bytes(static_cast<std::size_t>(workers), 'g');
  (void)!::write(go[1], bytes.data(), bytes.size());
  std::int64_t total = 0;
  bool ok = true;
  for (int k = 0; k < workers; ++k) {
    std::int64_t n = -1;
    if (::read(done[0], &n, sizeof n) != sizeof n || n < 0) ok = false;
    total += std::max<std::int64_t>(n, 0);
  }
  const double s = SecondsSince(t0);
  for (pid_t pid : pids) ::waitpid(pid, nullptr, 0);
  for (int fd : {ready[0], ready[1], go[0], go[1], done[0], done[1]}) ::close(fd);
  if (!ok || total != jobs) {
    throw std::runtime_error("claims: " + std::to_string(total) + " of " + std::to_string(jobs) +
                             " jobs claimed");
  }
  auto store = erz::storage::OpenStore(place.location);
  RequireAllDone(*store, jobs, "claims");
  return jobs / s;
}

// Runs K `worker` processes until the queue is idle; the seconds it took.
double RunWorkers(const std::string& worker_bin, const Place& place, int workers,
                  const std::vector<std::string>& extra, const fs::path& log) {
  std::vector<pid_t> pids;
  const auto t0 = Clock::now();
  for (int k = 0; k < workers; ++k) {
    std::vector<std::string> argv = {worker_bin};
    argv.insert(argv.end(), place.flags.begin(), place.flags.end());
    for (const char* a :
         {"--concurrency", "1", "--exit-when-idle", "--poll-s", "0.05", "--log-level", "warn"}) {
      argv.emplace_back(a);
    }
    argv.emplace_back("--name");
    argv.emplace_back("bench-" + std::to_string(k));
    argv.insert(argv.end(), extra.begin(), extra.end());
    pids.push_back(Spawn(argv, log));
  }
  for (pid_t pid : pids) WaitOk(pid, "worker", log);
  return SecondsSince(t0);
}

// A rover driving loops of 20 m radius at 1 m/s near San Francisco for `seconds`, stored as
// ingest stores an episode (its rows in one transaction) and scheduled; returns the rows written.
std::int64_t AddEpisode(erz::storage::Store& store, const std::string& id, double seconds,
                        const std::string& blob) {
  const double t0 = 1.75e9;
  erz::storage::Episode e;
  e.id = id;
  e.robot_id = "bench-rover";
  e.source = "sim";
  e.status = "complete";
  e.started_unix_s = t0;
  e.ended_unix_s = t0 + seconds;
  e.duration_s = seconds;
  const double r = 20, v = 1, w = v / r;
  const double lat0 = 37.77, lon0 = -122.41, m_per_deg = 111320.0;
  std::vector<erz::storage::ControlSample> control;
  std::vector<erz::storage::GpsSample> gps;
  std::vector<erz::storage::ImuSample> imu;
  std::vector<erz::storage::Frame> frames;
  for (int i = 0; i * 0.1 <= seconds; ++i) {
    control.push_back({.t_unix_s = t0 + i * 0.1, .linear = 0.5, .angular = 0.2});
  }
  for (int i = 0; i <= seconds; ++i) {
    const double a = w * i;
    const double x = r * std::sin(a), y = r * (1 - std::cos(a));
    const double noise = 1.5 * std::sin(7.3 * i);  // deterministic "GPS noise", metres
    gps.push_back(
        {.t_unix_s = t0 + i,
         .lat_deg = lat0 + (y + noise) / m_per_deg,
         .lon_deg = lon0 + (x - noise) / (m_per_deg * std::cos(lat0 * std::numbers::pi / 180)),
         .signal = 4});
  }
  for (int i = 0; i * 0.02 <= seconds; ++i) {
    imu.push_back({.t_unix_s = t0 + i * 0.02, .kind = "accel", .x = 0, .y = v * w / 9.81, .z = 1});
    if (i % 5 == 0) {
      const double t = i * 0.02;
      imu.push_back(
          {.t_unix_s = t0 + t, .kind = "gyro", .x = 0, .y = 0, .z = w * 180 / std::numbers::pi});
      // Clockwise from north; the heading starts east (90) and turns counter-clockwise.
      const double heading = std::fmod(90 - w * t * 180 / std::numbers::pi + 720, 360);
      imu.push_back({.t_unix_s = t0 + t,
                     .kind = "compass",
                     .x = heading,
                     .y = std::nan(""),
                     .z = std::nan("")});
    }
  }
  for (int i = 0; i / 3.0 <= seconds; ++i) {
    frames.push_back({.camera = "front",
                      .seq = i,
                      .t_unix_s = t0 + i / 3.0,
                      .blob_sha256 = blob,
                      .media = "jpeg",
                      .index_in_blob = 0,
                      .width = 160,
                      .height = 120});
  }
  e.n_samples = static_cast<std::int64_t>(control.size());
  e.n_frames = static_cast<std::int64_t>(frames.size());
  store.WithTransaction([&] {
    store.CreateEpisode(e);
    store.AppendControl(id, control);
    store.AppendGps(id, gps);
    store.AppendImu(id, imu);
    store.AppendFrames(id, frames);
  });
  erz::pipeline::ScheduleEpisode(store, id);
  return static_cast<std::int64_t>(control.size() + gps.size() + imu.size() + frames.size());
}

// The enqueue-to-done time of a 0 s job for one idle `worker` polling every poll_s; the median
// of `samples`.
double MeasureWake(const std::string& worker_bin, const Place& place, double poll_s, int samples,
                   const fs::path& log) {
  auto store = erz::storage::OpenStore(place.location);
  std::vector<std::string> argv = {worker_bin};
  argv.insert(argv.end(), place.flags.begin(), place.flags.end());
  for (const char* a : {"--concurrency", "1", "--no-schedule", "--kinds", "sleep", "--log-level",
                        "warn", "--name", "bench-wake"}) {
    argv.emplace_back(a);
  }
  argv.emplace_back("--poll-s");
  argv.emplace_back(std::to_string(poll_s));
  const pid_t pid = Spawn(argv, log);
  std::vector<double> took;
  std::string error;
  try {
    // Started and idle: its first job done shows it is claiming.
    const auto first = store->EnqueueJob({.kind = "sleep", .payload = {{"seconds", 0}}}).id;
    const auto start_deadline = Clock::now() + std::chrono::seconds(60);
    while (store->GetJob(first)->state != "done") {
      if (Clock::now() > start_deadline) throw std::runtime_error("the worker did not start");
      std::this_thread::sleep_for(std::chrono::milliseconds(5));
    }
    for (int i = 0; i < samples; ++i) {
      // Somewhere inside its poll interval, not in step with it.
      std::this_thread::sleep_for(std::chrono::duration<double>(poll_s * (0.3 + 0.15 * i)));
      const auto t0 = Clock::now();
      const auto id = store->EnqueueJob({.kind = "sleep", .payload = {{"seconds", 0}}}).id;
      while (store->GetJob(id)->state != "done") {
        if (SecondsSince(t0) > 10 * poll_s + 30) throw std::runtime_error("a job was not run");
        std::this_thread::sleep_for(std::chrono::milliseconds(1));
      }
      took.push_back(SecondsSince(t0));
    }
  } catch (const std::exception& e) {
    error = e.what();
  }
  ::kill(pid, SIGTERM);
  WaitOk(pid, "worker (wake)", log);
  if (!error.empty()) throw std::runtime_error("wake-up: " + error);
  std::sort(took.begin(), took.end());
  return took[took.size() / 2];
}

}  // namespace

int main(int argc, char** argv) {
  CLI::App app{"queue_bench: job claims, worker and pipeline throughput on SQLite and PostgreSQL"};
  std::string worker_bin, workers_arg = "1,2,4", backends_arg = "sqlite,postgresql";
  int claim_jobs = 2000, sleep_jobs = 500, episodes = 8, wake_samples = 5;
  double episode_s = 120, poll_s = 1;
  std::string sync_commit = "on";
  app.add_option("--worker", worker_bin, "the worker binary")->required()->check(CLI::ExistingFile);
  app.add_option("--workers", workers_arg, "worker process counts, comma-separated");
  app.add_option("--backends", backends_arg, "sqlite, postgresql or both");
  app.add_option("--claim-jobs", claim_jobs, "zero-work jobs per claims run")
      ->check(CLI::Range(1, 1000000));
  app.add_option("--sleep-jobs", sleep_jobs, "0 s sleep jobs per worker run")
      ->check(CLI::Range(0, 1000000));
  app.add_option("--episodes", episodes, "synthetic episodes per pipeline run")
      ->check(CLI::Range(0, 1000));
  app.add_option("--episode-s", episode_s, "length of each episode, seconds")
      ->check(CLI::Range(10.0, 3600.0));
  app.add_option("--wake-samples", wake_samples, "enqueue-to-done samples (0: skip)")
      ->check(CLI::Range(0, 100));
  app.add_option("--poll-s", poll_s, "the idle worker's poll interval for the wake-up")
      ->check(CLI::Range(0.05, 60.0));
  app.add_option("--pg-synchronous-commit", sync_commit, "PostgreSQL's synchronous_commit")
      ->check(CLI::IsMember({"on", "off"}));
  CLI11_PARSE(app, argc, argv);

  std::string tmpl = (fs::temp_directory_path() / "erz_queue_bench_XXXXXX").string();
  if (!::mkdtemp(tmpl.data())) {
    std::fprintf(stderr, "queue_bench: mkdtemp failed\n");
    return 1;
  }
  const fs::path root = tmpl;
  const fs::path log = root / "workers.log";
  int rc = 0;
  try {
    worker_bin = fs::absolute(worker_bin).string();
    const std::vector<int> counts = ParseInts(workers_arg);
    const std::vector<std::string> backends = Split(backends_arg);
    for (const std::string& b : backends) {
      if (b != "sqlite" && b != "postgresql") throw std::invalid_argument("unknown backend " + b);
    }
    if (std::find(backends.begin(), backends.end(), "postgresql") != backends.end()) {
      // Durable commits (the test server turns them off).
      erz::storage::testing::PgTestServer::Get().MakeDurable(sync_commit);
    }
    Places places(root);
    std::printf(
        "%d zero-work claims, %d sleep(0) jobs, %d episodes x %.0f s (3 stage jobs each) per run; "
        "%u cores; PostgreSQL fsync on, synchronous_commit %s\n",
        claim_jobs, sleep_jobs, episodes, episode_s, std::thread::hardware_concurrency(),
        sync_commit.c_str());
    std::printf("%-11s %7s %10s %13s %15s %11s %14s\n", "backend", "workers", "claims/s",
                "sleep jobs/s", "stage jobs/s", "episodes/s", "ingest rows/s");
    std::vector<std::pair<std::string, double>> wakes;
    for (const std::string& backend : backends) {
      for (int k : counts) {
        const double claims = MeasureClaims(places.Fresh(backend), k, claim_jobs);
        double sleeps = std::nan("");
        if (sleep_jobs > 0) {
          const Place p = places.Fresh(backend);
          {
            auto store = erz::storage::OpenStore(p.location);
            EnqueueMany(*store, "sleep", sleep_jobs, {{"seconds", 0}});
          }
          const double s = RunWorkers(worker_bin, p, k, {"--no-schedule", "--kinds", "sleep"}, log);
          RequireAllDone(*erz::storage::OpenStore(p.location), sleep_jobs, "sleep jobs");
          sleeps = sleep_jobs / s;
        }
        double stage_rate = std::nan(""), episode_rate = std::nan(""), row_rate = std::nan("");
        if (episodes > 0) {
          const Place p = places.Fresh(backend);
          {
            auto store = erz::storage::OpenStore(p.location);
            store->UpsertRobot({.id = "bench-rover"});
            const std::string blob = store->blobs().Put(std::string_view("\xff\xd8 not a jpeg"));
            std::int64_t rows = 0;
            const auto t0 = Clock::now();
            for (int i = 0; i < episodes; ++i) {
              rows += AddEpisode(*store, "bench_" + std::to_string(i), episode_s, blob);
            }
            row_rate = static_cast<double>(rows) / SecondsSince(t0);
          }
          const double s = RunWorkers(worker_bin, p, k, {"--no-schedule"}, log);
          RequireAllDone(*erz::storage::OpenStore(p.location), 3 * episodes, "pipeline");
          stage_rate = 3 * episodes / s;
          episode_rate = episodes / s;
        }
        std::printf("%-11s %7d %10.0f %13.1f %15.2f %11.2f %14.0f\n", backend.c_str(), k, claims,
                    sleeps, stage_rate, episode_rate, row_rate);
        std::fflush(stdout);
      }
      if (wake_samples > 0) {
        wakes.emplace_back(
            backend, MeasureWake(worker_bin, places.Fresh(backend), poll_s, wake_samples, log));
      }
    }
    for (const auto& [backend, s] : wakes) {
      std::printf(
          "wake-up, %s: enqueue -> done by an idle worker polling every %.2g s: median %.1f ms\n",
          backend.c_str(), poll_s, s * 1000);
    }
  } catch (const std::exception& e) {
    std::fprintf(stderr, "queue_bench: %s (worker logs: %s)\n", e.what(), log.string().c_str());
    rc = 1;
  }
  if (backends_arg.find("postgresql") != std::string::npos) {
    erz::storage::testing::PgTestServer::Get().Stop();
  }
  if (rc == 0) fs::remove_all(root);
  return rc;
}
