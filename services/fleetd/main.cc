// fleetd: the fleet's control plane API (fleetd/fleetd.h).
//
//   fleetd --data DIR [--port P] [--address 127.0.0.1] [--dds-config FILE]
//          [--session-ttl-s S] [--threads N]
//
// Users and API tokens come from `fleetctl --data DIR users add | tokens create`. Prints
// "fleetd ready on port N" once listening; SIGINT/SIGTERM stop it.
#include <spdlog/spdlog.h>

#include <iostream>

#include "common/config.h"
#include "common/dds.h"
#include "common/log.h"
#include "common/signals.h"
#include "fleetd/fleetd.h"

int main(int argc, char** argv) {
  CLI::App app{"fleetd: the fleet's control plane API for operators, gamers and scripts"};
  erz::config::CommonOptions common;
  erz::fleetd::FleetdOptions options;
  std::string data_dir, dds_config;
  int port = 8700;
  app.add_option("--data", data_dir, "data directory (the Store: users, tokens, episodes, jobs)")
      ->required();
  app.add_option("--port", port, "HTTP port (0 picks a free one)")
      ->check(CLI::Range(0, 65535))
      ->capture_default_str();
  app.add_option("--address", options.address, "address to listen on")->capture_default_str();
  app.add_option("--dds-config", dds_config,
                 "Cyclone DDS XML file; the discovery Tag comes from ERZ_DDS_TAG "
                 "(default: CYCLONEDDS_URI)");
  app.add_option("--session-ttl-s", options.session_ttl_s, "how long a login lasts")
      ->check(CLI::PositiveNumber)
      ->capture_default_str();
  app.add_option("--threads", options.http_threads, "HTTP threads")
      ->check(CLI::Range(1, 64))
      ->capture_default_str();
  erz::config::AddCommonOptions(app, common);
  try {
    if (!erz::config::ParseCommandLine(app, argc, argv)) return 0;
    erz::log::SetupLogging("fleetd", common.log_level);
    options.data_dir = data_dir;
    options.port = static_cast<std::uint16_t>(port);
    if (!dds_config.empty()) options.dds_config = erz::dds::CycloneUri(dds_config);
  } catch (const std::exception& e) {
    std::cerr << "fleetd: " << e.what() << "\n";
    return 2;
  }

  // Blocked before any thread starts (Cyclone's and the HTTP threads inherit the mask).
  const erz::StopSignals stop;
  try {
    erz::fleetd::Fleetd fleetd(options);
    fleetd.Start();
    spdlog::info("fleetd: serving {} on {}:{}", data_dir, options.address, fleetd.port());
    std::cout << "fleetd ready on port " << fleetd.port() << std::endl;
    const int sig = stop.Wait();
    spdlog::info("signal {}: stopping", sig);
    fleetd.Stop();
    return 0;
  } catch (const std::exception& e) {
    spdlog::critical("{}", e.what());
    return 1;
  }
}
