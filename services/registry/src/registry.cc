// The registry server (registry/registry.h): HTTP handlers over the model store, SQLite for the
// aliases and their log, Ed25519 signatures, DDS announcements.
//
// Concurrency: handlers run on the server's loop threads. The database connection is one,
// behind db_mu; publishing a version is serialised by publish_mu (so "exists already?" and the
// rename cannot interleave); the version cache (versions are immutable) by cache_mu; the DDS
// writer is thread-safe.
#include "registry/registry.h"

#include <fcntl.h>
#include <openssl/crypto.h>
#include <spdlog/spdlog.h>
#include <sqlite3.h>
#include <unistd.h>

#include <algorithm>
#include <cmath>
#include <fstream>
#include <map>
#include <mutex>
#include <optional>
#include <sstream>

#include "common/clock.h"
#include "common/dds.h"
#include "common/http.h"
#include "nav/model_store.h"
#include "registry/signing.h"
#include "storage/blob_store.h"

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

std::string ReadFile(const fs::path& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) throw std::runtime_error("cannot read " + path.string());
  std::ostringstream s;
  s << in.rdbuf();
  return s.str();
}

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

std::string Sha256Digest(std::string_view s) { return storage::Sha256Hex(s); }

void FsyncPath(const fs::path& path, bool directory) {
  const int fd = ::open(path.c_str(), (directory ? O_RDONLY | O_DIRECTORY : O_RDONLY) | O_CLOEXEC);
  if (fd < 0) {
    if (directory) return;  // best effort for directories
    throw std::runtime_error("cannot open " + path.string() + " to sync it");
  }
  const int rc = ::fsync(fd);
  ::close(fd);
  if (rc != 0 && !directory) throw std::runtime_error("fsync " + path.string() + " failed");
}

// ---- SQLite: a statement with RAII, enough for the two tables ----

class Db {
 public:
  explicit Db(const fs::path& path) {
    if (sqlite3_open_v2(path.c_str(), &db_, SQLITE_OPEN_READWRITE | SQLITE_OPEN_CREATE, nullptr) !=
        SQLITE_OK) {
      const std::string msg = db_ ? sqlite3_errmsg(db_) : "out of memory";
      sqlite3_close(db_);
      throw std::runtime_error("registry: cannot open " + path.string() + ": " + msg);
    }
    sqlite3_busy_timeout(db_, 5000);
    path_ = path.string();
  }
  ~Db() { sqlite3_close_v2(db_); }
  Db(const Db&) = delete;
  Db& operator=(const Db&) = delete;

  void Exec(const std::string& sql) {
    char* err = nullptr;
    if (sqlite3_exec(db_, sql.c_str(), nullptr, nullptr, &err) != SQLITE_OK) {
      const std::string msg = err ? err : sqlite3_errmsg(db_);
      sqlite3_free(err);
      throw std::runtime_error("registry: " + path_ + ": " + msg);
    }
  }

  class Stmt {
   public:
    Stmt(Db& db, const char* sql) : db_(db) {
      if (sqlite3_prepare_v2(db.db_, sql, -1, &stmt_, nullptr) != SQLITE_OK) db.Throw("prepare");
    }
    ~Stmt() { sqlite3_finalize(stmt_); }
    Stmt(const Stmt&) = delete;
    Stmt& operator=(const Stmt&) = delete;
    Stmt& Bind(int i, const std::string& v) {
      sqlite3_bind_text(stmt_, i, v.data(), static_cast<int>(v.size()), SQLITE_TRANSIENT);
      return *this;
    }
    Stmt& Bind(int i, double v) {
      sqlite3_bind_double(stmt_, i, v);
      return *this;
    }
    bool Step() {
      const int rc = sqlite3_step(stmt_);
      if (rc == SQLITE_ROW) return true;
      if (rc == SQLITE_DONE) return false;
      db_.Throw("step");
    }
    std::string Text(int col) const {
      const auto* p = sqlite3_column_text(stmt_, col);
      return p ? std::string(reinterpret_cast<const char*>(p),
                             static_cast<std::size_t>(sqlite3_column_bytes(stmt_, col)))
               : std::string();
    }
    double Double(int col) const { return sqlite3_column_double(stmt_, col); }
    std::int64_t Int(int col) const { return sqlite3_column_int64(stmt_, col); }

   private:
    Db& db_;
    sqlite3_stmt* stmt_ = nullptr;
  };

  [[noreturn]] void Throw(const char* op) {
    throw std::runtime_error("registry: " + path_ + ": " + op + ": " + sqlite3_errmsg(db_));
  }

 private:
  sqlite3* db_ = nullptr;
  std::string path_;
};

// The schema, version 1. alias_log refuses UPDATE and DELETE, so the history cannot be
// rewritten through SQL either.
constexpr const char* kSchema = R"sql(
CREATE TABLE IF NOT EXISTS aliases(
  alias TEXT PRIMARY KEY,
  version TEXT NOT NULL,
  rollout_percent REAL NOT NULL,
  base_version TEXT NOT NULL,
  note TEXT NOT NULL,
  updated_unix_s REAL NOT NULL);
CREATE TABLE IF NOT EXISTS alias_log(
  seq INTEGER PRIMARY KEY AUTOINCREMENT,
  alias TEXT NOT NULL,
  version TEXT NOT NULL,
  rollout_percent REAL NOT NULL,
  base_version TEXT NOT NULL,
  previous_version TEXT NOT NULL,
  previous_percent REAL,
  note TEXT NOT NULL,
  changed_unix_s REAL NOT NULL);
CREATE INDEX IF NOT EXISTS alias_log_by_alias ON alias_log(alias, seq);
CREATE TRIGGER IF NOT EXISTS alias_log_no_update BEFORE UPDATE ON alias_log
  BEGIN SELECT RAISE(ABORT, 'alias_log is append-only'); END;
CREATE TRIGGER IF NOT EXISTS alias_log_no_delete BEFORE DELETE ON alias_log
  BEGIN SELECT RAISE(ABORT, 'alias_log is append-only'); END;
)sql";

struct AliasRow {
  std::string alias, version, base_version, note;
  double rollout_percent = 100;
  double updated_unix_s = 0;

  json ToJson() const {
    return {{"alias", alias},
            {"version", version},
            {"rollout_percent", rollout_percent},
            {"base_version", base_version.empty() ? json(nullptr) : json(base_version)},
            {"note", note},
            {"updated_unix_s", updated_unix_s}};
  }
};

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
      : options(std::move(o)), store(options.data_dir), db(PrepareDir(options.data_dir)) {
    db.Exec("PRAGMA journal_mode=WAL; PRAGMA synchronous=FULL;");
    db.Exec("BEGIN IMMEDIATE;");
    try {
      Db::Stmt v(db, "PRAGMA user_version");
      v.Step();
      const std::int64_t version = v.Int(0);
      if (version > 1) {
        throw std::runtime_error("registry: " + (options.data_dir / "registry.db").string() +
                                 " has schema version " + std::to_string(version) +
                                 ", newer than this build (1)");
      }
      db.Exec(kSchema);
      db.Exec("PRAGMA user_version = 1; COMMIT;");
    } catch (...) {
      db.Exec("ROLLBACK;");
      throw;
    }
    keys = LoadOrCreateKeyPair(options.data_dir / "keys");
    token_digest = options.token.empty() ? "" : Sha256Digest(options.token);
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
    const std::string given = Sha256Digest(std::string_view(header).substr(kScheme.size()));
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
      nav::WriteFileAtomic(sig_path, v.signature);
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
    return "http://" + options.address + ":" + std::to_string(server ? server->port() : 0);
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
    if (!storage::IsSha256Hex(sha)) {
      throw BadRequest("upload: '" + sha + "' is not a sha256 (64 lower-case hex digits)");
    }
    if (req.body_file.empty()) throw BadRequest("upload: the body (the weights) is empty");
    const std::string actual = storage::Sha256HexOfFile(req.body_file);
    if (actual != sha) {
      throw BadRequest("upload: sha256 mismatch: the body hashes to " + actual + ", the URL says " +
                       sha);
    }
    std::error_code ec;
    const std::uint64_t size = fs::file_size(req.body_file, ec);
    FsyncPath(req.body_file, false);
    fs::rename(req.body_file, uploads_dir() / sha);
    FsyncPath(uploads_dir(), true);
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
      nav::WriteFileAtomic(staged / "manifest.json", bytes);
      nav::WriteFileAtomic(staged / "signature", SignEd25519(keys.private_pem, bytes));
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

  std::optional<AliasRow> ReadAlias(const std::string& alias) {
    Db::Stmt s(db,
               "SELECT alias, version, rollout_percent, base_version, note, updated_unix_s "
               "FROM aliases WHERE alias = ?");
    s.Bind(1, alias);
    if (!s.Step()) return std::nullopt;
    return Row(s);
  }

  static AliasRow Row(const Db::Stmt& s) {
    AliasRow a;
    a.alias = s.Text(0);
    a.version = s.Text(1);
    a.rollout_percent = s.Double(2);
    a.base_version = s.Text(3);
    a.note = s.Text(4);
    a.updated_unix_s = s.Double(5);
    return a;
  }

  std::vector<AliasRow> AllAliases() {
    std::lock_guard lock(db_mu);
    Db::Stmt s(db,
               "SELECT alias, version, rollout_percent, base_version, note, updated_unix_s "
               "FROM aliases ORDER BY alias");
    std::vector<AliasRow> out;
    while (s.Step()) out.push_back(Row(s));
    return out;
  }

  static std::string AliasFromPath(const std::string& rest) {
    if (!IsValidAlias(rest)) {
      throw BadRequest("alias '" + rest + "' is malformed (1-64 of [a-z0-9-])");
    }
    return rest;
  }

  Response PutAlias(const Request& req) {
    if (auto denied = RequireAuth(req)) return *denied;
    const std::string alias =
        AliasFromPath(req.path.substr(std::string_view("/v1/aliases/").size()));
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

    AliasRow row;
    bool changed = true;
    {
      std::lock_guard lock(db_mu);
      db.Exec("BEGIN IMMEDIATE;");
      try {
        const std::optional<AliasRow> current = ReadAlias(alias);
        row.alias = alias;
        row.version = version;
        row.rollout_percent = percent;
        row.note = note;
        row.updated_unix_s = NowUnixS();
        // The base is what every robot had before this rollout began: the previous version
        // once it reached 100 %, else the previous base (a replaced partial rollout never
        // became anybody's fallback).
        if (!current) {
          row.base_version = "";
        } else if (current->version == version) {
          row.base_version = current->base_version;
        } else if (current->rollout_percent >= 100) {
          row.base_version = current->version;
        } else {
          row.base_version = current->base_version;
        }
        if (current && current->version == version && current->rollout_percent == percent) {
          changed = false;  // the same state again: nothing to log or announce
          row = *current;
        } else {
          Db::Stmt up(db,
                      "INSERT OR REPLACE INTO aliases(alias, version, rollout_percent, "
                      "base_version, note, updated_unix_s) VALUES (?, ?, ?, ?, ?, ?)");
          up.Bind(1, row.alias).Bind(2, row.version).Bind(3, row.rollout_percent);
          up.Bind(4, row.base_version).Bind(5, row.note).Bind(6, row.updated_unix_s);
          up.Step();
          Db::Stmt log(db,
                       "INSERT INTO alias_log(alias, version, rollout_percent, base_version, "
                       "previous_version, previous_percent, note, changed_unix_s) "
                       "VALUES (?, ?, ?, ?, ?, ?, ?, ?)");
          log.Bind(1, row.alias).Bind(2, row.version).Bind(3, row.rollout_percent);
          log.Bind(4, row.base_version).Bind(5, current ? current->version : std::string());
          if (current) log.Bind(6, current->rollout_percent);
          log.Bind(7, row.note).Bind(8, row.updated_unix_s);
          log.Step();
        }
        db.Exec("COMMIT;");
      } catch (...) {
        db.Exec("ROLLBACK;");
        throw;
      }
    }
    if (changed) {
      spdlog::info("registry: alias {} -> {} at {}% (base {})", alias, row.version,
                   row.rollout_percent, row.base_version.empty() ? "none" : row.base_version);
      Announce(row);
    }
    json out = row.ToJson();
    out["changed"] = changed;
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
    const std::optional<AliasRow> row = ReadAlias(alias);
    if (!log) {
      if (!row) return Response::Error(404, "no alias " + alias);
      return Response::MakeJson(row->ToJson());
    }
    Db::Stmt s(db,
               "SELECT seq, version, rollout_percent, base_version, previous_version, "
               "previous_percent, note, changed_unix_s FROM alias_log WHERE alias = ? "
               "ORDER BY seq");
    s.Bind(1, alias);
    json entries = json::array();
    while (s.Step()) {
      const std::string previous = s.Text(4);
      entries.push_back({{"seq", s.Int(0)},
                         {"alias", alias},
                         {"version", s.Text(1)},
                         {"rollout_percent", s.Double(2)},
                         {"base_version", s.Text(3).empty() ? json(nullptr) : json(s.Text(3))},
                         {"previous_version", previous.empty() ? json(nullptr) : json(previous)},
                         {"previous_percent", previous.empty() ? json(nullptr) : json(s.Double(5))},
                         {"note", s.Text(6)},
                         {"changed_unix_s", s.Double(7)}});
    }
    if (!row && entries.empty()) return Response::Error(404, "no alias " + alias);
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
    {
      std::lock_guard lock(db_mu);
      row = ReadAlias(channel);
    }
    if (!row) return Response::Error(404, "no alias " + channel);
    const double bucket = RolloutBucket(channel, robot);
    const bool inside = bucket < row->rollout_percent;
    const std::string version = inside ? row->version : row->base_version;
    if (version.empty()) {
      return Response::Error(404, "robot " + robot + " is outside the rollout of " + channel +
                                      " and the alias has no base version");
    }
    const std::optional<VersionInfo> v = LoadVersion(version);
    if (!v) throw std::runtime_error("alias " + channel + " names missing version " + version);
    return Response::MakeJson({{"channel", channel},
                               {"robot", robot},
                               {"version", version},
                               {"model_name", v->kind},
                               {"sha256", v->sha256},
                               {"size_bytes", v->size_bytes},
                               {"url", WeightsUrl(version)},
                               {"rollout_percent", row->rollout_percent},
                               {"bucket", bucket},
                               {"canary", inside && row->rollout_percent < 100}});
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

  void Routes() {
    using http::RouteOptions;
    server->Route("GET", "/", [this](const Request&) {
      return Response::MakeJson({{"service", "registry"},
                                 {"status", "ok"},
                                 {"versions", store.List().size()},
                                 {"aliases", AllAliases().size()}});
    });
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
      if (!storage::IsSha256Hex(sha)) {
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
    server->Route("GET", "/v1/aliases", [this](const Request&) {
      json list = json::array();
      for (const AliasRow& a : AllAliases()) list.push_back(a.ToJson());
      return Response::MakeJson({{"aliases", list}});
    });
    server->RoutePrefix("PUT", "/v1/aliases/", [this](const Request& r) { return PutAlias(r); });
    server->RoutePrefix("GET", "/v1/aliases/", [this](const Request& r) { return GetAlias(r); });
    server->Route("GET", "/v1/assignment", [this](const Request& r) { return GetAssignment(r); });
  }

  RegistryOptions options;
  nav::ModelStore store;
  Db db;
  std::mutex db_mu;
  std::mutex publish_mu;
  std::mutex cache_mu;
  std::map<std::string, VersionInfo> cache;
  Ed25519KeyPair keys;
  std::string token_digest;
  std::string public_url;
  std::unique_ptr<dds::Participant> participant;
  std::unique_ptr<dds::Writer<erz_fleet_ModelRelease>> writer;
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
  d.loop = std::make_unique<http::EventLoop>(d.options.threads);
  http::ServerOptions so;
  so.address = d.options.address;
  so.port = d.options.port;
  so.max_body_bytes = kMaxJsonBodyBytes;
  // A 300 MB download to a slow robot takes long, but each write must make progress in this.
  so.read_timeout = std::chrono::seconds(60);
  // Fixed before the first request can be handled (handlers read it); empty means "from the
  // bound port" (PublicUrl()).
  d.public_url = d.options.public_url;
  while (!d.public_url.empty() && d.public_url.back() == '/') d.public_url.pop_back();
  d.server = std::make_unique<http::Server>(*d.loop, so);
  d.Routes();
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
