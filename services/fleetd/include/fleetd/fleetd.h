// fleetd: the fleet's control plane, one authenticated HTTP API for operators, gamers and
// scripts (the web dashboard uses it too). Every route is under /api/v1/ and described by
// proto/fleetd-openapi.json (served at /api/v1/openapi.json; a test keeps the two equal):
//
//   POST /api/v1/login   {"username", "password"} -> {"token", "role", "expires_unix_s"};
//                        401 for a wrong name or password (one message for both), 429 with
//                        Retry-After after repeated failures (auth::LoginLimiter)
//   robots (viewer)      the latest RobotState, mission status, teleop driver and camera frame
//                        per robot heard on DDS, and the robots the Store knows
//   e-stop (operator)    POST robots/{id}/estop and .../estop/clear: MissionCommand ESTOP out
//   missions             POST (operator) dispatches over DDS and keeps the mission and its
//                        history (MissionStatus in) in the Store; GET lists; abort (operator)
//   teleop sessions      one driver per rover (TeleopBook), gamers and operators; commands
//                        become TeleopCommand; fleetd's dead-man stops a silent session
//   episodes, jobs       the Store's records (viewer); episodes/{id}/track as GeoJSON
//   models, aliases      the registry's (--registry), read by viewers; operators set an alias
//                        and its rollout percent (fleetd calls the registry with its own token)
//   users, audit         admin; the audit log records every dispatch, abort, e-stop, teleop
//                        session, alias and user change
// With web_dir, GET / and every path outside /api/ serve that folder's files (index.html for
// a folder), never anything outside it.
// Every route but login and the API document needs "Authorization: Bearer TOKEN" (a session
// from login, or an API token from `fleetctl tokens create`): 401 without a valid one (with
// WWW-Authenticate), 403 when the token's role may not act. Errors are {"detail": message};
// bodies are checked strictly (types, ranges, sizes, unknown fields) and refused with 400.
//
// Thread safety: Start/Stop from one thread; handlers run on the HTTP loop's threads.
#pragma once

#include <cstdint>
#include <filesystem>
#include <memory>
#include <string>
#include <utility>
#include <vector>

#include "common/clock.h"

namespace erz::fleetd {

struct FleetdOptions {
  std::filesystem::path data_dir;  // the Store (users, tokens, episodes, jobs), eval/
  // The Store elsewhere than data_dir (--store, --blobs; storage::StoreLocationFromFlags): a
  // PostgreSQL URI with its blob directory. Empty: data_dir's.
  std::string store;
  std::filesystem::path blobs_dir;
  std::string address = "127.0.0.1";
  std::uint16_t port = 0;  // 0: the OS picks (see Fleetd::port)
  // A CYCLONEDDS_URI value for fleetd's domain; "" joins the process's domain as configured.
  std::string dds_config;
  double session_ttl_s = 12 * 3600;
  int http_threads = 2;
  // fleetd's teleop dead-man: a session silent this long gets a stop (the agent has its own).
  double teleop_deadman_s = 0.5;
  double teleop_max_session_s = 600;   // a teleop session ends after this long
  std::shared_ptr<const Clock> clock;  // null: the real clock
  // The model registry ("http://host:port", "" for none: the model routes answer 503) and the
  // token fleetd uses for alias changes (the browser never sees it).
  std::string registry_url;
  std::string registry_token;
  // The PEM CA certificate that the https:// servers fleetd calls (registry_url, sim_url) must
  // chain to (the fleet's DIR/pki/ca.pem); "" for plain http:// ones.
  std::filesystem::path tls_ca_file;
  // A folder served at / (the web dashboard); "" serves nothing outside /api/.
  std::filesystem::path web_dir;
  // The map's base layer: the simulator's sim-only API ("http://host:port", its /sim/map.png
  // and /sim/map.json), and for real fleets a tile URL template with {z}, {x}, {y} for the
  // browser (and its attribution). Either, both or neither.
  std::string sim_url;
  std::string tile_url;
  std::string tile_attribution;
  // Both set: HTTPS and WSS only (PEM certificate chain and unencrypted private key, see
  // http::ServerOptions::Tls); both empty: plain HTTP. One without the other is refused.
  std::filesystem::path tls_cert_file;
  std::filesystem::path tls_key_file;
};

class Fleetd {
 public:
  // Opens the Store (migrating it) and joins DDS. Throws std::invalid_argument naming a bad
  // option, StorageError or DdsError when those cannot be opened.
  explicit Fleetd(FleetdOptions options);
  ~Fleetd();  // Stop()
  Fleetd(const Fleetd&) = delete;
  Fleetd& operator=(const Fleetd&) = delete;

  void Start();
  void Stop();
  std::uint16_t port() const;  // after Start()
  // Every API route as (method, path template), e.g. ("GET", "/api/v1/robots/{id}").
  std::vector<std::pair<std::string, std::string>> Routes() const;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace erz::fleetd
