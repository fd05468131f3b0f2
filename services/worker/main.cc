// worker: runs the jobs of the store's queue (pipeline stages now) with a pool of threads.
//
//   worker --data DIR [--concurrency K] [--lease-s S] [--poll-s S] [--kinds filter,smooth]
//          [--exit-when-idle] [--no-schedule] [--grace-s S] [--name NAME] [--log-level L]
//          [--log-format text|json] [--metrics-port P [--metrics-address A]]
//
// At startup it schedules every complete episode's pipeline (pipeline::ScheduleEpisode; jobs
// that exist already are left alone) unless --no-schedule. SIGINT/SIGTERM: stop claiming, let
// the running jobs finish for --grace-s, then give back (release) what is still held, and exit
// 0. A kill -9 loses nothing either: the jobs it held are claimed again when their leases run
// out. Exit status: 0 ok, 1 the store could not be opened or used, 2 a bad command line.
#include <atomic>
#include <cstdlib>
#include <filesystem>
#include <iostream>
#include <map>
#include <mutex>
#include <sstream>
#include <string>
#include <thread>
#include <vector>

#include "common/config.h"
#include "common/log.h"
#include "common/metrics.h"
#include "common/signals.h"
#include "common/systemd_notify.h"
#include "pipeline/stages.h"
#include "storage/store.h"
#include "worker/worker.h"

namespace {

std::vector<std::string> SplitCommas(const std::string& s) {
  std::vector<std::string> out;
  std::stringstream in(s);
  for (std::string item; std::getline(in, item, ',');) {
    const auto b = item.find_first_not_of(" \t");
    const auto e = item.find_last_not_of(" \t");
    if (b != std::string::npos) out.push_back(item.substr(b, e - b + 1));
  }
  return out;
}

int ScheduleAll(erz::storage::Store& store) {
  int created = 0;
  // One transaction: at startup over thousands of episodes, one commit instead of one each.
  store.WithTransaction([&] {
    for (const auto& e : store.ListEpisodes({.status = "complete"})) {
      if (erz::pipeline::ScheduleEpisode(store, e.id).created) ++created;
    }
  });
  return created;
}

}  // namespace

int main(int argc, char** argv) {
  CLI::App app{
      "worker: runs queued jobs (pipeline stages filter -> smooth -> labels) with a pool of "
      "threads.\nJob kinds: filter, smooth, labels (payload {\"episode\": ID}); sleep (payload "
      "{\"seconds\": S}: a diagnostic that only sleeps, honouring cancellation, to exercise the "
      "pool's leases, crashes and shutdown)"};
  erz::config::CommonOptions common;
  erz::worker::PoolOptions options;
  std::string data_dir, kinds, store_arg, blobs_dir;
  bool no_schedule = false;
  app.add_option("--data", data_dir, "data directory (the store)")->required();
  app.add_option("--store", store_arg,
                 "the store instead of --data's: a PostgreSQL URI (postgresql://...) or a "
                 "directory; --data still holds models/");
  app.add_option("--blobs", blobs_dir, "blob directory (required with a PostgreSQL --store)");
  app.add_option("--concurrency", options.concurrency, "worker threads")
      ->check(CLI::Range(1, 256))
      ->capture_default_str();
  app.add_option("--lease-s", options.lease_s,
                 "lease of a claimed job, seconds (renewed every third of it)")
      ->check(CLI::Range(0.1, 86400.0))
      ->capture_default_str();
  app.add_option("--poll-s", options.poll_s,
                 "the longest an idle thread waits before looking for work again, seconds (on "
                 "PostgreSQL an enqueue wakes it at once: NOTIFY)")
      ->check(CLI::Range(0.01, 3600.0))
      ->capture_default_str();
  app.add_option("--archive-after-s", options.archive_after_s,
                 "move done jobs finished this long ago out of the live queue into the archive "
                 "(still listed and counted), seconds; 0: never")
      ->check(CLI::Range(0.0, 1e9))
      ->capture_default_str();
  app.add_option("--kinds", kinds,
                 "comma-separated job kinds to run (default: filter,labels,sleep,smooth)");
  app.add_flag("--exit-when-idle", options.exit_when_idle,
               "exit 0 once no job of these kinds is queued, running or awaiting a retry");
  app.add_flag("--no-schedule", no_schedule,
               "do not schedule the pipeline of the complete episodes at startup");
  app.add_option("--grace-s", options.grace_s,
                 "on SIGTERM/SIGINT: how long running jobs may finish before they are released")
      ->check(CLI::Range(0.0, 86400.0))
      ->capture_default_str();
  app.add_option("--name", options.name, "worker name in the jobs' records (default host:pid)");
  erz::metrics::OpsServerOptions ops;
  erz::metrics::AddOpsOptions(app, ops);
  erz::config::AddCommonOptions(app, common);
  erz::storage::StoreLocation location;  // the store: --data's, or --store's (and --blobs)
  try {
    if (!erz::config::ParseCommandLine(app, argc, argv)) return 0;
    location = erz::storage::StoreLocationFromFlags(data_dir, store_arg, blobs_dir);
    if (!store_arg.empty()) options.store_location = location;
    erz::log::SetupLogging("worker", common.log_level, common.log_format);
  } catch (const std::exception& e) {
    std::cerr << "worker: " << e.what() << "\n";
    return 2;
  }
  options.data_dir = data_dir;
  options.kinds = SplitCommas(kinds);

  // Job durations as they finish; the queue's depth read from the store at each scrape.
  erz::metrics::Metrics metrics;
  auto& durations = prometheus::BuildHistogram()
                        .Name("erz_job_duration_seconds")
                        .Help("How long job attempts ran, by kind and outcome.")
                        .Register(metrics.registry());
  std::mutex durations_mu;  // Family::Add is thread-safe; the map of handles is not
  std::map<std::pair<std::string, std::string>, prometheus::Histogram*> by_kind;
  options.on_finished = [&](const std::string& kind, const char* outcome, double seconds) {
    prometheus::Histogram* h;
    {
      std::lock_guard lock(durations_mu);
      auto& slot = by_kind[{kind, outcome}];
      if (slot == nullptr) {
        slot = &durations.Add({{"kind", kind}, {"outcome", outcome}}, erz::metrics::JobBuckets());
      }
      h = slot;
    }
    h->Observe(seconds);
  };
  std::unique_ptr<erz::storage::Store> metrics_store;  // set once, then store_open
  std::atomic<bool> store_open{false}, pool_started{false};
  metrics.AddCollector([&] {
    auto jobs =
        erz::metrics::GaugeFamily("erz_jobs", "Jobs in the store's queue, by kind and state.");
    if (!store_open) return std::vector{jobs};
    for (const auto& [kind, c] : metrics_store->CountJobsByKind()) {
      for (const auto& [state, n] : c.ByState()) {
        erz::metrics::AddSample(jobs, {{"kind", kind}, {"state", state}}, static_cast<double>(n));
      }
    }
    return std::vector{jobs};
  });
  erz::metrics::OpsServer ops_server(ops, metrics, [&]() -> std::string {
    if (!store_open) return "store not open";
    if (!pool_started) return "worker threads not started";
    return "";
  });

  // Signals go to the waiting thread below only (the pool's threads inherit this mask).
  const erz::StopSignals signals;

  std::unique_ptr<erz::worker::WorkerPool> pool;
  try {
    pool = std::make_unique<erz::worker::WorkerPool>(options, erz::worker::DefaultHandlers());
  } catch (const std::invalid_argument& e) {
    std::cerr << "worker: " << e.what() << "\n";
    return 2;
  }
  try {
    ops_server.Start();
    metrics_store = erz::storage::OpenStore(location);
    store_open = true;
    if (!no_schedule) {
      auto store = erz::storage::OpenStore(location);
      const int created = ScheduleAll(*store);
      if (created > 0) spdlog::info("scheduled the pipeline of {} episode(s)", created);
    }
    pool->Start();
    erz::systemd::NotifyReady("running jobs");
    pool_started = true;
  } catch (const std::exception& e) {
    spdlog::critical("{}", e.what());
    return 1;
  }

  {
    int signals_seen = 0;
    const erz::StopSignalWatcher watcher(signals, [&](int sig) {
      if (++signals_seen == 1) {
        spdlog::info("signal {}: stopping (grace {} s; a second signal exits at once)", sig,
                     options.grace_s);
        erz::systemd::NotifyStopping();
        pool->Stop();
        return;
      }
      // The jobs still held come back to the queue when their leases pass.
      spdlog::warn("signal {} again: exiting now", sig);
      std::_Exit(1);
    });
    pool->Wait();
  }
  ops_server.Stop();
  const erz::worker::PoolStats s = pool->stats();
  spdlog::info("stopped{}: {} claimed, {} done, {} failed, {} dead, {} released, {} leases lost",
               pool->stopped_idle() ? " (idle)" : "", s.claimed, s.completed, s.failed, s.dead,
               s.released, s.lost);
  return 0;
}
