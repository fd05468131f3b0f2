// The model registry: immutable, content-addressed model versions, signed manifests, aliases
// with staged rollout, resumable downloads, DDS release announcements.
//
// On disk (DIR = --data):
//   DIR/models/<version>/{weights.pt, manifest.json, signature}  (nav/model_store.h layout; the
//       version is the manifest id "<kind>-<size>-<sha12 of the weights>"); never rewritten
//   DIR/uploads/                 staged uploads (temp files, renamed into place)
//   DIR/registry.db              SQLite: aliases and the append-only alias change log
//   DIR/keys/registry-ed25519.pem, .pub.pem   the signing key (created on first start)
//
// HTTP API (JSON unless stated; errors {"detail": ...}; mutating calls need
// "Authorization: Bearer TOKEN", else 401):
//   GET  /                                  health: {"service": "registry", "status": "ok", ...}
//   GET  /v1/public-key                     the signing public key (PEM text)
//   PUT  /v1/uploads/<sha256>               body = weights bytes; stored when the sha256 matches
//   POST /v1/models                         body = manifest JSON; publishes the version whose
//                                           weights were uploaded; signs the manifest
//   GET  /v1/models                         {"versions": [{"version", "kind", "size", "sha256",
//                                           "size_bytes", "created_unix_s"}]}
//   GET  /v1/models/<version>               {"version", "manifest_json" (the exact signed
//                                           bytes), "signature", "sha256", "size_bytes", "url"}
//   GET|HEAD /v1/models/<version>/weights   the weights; ETag "<sha256>", Accept-Ranges, Range
//                                           (206/416), If-None-Match (304), If-Range
//   GET  /v1/aliases                        {"aliases": [{"alias", "version", "rollout_percent",
//                                           "base_version", "updated_unix_s"}]}
//   PUT  /v1/aliases/<alias>                {"version", "rollout_percent", "note"?}
//   GET  /v1/aliases/<alias>/log            {"entries": [...]} oldest first, append-only
//   GET  /v1/assignment?robot=ID&channel=A  registry/client.h's Assignment as JSON; 404 when
//                                           the alias does not exist
// Staged rollout: an alias holds `version` for robots whose bucket (RolloutBucket) is below
// rollout_percent and `base_version` (the version it fully held before) for the others, so
// raising the percent only adds robots. Every alias change is announced as a ModelRelease
// (robot_id "*") over DDS.
#pragma once

#include <cstdint>
#include <filesystem>
#include <memory>
#include <string>

namespace erz::registry {

// Deterministic bucket of a robot within an alias, in [0, 100): the first 8 bytes of
// sha256(alias + "/" + robot_id), big-endian, modulo 10000, divided by 100.
double RolloutBucket(const std::string& alias, const std::string& robot_id);

struct RegistryOptions {
  std::filesystem::path data_dir;
  std::string address = "127.0.0.1";
  std::uint16_t port = 0;              // 0 picks a free port
  std::string token;                   // required for uploads and alias changes; "" refuses them
  std::uint64_t max_upload_bytes = std::uint64_t{1} << 30;
  int threads = 2;
  bool announce = true;                // publish ModelRelease over DDS
  std::string dds_config;              // CYCLONEDDS_URI value; "" for the process default
  std::string public_url;              // base URL put into announcements; default from port
};

class Registry {
 public:
  // Opens (creating) the data directory, the database and the key. Throws std::runtime_error
  // naming the path or the DDS call that failed.
  explicit Registry(RegistryOptions options);
  ~Registry();
  Registry(const Registry&) = delete;
  Registry& operator=(const Registry&) = delete;
  void Start();  // binds; throws naming the address
  void Stop();   // idempotent
  std::uint16_t port() const;
  std::string public_key_pem() const;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace erz::registry
