// The model registry: immutable, content-addressed model versions, signed manifests, aliases
// with staged rollout, resumable downloads, DDS release announcements.
//
// On disk (DIR = --data):
//   DIR/models/<version>/{weights.pt, manifest.json, signature}  (nav/model_store.h layout; the
//       version is the manifest id "<kind>-<size>-<sha12 of the weights>"); never rewritten
//   DIR/uploads/<sha256>         verified uploads waiting for their manifest (.body-* files are
//                                uploads in flight, removed at start)
//   DIR/registry.db              SQLite: aliases and the append-only alias change log
//                                (registry/alias_db.h); with a PostgreSQL `store` they are in
//                                that database instead, and DIR keeps the rest (model files,
//                                uploads, the key), so registries sharing the database need
//                                DIR on one shared file system too
//   DIR/keys/registry-ed25519.pem, .pub.pem   the signing key (created on first start)
//
// HTTP API (JSON unless stated; errors {"detail": ...}; mutating calls need
// "Authorization: Bearer TOKEN", else 401; the token is compared in constant time; a database
// failure answers 500 {"detail": "internal error"} and is logged):
//   GET  /                                  health: {"service": "registry", "status": "ok",
//                                           "versions": N, "aliases": M}
//   GET  /v1/public-key                     the signing public key (PEM text). For operators:
//                                           a robot is given the key, it never fetches it
//   PUT  /v1/uploads/<sha256>               body = weights bytes (up to max_upload_bytes,
//                                           streamed to DIR/uploads/, never held in memory);
//                                           201 {"sha256", "size_bytes"} when the body hashes to
//                                           <sha256>, 400 otherwise. A bad token or a malformed
//                                           sha256 is refused from the header alone
//   POST /v1/models                         body = manifest JSON (ModelManifest::FromJson;
//                                           id must be <kind>-<size>-<sha12>); publishes the
//                                           version whose weights were uploaded (400 when they
//                                           were not) and signs the manifest. 201 new; 200 the
//                                           same manifest again; 409 the id exists with another
//                                           manifest (versions are immutable). The manifest is
//                                           stored and signed as ModelManifest::ToJson().dump()
//                                           writes it (unknown fields dropped)
//   GET  /v1/models                         {"versions": [{"version", "kind", "size", "sha256",
//                                           "size_bytes", "created_unix_s"}]}, newest first
//   GET  /v1/models/<version>               the above plus "manifest_json" (the exact signed
//                                           bytes), "signature" (base64), "url"
//   GET|HEAD /v1/models/<version>/weights   the weights, sent from disk with sendfile; ETag
//                                           "<sha256>", Accept-Ranges; one Range (206, 416 when
//                                           it starts beyond the end; several ranges answer 200
//                                           in full), If-None-Match (304), If-Range (a stale
//                                           tag answers 200 in full)
//   GET  /v1/aliases                        {"aliases": [{"alias", "version", "rollout_percent",
//                                           "base_version" (null when none), "note",
//                                           "updated_unix_s", "min_version" (null when none)}]}
//   PUT  /v1/aliases/<alias>                {"version", "rollout_percent"? (default 100, in
//                                           [0, 100]), "note"?}; alias [a-z0-9-]{1,64}; the
//                                           version must exist. Answers the alias plus
//                                           "changed" (false, and nothing logged or announced,
//                                           when version and percent are what they were)
//                                           A version that held the alias before its minimum
//                                           version is refused (400)
//   PUT  /v1/aliases/<alias>/min-version    {"version" ("" clears it), "note"?}: the channel's
//                                           minimum version, logged like an alias change. 400
//                                           when the version never held the alias or is above
//                                           what it assigns now (its version, or the base
//                                           during a partial rollout); 404 unknown alias
//   GET  /v1/aliases/<alias>                one alias (404 when absent)
//   GET  /v1/aliases/<alias>/log            {"alias", "entries": [{"seq", "version",
//                                           "rollout_percent", "base_version",
//                                           "previous_version", "previous_percent", "note",
//                                           "changed_unix_s", "min_version"}]} oldest first;
//                                           append-only (the table refuses UPDATE and DELETE)
//   GET  /v1/assignment?robot=ID&channel=A  the signed, expiring assignment
//                                           (registry/assignment.h): {"statement" (the signed
//                                           bytes), "signature"}, and for readers the
//                                           statement's fields plus "url" (unsigned: robots
//                                           use the statement alone). Valid for
//                                           assignment_ttl_s from issue; "sequence" is the
//                                           alias's latest log seq. 404 when the alias does
//                                           not exist or the robot is outside a rollout with
//                                           no base
// Versions on a channel are ordered by the seq at which each first held it; the minimum
// version refuses older ones. Moving the alias or its minimum raises the alias's sequence.
// Staged rollout: an alias holds `version` for robots whose bucket (RolloutBucket) is below
// rollout_percent and `base_version` for the others, so raising the percent only adds robots.
// The base is the version the alias last held at 100 %: moving to a new version from 100 %
// makes the old one the base; replacing an unfinished rollout keeps the earlier base.
//
// Announcements: every alias change, and every alias at Start() (transient-local history for
// late joiners), is published as a ModelRelease: robot_id "*", model_name = the manifest's kind,
// channel = alias, version, sha256, size_bytes, url = public_url + "/v1/models/<v>/weights",
// signature (over the manifest bytes, which a robot gets from GET /v1/models/<v>), and
// rollout_percent. A robot whose RolloutBucket(channel, robot) is not below rollout_percent
// keeps its version, or asks GET /v1/assignment for the base. A failed write is logged; the
// change stands.
//
// Models published into DIR/models by others (training writes the same layout) are served too:
// the first time one is seen without a signature, its weights are checked against its manifest
// and it is signed. Handlers run on `threads` loop threads; hashing a large upload occupies one
// of them for its duration.
#pragma once

#include <cstdint>
#include <filesystem>
#include <memory>
#include <optional>
#include <string>

#include "registry/client.h"  // RolloutBucket, Assignment

namespace erz::registry {

struct RegistryOptions {
  std::filesystem::path data_dir;
  // Where the aliases and their log live: "" for DIR/registry.db (SQLite), or a PostgreSQL URI
  // ("postgresql://...", storage::IsPostgresUri); anything else is std::invalid_argument.
  std::string store;
  std::string address = "127.0.0.1";
  std::uint16_t port = 0;  // 0 picks a free port
  std::string token;       // required for uploads and alias changes; "" refuses them
  std::uint64_t max_upload_bytes = std::uint64_t{1} << 30;
  int threads = 2;
  bool announce = true;    // publish ModelRelease over DDS
  std::string dds_config;  // CYCLONEDDS_URI value; "": join this process's domain 0, or
                           // configure it from the environment
  std::string public_url;  // base URL put into announcements; default from port
  // How long a signed assignment is valid from its issue (> 0). Agents poll every 30 s by
  // default, so 10 minutes outlasts many missed polls, and bounds how long a captured
  // assignment can be replayed to a robot that has not seen a newer one.
  double assignment_ttl_s = 600;
  // Set: HTTPS only (http::ServerOptions::tls; certificates from `fleetctl pki issue NAME --role
  // service --dns HOST`), and the default public_url is https://.
  std::optional<http::ServerOptions::Tls> tls;
};

class Registry {
 public:
  // Opens (creating) the data directory, the database (registry/alias_db.h) and the key.
  // Throws std::invalid_argument when options.store is neither empty nor a PostgreSQL URI,
  // storage::SchemaTooNewError when the database comes from a newer registry, another
  // storage::StorageError when it cannot be opened or migrated, and std::runtime_error naming
  // the path or the DDS call that failed otherwise.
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
