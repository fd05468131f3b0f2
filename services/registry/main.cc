// registry: serves model versions (signed manifests, resumable downloads), aliases with staged
// rollout, and announces alias changes over DDS (see include/registry/registry.h for the API).
//
//   registry --data DIR --port P [--store postgresql://...] [--address 127.0.0.1]
//            [--token-file F] [--dds-config FILE] [--no-announce] [--public-url URL]
//            [--max-upload-mb N] [--threads N] [--assignment-ttl-s S]
//            [--tls-cert F --tls-key F]
//
// --store keeps the aliases and their log in that PostgreSQL database instead of
// DIR/registry.db; model files, uploads and the signing key stay under --data either way.
//
// The token for uploads and alias changes comes from --token-file or ERZ_REGISTRY_TOKEN;
// without one the registry is read-only. --dds-config names a Cyclone XML file (e.g.
// deploy/dds/loopback.xml); the discovery Tag comes from ERZ_DDS_TAG. With --tls-cert/--tls-key
// (e.g. from `fleetctl pki issue registry --role service --dns HOST`) it serves HTTPS only.
// Prints "registry ready on port N" once listening; SIGINT/SIGTERM stop it.

#include <filesystem>
#include <iostream>

#include "common/config.h"
#include "common/dds.h"
#include "common/log.h"
#include "common/signals.h"
#include "common/systemd_notify.h"
#include "registry/client.h"
#include "registry/registry.h"

int main(int argc, char** argv) {
  CLI::App app{"registry: model versions, signed manifests, aliases and staged rollout"};
  erz::config::CommonOptions common;
  erz::registry::RegistryOptions options;
  std::string data_dir, token_file, dds_config, tls_cert, tls_key;
  int port = 8600;
  bool no_announce = false;
  std::uint64_t max_upload_mb = options.max_upload_bytes >> 20;
  app.add_option("--data", data_dir, "data directory (models/, registry.db, keys/)")->required();
  app.add_option("--store", options.store,
                 "PostgreSQL URI for the aliases and their log (default: DIR/registry.db); "
                 "model files stay under --data");
  app.add_option("--port", port, "HTTP port (0 picks a free one)")
      ->check(CLI::Range(0, 65535))
      ->capture_default_str();
  app.add_option("--address", options.address, "address to listen on")->capture_default_str();
  app.add_option("--token-file", token_file,
                 "file holding the bearer token for changes (default: ERZ_REGISTRY_TOKEN)");
  app.add_option("--dds-config", dds_config,
                 "Cyclone DDS XML file; the discovery Tag comes from ERZ_DDS_TAG "
                 "(default: CYCLONEDDS_URI)");
  app.add_flag("--no-announce", no_announce, "do not publish ModelRelease over DDS");
  app.add_option("--public-url", options.public_url,
                 "base URL robots reach this registry at (default: http://ADDRESS:PORT)");
  app.add_option("--max-upload-mb", max_upload_mb, "largest weights upload")
      ->check(CLI::Range(std::uint64_t{1}, std::uint64_t{1} << 20))
      ->capture_default_str();
  app.add_option("--threads", options.threads, "HTTP threads")
      ->check(CLI::Range(1, 64))
      ->capture_default_str();
  app.add_option("--assignment-ttl-s", options.assignment_ttl_s,
                 "how long a signed assignment is valid (robots refuse it after)")
      ->check(CLI::Range(1.0, 7.0 * 86400))
      ->capture_default_str();
  erz::config::AddTlsServerOptions(app, tls_cert, tls_key, "HTTP");
  erz::config::AddCommonOptions(app, common);
  try {
    if (!erz::config::ParseCommandLine(app, argc, argv)) return 0;
    erz::log::SetupLogging("registry", common.log_level, common.log_format);
    options.data_dir = data_dir;
    options.port = static_cast<std::uint16_t>(port);
    options.announce = !no_announce;
    options.max_upload_bytes = max_upload_mb << 20;
    options.token = erz::registry::ReadRegistryToken(token_file);
    if (!tls_cert.empty()) options.tls = erz::http::ServerOptions::Tls{tls_cert, tls_key};
    if (!dds_config.empty()) options.dds_config = erz::dds::CycloneUri(dds_config);
  } catch (const std::exception& e) {
    std::cerr << "registry: " << e.what() << "\n";
    return 2;
  }

  // Blocked before any thread starts (Cyclone's and the HTTP threads inherit the mask).
  const erz::StopSignals stop;

  try {
    if (options.token.empty()) spdlog::warn("no token: uploads and alias changes are refused");
    erz::registry::Registry registry(options);
    registry.Start();
    spdlog::info("registry: serving {} on {}:{}", std::filesystem::absolute(data_dir).string(),
                 options.address, registry.port());
    std::cout << "registry ready on port " << registry.port() << (options.tls ? " (https)" : "")
              << std::endl;
    erz::systemd::NotifyReady("serving on port " + std::to_string(registry.port()));
    const int sig = stop.Wait();
    spdlog::info("signal {}: stopping", sig);
    erz::systemd::NotifyStopping();
    registry.Stop();
    return 0;
  } catch (const std::exception& e) {
    spdlog::critical("{}", e.what());
    return 1;
  }
}
