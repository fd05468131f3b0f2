// fleetd: the fleet's control plane, one authenticated HTTP API for operators, gamers and
// scripts (the web dashboard uses it too). This is its first part: sign-in and the read side.
//
//   POST /api/v1/login   {"username", "password"} -> {"token", "role", "expires_unix_s"};
//                        401 for a wrong name or password (one message for both), 429 with
//                        Retry-After after repeated failures (auth::LoginLimiter)
//   POST /api/v1/logout  ends the caller's session (or revokes its API token)
//   GET  /api/v1/me      {"name", "role", "kind"}
//   GET  /api/v1/robots, /api/v1/robots/{id}   viewer: the latest RobotState per robot heard
//                        on DDS, and the robots the Store knows ("online": false until heard)
//   GET  /api/v1/episodes, /api/v1/episodes/{id}, /api/v1/jobs   viewer: the Store
//   GET  /api/v1/users   admin
// Every route but login needs "Authorization: Bearer TOKEN" (a session from login, or an API
// token from `fleetctl tokens create`): 401 without a valid one (with WWW-Authenticate),
// 403 when the token's role may not act. Errors are {"detail": message}.
//
// Thread safety: Start/Stop from one thread; handlers run on the HTTP loop's threads.
#pragma once

#include <cstdint>
#include <filesystem>
#include <memory>
#include <string>

namespace erz::fleetd {

struct FleetdOptions {
  std::filesystem::path data_dir;  // the Store (users, tokens, episodes, jobs)
  std::string address = "127.0.0.1";
  std::uint16_t port = 0;  // 0: the OS picks (see Fleetd::port)
  // A CYCLONEDDS_URI value for fleetd's domain; "" joins the process's domain as configured.
  std::string dds_config;
  double session_ttl_s = 12 * 3600;
  int http_threads = 2;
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

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace erz::fleetd
