// The SQLite implementation of Store, and OpenStore.
//
// Schema: episodes have an integer key (pk) that the stream tables reference, so a sample row
// carries 8 bytes of key instead of the episode id string; every child table cascades on
// episode delete. Migrations are an ordered list of SQL steps (kMigrations); never edit a
// released step, append a new one.
//
// Concurrency: one connection per Store, guarded by a recursive mutex so WithTransaction can
// hold it across the calls `fn` makes. Writes take SQLite's write lock up front
// (BEGIN IMMEDIATE), so two writers never deadlock upgrading read locks; busy_timeout makes
// other processes wait for it.
//
// Job queue: every lease operation runs in one write transaction, so checking the lease and
// acting on it cannot be split by another worker's claim. CompleteJob runs the caller's commit
// inside that transaction; the calls it makes on this Store nest as savepoints (same thread,
// recursive mutex). Fencing tokens come from the one-row job_tokens counter.
#include <sqlite3.h>

#include <algorithm>
#include <cmath>
#include <condition_variable>
#include <cstdio>
#include <functional>
#include <mutex>
#include <set>
#include <span>
#include <stdexcept>
#include <string>

#include "common/sha256.h"
#include "imu_blocks.h"
#include "pg_store.h"
#include "storage/pg_db.h"
#include "storage/sqlite_db.h"
#include "storage/store.h"
#include "store_checks.h"

namespace erz::storage {
namespace {

using sqlite::Db;
using sqlite::WriteScope;
using namespace internal;  // NOLINT: the shared checks read as part of this file

constexpr std::string_view kMigrations[] = {
    // 1: robots, episodes, chunks, streams, frames, pipeline work.
    R"sql(
CREATE TABLE robots(
  id TEXT PRIMARY KEY,
  created_unix_s REAL NOT NULL,
  meta TEXT NOT NULL DEFAULT '{}'
);
CREATE TABLE episodes(
  pk INTEGER PRIMARY KEY,
  id TEXT NOT NULL UNIQUE,
  robot_id TEXT NOT NULL REFERENCES robots(id) ON DELETE RESTRICT,
  source TEXT NOT NULL CHECK(source IN ('teleop', 'frodobots', 'sim')),
  status TEXT NOT NULL CHECK(status IN ('receiving', 'complete', 'failed')),
  started_unix_s REAL NOT NULL,
  ended_unix_s REAL,
  duration_s REAL NOT NULL DEFAULT 0,
  n_samples INTEGER NOT NULL DEFAULT 0,
  n_frames INTEGER NOT NULL DEFAULT 0,
  distance_m REAL NOT NULL DEFAULT 0,
  meta TEXT NOT NULL DEFAULT '{}'
);
CREATE INDEX episodes_by_robot ON episodes(robot_id, started_unix_s);
CREATE INDEX episodes_by_start ON episodes(started_unix_s);
CREATE TABLE chunks(
  episode INTEGER NOT NULL REFERENCES episodes(pk) ON DELETE CASCADE,
  seq INTEGER NOT NULL CHECK(seq >= 0),
  sha256 TEXT NOT NULL,
  size_bytes INTEGER NOT NULL CHECK(size_bytes >= 0),
  received_unix_s REAL NOT NULL,
  PRIMARY KEY(episode, seq)
) WITHOUT ROWID;
CREATE TABLE control_samples(
  episode INTEGER NOT NULL REFERENCES episodes(pk) ON DELETE CASCADE,
  t_unix_s REAL NOT NULL,
  linear REAL, angular REAL,
  rpm_1 REAL, rpm_2 REAL, rpm_3 REAL, rpm_4 REAL,
  sent_unix_s REAL, applied_unix_s REAL
);
CREATE INDEX control_by_time ON control_samples(episode, t_unix_s);
CREATE TABLE gps_samples(
  episode INTEGER NOT NULL REFERENCES episodes(pk) ON DELETE CASCADE,
  t_unix_s REAL NOT NULL,
  lat_deg REAL, lon_deg REAL, signal REAL
);
CREATE INDEX gps_by_time ON gps_samples(episode, t_unix_s);
CREATE TABLE imu_samples(
  episode INTEGER NOT NULL REFERENCES episodes(pk) ON DELETE CASCADE,
  t_unix_s REAL NOT NULL,
  kind TEXT NOT NULL CHECK(kind IN ('accel', 'gyro', 'mag', 'compass')),
  x REAL, y REAL, z REAL
);
CREATE INDEX imu_by_time ON imu_samples(episode, t_unix_s);
CREATE TABLE frames(
  episode INTEGER NOT NULL REFERENCES episodes(pk) ON DELETE CASCADE,
  camera TEXT NOT NULL CHECK(camera IN ('front', 'rear')),
  seq INTEGER NOT NULL,
  t_unix_s REAL NOT NULL,
  blob_sha256 TEXT NOT NULL,
  media TEXT NOT NULL CHECK(media IN ('jpeg', 'hls-segment')),
  index_in_blob INTEGER NOT NULL CHECK(index_in_blob >= 0),
  width INTEGER NOT NULL,
  height INTEGER NOT NULL,
  PRIMARY KEY(episode, camera, seq)
);
CREATE INDEX frames_by_time ON frames(episode, t_unix_s);
CREATE TABLE pipeline_work(
  episode INTEGER NOT NULL REFERENCES episodes(pk) ON DELETE CASCADE,
  stage TEXT NOT NULL,
  state TEXT NOT NULL CHECK(state IN ('queued', 'underway', 'completed', 'failed', 'canceled')),
  created_unix_s REAL NOT NULL,
  updated_unix_s REAL NOT NULL,
  PRIMARY KEY(episode, stage)
);
CREATE INDEX pipeline_work_by_state ON pipeline_work(state, created_unix_s);
)sql",
    // 2: the job queue and stage outputs.
    R"sql(
CREATE TABLE jobs(
  id INTEGER PRIMARY KEY,
  kind TEXT NOT NULL CHECK(kind != ''),
  payload TEXT NOT NULL DEFAULT '{}',
  priority INTEGER NOT NULL DEFAULT 0,
  dedupe_key TEXT NOT NULL DEFAULT '',
  state TEXT NOT NULL CHECK(state IN ('queued', 'running', 'done', 'failed', 'dead')),
  attempts INTEGER NOT NULL DEFAULT 0 CHECK(attempts >= 0),
  max_attempts INTEGER NOT NULL CHECK(max_attempts >= 1),
  backoff_s REAL NOT NULL CHECK(backoff_s >= 0),
  created_unix_s REAL NOT NULL,
  updated_unix_s REAL NOT NULL,
  run_after_unix_s REAL NOT NULL,
  worker TEXT NOT NULL DEFAULT '',
  lease_token INTEGER NOT NULL DEFAULT 0,
  lease_until_unix_s REAL,
  heartbeat_unix_s REAL,
  error TEXT NOT NULL DEFAULT '',
  result TEXT
);
CREATE UNIQUE INDEX jobs_by_dedupe_key ON jobs(dedupe_key) WHERE dedupe_key != '';
CREATE INDEX jobs_claimable ON jobs(state, priority, run_after_unix_s);
-- The last fencing token handed out. A counter of its own (not MAX(lease_token)) so tokens
-- keep increasing whatever happens to the jobs rows.
CREATE TABLE job_tokens(
  one INTEGER PRIMARY KEY CHECK(one = 1),
  last INTEGER NOT NULL
);
INSERT INTO job_tokens(one, last) VALUES(1, 0);
CREATE TABLE stage_outputs(
  episode INTEGER NOT NULL REFERENCES episodes(pk) ON DELETE CASCADE,
  stage TEXT NOT NULL CHECK(stage != ''),
  version INTEGER NOT NULL CHECK(version >= 1),
  params TEXT NOT NULL DEFAULT '{}',
  summary TEXT NOT NULL DEFAULT '{}',
  data BLOB NOT NULL,
  created_unix_s REAL NOT NULL,
  job_id INTEGER NOT NULL DEFAULT 0,
  PRIMARY KEY(episode, stage, version)
);
)sql",
    // 3: the control plane's users and access tokens (tokens kept only as their SHA-256).
    R"sql(
CREATE TABLE users(
  name TEXT PRIMARY KEY CHECK(name != ''),
  role TEXT NOT NULL CHECK(role IN ('admin', 'operator', 'gamer', 'viewer')),
  password_hash TEXT NOT NULL CHECK(password_hash != ''),
  created_unix_s REAL NOT NULL
);
CREATE TABLE access_tokens(
  hash TEXT PRIMARY KEY CHECK(length(hash) = 64),
  kind TEXT NOT NULL CHECK(kind IN ('api', 'session')),
  subject TEXT NOT NULL CHECK(subject != ''),
  role TEXT NOT NULL CHECK(role IN ('admin', 'operator', 'gamer', 'viewer')),
  created_unix_s REAL NOT NULL,
  expires_unix_s REAL
);
CREATE INDEX access_tokens_by_subject ON access_tokens(subject, kind);
CREATE INDEX access_tokens_by_expiry ON access_tokens(expires_unix_s);
)sql",
    // 4: missions dispatched through fleetd with their history, and the append-only audit log.
    R"sql(
CREATE TABLE missions(
  id TEXT PRIMARY KEY CHECK(id != ''),
  robot_id TEXT NOT NULL CHECK(robot_id != ''),
  waypoints TEXT NOT NULL,
  dispatched_by TEXT NOT NULL CHECK(dispatched_by != ''),
  created_unix_s REAL NOT NULL,
  state TEXT NOT NULL CHECK(state IN ('dispatched', 'queued', 'underway', 'completed', 'failed',
                                      'canceled')),
  message TEXT NOT NULL DEFAULT '',
  policy TEXT NOT NULL DEFAULT '',
  waypoint_index INTEGER NOT NULL DEFAULT 0,
  progress REAL NOT NULL DEFAULT 0,
  distance_left_m REAL,
  updated_unix_s REAL
);
CREATE INDEX missions_by_robot ON missions(robot_id, created_unix_s);
CREATE INDEX missions_by_time ON missions(created_unix_s);
CREATE TABLE mission_events(
  seq INTEGER PRIMARY KEY AUTOINCREMENT,
  mission_id TEXT NOT NULL REFERENCES missions(id) ON DELETE CASCADE,
  t_unix_s REAL NOT NULL,
  event TEXT NOT NULL CHECK(event != ''),
  actor TEXT NOT NULL,
  message TEXT NOT NULL DEFAULT ''
);
CREATE INDEX mission_events_by_mission ON mission_events(mission_id, seq);
CREATE TABLE audit(
  id INTEGER PRIMARY KEY AUTOINCREMENT,
  t_unix_s REAL NOT NULL,
  actor TEXT NOT NULL CHECK(actor != ''),
  action TEXT NOT NULL CHECK(action != ''),
  target TEXT NOT NULL DEFAULT '',
  detail TEXT NOT NULL DEFAULT '{}'
);
CREATE TRIGGER audit_is_append_only_update BEFORE UPDATE ON audit
BEGIN SELECT RAISE(ABORT, 'the audit log is append-only'); END;
CREATE TRIGGER audit_is_append_only_delete BEFORE DELETE ON audit
BEGIN SELECT RAISE(ABORT, 'the audit log is append-only'); END;
)sql",
    // 5: checkpoint games and their scores.
    R"sql(
CREATE TABLE games(
  id TEXT PRIMARY KEY CHECK(id != ''),
  robot_id TEXT NOT NULL CHECK(robot_id != ''),
  player TEXT NOT NULL CHECK(player != ''),
  created_unix_s REAL NOT NULL,
  state TEXT NOT NULL CHECK(state IN ('starting', 'playing', 'won', 'ended', 'failed')),
  checkpoints TEXT NOT NULL DEFAULT '[]',
  total INTEGER NOT NULL DEFAULT 0,
  reached INTEGER NOT NULL DEFAULT 0,
  duration_s REAL NOT NULL DEFAULT 0,
  score REAL NOT NULL DEFAULT 0,
  message TEXT NOT NULL DEFAULT '',
  updated_unix_s REAL
);
CREATE INDEX games_by_time ON games(created_unix_s);
CREATE INDEX games_by_score ON games(score);
)sql",
    // 6: the job archive (Store::ArchiveJobs): done jobs moved out of the live table, every
    // field kept, and their number per kind (so counting does not scan the archive).
    R"sql(
CREATE TABLE jobs_archive(
  id INTEGER PRIMARY KEY,
  kind TEXT NOT NULL CHECK(kind != ''),
  payload TEXT NOT NULL DEFAULT '{}',
  priority INTEGER NOT NULL DEFAULT 0,
  dedupe_key TEXT NOT NULL DEFAULT '',
  state TEXT NOT NULL CHECK(state = 'done'),
  attempts INTEGER NOT NULL DEFAULT 0 CHECK(attempts >= 0),
  max_attempts INTEGER NOT NULL CHECK(max_attempts >= 1),
  backoff_s REAL NOT NULL CHECK(backoff_s >= 0),
  created_unix_s REAL NOT NULL,
  updated_unix_s REAL NOT NULL,
  run_after_unix_s REAL NOT NULL,
  worker TEXT NOT NULL DEFAULT '',
  lease_token INTEGER NOT NULL DEFAULT 0,
  lease_until_unix_s REAL,
  heartbeat_unix_s REAL,
  error TEXT NOT NULL DEFAULT '',
  result TEXT
);
CREATE UNIQUE INDEX jobs_archive_by_dedupe_key ON jobs_archive(dedupe_key) WHERE dedupe_key != '';
CREATE TABLE jobs_archive_counts(
  kind TEXT PRIMARY KEY,
  n INTEGER NOT NULL CHECK(n >= 0)
);
)sql",
    // 7: frames of media "chunk" (the JPEG inside an episode chunk blob, what ingest stores
    // since): SQLite cannot alter a CHECK, so the table is rebuilt with the same rows.
    R"sql(
CREATE TABLE frames_v7(
  episode INTEGER NOT NULL REFERENCES episodes(pk) ON DELETE CASCADE,
  camera TEXT NOT NULL CHECK(camera IN ('front', 'rear')),
  seq INTEGER NOT NULL,
  t_unix_s REAL NOT NULL,
  blob_sha256 TEXT NOT NULL,
  media TEXT NOT NULL CHECK(media IN ('jpeg', 'hls-segment', 'chunk')),
  index_in_blob INTEGER NOT NULL CHECK(index_in_blob >= 0),
  width INTEGER NOT NULL,
  height INTEGER NOT NULL,
  PRIMARY KEY(episode, camera, seq)
);
INSERT INTO frames_v7(episode, camera, seq, t_unix_s, blob_sha256, media, index_in_blob, width,
                      height)
  SELECT episode, camera, seq, t_unix_s, blob_sha256, media, index_in_blob, width, height
  FROM frames;
DROP TABLE frames;
ALTER TABLE frames_v7 RENAME TO frames;
CREATE INDEX frames_by_time ON frames(episode, t_unix_s);
)sql",
    // 8: IMU samples in blocks of up to 4096, one row each (imu_blocks.h); imu_samples keeps
    // the rows stored before.
    R"sql(
CREATE TABLE imu_blocks(
  episode INTEGER NOT NULL REFERENCES episodes(pk) ON DELETE CASCADE,
  first_t_unix_s REAL NOT NULL,
  n INTEGER NOT NULL CHECK(n > 0),
  data BLOB NOT NULL
);
CREATE INDEX imu_blocks_by_episode ON imu_blocks(episode, first_t_unix_s);
)sql",
};

// Binds bytes as a BLOB without copying them (the caller steps before `bytes` goes away). A
// null pointer would bind NULL, so an empty blob gets a valid one.
void BindBlob(sqlite::Stmt& s, int i, std::span<const std::uint8_t> bytes) {
  static const std::uint8_t kNone = 0;
  int rc = sqlite3_bind_blob64(s.raw(), i, bytes.empty() ? &kNone : bytes.data(), bytes.size(),
                               SQLITE_STATIC);
  if (rc != SQLITE_OK) sqlite::ThrowSqlite(sqlite3_db_handle(s.raw()), rc, "bind");
}

std::vector<std::uint8_t> BlobColumn(sqlite::Stmt& s, int col) {
  const auto* p = static_cast<const std::uint8_t*>(sqlite3_column_blob(s.raw(), col));
  const int n = sqlite3_column_bytes(s.raw(), col);
  if (!p || n <= 0) return {};
  return std::vector<std::uint8_t>(p, p + n);
}

class SqliteStore final : public Store {
 public:
  SqliteStore(const std::filesystem::path& dir, const std::filesystem::path& blob_dir,
              const StoreOptions& options)
      : blobs_(blob_dir),
        db_(dir / "fleet.db", options.busy_timeout_ms),
        clock_(options.clock ? options.clock : std::function<double()>(erz::NowUnixS)) {
    // The job queue claims with UPDATE ... RETURNING (SQLite 3.35).
    if (sqlite3_libversion_number() < 3035000) {
      throw StorageError("open " + (dir / "fleet.db").string() + ": SQLite " +
                         sqlite3_libversion() + " is too old; 3.35 or newer is needed");
    }
    version_ = db_.Migrate(kMigrations, "open " + (dir / "fleet.db").string());
  }

  BlobStore& blobs() override { return blobs_; }

  int schema_version() override {
    Lock lock(mu_);
    return version_;
  }

  void WithTransaction(const std::function<void()>& fn) override {
    Lock lock(mu_);
    WriteScope tx(db_, "WithTransaction");
    fn();
    tx.Commit();
  }

  // ---- Robots ----

  void UpsertRobot(const Robot& robot) override {
    constexpr std::string_view op = "UpsertRobot";
    RequireNonEmpty(op, "id", robot.id);
    RequireFinite(op, "created_unix_s", robot.created_unix_s);
    Lock lock(mu_);
    WriteScope tx(db_, op);
    auto s = db_.Prepare(
        "INSERT INTO robots(id, created_unix_s, meta) VALUES(?1, ?2, ?3) "
        "ON CONFLICT(id) DO UPDATE SET meta = excluded.meta",
        op);
    s->Bind(1, robot.id);
    s->Bind(2, robot.created_unix_s == 0 ? Now() : robot.created_unix_s);
    s->Bind(3, robot.meta.dump());
    s->Run(op);
    tx.Commit();
  }

  std::optional<Robot> GetRobot(const std::string& id) override {
    Lock lock(mu_);
    auto s = db_.Prepare("SELECT id, created_unix_s, meta FROM robots WHERE id = ?1", "GetRobot");
    s->Bind(1, id);
    if (!s->Step("GetRobot")) return std::nullopt;
    return RobotRow(*s);
  }

  std::vector<Robot> ListRobots() override {
    Lock lock(mu_);
    auto s = db_.Prepare("SELECT id, created_unix_s, meta FROM robots ORDER BY id", "ListRobots");
    std::vector<Robot> out;
    while (s->Step("ListRobots")) out.push_back(RobotRow(*s));
    return out;
  }

  // ---- Episodes ----

  void CreateEpisode(const Episode& e) override {
    constexpr std::string_view op = "CreateEpisode";
    RequireNonEmpty(op, "id", e.id);
    RequireNonEmpty(op, "robot_id", e.robot_id);
    RequireOneOf(op, "source", e.source, kSources);
    RequireOneOf(op, "status", e.status, kStatuses);
    RequireFinite(op, "started_unix_s", e.started_unix_s);
    if (std::isinf(e.ended_unix_s)) RequireFinite(op, "ended_unix_s", e.ended_unix_s);
    RequireFinite(op, "duration_s", e.duration_s);
    RequireFinite(op, "distance_m", e.distance_m);
    RequireNonNegative(op, "n_samples", e.n_samples);
    RequireNonNegative(op, "n_frames", e.n_frames);
    const std::string what = std::string(op) + "(" + e.id + ")";
    Lock lock(mu_);
    WriteScope tx(db_, what);
    if (EpisodePk(e.id)) throw AlreadyExistsError(what + ": an episode with this id exists");
    if (!RobotExists(e.robot_id)) {
      throw NotFoundError(what + ": no robot '" + e.robot_id + "' (UpsertRobot first)");
    }
    auto s = db_.Prepare(
        "INSERT INTO episodes(id, robot_id, source, status, started_unix_s, ended_unix_s, "
        "duration_s, n_samples, n_frames, distance_m, meta) "
        "VALUES(?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11)",
        what);
    s->Bind(1, e.id);
    s->Bind(2, e.robot_id);
    s->Bind(3, e.source);
    s->Bind(4, e.status);
    s->Bind(5, e.started_unix_s);
    s->Bind(6, e.ended_unix_s);
    s->Bind(7, e.duration_s);
    s->Bind(8, e.n_samples);
    s->Bind(9, e.n_frames);
    s->Bind(10, e.distance_m);
    s->Bind(11, e.meta.dump());
    s->Run(what);
    tx.Commit();
  }

  std::optional<Episode> GetEpisode(const std::string& id) override {
    Lock lock(mu_);
    auto s = db_.Prepare(std::string(kEpisodeSelect) + " WHERE id = ?1", "GetEpisode");
    s->Bind(1, id);
    if (!s->Step("GetEpisode")) return std::nullopt;
    return EpisodeRow(*s);
  }

  std::vector<Episode> ListEpisodes(const EpisodeFilter& f) override {
    constexpr std::string_view op = "ListEpisodes";
    if (f.source) RequireOneOf(op, "source", *f.source, kSources);
    if (f.status) RequireOneOf(op, "status", *f.status, kStatuses);
    RequireNonNegative(op, "limit", f.limit);
    Lock lock(mu_);
    auto s = db_.Prepare(std::string(kEpisodeSelect) +
                             " WHERE (?1 IS NULL OR robot_id = ?1) AND (?2 IS NULL OR source = ?2)"
                             " AND (?3 IS NULL OR status = ?3)"
                             " ORDER BY started_unix_s DESC, id DESC LIMIT ?4",
                         op);
    if (f.robot_id) s->Bind(1, *f.robot_id);
    if (f.source) s->Bind(2, *f.source);
    if (f.status) s->Bind(3, *f.status);
    s->Bind(4, f.limit == 0 ? std::int64_t{-1} : f.limit);
    std::vector<Episode> out;
    while (s->Step(op)) out.push_back(EpisodeRow(*s));
    return out;
  }

  bool UpdateEpisode(const std::string& id, const EpisodeUpdate& u) override {
    constexpr std::string_view op = "UpdateEpisode";
    if (u.status) RequireOneOf(op, "status", *u.status, kStatuses);
    if (u.ended_unix_s && std::isinf(*u.ended_unix_s)) {
      RequireFinite(op, "ended_unix_s", *u.ended_unix_s);
    }
    if (u.duration_s) RequireFinite(op, "duration_s", *u.duration_s);
    if (u.distance_m) RequireFinite(op, "distance_m", *u.distance_m);
    if (u.n_samples) RequireNonNegative(op, "n_samples", *u.n_samples);
    if (u.n_frames) RequireNonNegative(op, "n_frames", *u.n_frames);
    if (u.started_unix_s) RequireFinite(op, "started_unix_s", *u.started_unix_s);
    const std::string what = std::string(op) + "(" + id + ")";
    Lock lock(mu_);
    WriteScope tx(db_, what);
    // ?k IS NULL means "keep"; ended_unix_s needs a separate flag because NULL is a value.
    auto s = db_.Prepare(
        "UPDATE episodes SET status = COALESCE(?2, status), "
        "ended_unix_s = CASE WHEN ?3 THEN ?4 ELSE ended_unix_s END, "
        "duration_s = COALESCE(?5, duration_s), n_samples = COALESCE(?6, n_samples), "
        "n_frames = COALESCE(?7, n_frames), distance_m = COALESCE(?8, distance_m), "
        "meta = COALESCE(?9, meta), started_unix_s = COALESCE(?10, started_unix_s) "
        "WHERE id = ?1",
        what);
    s->Bind(1, id);
    if (u.status) s->Bind(2, *u.status);
    s->Bind(3, u.ended_unix_s ? 1 : 0);
    if (u.ended_unix_s) s->Bind(4, *u.ended_unix_s);
    if (u.duration_s) s->Bind(5, *u.duration_s);
    if (u.n_samples) s->Bind(6, *u.n_samples);
    if (u.n_frames) s->Bind(7, *u.n_frames);
    if (u.distance_m) s->Bind(8, *u.distance_m);
    if (u.meta) s->Bind(9, u.meta->dump());
    if (u.started_unix_s) s->Bind(10, *u.started_unix_s);
    s->Run(what);
    bool changed = sqlite3_changes(db_.handle()) > 0;
    tx.Commit();
    return changed;
  }

  bool DeleteEpisode(const std::string& id) override {
    const std::string what = "DeleteEpisode(" + id + ")";
    Lock lock(mu_);
    WriteScope tx(db_, what);
    auto s = db_.Prepare("DELETE FROM episodes WHERE id = ?1", what);
    s->Bind(1, id);
    s->Run(what);
    bool changed = sqlite3_changes(db_.handle()) > 0;
    tx.Commit();
    return changed;
  }

  // ---- Chunks ----

  PutChunkResult PutChunk(const Chunk& c) override {
    constexpr std::string_view op = "PutChunk";
    RequireNonEmpty(op, "episode_id", c.episode_id);
    RequireNonNegative(op, "seq", c.seq);
    if (!IsSha256Hex(c.sha256_hex)) {
      throw std::invalid_argument(Where(op, "sha256_hex") + " is '" + c.sha256_hex +
                                  "'; expected 64 lowercase hex digits");
    }
    RequireNonNegative(op, "size_bytes", c.size_bytes);
    RequireFinite(op, "received_unix_s", c.received_unix_s);
    const std::string what =
        std::string(op) + "(" + c.episode_id + ", " + std::to_string(c.seq) + ")";
    Lock lock(mu_);
    // An ack follows this call, so outside a caller's transaction make the commit durable
    // against power loss, not only against a crash.
    const bool own_commit = db_.depth == 0;
    if (own_commit) db_.Exec("PRAGMA synchronous=FULL", what);
    struct RestoreSync {
      Db& db;
      bool on;
      ~RestoreSync() {
        if (on) sqlite3_exec(db.handle(), "PRAGMA synchronous=NORMAL", nullptr, nullptr, nullptr);
      }
    } restore{db_, own_commit};

    WriteScope tx(db_, what);
    std::int64_t pk = RequireEpisode(c.episode_id, what);
    {
      auto s = db_.Prepare("SELECT sha256 FROM chunks WHERE episode = ?1 AND seq = ?2", what);
      s->Bind(1, pk);
      s->Bind(2, c.seq);
      if (s->Step(what)) {
        return s->Text(0) == c.sha256_hex ? PutChunkResult::kDuplicate : PutChunkResult::kConflict;
      }
    }
    if (!blobs_.Has(c.sha256_hex)) {
      throw NotFoundError(what + ": blob " + c.sha256_hex +
                          " is not in the blob store (Put it first)");
    }
    auto s = db_.Prepare(
        "INSERT INTO chunks(episode, seq, sha256, size_bytes, received_unix_s) "
        "VALUES(?1, ?2, ?3, ?4, ?5)",
        what);
    s->Bind(1, pk);
    s->Bind(2, c.seq);
    s->Bind(3, c.sha256_hex);
    s->Bind(4, c.size_bytes);
    s->Bind(5, c.received_unix_s);
    s->Run(what);
    tx.Commit();
    return PutChunkResult::kStored;
  }

  std::vector<Chunk> ListChunks(const std::string& episode_id) override {
    Lock lock(mu_);
    auto s = db_.Prepare(
        "SELECT c.seq, c.sha256, c.size_bytes, c.received_unix_s FROM chunks c "
        "JOIN episodes e ON e.pk = c.episode WHERE e.id = ?1 ORDER BY c.seq",
        "ListChunks");
    s->Bind(1, episode_id);
    std::vector<Chunk> out;
    while (s->Step("ListChunks")) {
      out.push_back(Chunk{episode_id, s->Int64(0), s->Text(1), s->Int64(2), s->Double(3)});
    }
    return out;
  }

  // ---- Streams ----

  void AppendControl(const std::string& episode_id, std::span<const ControlSample> rows) override {
    constexpr std::string_view op = "AppendControl";
    for (std::size_t i = 0; i < rows.size(); ++i) {
      RequireFinite(op, "t_unix_s", rows[i].t_unix_s, static_cast<std::ptrdiff_t>(i));
    }
    Append(op, episode_id,
           "control_samples(episode, t_unix_s, linear, angular, rpm_1, rpm_2, rpm_3, rpm_4, "
           "sent_unix_s, applied_unix_s)",
           10, rows, [](sqlite::Stmt& s, int o, const ControlSample& r) {
             s.Bind(o + 2, r.t_unix_s);
             s.Bind(o + 3, r.linear);
             s.Bind(o + 4, r.angular);
             for (int k = 0; k < 4; ++k) s.Bind(o + 5 + k, r.rpm[static_cast<std::size_t>(k)]);
             s.Bind(o + 9, r.sent_unix_s);
             s.Bind(o + 10, r.applied_unix_s);
           });
  }

  void AppendGps(const std::string& episode_id, std::span<const GpsSample> rows) override {
    constexpr std::string_view op = "AppendGps";
    for (std::size_t i = 0; i < rows.size(); ++i) {
      RequireFinite(op, "t_unix_s", rows[i].t_unix_s, static_cast<std::ptrdiff_t>(i));
    }
    Append(op, episode_id, "gps_samples(episode, t_unix_s, lat_deg, lon_deg, signal)", 5, rows,
           [](sqlite::Stmt& s, int o, const GpsSample& r) {
             s.Bind(o + 2, r.t_unix_s);
             s.Bind(o + 3, r.lat_deg);
             s.Bind(o + 4, r.lon_deg);
             s.Bind(o + 5, r.signal);
           });
  }

  void AppendImu(const std::string& episode_id, std::span<const ImuSample> rows) override {
    constexpr std::string_view op = "AppendImu";
    for (std::size_t i = 0; i < rows.size(); ++i) {
      auto row = static_cast<std::ptrdiff_t>(i);
      RequireFinite(op, "t_unix_s", rows[i].t_unix_s, row);
      RequireOneOf(op, "kind", rows[i].kind, {"accel", "gyro", "mag", "compass"}, row);
    }
    const std::vector<ImuBlock> blocks = PackImuBlocks(rows);
    Append(op, episode_id, "imu_blocks(episode, first_t_unix_s, n, data)", 4,
           std::span<const ImuBlock>(blocks), [](sqlite::Stmt& s, int o, const ImuBlock& b) {
             s.Bind(o + 2, b.first_t_unix_s);
             s.Bind(o + 3, b.n);
             BindBlob(s, o + 4, b.data);
           });
  }

  void AppendFrames(const std::string& episode_id, std::span<const Frame> rows) override {
    constexpr std::string_view op = "AppendFrames";
    std::set<std::string> shas;
    for (std::size_t i = 0; i < rows.size(); ++i) {
      auto row = static_cast<std::ptrdiff_t>(i);
      const Frame& f = rows[i];
      RequireOneOf(op, "camera", f.camera, {"front", "rear"}, row);
      RequireFinite(op, "t_unix_s", f.t_unix_s, row);
      if (!IsSha256Hex(f.blob_sha256)) {
        throw std::invalid_argument(Where(op, "blob_sha256", row) + " is '" + f.blob_sha256 +
                                    "'; expected 64 lowercase hex digits");
      }
      RequireOneOf(op, "media", f.media, {"jpeg", "hls-segment", "chunk"}, row);
      RequireNonNegative(op, "index_in_blob", f.index_in_blob, row);
      RequireNonNegative(op, "width", f.width, row);
      RequireNonNegative(op, "height", f.height, row);
      shas.insert(f.blob_sha256);
    }
    for (const auto& sha : shas) {
      if (!blobs_.Has(sha)) {
        throw NotFoundError(std::string(op) + "(" + episode_id + "): blob " + sha +
                            " is not in the blob store (Put it first)");
      }
    }
    Append(op, episode_id,
           "frames(episode, camera, seq, t_unix_s, blob_sha256, media, index_in_blob, width, "
           "height)",
           9, rows, [](sqlite::Stmt& s, int o, const Frame& f) {
             s.Bind(o + 2, f.camera);
             s.Bind(o + 3, f.seq);
             s.Bind(o + 4, f.t_unix_s);
             s.Bind(o + 5, f.blob_sha256);
             s.Bind(o + 6, f.media);
             s.Bind(o + 7, f.index_in_blob);
             s.Bind(o + 8, f.width);
             s.Bind(o + 9, f.height);
           });
  }

  std::vector<ControlSample> ReadControl(const std::string& episode_id) override {
    return Read<ControlSample>(
        "ReadControl", episode_id,
        "SELECT t_unix_s, linear, angular, rpm_1, rpm_2, rpm_3, rpm_4, sent_unix_s, "
        "applied_unix_s FROM control_samples WHERE episode = ?1 ORDER BY t_unix_s, rowid",
        [](sqlite::Stmt& s) {
          ControlSample r;
          r.t_unix_s = s.Double(0);
          r.linear = s.Double(1);
          r.angular = s.Double(2);
          for (int k = 0; k < 4; ++k) r.rpm[static_cast<std::size_t>(k)] = s.Double(3 + k);
          r.sent_unix_s = s.Double(7);
          r.applied_unix_s = s.Double(8);
          return r;
        });
  }

  std::vector<GpsSample> ReadGps(const std::string& episode_id) override {
    return Read<GpsSample>(
        "ReadGps", episode_id,
        "SELECT t_unix_s, lat_deg, lon_deg, signal FROM gps_samples WHERE episode = ?1 "
        "ORDER BY t_unix_s, rowid",
        [](sqlite::Stmt& s) {
          return GpsSample{s.Double(0), s.Double(1), s.Double(2), s.Double(3)};
        });
  }

  std::vector<ImuSample> ReadImu(const std::string& episode_id) override {
    constexpr std::string_view op = "ReadImu";
    Lock lock(mu_);
    // The rows stored before migration 8, then the blocks in the order they were stored; by
    // time, ties in the order stored (what ORDER BY t_unix_s, rowid gave).
    std::vector<ImuSample> out = Read<ImuSample>(
        op, episode_id,
        "SELECT t_unix_s, kind, x, y, z FROM imu_samples WHERE episode = ?1 "
        "ORDER BY t_unix_s, rowid",
        [](sqlite::Stmt& s) {
          return ImuSample{s.Double(0), s.Text(1), s.Double(2), s.Double(3), s.Double(4)};
        });
    const auto pk = EpisodePk(episode_id);
    if (!pk) return out;
    const std::string what = std::string(op) + "(" + episode_id + ")";
    auto s = db_.Prepare("SELECT data FROM imu_blocks WHERE episode = ?1 ORDER BY rowid", what);
    s->Bind(1, *pk);
    while (s->Step(what)) UnpackImu(BlobColumn(*s, 0), what, out);
    std::stable_sort(out.begin(), out.end(), [](const ImuSample& a, const ImuSample& b) {
      return a.t_unix_s < b.t_unix_s;
    });
    return out;
  }

  std::vector<Frame> ReadFrames(const std::string& episode_id) override {
    return Read<Frame>(
        "ReadFrames", episode_id,
        "SELECT camera, seq, t_unix_s, blob_sha256, media, index_in_blob, width, height "
        "FROM frames WHERE episode = ?1 ORDER BY t_unix_s, camera, seq",
        [](sqlite::Stmt& s) {
          Frame f;
          f.camera = s.Text(0);
          f.seq = s.Int64(1);
          f.t_unix_s = s.Double(2);
          f.blob_sha256 = s.Text(3);
          f.media = s.Text(4);
          f.index_in_blob = s.Int64(5);
          f.width = static_cast<std::int32_t>(s.Int64(6));
          f.height = static_cast<std::int32_t>(s.Int64(7));
          return f;
        });
  }

  // ---- Pipeline work ----

  void RecordPipelineWork(const PipelineWork& w) override {
    constexpr std::string_view op = "RecordPipelineWork";
    RequireNonEmpty(op, "episode_id", w.episode_id);
    RequireNonEmpty(op, "stage", w.stage);
    RequireOneOf(op, "state", w.state, kWorkStates);
    RequireFinite(op, "created_unix_s", w.created_unix_s);
    const std::string what = std::string(op) + "(" + w.episode_id + ", " + w.stage + ")";
    Lock lock(mu_);
    WriteScope tx(db_, what);
    std::int64_t pk = RequireEpisode(w.episode_id, what);
    auto s = db_.Prepare(
        "INSERT INTO pipeline_work(episode, stage, state, created_unix_s, updated_unix_s) "
        "VALUES(?1, ?2, ?3, ?4, ?5) ON CONFLICT(episode, stage) DO UPDATE SET "
        "state = excluded.state, updated_unix_s = excluded.updated_unix_s",
        what);
    s->Bind(1, pk);
    s->Bind(2, w.stage);
    s->Bind(3, w.state);
    s->Bind(4, w.created_unix_s);
    s->Bind(5, Now());
    s->Run(what);
    tx.Commit();
  }

  std::vector<PipelineWork> ListPipelineWork(const std::string& episode_id,
                                             const std::optional<std::string>& state) override {
    constexpr std::string_view op = "ListPipelineWork";
    if (state) RequireOneOf(op, "state", *state, kWorkStates);
    Lock lock(mu_);
    auto s = db_.Prepare(
        "SELECT e.id, w.stage, w.state, w.created_unix_s FROM pipeline_work w "
        "JOIN episodes e ON e.pk = w.episode WHERE (?1 IS NULL OR e.id = ?1) "
        "AND (?2 IS NULL OR w.state = ?2) ORDER BY w.created_unix_s, e.id, w.stage",
        op);
    if (!episode_id.empty()) s->Bind(1, episode_id);
    if (state) s->Bind(2, *state);
    std::vector<PipelineWork> out;
    while (s->Step(op)) out.push_back({s->Text(0), s->Text(1), s->Text(2), s->Double(3)});
    return out;
  }

  // ---- Job queue ----

  EnqueueResult EnqueueJob(const JobSpec& spec) override {
    constexpr std::string_view op = "EnqueueJob";
    RequireNonEmpty(op, "kind", spec.kind);
    RequireObject(op, "payload", spec.payload);
    if (spec.max_attempts < 1) {
      throw std::invalid_argument(Where(op, "max_attempts") + " must be >= 1, got " +
                                  std::to_string(spec.max_attempts));
    }
    RequireFinite(op, "backoff_s", spec.backoff_s);
    if (spec.backoff_s < 0) {
      throw std::invalid_argument(Where(op, "backoff_s") + " must be >= 0, got " +
                                  std::to_string(spec.backoff_s));
    }
    RequireFinite(op, "run_after_unix_s", spec.run_after_unix_s);
    const std::string payload = DumpJson(op, "payload", spec.payload);
    const std::string what = std::string(op) + "(" + spec.kind +
                             (spec.dedupe_key.empty() ? "" : ", " + spec.dedupe_key) + ")";
    Lock lock(mu_);
    WriteScope tx(db_, what);
    if (!spec.dedupe_key.empty()) {
      // Inside the write transaction, so no other writer can add the key between the check
      // and the insert (the unique indexes back this up), nor archive its job in between.
      auto s = db_.Prepare(
          "SELECT id FROM jobs WHERE dedupe_key = ?1 "
          "UNION ALL SELECT id FROM jobs_archive WHERE dedupe_key = ?1",
          what);
      s->Bind(1, spec.dedupe_key);
      if (s->Step(what)) return {s->Int64(0), false};
    }
    const double now = Now();
    // The id is past both tables' largest: a rowid of its own would reuse an archived job's.
    auto s = db_.Prepare(
        "INSERT INTO jobs(id, kind, payload, priority, dedupe_key, state, max_attempts, "
        "backoff_s, created_unix_s, updated_unix_s, run_after_unix_s) "
        "VALUES((SELECT MAX(COALESCE((SELECT MAX(id) FROM jobs), 0), "
        "COALESCE((SELECT MAX(id) FROM jobs_archive), 0)) + 1), "
        "?1, ?2, ?3, ?4, 'queued', ?5, ?6, ?7, ?7, ?8) RETURNING id",
        what);
    s->Bind(1, spec.kind);
    s->Bind(2, payload);
    s->Bind(3, spec.priority);
    s->Bind(4, spec.dedupe_key);
    s->Bind(5, spec.max_attempts);
    s->Bind(6, spec.backoff_s);
    s->Bind(7, now);
    s->Bind(8, spec.run_after_unix_s == 0 ? now : spec.run_after_unix_s);
    if (!s->Step(what)) throw StorageError(what + ": insert returned no id");
    const std::int64_t id = s->Int64(0);
    s->Reset();
    tx.Commit();
    return {id, true};
  }

  std::optional<Job> ClaimJob(const ClaimRequest& r) override {
    constexpr std::string_view op = "ClaimJob";
    RequireNonEmpty(op, "worker", r.worker);
    RequirePositive(op, "lease_s", r.lease_s);
    for (std::size_t i = 0; i < r.kinds.size(); ++i) {
      RequireNonEmpty(op, "kinds[" + std::to_string(i) + "]", r.kinds[i]);
    }
    const std::string what = std::string(op) + "(" + r.worker + ")";
    // One statement per number of kinds; workers use few distinct lists, so the cache stays small.
    std::string kinds_sql;
    for (std::size_t i = 0; i < r.kinds.size(); ++i) {
      kinds_sql += (i == 0 ? " AND kind IN (?" : ", ?") + std::to_string(4 + i);
    }
    if (!kinds_sql.empty()) kinds_sql += ")";
    const std::string claim_sql =
        "UPDATE jobs SET state = 'running', attempts = attempts + 1, worker = ?1, "
        "lease_token = (SELECT last + 1 FROM job_tokens), lease_until_unix_s = ?2 + ?3, "
        "heartbeat_unix_s = ?2, updated_unix_s = ?2 "
        "WHERE id = (SELECT id FROM jobs WHERE "
        "((state IN ('queued', 'failed') AND run_after_unix_s <= ?2) "
        "OR (state = 'running' AND lease_until_unix_s < ?2))" +
        kinds_sql + " ORDER BY priority DESC, run_after_unix_s, id LIMIT 1) RETURNING " +
        std::string(kJobColumns);

    Lock lock(mu_);
    WriteScope tx(db_, what);
    const double now = Now();
    {
      // Jobs whose last allowed attempt was abandoned (the worker died or hung) are not rerun.
      auto s = db_.Prepare(
          "UPDATE jobs SET state = 'dead', updated_unix_s = ?1, "
          "error = 'lease expired after ' || attempts || ' attempts' "
          "WHERE state = 'running' AND lease_until_unix_s < ?1 AND attempts >= max_attempts",
          what);
      s->Bind(1, now);
      s->Run(what);
    }
    std::optional<Job> claimed;
    // Each pass claims one job. A row that does not parse (written by something other than
    // this store) is buried as dead, so it cannot block the queue, and the next one is tried.
    while (!claimed) {
      std::int64_t bad_id = 0;
      std::string bad_why;
      {
        auto s = db_.Prepare(claim_sql, what);
        s->Bind(1, r.worker);
        s->Bind(2, now);
        s->Bind(3, r.lease_s);
        for (std::size_t i = 0; i < r.kinds.size(); ++i) {
          s->Bind(4 + static_cast<int>(i), r.kinds[i]);
        }
        if (!s->Step(what)) break;
        try {
          claimed = JobRow(*s, what);
        } catch (const StorageError& e) {
          bad_id = s->Int64(0);
          bad_why = e.what();
        }
      }
      db_.Exec("UPDATE job_tokens SET last = last + 1", what);
      if (!claimed) {
        auto s = db_.Prepare(
            "UPDATE jobs SET state = 'dead', error = ?2, updated_unix_s = ?3 WHERE id = ?1", what);
        s->Bind(1, bad_id);
        s->Bind(2, "unreadable row: " + bad_why);
        s->Bind(3, now);
        s->Run(what);
      }
    }
    tx.Commit();
    return claimed;
  }

  bool HeartbeatJob(const JobLease& lease, double lease_s) override {
    const std::string what = LeaseWhat("HeartbeatJob", lease);
    RequirePositive("HeartbeatJob", "lease_s", lease_s);
    Lock lock(mu_);
    WriteScope tx(db_, what);
    const double now = Now();
    auto s = db_.Prepare(
        "UPDATE jobs SET lease_until_unix_s = ?4 + ?3, heartbeat_unix_s = ?4, updated_unix_s = ?4 "
        "WHERE " +
            std::string(kLeaseHeld),
        what);
    s->Bind(1, lease.job_id);
    s->Bind(2, lease.token);
    s->Bind(3, lease_s);
    s->Bind(4, now);
    s->Run(what);
    const bool held = sqlite3_changes(db_.handle()) > 0;
    tx.Commit();
    return held;
  }

  void CompleteJob(const JobLease& lease, const nlohmann::json& result,
                   const std::function<void()>& commit) override {
    const std::string what = LeaseWhat("CompleteJob", lease);
    const std::string result_text = DumpJson("CompleteJob", "result", result);
    Lock lock(mu_);
    WriteScope tx(db_, what);
    // The write lock is held from here to the commit: no claim can come between the check and
    // the "done", however long `commit` takes.
    if (std::string why = LeaseProblem(lease, Now(), what); !why.empty()) {
      throw LeaseLostError(what + ": lease lost: " + why + "; the result is not stored");
    }
    if (commit) commit();
    auto s = db_.Prepare(
        "UPDATE jobs SET state = 'done', result = ?2, updated_unix_s = ?3 WHERE id = ?1", what);
    s->Bind(1, lease.job_id);
    s->Bind(2, result_text);
    s->Bind(3, Now());
    s->Run(what);
    tx.Commit();
  }

  std::optional<Job> FailJob(const JobLease& lease, const std::string& error,
                             bool permanent) override {
    const std::string what = LeaseWhat("FailJob", lease);
    Lock lock(mu_);
    WriteScope tx(db_, what);
    const double now = Now();
    int attempts = 0;
    int max_attempts = 0;
    double backoff_s = 0;
    {
      auto s = db_.Prepare(
          "SELECT attempts, max_attempts, backoff_s FROM jobs WHERE " + std::string(kLeaseHeld),
          what);
      s->Bind(1, lease.job_id);
      s->Bind(2, lease.token);
      s->Bind(4, now);
      if (!s->Step(what)) return std::nullopt;
      attempts = static_cast<int>(s->Int64(0));
      max_attempts = static_cast<int>(s->Int64(1));
      backoff_s = s->Double(2);
    }
    const bool retry = !permanent && attempts < max_attempts;
    // Retry n (after the n-th failed attempt) waits backoff_s * 2^(n-1); ldexp saturates to
    // inf for huge n, which the cap absorbs.
    const double delay_s = std::min(kMaxBackoffS, std::ldexp(backoff_s, std::max(attempts, 1) - 1));
    auto s = db_.Prepare(
        "UPDATE jobs SET state = ?2, error = ?3, updated_unix_s = ?4, "
        "run_after_unix_s = CASE WHEN ?2 = 'failed' THEN ?4 + ?5 ELSE run_after_unix_s END "
        "WHERE id = ?1 RETURNING " +
            std::string(kJobColumns),
        what);
    s->Bind(1, lease.job_id);
    s->Bind(2, retry ? "failed" : "dead");
    s->Bind(3, error);
    s->Bind(4, now);
    s->Bind(5, delay_s);
    if (!s->Step(what)) throw StorageError(what + ": job vanished");
    Job job = JobRow(*s, what);
    s->Reset();
    tx.Commit();
    return job;
  }

  bool ReleaseJob(const JobLease& lease) override {
    const std::string what = LeaseWhat("ReleaseJob", lease);
    Lock lock(mu_);
    WriteScope tx(db_, what);
    const double now = Now();
    // run_after is kept, so the job keeps its place among the oldest.
    auto s = db_.Prepare(
        "UPDATE jobs SET state = 'queued', attempts = MAX(attempts - 1, 0), "
        "lease_until_unix_s = NULL, heartbeat_unix_s = NULL, updated_unix_s = ?4 "
        "WHERE " +
            std::string(kLeaseHeld),
        what);
    s->Bind(1, lease.job_id);
    s->Bind(2, lease.token);
    s->Bind(4, now);
    s->Run(what);
    const bool held = sqlite3_changes(db_.handle()) > 0;
    tx.Commit();
    return held;
  }

  bool RetryJob(std::int64_t id) override {
    const std::string what = "RetryJob(" + std::to_string(id) + ")";
    Lock lock(mu_);
    WriteScope tx(db_, what);
    if (!InLiveTable(id, what) && !Unarchive(id, what)) return false;
    {
      auto s = db_.Prepare("SELECT state FROM jobs WHERE id = ?1", what);
      s->Bind(1, id);
      if (!s->Step(what)) throw StorageError(what + ": job vanished");
      const std::string state = s->Text(0);
      if (state == "queued" || state == "running") {
        throw std::invalid_argument(what + ": job is " + state +
                                    "; only failed, dead or done jobs can be retried");
      }
    }
    auto s = db_.Prepare(
        "UPDATE jobs SET state = 'queued', attempts = 0, error = '', result = NULL, "
        "lease_until_unix_s = NULL, heartbeat_unix_s = NULL, run_after_unix_s = ?2, "
        "updated_unix_s = ?2 WHERE id = ?1",
        what);
    s->Bind(1, id);
    s->Bind(2, Now());
    s->Run(what);
    tx.Commit();
    return true;
  }

  std::optional<Job> GetJob(std::int64_t id) override {
    const std::string what = "GetJob(" + std::to_string(id) + ")";
    Lock lock(mu_);
    auto s = db_.Prepare("SELECT " + std::string(kJobColumns) + " FROM jobs WHERE id = ?1 " +
                             "UNION ALL SELECT " + std::string(kJobColumns) +
                             " FROM jobs_archive WHERE id = ?1",
                         what);
    s->Bind(1, id);
    if (!s->Step(what)) return std::nullopt;
    return JobRow(*s, what);
  }

  std::vector<Job> ListJobs(const JobFilter& f) override {
    constexpr std::string_view op = "ListJobs";
    if (f.state) RequireOneOf(op, "state", *f.state, kJobStates);
    RequireNonNegative(op, "limit", f.limit);
    Lock lock(mu_);
    const std::string where =
        " WHERE (?1 IS NULL OR state = ?1) AND (?2 IS NULL OR kind = ?2) "
        "AND (?4 IS NULL OR dedupe_key = ?4)";
    auto s = db_.Prepare("SELECT " + std::string(kJobColumns) + " FROM jobs" + where +
                             " UNION ALL SELECT " + std::string(kJobColumns) + " FROM jobs_archive" +
                             where + " ORDER BY id LIMIT ?3",
                         op);
    if (f.state) s->Bind(1, *f.state);
    if (f.kind) s->Bind(2, *f.kind);
    if (f.dedupe_key) s->Bind(4, *f.dedupe_key);
    s->Bind(3, f.limit == 0 ? std::int64_t{-1} : f.limit);
    std::vector<Job> out;
    while (s->Step(op)) out.push_back(JobRow(*s, op));
    return out;
  }

  JobCounts CountJobs() override {
    constexpr std::string_view op = "CountJobs";
    Lock lock(mu_);
    auto s = db_.Prepare(
        "SELECT state, COUNT(*) FROM jobs GROUP BY state "
        "UNION ALL SELECT 'done', COALESCE(SUM(n), 0) FROM jobs_archive_counts",
        op);
    JobCounts c;
    while (s->Step(op)) AddJobCount(c, s->Text(0), s->Int64(1));
    return c;
  }

  std::map<std::string, JobCounts> CountJobsByKind() override {
    constexpr std::string_view op = "CountJobsByKind";
    Lock lock(mu_);
    auto s = db_.Prepare(
        "SELECT kind, state, COUNT(*) FROM jobs GROUP BY kind, state "
        "UNION ALL SELECT kind, 'done', n FROM jobs_archive_counts WHERE n > 0",
        op);
    std::map<std::string, JobCounts> by_kind;
    while (s->Step(op)) AddJobCount(by_kind[s->Text(0)], s->Text(1), s->Int64(2));
    return by_kind;
  }

  std::int64_t ArchiveJobs(double finished_before_unix_s, std::int64_t limit) override {
    constexpr std::string_view op = "ArchiveJobs";
    RequireFinite(op, "finished_before_unix_s", finished_before_unix_s);
    RequireNonNegative(op, "limit", limit);
    Lock lock(mu_);
    WriteScope tx(db_, op);
    // The same selection three times inside one write transaction, which nothing else can
    // change in between: count by kind, copy, delete.
    const std::string chosen =
        "id IN (SELECT id FROM jobs WHERE state = 'done' AND updated_unix_s < ?1 "
        "ORDER BY id LIMIT ?2)";
    auto bind = [&](sqlite::Stmt& s) {
      s.Bind(1, finished_before_unix_s);
      s.Bind(2, limit == 0 ? std::int64_t{-1} : limit);
    };
    auto count = db_.Prepare(
        "INSERT INTO jobs_archive_counts(kind, n) SELECT kind, COUNT(*) FROM jobs WHERE " + chosen +
            " GROUP BY kind ON CONFLICT(kind) DO UPDATE SET n = n + excluded.n",
        op);
    bind(*count);
    count->Run(op);
    auto copy = db_.Prepare("INSERT INTO jobs_archive(" + std::string(kJobColumns) + ") SELECT " +
                                std::string(kJobColumns) + " FROM jobs WHERE " + chosen,
                            op);
    bind(*copy);
    copy->Run(op);
    auto remove = db_.Prepare("DELETE FROM jobs WHERE " + chosen, op);
    bind(*remove);
    remove->Run(op);
    const std::int64_t moved = sqlite3_changes64(db_.handle());
    tx.Commit();
    return moved;
  }

  // ---- Waiting for work ----

  // No notification crosses SQLite processes: this waits out the timeout unless interrupted.
  JobWait WaitForJobs(std::span<const std::string> /*kinds*/, double timeout_s) override {
    RequireWaitTimeout(timeout_s);
    std::unique_lock lk(wait_mu_);
    if (!wait_cv_.wait_for(lk, WaitDuration(timeout_s), [this] { return wait_interrupted_; })) {
      return JobWait::kTimedOut;
    }
    wait_interrupted_ = false;
    return JobWait::kInterrupted;
  }

  void InterruptWaitForJobs() override {
    {
      std::lock_guard lk(wait_mu_);
      wait_interrupted_ = true;
    }
    wait_cv_.notify_all();
  }

  // ---- Users and access tokens ----

  void CreateUser(const User& u) override {
    constexpr std::string_view op = "CreateUser";
    RequireNonEmpty(op, "name", u.name);
    RequireOneOf(op, "role", u.role, kRoles);
    RequireNonEmpty(op, "password_hash", u.password_hash);
    RequireFinite(op, "created_unix_s", u.created_unix_s);
    const std::string what = std::string(op) + "(" + u.name + ")";
    Lock lock(mu_);
    WriteScope tx(db_, what);
    auto s = db_.Prepare(
        "INSERT INTO users(name, role, password_hash, created_unix_s) VALUES(?1, ?2, ?3, ?4)",
        what);
    s->Bind(1, u.name);
    s->Bind(2, u.role);
    s->Bind(3, u.password_hash);
    s->Bind(4, u.created_unix_s == 0 ? Now() : u.created_unix_s);
    s->Run(what);
    tx.Commit();
  }

  std::optional<User> GetUser(const std::string& name) override {
    Lock lock(mu_);
    auto s = db_.Prepare(
        "SELECT name, role, password_hash, created_unix_s FROM users WHERE name = ?1", "GetUser");
    s->Bind(1, name);
    if (!s->Step("GetUser")) return std::nullopt;
    return UserRow(*s);
  }

  std::vector<User> ListUsers() override {
    Lock lock(mu_);
    auto s = db_.Prepare(
        "SELECT name, role, password_hash, created_unix_s FROM users ORDER BY name", "ListUsers");
    std::vector<User> out;
    while (s->Step("ListUsers")) out.push_back(UserRow(*s));
    return out;
  }

  bool DeleteUser(const std::string& name) override {
    const std::string what = "DeleteUser(" + name + ")";
    Lock lock(mu_);
    WriteScope tx(db_, what);
    auto sessions =
        db_.Prepare("DELETE FROM access_tokens WHERE subject = ?1 AND kind = 'session'", what);
    sessions->Bind(1, name);
    sessions->Run(what);
    auto s = db_.Prepare("DELETE FROM users WHERE name = ?1", what);
    s->Bind(1, name);
    s->Run(what);
    const bool changed = sqlite3_changes(db_.handle()) > 0;
    tx.Commit();
    return changed;
  }

  void CreateAccessToken(const AccessToken& t) override {
    constexpr std::string_view op = "CreateAccessToken";
    RequireTokenHash(op, t.hash);
    RequireOneOf(op, "kind", t.kind, kTokenKinds);
    RequireNonEmpty(op, "subject", t.subject);
    RequireOneOf(op, "role", t.role, kRoles);
    RequireFinite(op, "created_unix_s", t.created_unix_s);
    if (std::isinf(t.expires_unix_s)) RequireFinite(op, "expires_unix_s", t.expires_unix_s);
    const std::string what = std::string(op) + "(" + t.kind + " of " + t.subject + ")";
    Lock lock(mu_);
    WriteScope tx(db_, what);
    auto s = db_.Prepare(
        "INSERT INTO access_tokens(hash, kind, subject, role, created_unix_s, expires_unix_s) "
        "VALUES(?1, ?2, ?3, ?4, ?5, ?6)",
        what);
    s->Bind(1, t.hash);
    s->Bind(2, t.kind);
    s->Bind(3, t.subject);
    s->Bind(4, t.role);
    s->Bind(5, t.created_unix_s == 0 ? Now() : t.created_unix_s);
    s->Bind(6, t.expires_unix_s);  // NaN binds NULL: never expires
    s->Run(what);
    tx.Commit();
  }

  std::optional<AccessToken> GetAccessToken(const std::string& hash) override {
    Lock lock(mu_);
    auto s = db_.Prepare(
        "SELECT hash, kind, subject, role, created_unix_s, expires_unix_s FROM access_tokens "
        "WHERE hash = ?1",
        "GetAccessToken");
    s->Bind(1, hash);
    if (!s->Step("GetAccessToken")) return std::nullopt;
    return TokenRow(*s);
  }

  std::vector<AccessToken> ListAccessTokens() override {
    Lock lock(mu_);
    auto s = db_.Prepare(
        "SELECT hash, kind, subject, role, created_unix_s, expires_unix_s FROM access_tokens "
        "ORDER BY created_unix_s, hash",
        "ListAccessTokens");
    std::vector<AccessToken> out;
    while (s->Step("ListAccessTokens")) out.push_back(TokenRow(*s));
    return out;
  }

  bool DeleteAccessToken(const std::string& hash) override {
    const std::string what = "DeleteAccessToken";
    Lock lock(mu_);
    WriteScope tx(db_, what);
    auto s = db_.Prepare("DELETE FROM access_tokens WHERE hash = ?1", what);
    s->Bind(1, hash);
    s->Run(what);
    const bool changed = sqlite3_changes(db_.handle()) > 0;
    tx.Commit();
    return changed;
  }

  std::int64_t DeleteExpiredAccessTokens(double now_unix_s) override {
    const std::string what = "DeleteExpiredAccessTokens";
    RequireFinite(what, "now_unix_s", now_unix_s);
    Lock lock(mu_);
    WriteScope tx(db_, what);
    auto s = db_.Prepare(
        "DELETE FROM access_tokens WHERE expires_unix_s IS NOT NULL AND expires_unix_s < ?1", what);
    s->Bind(1, now_unix_s);
    s->Run(what);
    const std::int64_t n = sqlite3_changes(db_.handle());
    tx.Commit();
    return n;
  }

  // ---- Missions and the audit log ----

  void CreateMission(const Mission& m) override {
    constexpr std::string_view op = "CreateMission";
    RequireNonEmpty(op, "id", m.id);
    RequireNonEmpty(op, "robot_id", m.robot_id);
    RequireNonEmpty(op, "dispatched_by", m.dispatched_by);
    if (!m.waypoints.is_array() || m.waypoints.empty()) {
      throw std::invalid_argument(Where(op, "waypoints") + " must be a non-empty JSON array");
    }
    if (m.state != "dispatched") {
      throw std::invalid_argument(Where(op, "state") + " must be 'dispatched', got '" + m.state +
                                  "'");
    }
    RequireFinite(op, "created_unix_s", m.created_unix_s);
    const std::string waypoints = DumpJson(op, "waypoints", m.waypoints);
    const std::string what = std::string(op) + "(" + m.id + ")";
    const double t = m.created_unix_s == 0 ? Now() : m.created_unix_s;
    Lock lock(mu_);
    WriteScope tx(db_, what);
    auto s = db_.Prepare(
        "INSERT INTO missions(id, robot_id, waypoints, dispatched_by, created_unix_s, state, "
        "updated_unix_s) VALUES(?1, ?2, ?3, ?4, ?5, 'dispatched', ?5)",
        what);
    s->Bind(1, m.id);
    s->Bind(2, m.robot_id);
    s->Bind(3, waypoints);
    s->Bind(4, m.dispatched_by);
    s->Bind(5, t);
    s->Run(what);
    InsertMissionEvent({m.id, t, "dispatched", m.dispatched_by, ""}, what);
    tx.Commit();
  }

  std::optional<Mission> GetMission(const std::string& id) override {
    Lock lock(mu_);
    auto s = db_.Prepare(std::string(kMissionColumns) + " WHERE id = ?1", "GetMission");
    s->Bind(1, id);
    if (!s->Step("GetMission")) return std::nullopt;
    return MissionRow(*s);
  }

  std::vector<Mission> ListMissions(const std::optional<std::string>& robot_id,
                                    int limit) override {
    constexpr std::string_view op = "ListMissions";
    RequireNonNegative(op, "limit", limit);
    Lock lock(mu_);
    // ?1 NULL: every robot; ?2 -1: no limit.
    auto s = db_.Prepare(std::string(kMissionColumns) +
                             " WHERE ?1 IS NULL OR robot_id = ?1 "
                             "ORDER BY created_unix_s DESC, id DESC LIMIT ?2",
                         op);
    if (robot_id) {
      s->Bind(1, *robot_id);
    } else {
      s->BindNull(1);
    }
    s->Bind(2, limit == 0 ? -1 : limit);
    std::vector<Mission> out;
    while (s->Step(op)) out.push_back(MissionRow(*s));
    return out;
  }

  bool UpdateMission(const std::string& id, const MissionReport& r) override {
    constexpr std::string_view op = "UpdateMission";
    RequireOneOf(op, "state", r.state, kMissionStates);
    if (r.state == "dispatched") {
      throw std::invalid_argument(Where(op, "state") + " 'dispatched' is not a robot's report");
    }
    RequireFinite(op, "t_unix_s", r.t_unix_s);
    const double t = r.t_unix_s == 0 ? Now() : r.t_unix_s;
    const std::string what = std::string(op) + "(" + id + ")";
    Lock lock(mu_);
    WriteScope tx(db_, what);
    std::string state, robot;
    {
      auto q = db_.Prepare("SELECT state, robot_id FROM missions WHERE id = ?1", what);
      q->Bind(1, id);
      if (!q->Step(what)) return false;
      state = q->Text(0);
      robot = q->Text(1);
    }
    const int old_rank = MissionStateRank(state);
    if (old_rank == 3) return true;  // final: later reports are replays
    const bool advances = MissionStateRank(r.state) > old_rank;
    auto u = db_.Prepare(
        "UPDATE missions SET state = ?2, message = ?3, policy = ?4, waypoint_index = ?5, "
        "progress = ?6, distance_left_m = ?7, updated_unix_s = ?8 WHERE id = ?1",
        what);
    u->Bind(1, id);
    u->Bind(2, advances ? r.state : state);
    u->Bind(3, r.message);
    u->Bind(4, r.policy);
    u->Bind(5, r.waypoint_index);
    u->Bind(6, r.progress);
    u->Bind(7, r.distance_left_m);
    u->Bind(8, t);
    u->Run(what);
    if (advances) InsertMissionEvent({id, t, r.state, robot, r.message}, what);
    tx.Commit();
    return true;
  }

  bool AppendMissionEvent(const MissionEvent& e) override {
    constexpr std::string_view op = "AppendMissionEvent";
    RequireNonEmpty(op, "event", e.event);
    RequireFinite(op, "t_unix_s", e.t_unix_s);
    const std::string what = std::string(op) + "(" + e.mission_id + ")";
    Lock lock(mu_);
    WriteScope tx(db_, what);
    {
      auto q = db_.Prepare("SELECT 1 FROM missions WHERE id = ?1", what);
      q->Bind(1, e.mission_id);
      if (!q->Step(what)) return false;
    }
    MissionEvent copy = e;
    if (copy.t_unix_s == 0) copy.t_unix_s = Now();
    InsertMissionEvent(copy, what);
    tx.Commit();
    return true;
  }

  std::vector<MissionEvent> ListMissionEvents(const std::string& mission_id) override {
    constexpr std::string_view op = "ListMissionEvents";
    Lock lock(mu_);
    auto s = db_.Prepare(
        "SELECT mission_id, t_unix_s, event, actor, message FROM mission_events "
        "WHERE mission_id = ?1 ORDER BY seq",
        op);
    s->Bind(1, mission_id);
    std::vector<MissionEvent> out;
    while (s->Step(op))
      out.push_back({s->Text(0), s->Double(1), s->Text(2), s->Text(3), s->Text(4)});
    return out;
  }

  std::int64_t AppendAudit(const AuditEntry& a) override {
    constexpr std::string_view op = "AppendAudit";
    RequireNonEmpty(op, "actor", a.actor);
    RequireNonEmpty(op, "action", a.action);
    RequireObject(op, "detail", a.detail);
    RequireFinite(op, "t_unix_s", a.t_unix_s);
    const std::string detail = DumpJson(op, "detail", a.detail);
    const std::string what = std::string(op) + "(" + a.action + ")";
    Lock lock(mu_);
    WriteScope tx(db_, what);
    auto s = db_.Prepare(
        "INSERT INTO audit(t_unix_s, actor, action, target, detail) VALUES(?1, ?2, ?3, ?4, ?5)",
        what);
    s->Bind(1, a.t_unix_s == 0 ? Now() : a.t_unix_s);
    s->Bind(2, a.actor);
    s->Bind(3, a.action);
    s->Bind(4, a.target);
    s->Bind(5, detail);
    s->Run(what);
    const std::int64_t id = sqlite3_last_insert_rowid(db_.handle());
    tx.Commit();
    return id;
  }

  std::vector<AuditEntry> ListAudit(std::int64_t after_id, int limit) override {
    constexpr std::string_view op = "ListAudit";
    RequireNonNegative(op, "limit", limit);
    Lock lock(mu_);
    auto s = db_.Prepare(
        "SELECT id, t_unix_s, actor, action, target, detail FROM audit WHERE id > ?1 "
        "ORDER BY id LIMIT ?2",
        op);
    s->Bind(1, after_id);
    s->Bind(2, limit == 0 ? -1 : limit);
    std::vector<AuditEntry> out;
    while (s->Step(op)) {
      out.push_back({s->Int64(0), s->Double(1), s->Text(2), s->Text(3), s->Text(4),
                     ParseJson(s->Text(5), op, "detail")});
    }
    return out;
  }

  // ---- Checkpoint games ----

  void CreateGame(const Game& g) override {
    constexpr std::string_view op = "CreateGame";
    RequireNonEmpty(op, "id", g.id);
    RequireNonEmpty(op, "robot_id", g.robot_id);
    RequireNonEmpty(op, "player", g.player);
    RequireFinite(op, "created_unix_s", g.created_unix_s);
    const std::string what = std::string(op) + "(" + g.id + ")";
    const double t = g.created_unix_s == 0 ? Now() : g.created_unix_s;
    Lock lock(mu_);
    WriteScope tx(db_, what);
    auto s = db_.Prepare(
        "INSERT INTO games(id, robot_id, player, created_unix_s, state, updated_unix_s) "
        "VALUES(?1, ?2, ?3, ?4, 'starting', ?4)",
        what);
    s->Bind(1, g.id);
    s->Bind(2, g.robot_id);
    s->Bind(3, g.player);
    s->Bind(4, t);
    s->Run(what);
    tx.Commit();
  }

  std::optional<Game> GetGame(const std::string& id) override {
    Lock lock(mu_);
    auto s = db_.Prepare(std::string(kGameColumns) + " WHERE id = ?1", "GetGame");
    s->Bind(1, id);
    if (!s->Step("GetGame")) return std::nullopt;
    return GameRow(*s);
  }

  std::vector<Game> ListGames(int limit) override {
    return Games(" ORDER BY created_unix_s DESC, id DESC LIMIT ?1", limit, "ListGames");
  }

  std::vector<Game> Leaderboard(int limit) override {
    return Games(" ORDER BY score DESC, duration_s ASC, id LIMIT ?1", limit, "Leaderboard");
  }

  bool UpdateGame(const std::string& id, const Game& r) override {
    constexpr std::string_view op = "UpdateGame";
    RequireOneOf(op, "state", r.state, kGameStates);
    const std::string checkpoints = DumpJson(op, "checkpoints", r.checkpoints);
    const std::string what = std::string(op) + "(" + id + ")";
    Lock lock(mu_);
    WriteScope tx(db_, what);
    std::string state;
    {
      auto q = db_.Prepare("SELECT state FROM games WHERE id = ?1", what);
      q->Bind(1, id);
      if (!q->Step(what)) return false;
      state = q->Text(0);
    }
    if (state == "won" || state == "ended" || state == "failed") return true;
    // A "starting" report after "playing" is one replayed late: the snapshot is older.
    if (state == "playing" && r.state == "starting") return true;
    const std::string& next = r.state;
    auto u = db_.Prepare(
        "UPDATE games SET state = ?2, checkpoints = ?3, total = ?4, reached = ?5, "
        "duration_s = ?6, score = ?7, message = ?8, updated_unix_s = ?9 WHERE id = ?1",
        what);
    u->Bind(1, id);
    u->Bind(2, next);
    u->Bind(3, checkpoints);
    u->Bind(4, r.total);
    u->Bind(5, r.reached);
    u->Bind(6, r.duration_s);
    u->Bind(7, r.score);
    u->Bind(8, r.message);
    u->Bind(9, Now());
    u->Run(what);
    tx.Commit();
    return true;
  }

  // ---- Stage outputs ----

  void PutStageOutput(const StageOutput& o) override {
    constexpr std::string_view op = "PutStageOutput";
    RequireNonEmpty(op, "episode_id", o.episode_id);
    RequireNonEmpty(op, "stage", o.stage);
    RequireVersion(op, o.version);
    RequireObject(op, "params", o.params);
    RequireObject(op, "summary", o.summary);
    RequireFinite(op, "created_unix_s", o.created_unix_s);
    RequireNonNegative(op, "job_id", o.job_id);
    const std::string params = DumpJson(op, "params", o.params);
    const std::string summary = DumpJson(op, "summary", o.summary);
    const std::string what = std::string(op) + "(" + o.episode_id + ", " + o.stage + ", v" +
                             std::to_string(o.version) + ")";
    Lock lock(mu_);
    WriteScope tx(db_, what);
    const std::int64_t pk = RequireEpisode(o.episode_id, what);
    auto s = db_.Prepare(
        "INSERT INTO stage_outputs(episode, stage, version, params, summary, data, "
        "created_unix_s, job_id) VALUES(?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8) "
        "ON CONFLICT(episode, stage, version) DO UPDATE SET params = excluded.params, "
        "summary = excluded.summary, data = excluded.data, "
        "created_unix_s = excluded.created_unix_s, job_id = excluded.job_id",
        what);
    s->Bind(1, pk);
    s->Bind(2, o.stage);
    s->Bind(3, o.version);
    s->Bind(4, params);
    s->Bind(5, summary);
    BindBlob(*s, 6, o.data);
    s->Bind(7, o.created_unix_s == 0 ? Now() : o.created_unix_s);
    s->Bind(8, o.job_id);
    s->Run(what);
    tx.Commit();
  }

  std::optional<StageOutput> GetStageOutput(const std::string& episode_id, const std::string& stage,
                                            std::optional<int> version) override {
    constexpr std::string_view op = "GetStageOutput";
    if (version) RequireVersion(op, *version);
    const std::string what = std::string(op) + "(" + episode_id + ", " + stage + ")";
    Lock lock(mu_);
    auto pk = EpisodePk(episode_id);
    if (!pk) return std::nullopt;
    // ?3 NULL: the highest version.
    auto s = db_.Prepare(
        "SELECT stage, version, params, summary, created_unix_s, job_id, data "
        "FROM stage_outputs WHERE episode = ?1 AND stage = ?2 AND (?3 IS NULL OR version = ?3) "
        "ORDER BY version DESC LIMIT 1",
        what);
    s->Bind(1, *pk);
    s->Bind(2, stage);
    if (version) s->Bind(3, *version);
    if (!s->Step(what)) return std::nullopt;
    StageOutput out = StageOutputRow(*s, episode_id, what);
    out.data = BlobColumn(*s, 6);
    return out;
  }

  std::vector<StageOutput> ListStageOutputs(const std::string& episode_id) override {
    const std::string what = "ListStageOutputs(" + episode_id + ")";
    Lock lock(mu_);
    std::vector<StageOutput> out;
    auto pk = EpisodePk(episode_id);
    if (!pk) return out;
    auto s = db_.Prepare(
        "SELECT stage, version, params, summary, created_unix_s, job_id "
        "FROM stage_outputs WHERE episode = ?1 ORDER BY stage, version",
        what);
    s->Bind(1, *pk);
    while (s->Step(what)) out.push_back(StageOutputRow(*s, episode_id, what));
    return out;
  }

 private:
  using Lock = std::lock_guard<std::recursive_mutex>;

  static constexpr std::string_view kEpisodeSelect =
      "SELECT id, robot_id, source, status, started_unix_s, ended_unix_s, duration_s, "
      "n_samples, n_frames, distance_m, meta FROM episodes";

  static constexpr std::string_view kMissionColumns =
      "SELECT id, robot_id, waypoints, dispatched_by, created_unix_s, state, message, policy, "
      "waypoint_index, progress, distance_left_m, updated_unix_s FROM missions";

  static Mission MissionRow(sqlite::Stmt& s) {
    Mission m;
    m.id = s.Text(0);
    m.robot_id = s.Text(1);
    m.waypoints = ParseJson(s.Text(2), "mission " + m.id, "waypoints");
    m.dispatched_by = s.Text(3);
    m.created_unix_s = s.Double(4);
    m.state = s.Text(5);
    m.message = s.Text(6);
    m.policy = s.Text(7);
    m.waypoint_index = s.Int64(8);
    m.progress = s.Double(9);
    m.distance_left_m = s.Double(10);
    m.updated_unix_s = s.Double(11);
    return m;
  }

  // Inside the caller's write transaction.
  void InsertMissionEvent(const MissionEvent& e, const std::string& what) {
    auto s = db_.Prepare(
        "INSERT INTO mission_events(mission_id, t_unix_s, event, actor, message) "
        "VALUES(?1, ?2, ?3, ?4, ?5)",
        what);
    s->Bind(1, e.mission_id);
    s->Bind(2, e.t_unix_s);
    s->Bind(3, e.event);
    s->Bind(4, e.actor);
    s->Bind(5, e.message);
    s->Run(what);
  }

  static constexpr std::string_view kGameColumns =
      "SELECT id, robot_id, player, created_unix_s, state, checkpoints, total, reached, "
      "duration_s, score, message, updated_unix_s FROM games";

  static Game GameRow(sqlite::Stmt& s) {
    Game g;
    g.id = s.Text(0);
    g.robot_id = s.Text(1);
    g.player = s.Text(2);
    g.created_unix_s = s.Double(3);
    g.state = s.Text(4);
    g.checkpoints = ParseJson(s.Text(5), "game " + g.id, "checkpoints");
    g.total = s.Int64(6);
    g.reached = s.Int64(7);
    g.duration_s = s.Double(8);
    g.score = s.Double(9);
    g.message = s.Text(10);
    g.updated_unix_s = s.Double(11);
    return g;
  }

  std::vector<Game> Games(std::string_view order, int limit, std::string_view op) {
    RequireNonNegative(op, "limit", limit);
    Lock lock(mu_);
    auto s = db_.Prepare(std::string(kGameColumns) + std::string(order), op);
    s->Bind(1, limit == 0 ? -1 : limit);
    std::vector<Game> out;
    while (s->Step(op)) out.push_back(GameRow(*s));
    return out;
  }

  static User UserRow(sqlite::Stmt& s) {
    return {.name = s.Text(0),
            .role = s.Text(1),
            .password_hash = s.Text(2),
            .created_unix_s = s.Double(3)};
  }

  static AccessToken TokenRow(sqlite::Stmt& s) {
    return {.hash = s.Text(0),
            .kind = s.Text(1),
            .subject = s.Text(2),
            .role = s.Text(3),
            .created_unix_s = s.Double(4),
            .expires_unix_s = s.Double(5)};
  }

  static Robot RobotRow(sqlite::Stmt& s) {
    return Robot{s.Text(0), s.Double(1), ParseMeta(s.Text(2), "robot meta")};
  }

  static Episode EpisodeRow(sqlite::Stmt& s) {
    Episode e;
    e.id = s.Text(0);
    e.robot_id = s.Text(1);
    e.source = s.Text(2);
    e.status = s.Text(3);
    e.started_unix_s = s.Double(4);
    e.ended_unix_s = s.Double(5);
    e.duration_s = s.Double(6);
    e.n_samples = s.Int64(7);
    e.n_frames = s.Int64(8);
    e.distance_m = s.Double(9);
    e.meta = ParseMeta(s.Text(10), "episode meta");
    return e;
  }

  // The columns JobRow reads, in its order.
  static constexpr std::string_view kJobColumns =
      "id, kind, payload, priority, dedupe_key, state, attempts, max_attempts, backoff_s, "
      "created_unix_s, updated_unix_s, run_after_unix_s, worker, lease_token, "
      "lease_until_unix_s, heartbeat_unix_s, error, result";

  bool InLiveTable(std::int64_t id, const std::string& what) {
    auto s = db_.Prepare("SELECT 1 FROM jobs WHERE id = ?1", what);
    s->Bind(1, id);
    return s->Step(what);
  }

  // Moves an archived job back into the live table (RetryJob); false when it is not archived.
  // Inside the caller's write transaction.
  bool Unarchive(std::int64_t id, const std::string& what) {
    auto kind = db_.Prepare("SELECT kind FROM jobs_archive WHERE id = ?1", what);
    kind->Bind(1, id);
    if (!kind->Step(what)) return false;
    const std::string k = kind->Text(0);
    kind->Reset();
    auto copy = db_.Prepare("INSERT INTO jobs(" + std::string(kJobColumns) + ") SELECT " +
                                std::string(kJobColumns) + " FROM jobs_archive WHERE id = ?1",
                            what);
    copy->Bind(1, id);
    copy->Run(what);
    auto remove = db_.Prepare("DELETE FROM jobs_archive WHERE id = ?1", what);
    remove->Bind(1, id);
    remove->Run(what);
    auto count = db_.Prepare("UPDATE jobs_archive_counts SET n = n - 1 WHERE kind = ?1", what);
    count->Bind(1, k);
    count->Run(what);
    return true;
  }

  // The lease (?1 job id, ?2 token) is held at time ?4.
  static constexpr std::string_view kLeaseHeld =
      "id = ?1 AND state = 'running' AND lease_token = ?2 AND lease_until_unix_s >= ?4";

  static Job JobRow(sqlite::Stmt& s, std::string_view what) {
    Job j;
    j.id = s.Int64(0);
    const std::string where = std::string(what) + ": job " + std::to_string(j.id);
    j.kind = s.Text(1);
    j.payload = ParseJson(s.Text(2), where, "payload");
    j.priority = static_cast<int>(s.Int64(3));
    j.dedupe_key = s.Text(4);
    j.state = s.Text(5);
    j.attempts = static_cast<int>(s.Int64(6));
    j.max_attempts = static_cast<int>(s.Int64(7));
    j.backoff_s = s.Double(8);
    j.created_unix_s = s.Double(9);
    j.updated_unix_s = s.Double(10);
    j.run_after_unix_s = s.Double(11);
    j.worker = s.Text(12);
    j.lease_token = s.Int64(13);
    j.lease_until_unix_s = s.Double(14);
    j.heartbeat_unix_s = s.Double(15);
    j.error = s.Text(16);
    if (!s.IsNull(17)) j.result = ParseJson(s.Text(17), where, "result");
    return j;
  }

  static StageOutput StageOutputRow(sqlite::Stmt& s, const std::string& episode_id,
                                    std::string_view what) {
    StageOutput o;
    o.episode_id = episode_id;
    o.stage = s.Text(0);
    o.version = static_cast<int>(s.Int64(1));
    o.params = ParseJson(s.Text(2), what, "params");
    o.summary = ParseJson(s.Text(3), what, "summary");
    o.created_unix_s = s.Double(4);
    o.job_id = s.Int64(5);
    return o;
  }

  // Why `lease` is not held at `now`, or "" when it is. Caller holds the write transaction.
  std::string LeaseProblem(const JobLease& lease, double now, const std::string& what) {
    auto s =
        db_.Prepare("SELECT state, lease_token, lease_until_unix_s FROM jobs WHERE id = ?1", what);
    s->Bind(1, lease.job_id);
    if (!s->Step(what)) return "no such job";
    const std::string state = s->Text(0);
    const std::int64_t token = s->Int64(1);
    const double until = s->Double(2);
    if (token != lease.token) {
      return "claimed by another worker (token " + std::to_string(token) + ")";
    }
    if (state != "running") return "job is " + state;
    if (!(until >= now)) return "expired " + FormatSeconds(now - until) + " ago";
    return "";
  }

  bool RobotExists(const std::string& id) {
    auto s = db_.Prepare("SELECT 1 FROM robots WHERE id = ?1", "robot lookup");
    s->Bind(1, id);
    return s->Step("robot lookup");
  }

  std::optional<std::int64_t> EpisodePk(const std::string& id) {
    auto s = db_.Prepare("SELECT pk FROM episodes WHERE id = ?1", "episode lookup");
    s->Bind(1, id);
    if (!s->Step("episode lookup")) return std::nullopt;
    return s->Int64(0);
  }

  std::int64_t RequireEpisode(const std::string& id, const std::string& what) {
    auto pk = EpisodePk(id);
    if (!pk) throw NotFoundError(what + ": no episode '" + id + "'");
    return *pk;
  }

  // INSERT INTO `target` (a table and its `columns` columns, the episode's pk first) of `rows`
  // rows: VALUES(?1, ..., ?columns), (?columns+1, ...), ...
  static std::string InsertSql(const std::string& target, int columns, std::size_t rows) {
    std::string sql = "INSERT INTO " + target + " VALUES";
    int n = 0;
    for (std::size_t r = 0; r < rows; ++r) {
      sql += r == 0 ? "(" : ", (";
      for (int c = 0; c < columns; ++c) sql += (c == 0 ? "?" : ", ?") + std::to_string(++n);
      sql += ")";
    }
    return sql;
  }

  // Rows per INSERT when appending samples: a statement step per 64 rows instead of per row
  // (ingest's IMU rows, 100 a second per robot, spent most of their time in per-row steps).
  static constexpr std::size_t kRowsPerInsert = 64;

  // Inserts all rows in one transaction (or savepoint), kRowsPerInsert per statement.
  // bind_row(stmt, o, row) binds the row's columns 2.. at o + 2, ...; the caller has validated
  // them.
  template <typename Row, typename BindRow>
  void Append(std::string_view op, const std::string& episode_id, const std::string& target,
              int columns, std::span<const Row> rows, BindRow bind_row) {
    const std::string what = std::string(op) + "(" + episode_id + ")";
    Lock lock(mu_);
    WriteScope tx(db_, what);
    std::int64_t pk = RequireEpisode(episode_id, what);
    const std::string block_sql = InsertSql(target, columns, kRowsPerInsert);
    const std::string row_sql = InsertSql(target, columns, 1);
    for (std::size_t first = 0; first < rows.size();) {
      const std::size_t n = rows.size() - first >= kRowsPerInsert ? kRowsPerInsert : 1;
      auto s = db_.Prepare(n == 1 ? row_sql : block_sql, what);
      for (std::size_t j = 0; j < n; ++j) {
        const int o = static_cast<int>(j) * columns;
        s->Bind(o + 1, pk);
        bind_row(*s, o, rows[first + j]);
      }
      s->Run(what);
      sqlite3_reset(s->raw());
      first += n;
    }
    tx.Commit();
  }

  template <typename Row, typename ReadRow>
  std::vector<Row> Read(std::string_view op, const std::string& episode_id, const std::string& sql,
                        ReadRow read_row) {
    Lock lock(mu_);
    std::vector<Row> out;
    auto pk = EpisodePk(episode_id);
    if (!pk) return out;
    auto s = db_.Prepare(sql, op);
    s->Bind(1, *pk);
    while (s->Step(op)) out.push_back(read_row(*s));
    return out;
  }

  std::recursive_mutex mu_;
  std::mutex wait_mu_;  // WaitForJobs's, apart from mu_ so a waiter blocks no other call
  std::condition_variable wait_cv_;
  bool wait_interrupted_ = false;  // guarded by wait_mu_
  BlobStore blobs_;
  Db db_;
  int version_ = 0;
  std::function<double()> clock_;  // StoreOptions::clock or the wall clock
  double Now() const { return clock_(); }
};

}  // namespace

std::unique_ptr<Store> OpenStore(const std::filesystem::path& data_dir,
                                 const StoreOptions& options) {
  std::error_code ec;
  std::filesystem::create_directories(data_dir, ec);
  if (ec) {
    throw StorageError("OpenStore: cannot create data directory " + data_dir.string() + ": " +
                       ec.message());
  }
  return std::make_unique<SqliteStore>(data_dir, data_dir / "blobs", options);
}

bool IsPostgresUri(std::string_view store) {
  return store.starts_with("postgresql://") || store.starts_with("postgres://");
}

StoreLocation StoreLocationFromFlags(const std::string& data_dir, const std::string& store,
                                     const std::string& blobs) {
  if (data_dir.empty() && store.empty()) {
    throw std::invalid_argument("the store is missing: give --data DIR or --store URI --blobs DIR");
  }
  if (store.empty()) {
    if (!blobs.empty()) throw std::invalid_argument("--blobs goes with --store, not --data alone");
    return {.store = data_dir, .blobs = {}};
  }
  if (IsPostgresUri(store) && blobs.empty()) {
    throw std::invalid_argument("--store " + pg::MaskPassword(store) +
                                " is a PostgreSQL URI: --blobs DIR must say where the blobs are");
  }
  return {.store = store, .blobs = blobs};
}

std::unique_ptr<Store> OpenStore(const StoreLocation& location, const StoreOptions& options) {
  if (location.store.empty()) {
    throw std::invalid_argument("OpenStore: store must be a data directory or a PostgreSQL URI");
  }
  if (IsPostgresUri(location.store)) {
    if (location.blobs.empty()) {
      throw std::invalid_argument(
          "OpenStore: a PostgreSQL store needs a blob directory (--blobs DIR)");
    }
    return pg::OpenPgStore(location.store, location.blobs, options);
  }
  if (location.blobs.empty()) return OpenStore(std::filesystem::path(location.store), options);
  const std::filesystem::path dir(location.store);
  std::error_code ec;
  std::filesystem::create_directories(dir, ec);
  if (ec) {
    throw StorageError("OpenStore: cannot create data directory " + dir.string() + ": " +
                       ec.message());
  }
  return std::make_unique<SqliteStore>(dir, location.blobs, options);
}

}  // namespace erz::storage
