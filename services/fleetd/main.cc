// fleetd: the fleet's control plane API (fleetd/fleetd.h).
//
//   fleetd --data DIR [--port P] [--address 127.0.0.1] [--dds-config FILE]
//          [--registry URL --registry-token-file F] [--web DIR]
//          [--sim URL] [--tile-url TEMPLATE [--tile-attribution TEXT]]
//          [--tls-cert F --tls-key F] [--tls-ca CA_PEM] [--session-ttl-s S] [--teleop-max-session-s S] [--threads N]
//
// Users and API tokens come from `fleetctl --data DIR users add | tokens create`. Prints
// "fleetd ready on port N" once listening (HTTPS and WSS only with the TLS options); SIGINT/SIGTERM stop it.
#include <spdlog/spdlog.h>

#include <iostream>

#include "common/config.h"
#include "common/dds.h"
#include "common/log.h"
#include "common/signals.h"
#include "common/systemd_notify.h"
#include "fleetd/fleetd.h"
#include "registry/client.h"

int main(int argc, char** argv) {
  CLI::App app{"fleetd: the fleet's control plane API for operators, gamers and scripts"};
  erz::config::CommonOptions common;
  erz::fleetd::FleetdOptions options;
  std::string data_dir, dds_config, registry_token_file, web_dir, tls_cert, tls_key;
  int port = 8700;
  app.add_option("--data", data_dir, "data directory (the Store: users, tokens, episodes, jobs)")
      ->required();
  app.add_option("--store", options.store,
                 "the Store instead of --data's: a PostgreSQL URI (postgresql://...) or a "
                 "directory; --data still holds eval/");
  app.add_option("--blobs", options.blobs_dir,
                 "blob directory (required with a PostgreSQL --store)");
  app.add_option("--port", port, "HTTP port (0 picks a free one)")
      ->check(CLI::Range(0, 65535))
      ->capture_default_str();
  app.add_option("--address", options.address, "address to listen on")->capture_default_str();
  app.add_option("--dds-config", dds_config,
                 "Cyclone DDS XML file; the discovery Tag comes from ERZ_DDS_TAG "
                 "(default: CYCLONEDDS_URI)");
  app.add_option("--registry", options.registry_url,
                 "the model registry, e.g. http://127.0.0.1:8600 (models and aliases)");
  app.add_option("--registry-token-file", registry_token_file,
                 "the registry's token, for alias changes (default: ERZ_REGISTRY_TOKEN)");
  app.add_option("--sim", options.sim_url,
                 "the simulator's sim-only API, e.g. http://127.0.0.1:7999: its map image is "
                 "the dashboard map's base layer");
  app.add_option("--tile-url", options.tile_url,
                 "a map tile URL template for real fleets, e.g. "
                 "https://tile.example.org/{z}/{x}/{y}.png");
  app.add_option("--tile-attribution", options.tile_attribution,
                 "the attribution the map shows for --tile-url");
  app.add_option("--web", web_dir, "a folder served at / (the web dashboard)")
      ->check(CLI::ExistingDirectory);
  auto* cert = app.add_option("--tls-cert", tls_cert,
                              "PEM certificate chain: serve HTTPS and WSS only (with --tls-key)")
                   ->check(CLI::ExistingFile);
  auto* key = app.add_option("--tls-key", tls_key, "PEM private key of --tls-cert (unencrypted)")
                  ->check(CLI::ExistingFile);
  cert->needs(key);
  key->needs(cert);
  std::string tls_ca;
  erz::config::AddTlsCaOption(app, tls_ca);
  app.add_option("--teleop-max-session-s", options.teleop_max_session_s,
                 "how long a teleop session may last")
      ->check(CLI::PositiveNumber)
      ->capture_default_str();
  app.add_option("--session-ttl-s", options.session_ttl_s, "how long a login lasts")
      ->check(CLI::PositiveNumber)
      ->capture_default_str();
  app.add_option("--threads", options.http_threads, "HTTP threads")
      ->check(CLI::Range(1, 64))
      ->capture_default_str();
  erz::config::AddCommonOptions(app, common);
  try {
    if (!erz::config::ParseCommandLine(app, argc, argv)) return 0;
    erz::log::SetupLogging("fleetd", common.log_level, common.log_format);
    options.data_dir = data_dir;
    options.web_dir = web_dir;
    options.tls_cert_file = tls_cert;
    options.tls_key_file = tls_key;
    erz::config::RequireTlsCaForHttps("--registry", options.registry_url, tls_ca);
    erz::config::RequireTlsCaForHttps("--sim", options.sim_url, tls_ca);
    options.tls_ca_file = tls_ca;
    if (!options.registry_url.empty()) {
      options.registry_token = erz::registry::ReadRegistryToken(registry_token_file);
    }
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
    spdlog::info("fleetd: serving {}{} on {}:{}", data_dir,
                 options.store.empty() ? "" : " (the Store given by --store)", options.address,
                 fleetd.port());
    std::cout << "fleetd ready on port " << fleetd.port()
              << (tls_cert.empty() ? "" : " (https)") << std::endl;
    erz::systemd::NotifyReady("serving on port " + std::to_string(fleetd.port()));
    const int sig = stop.Wait();
    spdlog::info("signal {}: stopping", sig);
    erz::systemd::NotifyStopping();
    fleetd.Stop();
    return 0;
  } catch (const std::exception& e) {
    spdlog::critical("{}", e.what());
    return 1;
  }
}
