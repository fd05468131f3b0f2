// ingest: receives episode chunks from the edge agents over DDS, verifies and stores them, and
// answers a ChunkAck for each (see include/ingest/ingestor.h for what is checked and stored).
//
//   ingest --data DIR [--config FILE] [--dds-config FILE] [--log-level LEVEL]
//          [--log-format text|json] [--metrics-port P [--metrics-address A]]
//   ingest --store postgresql://... --blobs DIR [...]   (the PostgreSQL store, storage/README.md)
//
// --dds-config names a Cyclone XML file (e.g. deploy/dds/loopback.xml); the discovery Tag comes
// from ERZ_DDS_TAG. Without it, Cyclone is configured from CYCLONEDDS_URI as usual.
// SIGINT/SIGTERM stop it cleanly; a kill -9 loses nothing that was acked.
#include <malloc.h>

#include <atomic>
#include <chrono>
#include <filesystem>
#include <iostream>

#include "common/config.h"
#include "common/dds.h"
#include "common/log.h"
#include "common/metrics.h"
#include "common/signals.h"
#include "common/systemd_notify.h"
#include "ingest/ingestor.h"
#include "ingest/server.h"
#include "storage/store.h"

int main(int argc, char** argv) {
  CLI::App app{"ingest: receives, verifies and stores episode chunks from the robots"};
  erz::config::CommonOptions common;
  std::string data_dir;
  std::string store_arg;
  std::string blobs_dir;
  std::string dds_config;
  app.add_option("--data", data_dir, "data directory (fleet.db, blobs/)");
  app.add_option("--store", store_arg,
                 "the store instead of --data's: a data directory or a PostgreSQL URI "
                 "(postgresql://...)");
  app.add_option("--blobs", blobs_dir, "blob directory (required with a PostgreSQL --store)");
  app.add_option("--dds-config", dds_config,
                 "Cyclone DDS XML file; the discovery Tag comes from ERZ_DDS_TAG "
                 "(default: CYCLONEDDS_URI)");
  erz::metrics::OpsServerOptions ops;
  erz::metrics::AddOpsOptions(app, ops);
  erz::config::AddCommonOptions(app, common);
  erz::storage::StoreLocation location;
  try {
    if (!erz::config::ParseCommandLine(app, argc, argv)) return 0;
    location = erz::storage::StoreLocationFromFlags(data_dir, store_arg, blobs_dir);
    erz::log::SetupLogging("ingest", common.log_level, common.log_format);
  } catch (const std::exception& e) {
    std::cerr << "ingest: " << e.what() << "\n";
    return 2;
  }

  // Every chunk arrives in buffers of about 1 MiB (Cyclone's sample, our decoded copies), above
  // glibc's mmap threshold: each would be a fresh mapping, page-faulted in and unmapped again,
  // which was a fifth of ingest's CPU time. Kept on the heap and reused instead.
  mallopt(M_MMAP_MAX, 0);
  mallopt(M_TRIM_THRESHOLD, 256 << 20);

  // Signals go to the waiting thread below only (Cyclone's threads inherit this mask).
  const erz::StopSignals signals;

  try {
    // The ops endpoints answer from the start; /readyz says 503 until the store is open and
    // the DDS participant is up.
    erz::metrics::Metrics metrics;
    std::atomic<const char*> not_ready{"store not open"};
    erz::metrics::OpsServer ops_server(ops, metrics, [&] { return std::string(not_ready.load()); });
    ops_server.Start();

    auto store = erz::storage::OpenStore(location);
    erz::ingest::Ingestor ingestor(*store);
    not_ready = "DDS participant not up";
    erz::dds::ParticipantOptions popts;
    if (!dds_config.empty()) popts.config = erz::dds::CycloneUri(dds_config);
    erz::dds::Participant participant(popts);
    erz::ingest::Server server(participant, ingestor);
    metrics.AddCollector([&] {
      const erz::ingest::ServerStats s = server.stats();
      auto chunks = erz::metrics::CounterFamily("erz_ingest_chunks_total",
                                                "Episode chunks received, by what became of them.");
      erz::metrics::AddSample(chunks, {{"result", "accepted"}}, static_cast<double>(s.accepted));
      erz::metrics::AddSample(chunks, {{"result", "duplicate"}}, static_cast<double>(s.duplicate));
      erz::metrics::AddSample(chunks, {{"result", "rejected"}}, static_cast<double>(s.rejected));
      erz::metrics::AddSample(chunks, {{"result", "failed"}}, static_cast<double>(s.failed));
      auto bytes = erz::metrics::CounterFamily("erz_ingest_bytes_total",
                                               "Payload bytes of the accepted chunks.");
      erz::metrics::AddSample(bytes, {}, static_cast<double>(s.payload_bytes));
      auto episodes = erz::metrics::CounterFamily("erz_ingest_episodes_completed_total",
                                                  "Episodes whose last chunk arrived.");
      erz::metrics::AddSample(episodes, {}, static_cast<double>(s.episodes_completed));
      return std::vector{chunks, bytes, episodes, erz::metrics::DdsTraffic(participant)};
    });
    not_ready = "";
    // The collector reads `server`: the ops server stops before it goes, also on a throw.
    const struct StopFirst {
      erz::metrics::OpsServer& to_stop;
      ~StopFirst() { to_stop.Stop(); }
    } stop_ops_first{ops_server};

    std::atomic<bool> stop{false};
    {
      const erz::StopSignalWatcher watcher(signals, [&](int sig) {
        spdlog::info("signal {}: stopping", sig);
        stop = true;
      });
      // Not the URI itself: it may carry a password.
      spdlog::info(
          "ingest: storing chunks in {}",
          erz::storage::IsPostgresUri(location.store)
              ? "PostgreSQL, blobs in " + std::filesystem::absolute(location.blobs).string()
              : std::filesystem::absolute(location.store).string());
      // The store is open and the DDS reader and writer exist: chunks are taken from now on.
      erz::systemd::NotifyReady("storing chunks");
      erz::systemd::Watchdog watchdog;  // fed by the DDS loop itself, at least every 100 ms
      server.Run(stop, std::chrono::milliseconds(100), [&watchdog] { watchdog.Ping(); });
      erz::systemd::NotifyStopping();
    }
    ops_server.Stop();
    const erz::ingest::ServerStats s = server.stats();
    spdlog::info(
        "stopped: {} accepted, {} duplicate, {} rejected, {} failed, {} episodes completed",
        s.accepted, s.duplicate, s.rejected, s.failed, s.episodes_completed);
    return 0;
  } catch (const std::exception& e) {
    spdlog::critical("{}", e.what());
    return 1;
  }
}
