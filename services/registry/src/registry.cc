// The registry server (registry/registry.h): HTTP handlers over the model store, the aliases and
// their log (registry/alias_db.h: SQLite DIR/registry.db or PostgreSQL), Ed25519 signatures, DDS
// announcements. Database errors answer by their type: NotFoundError 404, AlreadyExistsError 409,
// any other StorageError 500 (WithStorageErrors).
//
// Concurrency: handlers run on the server's loop threads. The database connection is one,
// behind db_mu; publishing a version is serialised by publish_mu (so "exists already?" and the
// rename cannot interleave); the version cache (versions are immutable) by cache_mu; the DDS
// writer is thread-safe.
#include "registry/registry.h"

#include <fcntl.h>
#include <openssl/crypto.h>
#include <spdlog/spdlog.h>
#include <unistd.h>

#include <algorithm>
#include <cmath>
#include <fstream>
#include <map>
#include <mutex>
#include <optional>
#include <sstream>
#include <vector>

#include "common/clock.h"
#include "common/dds.h"
#include "common/files.h"
#include "common/http.h"
#include "common/metrics.h"
#include "common/sha256.h"
#include "nav/model_store.h"
#include "registry/alias_db.h"
#include "registry/assignment.h"
#include "registry/signing.h"
#include "storage/errors.h"

namespace erz::registry {
namespace {

namespace fs = std::filesystem;
using http::BadRequest;
using http::Request;
using http::Response;
using nlohmann::json;

constexpr std::size_t kMaxAliasChars = 64;
constexpr std::size_t kMaxRobotIdChars = 128;
constexpr std::size_t kMaxNoteChars = 1000;
constexpr std::size_t kMaxJsonBodyBytes = 1 << 20;

bool IsValidAlias(std::string_view a) {
  if (a.empty() || a.size() > kMaxAliasChars) return false;
  return std::all_of(a.begin(), a.end(), [](char c) {
    return (c >= 'a' && c <= 'z') || (c >= '0' && c <= '9') || c == '-';
  });
}

bool IsValidRobotId(std::string_view id) {
  if (id.empty() || id.size() > kMaxRobotIdChars) return false;
  return std::all_of(id.begin(), id.end(), [](char c) { return c > ' ' && c < 0x7f; });
}

// Makes a file's data durable before it is renamed into place.
void FsyncFile(const fs::path& path) {
  const int fd = ::open(path.c_str(), O_RDONLY | O_CLOEXEC);
  if (fd < 0) throw std::runtime_error("cannot open " + path.string() + " to sync it");
  const int rc = ::fsync(fd);
  ::close(fd);
  if (rc != 0) throw std::runtime_error("fsync " + path.string() + " failed");
}

json AliasJson(const AliasRow& a) {
  return {{"alias", a.alias},
          {"version", a.version},
          {"rollout_percent", a.rollout_percent},
          {"base_version", a.base_version.empty() ? json(nullptr) : json(a.base_version)},
          {"note", a.note},
          {"updated_unix_s", a.updated_unix_s},
          {"min_version", a.min_version.empty() ? json(nullptr) : json(a.min_version)}};
}

// Answers the database's typed errors from `handler`: what is missing 404, a key in use 409
// (both with the error's message as the detail), any other StorageError 500 "internal error"
// (logged; the HTTP server answers other exceptions the same way).
http::Handler WithStorageErrors(http::Handler handler) {
  return [handler = std::move(handler)](const Request& req) -> Response {
    try {
      return handler(req);
    } catch (const storage::NotFoundError& e) {
      return Response::Error(404, e.what());
    } catch (const storage::AlreadyExistsError& e) {
      return Response::Error(409, e.what());
    } catch (const storage::StorageError& e) {
      spdlog::error("registry: {} {}: database error: {}", req.method, req.target, e.what());
      return Response::Error(500, "internal error");
    }
  };
}

// What the registry knows of a published version (immutable, so cached).
struct VersionInfo {
  std::string version, kind, size, sha256, manifest_bytes, signature;
  std::uint64_t size_bytes = 0;
  double created_unix_s = 0;
  fs::path weights;
};

}  // namespace

struct Registry::Impl {
  explicit Impl(RegistryOptions o)
      : options(std::move(o)),
        store(options.data_dir),
        db_owner(OpenAliasDb(PrepareDir(options.data_dir), options.store)),
        db(*db_owner) {
    keys = LoadOrCreateKeyPair(options.data_dir / "keys");
    token_digest = options.token.empty() ? "" : Sha256Hex(options.token);
    // Bodies of uploads interrupted by a crash or a stop.
    std::error_code ec;
    for (fs::directory_iterator it(uploads_dir(), ec), end; !ec && it != end; it.increment(ec)) {
      if (it->path().filename().string().starts_with(".body-")) fs::remove(it->path(), ec);
    }
    if (options.announce) {
      dds::ParticipantOptions p;
      p.config = options.dds_config;
      participant = std::make_unique<dds::Participant>(p);
      writer = std::make_unique<dds::Writer<erz_fleet_ModelRelease>>(*participant);
    }
  }

  static fs::path PrepareDir(const fs::path& dir) {
    std::error_code ec;
    fs::create_directories(dir / "models", ec);
    if (!ec) fs::create_directories(dir / "uploads", ec);
    if (ec)
      throw std::runtime_error("registry: cannot create " + dir.string() + ": " + ec.message());
    return dir / "registry.db";
  }

  fs::path uploads_dir() const { return options.data_dir / "uploads"; }

  // ---- auth ----

  // Constant-time: both sides are hashed to 32 bytes first, so neither the token's length nor
  // its first differing byte shows in the time taken.
  bool Authorized(const Request& req) const {
    if (token_digest.empty()) return false;
    const std::string header = req.Header("authorization");
    constexpr std::string_view kScheme = "Bearer ";
    if (header.size() <= kScheme.size() || header.compare(0, kScheme.size(), kScheme) != 0) {
      return false;
    }
    const std::string given = Sha256Hex(std::string_view(header).substr(kScheme.size()));
    return CRYPTO_memcmp(given.data(), token_digest.data(), token_digest.size()) == 0;
  }

  std::optional<Response> RequireAuth(const Request& req) const {
    if (Authorized(req)) return std::nullopt;
    Response r = Response::Error(
        401, token_digest.empty() ? "this registry has no token configured: changes are disabled"
                                  : "missing or wrong bearer token");
    r.headers["WWW-Authenticate"] = "Bearer";
    return r;
  }

  // ---- versions ----

  // The version's info, signing it first when it was published into the store by someone else
  // (training writes DIR/models too): its weights are checked against the manifest before the
  // registry puts its name under it. nullopt when absent or broken.
  std::optional<VersionInfo> LoadVersion(const std::string& id) {
    if (!nav::IsValidModelId(id)) return std::nullopt;
    {
      std::lock_guard lock(cache_mu);
      if (auto it = cache.find(id); it != cache.end()) return it->second;
    }
    const fs::path dir = store.root() / id;
    std::error_code ec;
    if (!fs::is_regular_file(dir / "manifest.json", ec)) return std::nullopt;
    VersionInfo v;
    nav::ModelManifest m;
    try {
      m = store.Read(id);
      v.manifest_bytes = ReadFile(dir / "manifest.json");
    } catch (const std::exception& e) {
      spdlog::warn("registry: version {} is unreadable: {}", id, e.what());
      return std::nullopt;
    }
    v.version = id;
    v.kind = m.kind;
    v.size = m.size;
    v.sha256 = m.weights_sha256;
    v.created_unix_s = m.created_unix_s;
    v.weights = dir / m.weights_file;
    v.size_bytes = fs::file_size(v.weights, ec);
    if (ec) {
      spdlog::warn("registry: version {} has no weights file {}", id, v.weights.string());
      return std::nullopt;
    }
    const fs::path sig_path = dir / "signature";
    if (fs::is_regular_file(sig_path, ec)) {
      v.signature = ReadFile(sig_path);
    } else {
      if (!store.Verify(m)) {
        spdlog::error("registry: version {}: weights do not match the manifest; not signing it",
                      id);
        return std::nullopt;
      }
      v.signature = SignEd25519(keys.private_pem, v.manifest_bytes);
      WriteFileAtomic(sig_path, v.signature);
      spdlog::info("registry: signed version {} found in the store", id);
    }
    std::lock_guard lock(cache_mu);
    cache.emplace(id, v);
    return v;
  }

  // The configured public_url, else one from the bound port. public_url is set before the
  // server starts and never changed after, and the port is atomic, so handlers may call this.
  std::string PublicUrl() const {
    if (!public_url.empty()) return public_url;
    return (options.tls ? "https://" : "http://") + options.address + ":" +
           std::to_string(server ? server->port() : 0);
  }

  std::string WeightsUrl(const std::string& version) const {
    return PublicUrl() + "/v1/models/" + version + "/weights";
  }

  json ListEntry(const VersionInfo& v) const {
    return {{"version", v.version},
            {"kind", v.kind},
            {"size", v.size},
            {"sha256", v.sha256},
            {"size_bytes", v.size_bytes},
            {"created_unix_s", v.created_unix_s}};
  }

  json VersionJson(const VersionInfo& v) const {
    json j = ListEntry(v);
    j["manifest_json"] = v.manifest_bytes;
    j["signature"] = v.signature;
    j["url"] = WeightsUrl(v.version);
    return j;
  }

  Response PutUpload(const Request& req) {
    if (auto denied = RequireAuth(req)) return *denied;
    const std::string sha = req.path.substr(std::string_view("/v1/uploads/").size());
    if (!IsSha256Hex(sha)) {
      throw BadRequest("upload: '" + sha + "' is not a sha256 (64 lower-case hex digits)");
    }
    if (req.body_file.empty()) throw BadRequest("upload: the body (the weights) is empty");
    const std::string actual = Sha256HexOfFile(req.body_file);
    if (actual != sha) {
      throw BadRequest("upload: sha256 mismatch: the body hashes to " + actual + ", the URL says " +
                       sha);
    }
    std::error_code ec;
    const std::uint64_t size = fs::file_size(req.body_file, ec);
    FsyncFile(req.body_file);
    fs::rename(req.body_file, uploads_dir() / sha);
    FsyncDirectory(uploads_dir());
    return Response::MakeJson({{"sha256", sha}, {"size_bytes", size}}, 201);
  }

  // The weights for a new version: a finished upload, else the same bytes of another version.
  std::optional<fs::path> FindWeights(const std::string& sha) {
    std::error_code ec;
    const fs::path upload = uploads_dir() / sha;
    if (fs::is_regular_file(upload, ec)) return upload;
    for (const nav::ModelManifest& m : store.List()) {
      if (m.weights_sha256 != sha) continue;
      if (auto v = LoadVersion(m.id)) return v->weights;
    }
    return std::nullopt;
  }

  // Whether the stored manifest bytes say what `m` says (canonical forms equal). Unparsable
  // stored bytes are never the same.
  static bool SameManifest(const std::string& stored_bytes, const nav::ModelManifest& m) {
    try {
      return nav::ModelManifest::FromJson(json::parse(stored_bytes)).ToJson() == m.ToJson();
    } catch (const std::exception&) {
      return false;
    }
  }

  Response PostModel(const Request& req) {
    if (auto denied = RequireAuth(req)) return *denied;
    const json j = req.JsonBody();
    nav::ModelManifest m;
    try {
      m = nav::ModelManifest::FromJson(j);
    } catch (const std::invalid_argument& e) {
      throw BadRequest(e.what());
    }
    const std::string expected_id = m.kind + "-" + m.size + "-" + m.weights_sha256.substr(0, 12);
    if (m.id != expected_id) {
      throw BadRequest("manifest: id '" + m.id + "' should be '" + expected_id +
                       "' (<kind>-<size>-<first 12 hex of weights_sha256>)");
    }
    if (m.weights_file == "manifest.json" || m.weights_file == "signature") {
      throw BadRequest("manifest: weights_file may not be '" + m.weights_file + "'");
    }
    // Stored (and signed) as the model store writes it: one canonical byte string per manifest.
    const std::string bytes = m.ToJson().dump();

    std::lock_guard lock(publish_mu);
    if (auto existing = LoadVersion(m.id)) {
      // Compared parsed, not as bytes: a version that training wrote into DIR/models keeps its
      // own formatting (dump(2)), which is what is signed and served; the same manifest pushed
      // again must not be a conflict.
      if (!SameManifest(existing->manifest_bytes, m)) {
        return Response::Error(
            409, "version " + m.id + " exists with another manifest; versions are immutable");
      }
      json out = VersionJson(*existing);
      out["created"] = false;
      return Response::MakeJson(out, 200);
    }
    std::error_code ec;
    if (fs::exists(store.root() / m.id, ec)) {
      return Response::Error(409, "version " + m.id + " exists but does not verify");
    }
    const std::optional<fs::path> weights = FindWeights(m.weights_sha256);
    if (!weights) {
      throw BadRequest("weights " + m.weights_sha256 + " were not uploaded (PUT /v1/uploads/" +
                       m.weights_sha256 + " first)");
    }
    const fs::path staged = store.StagingDir();
    try {
      const fs::path dest = staged / m.weights_file;
      if (weights->parent_path() == uploads_dir()) {
        fs::rename(*weights, dest);
      } else {
        fs::create_hard_link(*weights, dest, ec);
        if (ec) fs::copy_file(*weights, dest);
      }
      WriteFileAtomic(staged / "manifest.json", bytes);
      WriteFileAtomic(staged / "signature", SignEd25519(keys.private_pem, bytes));
      store.Publish(staged, m.id);
    } catch (...) {
      fs::remove_all(staged, ec);
      throw;
    }
    const std::optional<VersionInfo> v = LoadVersion(m.id);
    if (!v) throw std::runtime_error("version " + m.id + " unreadable right after publishing");
    spdlog::info("registry: published {} ({} bytes)", m.id, v->size_bytes);
    json out = VersionJson(*v);
    out["created"] = true;
    return Response::MakeJson(out, 201);
  }

  Response ListModels() {
    json versions = json::array();
    for (const nav::ModelManifest& m : store.List()) {
      if (auto v = LoadVersion(m.id)) versions.push_back(ListEntry(*v));
    }
    return Response::MakeJson({{"versions", versions}});
  }

  // GET|HEAD /v1/models/<version>[/weights]
  Response GetModel(const Request& req) {
    std::string rest = req.path.substr(std::string_view("/v1/models/").size());
    bool weights = false;
    constexpr std::string_view kWeights = "/weights";
    if (rest.size() > kWeights.size() && rest.ends_with(kWeights)) {
      weights = true;
      rest.resize(rest.size() - kWeights.size());
    }
    if (!nav::IsValidModelId(rest)) {
      throw BadRequest("'" + rest + "' is not a version id (1-128 of [a-z0-9-])");
    }
    const std::optional<VersionInfo> v = LoadVersion(rest);
    if (!v) return Response::Error(404, "no version " + rest);
    if (!weights) return Response::MakeJson(VersionJson(*v));
    return http::ServeFile(req, v->weights, "\"" + v->sha256 + "\"");
  }

  // ---- aliases ----

  std::vector<AliasRow> AllAliases() {
    std::lock_guard lock(db_mu);
    return db.List();
  }

  static std::string AliasFromPath(const std::string& rest) {
    if (!IsValidAlias(rest)) {
      throw BadRequest("alias '" + rest + "' is malformed (1-64 of [a-z0-9-])");
    }
    return rest;
  }

  Response PutAlias(const Request& req) {
    if (auto denied = RequireAuth(req)) return *denied;
    std::string rest = req.path.substr(std::string_view("/v1/aliases/").size());
    constexpr std::string_view kMin = "/min-version";
    if (rest.size() > kMin.size() && rest.ends_with(kMin)) {
      rest.resize(rest.size() - kMin.size());
      return PutMinVersion(AliasFromPath(rest), req);
    }
    const std::string alias = AliasFromPath(rest);
    const json j = req.JsonBody();
    if (!j.is_object()) throw BadRequest("alias: body must be a JSON object");
    for (const auto& [key, value] : j.items()) {
      if (key != "version" && key != "rollout_percent" && key != "note") {
        throw BadRequest("alias: unknown field '" + key + "'");
      }
    }
    if (!j.contains("version") || !j["version"].is_string()) {
      throw BadRequest("alias: field 'version' (a string) is required");
    }
    const std::string version = j["version"].get<std::string>();
    double percent = 100;
    if (j.contains("rollout_percent")) {
      if (!j["rollout_percent"].is_number()) {
        throw BadRequest("alias: field 'rollout_percent' must be a number");
      }
      percent = j["rollout_percent"].get<double>();
      if (!std::isfinite(percent) || percent < 0 || percent > 100) {
        throw BadRequest("alias: field 'rollout_percent' must be in [0, 100]");
      }
    }
    std::string note;
    if (j.contains("note")) {
      if (!j["note"].is_string()) throw BadRequest("alias: field 'note' must be a string");
      note = j["note"].get<std::string>();
      if (note.size() > kMaxNoteChars) {
        throw BadRequest("alias: field 'note' is longer than " + std::to_string(kMaxNoteChars));
      }
    }
    if (!nav::IsValidModelId(version) || !LoadVersion(version)) {
      throw BadRequest("alias: unknown version '" + version + "'");
    }

    AliasDb::SetResult set;
    {
      std::lock_guard lock(db_mu);
      set = db.Set(alias, version, percent, note, NowUnixS(),
                   [&](const std::optional<AliasRow>& current) {
                     RefuseBelowMinimum(current, alias, version);
                   });
    }
    const AliasRow& row = set.row;
    const bool changed = set.changed;
    if (changed) {
      spdlog::info("registry: alias {} -> {} at {}% (base {})", alias, row.version,
                   row.rollout_percent, row.base_version.empty() ? "none" : row.base_version);
      Announce(row);
    }
    json out = AliasJson(row);
    out["changed"] = changed;
    return Response::MakeJson(out);
  }

  // Throws BadRequest when `alias` (`row`, nullopt when new) has a minimum version and
  // `version` held the alias before it (a version new to the alias is above every minimum).
  // AliasDb::Set's precondition: runs with the alias locked.
  void RefuseBelowMinimum(const std::optional<AliasRow>& row, const std::string& alias,
                          const std::string& version) {
    if (!row || row->min_version.empty()) return;
    const std::optional<std::int64_t> min_seq = db.FirstSeq(alias, row->min_version);
    const std::optional<std::int64_t> seq = db.FirstSeq(alias, version);
    if (min_seq && seq && *seq < *min_seq) {
      throw BadRequest("alias: version " + version + " is below the minimum version " +
                       row->min_version + " of " + alias +
                       " (it held the alias before); lower the minimum first");
    }
  }

  // PUT /v1/aliases/<alias>/min-version {"version", "note"?}: "" clears the minimum. The
  // version must have held the alias, and must not be above what the alias assigns now (its
  // version and, during a partial rollout, its base), so that every robot keeps a version it
  // may run.
  Response PutMinVersion(const std::string& alias, const Request& req) {
    const json j = req.JsonBody();
    if (!j.is_object()) throw BadRequest("min-version: body must be a JSON object");
    for (const auto& [key, value] : j.items()) {
      if (key != "version" && key != "note") {
        throw BadRequest("min-version: unknown field '" + key + "'");
      }
    }
    if (!j.contains("version") || !j["version"].is_string()) {
      throw BadRequest("min-version: field 'version' (a string; \"\" clears it) is required");
    }
    const std::string version = j["version"].get<std::string>();
    std::string note;
    if (j.contains("note")) {
      if (!j["note"].is_string()) throw BadRequest("min-version: field 'note' must be a string");
      note = j["note"].get<std::string>();
      if (note.size() > kMaxNoteChars) {
        throw BadRequest("min-version: field 'note' is longer than " +
                         std::to_string(kMaxNoteChars));
      }
    }
    AliasDb::SetResult set;
    {
      std::lock_guard lock(db_mu);
      // Checked with the alias locked (AliasDb::Precondition); NotFoundError (404) when none.
      set = db.SetMinVersion(
          alias, version, note, NowUnixS(), [&](const std::optional<AliasRow>& current) {
            const AliasRow& row = *current;
            if (!version.empty()) {
              const std::optional<std::int64_t> min_seq = db.FirstSeq(alias, version);
              if (!min_seq) {
                throw BadRequest("min-version: version '" + version + "' never was on " + alias);
              }
              std::vector<std::string> assigned{row.version};
              if (row.rollout_percent < 100 && !row.base_version.empty()) {
                assigned.push_back(row.base_version);
              }
              for (const std::string& v : assigned) {
                if (db.FirstSeq(alias, v).value_or(0) < *min_seq) {
                  throw BadRequest("min-version: " + version + " is above " + v + ", which " +
                                   alias + " still assigns" +
                                   (v == row.version ? "" : " to robots outside its rollout") +
                                   "; move the alias first");
                }
              }
            }
          });
    }
    if (set.changed) {
      spdlog::info("registry: alias {} minimum version {}", alias,
                   version.empty() ? "cleared" : version);
    }
    json out = AliasJson(set.row);
    out["changed"] = set.changed;
    return Response::MakeJson(out);
  }

  // GET /v1/aliases/<alias> and /v1/aliases/<alias>/log
  Response GetAlias(const Request& req) {
    std::string rest = req.path.substr(std::string_view("/v1/aliases/").size());
    constexpr std::string_view kLog = "/log";
    const bool log = rest.size() > kLog.size() && rest.ends_with(kLog);
    if (log) rest.resize(rest.size() - kLog.size());
    const std::string alias = AliasFromPath(rest);
    std::lock_guard lock(db_mu);
    if (!log) return Response::MakeJson(AliasJson(db.Get(alias)));
    json entries = json::array();
    for (const AliasLogEntry& e : db.Log(alias)) {
      const bool first = e.previous_version.empty();
      entries.push_back(
          {{"seq", e.seq},
           {"alias", alias},
           {"version", e.version},
           {"rollout_percent", e.rollout_percent},
           {"base_version", e.base_version.empty() ? json(nullptr) : json(e.base_version)},
           {"previous_version", first ? json(nullptr) : json(e.previous_version)},
           {"previous_percent", first ? json(nullptr) : json(e.previous_percent)},
           {"note", e.note},
           {"changed_unix_s", e.changed_unix_s},
           {"min_version", e.min_version.empty() ? json(nullptr) : json(e.min_version)}});
    }
    return Response::MakeJson({{"alias", alias}, {"entries", entries}});
  }

  Response GetAssignment(const Request& req) {
    const auto robot_it = req.query.find("robot");
    const auto channel_it = req.query.find("channel");
    if (robot_it == req.query.end() || !IsValidRobotId(robot_it->second)) {
      throw BadRequest("assignment: query parameter 'robot' must be 1-128 printable characters");
    }
    if (channel_it == req.query.end() || !IsValidAlias(channel_it->second)) {
      throw BadRequest("assignment: query parameter 'channel' must be an alias ([a-z0-9-])");
    }
    const std::string& robot = robot_it->second;
    const std::string& channel = channel_it->second;
    std::optional<AliasRow> row;
    std::int64_t sequence = 0;
    std::optional<std::int64_t> version_seq, min_version_seq;
    const double bucket = RolloutBucket(channel, robot);
    std::string version;
    {
      std::lock_guard lock(db_mu);
      row = db.Get(channel);  // NotFoundError: 404 "no alias CHANNEL"
      version = bucket < row->rollout_percent ? row->version : row->base_version;
      sequence = db.LatestSeq(channel);
      if (!version.empty()) version_seq = db.FirstSeq(channel, version);
      if (!row->min_version.empty()) min_version_seq = db.FirstSeq(channel, row->min_version);
    }
    const bool inside = bucket < row->rollout_percent;
    if (version.empty()) {
      return Response::Error(404, "robot " + robot + " is outside the rollout of " + channel +
                                      " and the alias has no base version");
    }
    const std::optional<VersionInfo> v = LoadVersion(version);
    if (!v) throw std::runtime_error("alias " + channel + " names missing version " + version);
    if (!version_seq) throw std::runtime_error("alias " + channel + " has no log of " + version);
    Assignment a;
    a.robot = robot;
    a.channel = channel;
    a.version = version;
    a.model_name = v->kind;
    a.sha256 = v->sha256;
    a.size_bytes = v->size_bytes;
    a.manifest_sha256 = Sha256Hex(v->manifest_bytes);
    a.rollout_percent = row->rollout_percent;
    a.bucket = bucket;
    a.canary = inside && row->rollout_percent < 100;
    a.sequence = sequence;
    a.version_seq = *version_seq;
    a.min_version = row->min_version;
    a.min_version_seq = min_version_seq.value_or(0);
    a.issued_at_unix_s = NowUnixS();
    a.expires_at_unix_s = a.issued_at_unix_s + options.assignment_ttl_s;
    const SignedAssignment signed_assignment = SignAssignment(keys.private_pem, a);
    json out = json::parse(signed_assignment.statement);
    out["url"] = WeightsUrl(version);
    out["statement"] = signed_assignment.statement;
    out["signature"] = signed_assignment.signature;
    return Response::MakeJson(out);
  }

  // ---- DDS ----

  void Announce(const AliasRow& row) {
    if (!writer) return;
    try {
      const std::optional<VersionInfo> v = LoadVersion(row.version);
      if (!v) throw std::runtime_error("version " + row.version + " is missing");
      dds::Owned<erz_fleet_ModelRelease> s;
      dds::Assign(s->robot_id, "*");
      dds::Assign(s->model_name, v->kind);
      dds::Assign(s->channel, row.alias);
      dds::Assign(s->version, v->version);
      dds::Assign(s->sha256, v->sha256);
      s->size_bytes = v->size_bytes;
      dds::Assign(s->url, WeightsUrl(v->version));
      dds::Assign(s->signature, v->signature);
      s->rollout_percent = row.rollout_percent;
      writer->Write(*s);
    } catch (const std::exception& e) {
      // The alias changed all the same; agents also poll /v1/assignment.
      spdlog::error("registry: announcing alias {} failed: {}", row.alias, e.what());
    }
  }

  // The handlers that read or write the alias database answer its errors by type
  // (WithStorageErrors); the others never touch it.
  void Routes() {
    using http::RouteOptions;
    server->Route("GET", "/", WithStorageErrors([this](const Request&) {
                    return Response::MakeJson({{"service", "registry"},
                                               {"status", "ok"},
                                               {"versions", store.List().size()},
                                               {"aliases", AllAliases().size()}});
                  }));
    server->Route("GET", "/v1/public-key", [this](const Request&) {
      return Response::Bytes(keys.public_pem, "application/x-pem-file");
    });
    RouteOptions upload;
    upload.max_body_bytes = options.max_upload_bytes;
    upload.body_dir = uploads_dir();
    // Refused before the body is received: a wrong token or URL costs no transfer.
    upload.on_header = [this](const Request& req) -> std::optional<Response> {
      if (auto denied = RequireAuth(req)) return denied;
      const std::string sha = req.path.substr(std::string_view("/v1/uploads/").size());
      if (!IsSha256Hex(sha)) {
        return Response::Error(400,
                               "upload: '" + sha + "' is not a sha256 (64 lower-case hex digits)");
      }
      return std::nullopt;
    };
    server->RoutePrefix(
        "PUT", "/v1/uploads/", [this](const Request& r) { return PutUpload(r); }, upload);
    server->Route("POST", "/v1/models", [this](const Request& r) { return PostModel(r); });
    server->Route("GET", "/v1/models", [this](const Request&) { return ListModels(); });
    server->RoutePrefix("GET", "/v1/models/", [this](const Request& r) { return GetModel(r); });
    server->RoutePrefix("HEAD", "/v1/models/", [this](const Request& r) { return GetModel(r); });
    server->Route("GET", "/v1/aliases", WithStorageErrors([this](const Request&) {
                    json list = json::array();
                    for (const AliasRow& a : AllAliases()) list.push_back(AliasJson(a));
                    return Response::MakeJson({{"aliases", list}});
                  }));
    server->RoutePrefix("PUT", "/v1/aliases/",
                        WithStorageErrors([this](const Request& r) { return PutAlias(r); }));
    server->RoutePrefix("GET", "/v1/aliases/",
                        WithStorageErrors([this](const Request& r) { return GetAlias(r); }));
    server->Route("GET", "/v1/assignment",
                  WithStorageErrors([this](const Request& r) { return GetAssignment(r); }));
  }

  RegistryOptions options;
  nav::ModelStore store;
  std::unique_ptr<AliasDb> db_owner;  // SQLite DIR/registry.db or PostgreSQL (options.store)
  AliasDb& db;
  std::mutex db_mu;
  std::mutex publish_mu;
  std::mutex cache_mu;
  std::map<std::string, VersionInfo> cache;
  Ed25519KeyPair keys;
  std::string token_digest;
  std::string public_url;
  std::unique_ptr<dds::Participant> participant;
  std::unique_ptr<dds::Writer<erz_fleet_ModelRelease>> writer;
  metrics::Metrics ops_metrics;
  metrics::HttpMetrics http_metrics{ops_metrics};
  std::unique_ptr<http::EventLoop> loop;
  std::unique_ptr<http::Server> server;
  bool started = false;
  bool stopped = false;
};

Registry::Registry(RegistryOptions options) : impl_(std::make_unique<Impl>(std::move(options))) {}

Registry::~Registry() { Stop(); }

void Registry::Start() {
  Impl& d = *impl_;
  if (d.started) throw std::logic_error("Registry::Start() called twice");
  d.started = true;
  if (d.options.threads < 1) throw std::invalid_argument("Registry: threads must be >= 1");
  if (!(d.options.assignment_ttl_s > 0) || !std::isfinite(d.options.assignment_ttl_s)) {
    throw std::invalid_argument("Registry: --assignment-ttl-s must be a positive number");
  }
  d.loop = std::make_unique<http::EventLoop>(d.options.threads);
  http::ServerOptions so;
  so.address = d.options.address;
  so.port = d.options.port;
  so.max_body_bytes = kMaxJsonBodyBytes;
  so.tls = d.options.tls;
  // A 300 MB download to a slow robot takes long, but each write must make progress in this.
  so.read_timeout = std::chrono::seconds(60);
  // Fixed before the first request can be handled (handlers read it); empty means "from the
  // bound port" (PublicUrl()).
  d.public_url = d.options.public_url;
  while (!d.public_url.empty() && d.public_url.back() == '/') d.public_url.pop_back();
  so.observe = [&d](const http::Request& req, std::string_view route, int status,
                    std::chrono::nanoseconds elapsed) {
    d.http_metrics.Observe(req, route, status, elapsed);
  };
  d.server = std::make_unique<http::Server>(*d.loop, so);
  d.Routes();
  d.ops_metrics.AddCollector([&d] {
    std::size_t aliases = 0;
    {
      std::lock_guard lock(d.db_mu);
      aliases = d.db.List().size();
    }
    auto family = metrics::GaugeFamily("erz_registry_aliases", "Aliases (channels) defined.");
    metrics::AddSample(family, {}, static_cast<double>(aliases));
    std::vector<prometheus::MetricFamily> out{family};
    if (d.participant) out.push_back(metrics::DdsTraffic(*d.participant));
    return out;
  });
  // Ready when the alias database answers (and, announcing, the DDS writer exists).
  metrics::AddOpsRoutes(*d.server, d.ops_metrics, [&d]() -> std::string {
    if (d.options.announce && !d.writer) return "DDS participant not up";
    try {
      std::lock_guard lock(d.db_mu);
      d.db.List();
    } catch (const std::exception& e) {
      return std::string("alias database: ") + e.what();
    }
    return "";
  });
  d.server->Start();
  // Late joiners get these from the writer's transient-local history.
  for (const AliasRow& a : d.AllAliases()) d.Announce(a);
}

void Registry::Stop() {
  Impl& d = *impl_;
  if (d.stopped) return;
  d.stopped = true;
  if (d.server) d.server->Stop();
  if (d.loop) d.loop->Stop();
}

std::uint16_t Registry::port() const { return impl_->server ? impl_->server->port() : 0; }

std::string Registry::public_key_pem() const { return impl_->keys.public_pem; }

}  // namespace erz::registry
