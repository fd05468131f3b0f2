// The PostgreSQL implementation of Store (chosen by a "postgresql://" location).
//
// Schema: the same tables, keys and checks as SQLite's (sqlite_store.cc), in five migrations
// numbered like SQLite's so schema_version() means the same on both. Differences: sample tables
// have an identity column `seq` for "ties in the order they were appended" (SQLite uses rowid);
// JSON stays TEXT, so a row written behind the store's back can be unreadable exactly as on
// SQLite; stage output bytes are BYTEA; the audit log's append-only rule is a trigger function.
//
// Concurrency: one connection per Store behind a recursive mutex (WithTransaction holds it
// across `fn`). Transactions are READ COMMITTED; a write that reads before it writes locks the
// rows it reads (SELECT ... FOR UPDATE), and inserts that could race use ON CONFLICT, so the
// results match SQLite's one-writer-at-a-time behaviour without a database-wide lock.
//
// Job queue: a claim is one UPDATE ... WHERE id IN (SELECT ... FOR UPDATE SKIP LOCKED LIMIT 1)
// RETURNING, so concurrent claimers never wait for nor get the same job. Lease operations lock
// the job's row for their transaction, so a claim cannot come between checking a lease and
// acting on it (CompleteJob holds it across the caller's `commit`). Fencing tokens come from
// the sequence job_tokens (strictly increasing, never reused). The claim index is partial:
// `jobs_claimable` holds only queued, failed and running jobs, so done and dead jobs piling up
// neither grow it nor slow claims down; ArchiveJobs moves done ones out of `jobs` altogether
// (jobs_archive, with counts per kind), under an advisory lock that dedupe-keyed enqueues take
// shared, so a key's job is always in one table or the other when an enqueue looks. Enqueue,
// release, retry and a retryable failure send NOTIFY erz_jobs (payload: the kind) at commit;
// WaitForJobs LISTENs for them on a connection of its own (pg::Listener), so a waiting worker
// wakes when work arrives instead of polling.
//
// Time: every stamped time is StoreOptions::clock's, never the server's now().
#include "pg_store.h"

#include <sys/eventfd.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <chrono>
#include <cmath>
#include <cstring>
#include <functional>
#include <mutex>
#include <set>
#include <span>
#include <stdexcept>
#include <string>

#include "common/clock.h"
#include "imu_blocks.h"
#include "storage/pg_db.h"
#include "store_checks.h"

namespace erz::storage::pg {
namespace {

using namespace erz::storage::internal;  // NOLINT: the shared checks read as part of this file

constexpr std::string_view kPgMigrations[] = {
    // 1: robots, episodes, chunks, streams, frames, pipeline work.
    R"sql(
CREATE TABLE robots(
  id TEXT PRIMARY KEY,
  created_unix_s DOUBLE PRECISION NOT NULL,
  meta TEXT NOT NULL DEFAULT '{}'
);
CREATE TABLE episodes(
  pk BIGINT GENERATED ALWAYS AS IDENTITY PRIMARY KEY,
  id TEXT NOT NULL UNIQUE,
  robot_id TEXT NOT NULL REFERENCES robots(id) ON DELETE RESTRICT,
  source TEXT NOT NULL CHECK(source IN ('teleop', 'frodobots', 'sim')),
  status TEXT NOT NULL CHECK(status IN ('receiving', 'complete', 'failed')),
  started_unix_s DOUBLE PRECISION NOT NULL,
  ended_unix_s DOUBLE PRECISION,
  duration_s DOUBLE PRECISION NOT NULL DEFAULT 0,
  n_samples BIGINT NOT NULL DEFAULT 0,
  n_frames BIGINT NOT NULL DEFAULT 0,
  distance_m DOUBLE PRECISION NOT NULL DEFAULT 0,
  meta TEXT NOT NULL DEFAULT '{}'
);
CREATE INDEX episodes_by_robot ON episodes(robot_id, started_unix_s);
CREATE INDEX episodes_by_start ON episodes(started_unix_s);
CREATE TABLE chunks(
  episode BIGINT NOT NULL REFERENCES episodes(pk) ON DELETE CASCADE,
  seq BIGINT NOT NULL CHECK(seq >= 0),
  sha256 TEXT NOT NULL,
  size_bytes BIGINT NOT NULL CHECK(size_bytes >= 0),
  received_unix_s DOUBLE PRECISION NOT NULL,
  PRIMARY KEY(episode, seq)
);
CREATE TABLE control_samples(
  seq BIGINT GENERATED ALWAYS AS IDENTITY,
  episode BIGINT NOT NULL REFERENCES episodes(pk) ON DELETE CASCADE,
  t_unix_s DOUBLE PRECISION NOT NULL,
  linear DOUBLE PRECISION, angular DOUBLE PRECISION,
  rpm_1 DOUBLE PRECISION, rpm_2 DOUBLE PRECISION, rpm_3 DOUBLE PRECISION,
  rpm_4 DOUBLE PRECISION,
  sent_unix_s DOUBLE PRECISION, applied_unix_s DOUBLE PRECISION
);
CREATE INDEX control_by_time ON control_samples(episode, t_unix_s);
CREATE TABLE gps_samples(
  seq BIGINT GENERATED ALWAYS AS IDENTITY,
  episode BIGINT NOT NULL REFERENCES episodes(pk) ON DELETE CASCADE,
  t_unix_s DOUBLE PRECISION NOT NULL,
  lat_deg DOUBLE PRECISION, lon_deg DOUBLE PRECISION, signal DOUBLE PRECISION
);
CREATE INDEX gps_by_time ON gps_samples(episode, t_unix_s);
CREATE TABLE imu_samples(
  seq BIGINT GENERATED ALWAYS AS IDENTITY,
  episode BIGINT NOT NULL REFERENCES episodes(pk) ON DELETE CASCADE,
  t_unix_s DOUBLE PRECISION NOT NULL,
  kind TEXT NOT NULL CHECK(kind IN ('accel', 'gyro', 'mag', 'compass')),
  x DOUBLE PRECISION, y DOUBLE PRECISION, z DOUBLE PRECISION
);
CREATE INDEX imu_by_time ON imu_samples(episode, t_unix_s);
CREATE TABLE frames(
  episode BIGINT NOT NULL REFERENCES episodes(pk) ON DELETE CASCADE,
  camera TEXT NOT NULL CHECK(camera IN ('front', 'rear')),
  seq BIGINT NOT NULL,
  t_unix_s DOUBLE PRECISION NOT NULL,
  blob_sha256 TEXT NOT NULL,
  media TEXT NOT NULL CHECK(media IN ('jpeg', 'hls-segment')),
  index_in_blob BIGINT NOT NULL CHECK(index_in_blob >= 0),
  width INTEGER NOT NULL,
  height INTEGER NOT NULL,
  PRIMARY KEY(episode, camera, seq)
);
CREATE INDEX frames_by_time ON frames(episode, t_unix_s);
CREATE TABLE pipeline_work(
  episode BIGINT NOT NULL REFERENCES episodes(pk) ON DELETE CASCADE,
  stage TEXT NOT NULL,
  state TEXT NOT NULL CHECK(state IN ('queued', 'underway', 'completed', 'failed', 'canceled')),
  created_unix_s DOUBLE PRECISION NOT NULL,
  updated_unix_s DOUBLE PRECISION NOT NULL,
  PRIMARY KEY(episode, stage)
);
CREATE INDEX pipeline_work_by_state ON pipeline_work(state, created_unix_s);
)sql",
    // 2: the job queue and stage outputs.
    R"sql(
CREATE TABLE jobs(
  id BIGINT GENERATED BY DEFAULT AS IDENTITY PRIMARY KEY,
  kind TEXT NOT NULL CHECK(kind != ''),
  payload TEXT NOT NULL DEFAULT '{}',
  priority INTEGER NOT NULL DEFAULT 0,
  dedupe_key TEXT NOT NULL DEFAULT '',
  state TEXT NOT NULL CHECK(state IN ('queued', 'running', 'done', 'failed', 'dead')),
  attempts INTEGER NOT NULL DEFAULT 0 CHECK(attempts >= 0),
  max_attempts INTEGER NOT NULL CHECK(max_attempts >= 1),
  backoff_s DOUBLE PRECISION NOT NULL CHECK(backoff_s >= 0),
  created_unix_s DOUBLE PRECISION NOT NULL,
  updated_unix_s DOUBLE PRECISION NOT NULL,
  run_after_unix_s DOUBLE PRECISION NOT NULL,
  worker TEXT NOT NULL DEFAULT '',
  lease_token BIGINT NOT NULL DEFAULT 0,
  lease_until_unix_s DOUBLE PRECISION,
  heartbeat_unix_s DOUBLE PRECISION,
  error TEXT NOT NULL DEFAULT '',
  result TEXT
);
CREATE UNIQUE INDEX jobs_by_dedupe_key ON jobs(dedupe_key) WHERE dedupe_key != '';
-- Only jobs a claim may take: done and dead jobs stay out of the hot index.
CREATE INDEX jobs_claimable ON jobs(priority DESC, run_after_unix_s, id)
  WHERE state IN ('queued', 'failed', 'running');
-- Fencing tokens: strictly increasing across all claims, whatever happens to the jobs rows.
CREATE SEQUENCE job_tokens;
CREATE TABLE stage_outputs(
  episode BIGINT NOT NULL REFERENCES episodes(pk) ON DELETE CASCADE,
  stage TEXT NOT NULL CHECK(stage != ''),
  version INTEGER NOT NULL CHECK(version >= 1),
  params TEXT NOT NULL DEFAULT '{}',
  summary TEXT NOT NULL DEFAULT '{}',
  data BYTEA NOT NULL,
  created_unix_s DOUBLE PRECISION NOT NULL,
  job_id BIGINT NOT NULL DEFAULT 0,
  PRIMARY KEY(episode, stage, version)
);
)sql",
    // 3: the control plane's users and access tokens (tokens kept only as their SHA-256).
    R"sql(
CREATE TABLE users(
  name TEXT PRIMARY KEY CHECK(name != ''),
  role TEXT NOT NULL CHECK(role IN ('admin', 'operator', 'gamer', 'viewer')),
  password_hash TEXT NOT NULL CHECK(password_hash != ''),
  created_unix_s DOUBLE PRECISION NOT NULL
);
CREATE TABLE access_tokens(
  hash TEXT PRIMARY KEY CHECK(length(hash) = 64),
  kind TEXT NOT NULL CHECK(kind IN ('api', 'session')),
  subject TEXT NOT NULL CHECK(subject != ''),
  role TEXT NOT NULL CHECK(role IN ('admin', 'operator', 'gamer', 'viewer')),
  created_unix_s DOUBLE PRECISION NOT NULL,
  expires_unix_s DOUBLE PRECISION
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
  created_unix_s DOUBLE PRECISION NOT NULL,
  state TEXT NOT NULL CHECK(state IN ('dispatched', 'queued', 'underway', 'completed', 'failed',
                                      'canceled')),
  message TEXT NOT NULL DEFAULT '',
  policy TEXT NOT NULL DEFAULT '',
  waypoint_index BIGINT NOT NULL DEFAULT 0,
  progress DOUBLE PRECISION NOT NULL DEFAULT 0,
  distance_left_m DOUBLE PRECISION,
  updated_unix_s DOUBLE PRECISION
);
CREATE INDEX missions_by_robot ON missions(robot_id, created_unix_s);
CREATE INDEX missions_by_time ON missions(created_unix_s);
CREATE TABLE mission_events(
  seq BIGINT GENERATED ALWAYS AS IDENTITY PRIMARY KEY,
  mission_id TEXT NOT NULL REFERENCES missions(id) ON DELETE CASCADE,
  t_unix_s DOUBLE PRECISION NOT NULL,
  event TEXT NOT NULL CHECK(event != ''),
  actor TEXT NOT NULL,
  message TEXT NOT NULL DEFAULT ''
);
CREATE INDEX mission_events_by_mission ON mission_events(mission_id, seq);
CREATE TABLE audit(
  id BIGINT GENERATED ALWAYS AS IDENTITY PRIMARY KEY,
  t_unix_s DOUBLE PRECISION NOT NULL,
  actor TEXT NOT NULL CHECK(actor != ''),
  action TEXT NOT NULL CHECK(action != ''),
  target TEXT NOT NULL DEFAULT '',
  detail TEXT NOT NULL DEFAULT '{}'
);
CREATE FUNCTION audit_is_append_only() RETURNS trigger LANGUAGE plpgsql AS $$
BEGIN RAISE EXCEPTION 'the audit log is append-only'; END $$;
CREATE TRIGGER audit_is_append_only_change BEFORE UPDATE OR DELETE ON audit
  FOR EACH ROW EXECUTE FUNCTION audit_is_append_only();
CREATE TRIGGER audit_is_append_only_truncate BEFORE TRUNCATE ON audit
  FOR EACH STATEMENT EXECUTE FUNCTION audit_is_append_only();
)sql",
    // 5: checkpoint games and their scores.
    R"sql(
CREATE TABLE games(
  id TEXT PRIMARY KEY CHECK(id != ''),
  robot_id TEXT NOT NULL CHECK(robot_id != ''),
  player TEXT NOT NULL CHECK(player != ''),
  created_unix_s DOUBLE PRECISION NOT NULL,
  state TEXT NOT NULL CHECK(state IN ('starting', 'playing', 'won', 'ended', 'failed')),
  checkpoints TEXT NOT NULL DEFAULT '[]',
  total BIGINT NOT NULL DEFAULT 0,
  reached BIGINT NOT NULL DEFAULT 0,
  duration_s DOUBLE PRECISION NOT NULL DEFAULT 0,
  score DOUBLE PRECISION NOT NULL DEFAULT 0,
  message TEXT NOT NULL DEFAULT '',
  updated_unix_s DOUBLE PRECISION
);
CREATE INDEX games_by_time ON games(created_unix_s);
CREATE INDEX games_by_score ON games(score);
)sql",
    // 6: the job archive (Store::ArchiveJobs), as SQLite's migration 6, and the index that
    // finds what to archive (done jobs by age; outside the claim index).
    R"sql(
CREATE TABLE jobs_archive(
  id BIGINT PRIMARY KEY,
  kind TEXT NOT NULL CHECK(kind != ''),
  payload TEXT NOT NULL DEFAULT '{}',
  priority INTEGER NOT NULL DEFAULT 0,
  dedupe_key TEXT NOT NULL DEFAULT '',
  state TEXT NOT NULL CHECK(state = 'done'),
  attempts INTEGER NOT NULL DEFAULT 0 CHECK(attempts >= 0),
  max_attempts INTEGER NOT NULL CHECK(max_attempts >= 1),
  backoff_s DOUBLE PRECISION NOT NULL CHECK(backoff_s >= 0),
  created_unix_s DOUBLE PRECISION NOT NULL,
  updated_unix_s DOUBLE PRECISION NOT NULL,
  run_after_unix_s DOUBLE PRECISION NOT NULL,
  worker TEXT NOT NULL DEFAULT '',
  lease_token BIGINT NOT NULL DEFAULT 0,
  lease_until_unix_s DOUBLE PRECISION,
  heartbeat_unix_s DOUBLE PRECISION,
  error TEXT NOT NULL DEFAULT '',
  result TEXT
);
CREATE UNIQUE INDEX jobs_archive_by_dedupe_key ON jobs_archive(dedupe_key) WHERE dedupe_key != '';
CREATE TABLE jobs_archive_counts(
  kind TEXT PRIMARY KEY,
  n BIGINT NOT NULL CHECK(n >= 0)
);
CREATE INDEX jobs_done_by_age ON jobs(updated_unix_s, id) WHERE state = 'done';
)sql",
    // 7: frames of media "chunk" (the JPEG inside an episode chunk blob), as SQLite's 7.
    R"sql(
ALTER TABLE frames DROP CONSTRAINT frames_media_check;
ALTER TABLE frames ADD CONSTRAINT frames_media_check
  CHECK(media IN ('jpeg', 'hls-segment', 'chunk'));
)sql",
    // 8: IMU samples in blocks (imu_blocks.h), as SQLite's 8.
    R"sql(
CREATE TABLE imu_blocks(
  seq BIGINT GENERATED ALWAYS AS IDENTITY,
  episode BIGINT NOT NULL REFERENCES episodes(pk) ON DELETE CASCADE,
  first_t_unix_s DOUBLE PRECISION NOT NULL,
  n INTEGER NOT NULL CHECK(n > 0),
  data BYTEA NOT NULL
);
CREATE INDEX imu_blocks_by_episode ON imu_blocks(episode, seq);
)sql",
};

// LIMIT n, where 0 means "all" (LIMIT NULL).
std::optional<std::int64_t> LimitOrAll(std::int64_t limit) {
  if (limit == 0) return std::nullopt;
  return limit;
}

// Rows per INSERT when appending samples: few round trips, well under libpq's 65535 parameters.
constexpr std::size_t kRowsPerInsert = 500;

class PgStore final : public Store {
 public:
  PgStore(const std::string& uri, const std::filesystem::path& blob_dir,
          const StoreOptions& options)
      : uri_(uri),
        blobs_(blob_dir),
        // A row lock another writer holds is waited for as long as SQLite waits for its lock.
        conn_(uri, "SET lock_timeout = " + std::to_string(std::max(0, options.busy_timeout_ms))),
        clock_(options.clock ? options.clock : std::function<double()>(erz::NowUnixS)) {
    version_ = conn_.Migrate(kPgMigrations, "open " + MaskPassword(uri), erz::NowUnixS());
    wake_fd_ = ::eventfd(0, EFD_CLOEXEC | EFD_NONBLOCK);
    if (wake_fd_ < 0) {
      throw StorageError("open " + MaskPassword(uri) + ": eventfd: " + std::strerror(errno));
    }
  }

  ~PgStore() override { ::close(wake_fd_); }

  BlobStore& blobs() override { return blobs_; }

  int schema_version() override {
    Lock lock(mu_);
    return version_;
  }

  void WithTransaction(const std::function<void()>& fn) override {
    Lock lock(mu_);
    Transaction tx(conn_, "WithTransaction");
    fn();
    tx.Commit();
  }

  // ---- Robots ----

  void UpsertRobot(const Robot& robot) override {
    constexpr std::string_view op = "UpsertRobot";
    RequireNonEmpty(op, "id", robot.id);
    RequireFinite(op, "created_unix_s", robot.created_unix_s);
    Lock lock(mu_);
    Transaction tx(conn_, op);
    conn_.Exec(
        "INSERT INTO robots(id, created_unix_s, meta) VALUES($1, $2, $3) "
        "ON CONFLICT(id) DO UPDATE SET meta = excluded.meta",
        Params()
            .Add(robot.id)
            .Add(robot.created_unix_s == 0 ? Now() : robot.created_unix_s)
            .Add(robot.meta.dump()),
        op);
    tx.Commit();
  }

  std::optional<Robot> GetRobot(const std::string& id) override {
    Lock lock(mu_);
    auto r = conn_.Exec("SELECT id, created_unix_s, meta FROM robots WHERE id = $1",
                        Params().Add(id), "GetRobot");
    if (r.rows() == 0) return std::nullopt;
    return RobotRow(r, 0);
  }

  std::vector<Robot> ListRobots() override {
    Lock lock(mu_);
    auto r = conn_.Exec("SELECT id, created_unix_s, meta FROM robots ORDER BY id", "ListRobots");
    std::vector<Robot> out;
    for (int i = 0; i < r.rows(); ++i) out.push_back(RobotRow(r, i));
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
    Transaction tx(conn_, what);
    if (EpisodePk(e.id)) throw AlreadyExistsError(what + ": an episode with this id exists");
    if (!RobotExists(e.robot_id)) {
      throw NotFoundError(what + ": no robot '" + e.robot_id + "' (UpsertRobot first)");
    }
    // A concurrent insert of the same id or delete of the robot still fails cleanly: the
    // unique and foreign keys map to AlreadyExistsError and NotFoundError.
    conn_.Exec(
        "INSERT INTO episodes(id, robot_id, source, status, started_unix_s, ended_unix_s, "
        "duration_s, n_samples, n_frames, distance_m, meta) "
        "VALUES($1, $2, $3, $4, $5, $6, $7, $8, $9, $10, $11)",
        Params()
            .Add(e.id)
            .Add(e.robot_id)
            .Add(e.source)
            .Add(e.status)
            .Add(e.started_unix_s)
            .Add(e.ended_unix_s)
            .Add(e.duration_s)
            .Add(e.n_samples)
            .Add(e.n_frames)
            .Add(e.distance_m)
            .Add(e.meta.dump()),
        what);
    tx.Commit();
  }

  std::optional<Episode> GetEpisode(const std::string& id) override {
    Lock lock(mu_);
    auto r =
        conn_.Exec(std::string(kEpisodeSelect) + " WHERE id = $1", Params().Add(id), "GetEpisode");
    if (r.rows() == 0) return std::nullopt;
    return EpisodeRow(r, 0);
  }

  std::vector<Episode> ListEpisodes(const EpisodeFilter& f) override {
    constexpr std::string_view op = "ListEpisodes";
    if (f.source) RequireOneOf(op, "source", *f.source, kSources);
    if (f.status) RequireOneOf(op, "status", *f.status, kStatuses);
    RequireNonNegative(op, "limit", f.limit);
    Lock lock(mu_);
    auto r = conn_.Exec(
        std::string(kEpisodeSelect) +
            " WHERE ($1::text IS NULL OR robot_id = $1)"
            " AND ($2::text IS NULL OR source = $2)"
            " AND ($3::text IS NULL OR status = $3)"
            " ORDER BY started_unix_s DESC, id DESC LIMIT $4::bigint",
        Params().Add(f.robot_id).Add(f.source).Add(f.status).Add(LimitOrAll(f.limit)), op);
    std::vector<Episode> out;
    for (int i = 0; i < r.rows(); ++i) out.push_back(EpisodeRow(r, i));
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
    Params p;
    p.Add(id).Add(u.status).Add(u.ended_unix_s.has_value());
    if (u.ended_unix_s) {
      p.Add(*u.ended_unix_s);
    } else {
      p.AddNull();
    }
    p.Add(u.duration_s).Add(u.n_samples).Add(u.n_frames).Add(u.distance_m);
    if (u.meta) {
      p.Add(u.meta->dump());
    } else {
      p.AddNull();
    }
    p.Add(u.started_unix_s);
    Lock lock(mu_);
    Transaction tx(conn_, what);
    // $k NULL means "keep"; ended_unix_s needs a separate flag because NULL is a value.
    auto r = conn_.Exec(
        "UPDATE episodes SET status = COALESCE($2::text, status), "
        "ended_unix_s = CASE WHEN $3::boolean THEN $4::float8 ELSE ended_unix_s END, "
        "duration_s = COALESCE($5::float8, duration_s), "
        "n_samples = COALESCE($6::bigint, n_samples), n_frames = COALESCE($7::bigint, n_frames), "
        "distance_m = COALESCE($8::float8, distance_m), meta = COALESCE($9::text, meta), "
        "started_unix_s = COALESCE($10::float8, started_unix_s) WHERE id = $1",
        p, what);
    const bool changed = r.affected() > 0;
    tx.Commit();
    return changed;
  }

  bool DeleteEpisode(const std::string& id) override {
    const std::string what = "DeleteEpisode(" + id + ")";
    Lock lock(mu_);
    Transaction tx(conn_, what);
    auto r = conn_.Exec("DELETE FROM episodes WHERE id = $1", Params().Add(id), what);
    const bool changed = r.affected() > 0;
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
    // PostgreSQL's commit is durable (synchronous_commit on), so the ack may follow at once.
    Transaction tx(conn_, what);
    const std::int64_t pk = RequireEpisode(c.episode_id, what);
    auto existing = [&]() -> std::optional<PutChunkResult> {
      auto r = conn_.Exec("SELECT sha256 FROM chunks WHERE episode = $1 AND seq = $2",
                          Params().Add(pk).Add(c.seq), what);
      if (r.rows() == 0) return std::nullopt;
      return r.Text(0, 0) == c.sha256_hex ? PutChunkResult::kDuplicate : PutChunkResult::kConflict;
    };
    if (auto seen = existing()) return *seen;
    if (!blobs_.Has(c.sha256_hex)) {
      throw NotFoundError(what + ": blob " + c.sha256_hex +
                          " is not in the blob store (Put it first)");
    }
    // Another connection may store the same chunk meanwhile: then it is a duplicate (or a
    // conflict), not an error.
    auto r = conn_.Exec(
        "INSERT INTO chunks(episode, seq, sha256, size_bytes, received_unix_s) "
        "VALUES($1, $2, $3, $4, $5) ON CONFLICT(episode, seq) DO NOTHING",
        Params().Add(pk).Add(c.seq).Add(c.sha256_hex).Add(c.size_bytes).Add(c.received_unix_s),
        what);
    if (r.affected() == 0) {
      if (auto seen = existing()) return *seen;
    }
    tx.Commit();
    return PutChunkResult::kStored;
  }

  std::vector<Chunk> ListChunks(const std::string& episode_id) override {
    Lock lock(mu_);
    auto r = conn_.Exec(
        "SELECT c.seq, c.sha256, c.size_bytes, c.received_unix_s FROM chunks c "
        "JOIN episodes e ON e.pk = c.episode WHERE e.id = $1 ORDER BY c.seq",
        Params().Add(episode_id), "ListChunks");
    std::vector<Chunk> out;
    for (int i = 0; i < r.rows(); ++i) {
      out.push_back(Chunk{episode_id, r.Int64(i, 0), r.Text(i, 1), r.Int64(i, 2), r.Double(i, 3)});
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
           "INSERT INTO control_samples(episode, t_unix_s, linear, angular, rpm_1, rpm_2, rpm_3, "
           "rpm_4, sent_unix_s, applied_unix_s) VALUES",
           9, rows, [](Params& p, const ControlSample& r) {
             p.Add(r.t_unix_s).Add(r.linear).Add(r.angular);
             for (double rpm : r.rpm) p.Add(rpm);
             p.Add(r.sent_unix_s).Add(r.applied_unix_s);
           });
  }

  void AppendGps(const std::string& episode_id, std::span<const GpsSample> rows) override {
    constexpr std::string_view op = "AppendGps";
    for (std::size_t i = 0; i < rows.size(); ++i) {
      RequireFinite(op, "t_unix_s", rows[i].t_unix_s, static_cast<std::ptrdiff_t>(i));
    }
    Append(op, episode_id,
           "INSERT INTO gps_samples(episode, t_unix_s, lat_deg, lon_deg, signal) VALUES", 4, rows,
           [](Params& p, const GpsSample& r) {
             p.Add(r.t_unix_s).Add(r.lat_deg).Add(r.lon_deg).Add(r.signal);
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
    Append(op, episode_id, "INSERT INTO imu_blocks(episode, first_t_unix_s, n, data) VALUES", 3,
           std::span<const ImuBlock>(blocks), [](Params& p, const ImuBlock& b) {
             p.Add(b.first_t_unix_s).Add(b.n).AddBytes(b.data);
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
           "INSERT INTO frames(episode, camera, seq, t_unix_s, blob_sha256, media, index_in_blob, "
           "width, height) VALUES",
           8, rows, [](Params& p, const Frame& f) {
             p.Add(f.camera).Add(f.seq).Add(f.t_unix_s).Add(f.blob_sha256).Add(f.media);
             p.Add(f.index_in_blob).Add(static_cast<std::int64_t>(f.width));
             p.Add(static_cast<std::int64_t>(f.height));
           });
  }

  std::vector<ControlSample> ReadControl(const std::string& episode_id) override {
    return Read<ControlSample>(
        "ReadControl", episode_id,
        "SELECT t_unix_s, linear, angular, rpm_1, rpm_2, rpm_3, rpm_4, sent_unix_s, "
        "applied_unix_s FROM control_samples WHERE episode = $1 ORDER BY t_unix_s, seq",
        [](const Result& r, int i) {
          ControlSample s;
          s.t_unix_s = r.Double(i, 0);
          s.linear = r.Double(i, 1);
          s.angular = r.Double(i, 2);
          for (int k = 0; k < 4; ++k) s.rpm[static_cast<std::size_t>(k)] = r.Double(i, 3 + k);
          s.sent_unix_s = r.Double(i, 7);
          s.applied_unix_s = r.Double(i, 8);
          return s;
        });
  }

  std::vector<GpsSample> ReadGps(const std::string& episode_id) override {
    return Read<GpsSample>(
        "ReadGps", episode_id,
        "SELECT t_unix_s, lat_deg, lon_deg, signal FROM gps_samples WHERE episode = $1 "
        "ORDER BY t_unix_s, seq",
        [](const Result& r, int i) {
          return GpsSample{r.Double(i, 0), r.Double(i, 1), r.Double(i, 2), r.Double(i, 3)};
        });
  }

  std::vector<ImuSample> ReadImu(const std::string& episode_id) override {
    constexpr std::string_view op = "ReadImu";
    Lock lock(mu_);
    // As SQLite's: the rows stored before migration 8, then the blocks in the order stored, by
    // time with ties in the order stored.
    std::vector<ImuSample> out =
        Read<ImuSample>(op, episode_id,
                        "SELECT t_unix_s, kind, x, y, z FROM imu_samples WHERE episode = $1 "
                        "ORDER BY t_unix_s, seq",
                        [](const Result& r, int i) {
                          return ImuSample{r.Double(i, 0), r.Text(i, 1), r.Double(i, 2),
                                           r.Double(i, 3), r.Double(i, 4)};
                        });
    const auto pk = EpisodePk(episode_id);
    if (!pk) return out;
    const std::string what = std::string(op) + "(" + episode_id + ")";
    const auto r = conn_.Exec("SELECT data FROM imu_blocks WHERE episode = $1 ORDER BY seq",
                              Params().Add(*pk), what);
    for (int i = 0; i < r.rows(); ++i) UnpackImu(r.Bytes(i, 0), what, out);
    std::stable_sort(out.begin(), out.end(), [](const ImuSample& a, const ImuSample& b) {
      return a.t_unix_s < b.t_unix_s;
    });
    return out;
  }

  std::vector<Frame> ReadFrames(const std::string& episode_id) override {
    return Read<Frame>(
        "ReadFrames", episode_id,
        "SELECT camera, seq, t_unix_s, blob_sha256, media, index_in_blob, width, height "
        "FROM frames WHERE episode = $1 ORDER BY t_unix_s, camera, seq",
        [](const Result& r, int i) {
          Frame f;
          f.camera = r.Text(i, 0);
          f.seq = r.Int64(i, 1);
          f.t_unix_s = r.Double(i, 2);
          f.blob_sha256 = r.Text(i, 3);
          f.media = r.Text(i, 4);
          f.index_in_blob = r.Int64(i, 5);
          f.width = static_cast<std::int32_t>(r.Int64(i, 6));
          f.height = static_cast<std::int32_t>(r.Int64(i, 7));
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
    Transaction tx(conn_, what);
    const std::int64_t pk = RequireEpisode(w.episode_id, what);
    conn_.Exec(
        "INSERT INTO pipeline_work(episode, stage, state, created_unix_s, updated_unix_s) "
        "VALUES($1, $2, $3, $4, $5) ON CONFLICT(episode, stage) DO UPDATE SET "
        "state = excluded.state, updated_unix_s = excluded.updated_unix_s",
        Params().Add(pk).Add(w.stage).Add(w.state).Add(w.created_unix_s).Add(Now()), what);
    tx.Commit();
  }

  std::vector<PipelineWork> ListPipelineWork(const std::string& episode_id,
                                             const std::optional<std::string>& state) override {
    constexpr std::string_view op = "ListPipelineWork";
    if (state) RequireOneOf(op, "state", *state, kWorkStates);
    Lock lock(mu_);
    Params p;
    if (episode_id.empty()) {
      p.AddNull();
    } else {
      p.Add(episode_id);
    }
    p.Add(state);
    auto r = conn_.Exec(
        "SELECT e.id, w.stage, w.state, w.created_unix_s FROM pipeline_work w "
        "JOIN episodes e ON e.pk = w.episode WHERE ($1::text IS NULL OR e.id = $1) "
        "AND ($2::text IS NULL OR w.state = $2) ORDER BY w.created_unix_s, e.id, w.stage",
        p, op);
    std::vector<PipelineWork> out;
    for (int i = 0; i < r.rows(); ++i) {
      out.push_back({r.Text(i, 0), r.Text(i, 1), r.Text(i, 2), r.Double(i, 3)});
    }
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
    Transaction tx(conn_, what);
    if (!spec.dedupe_key.empty()) {
      // The archive lock, shared: no ArchiveJobs can move the key's job between this look at
      // the archive and the insert below.
      conn_.Exec("SELECT pg_advisory_xact_lock_shared($1)", Params().Add(kArchiveLock), what);
      auto archived = conn_.Exec("SELECT id FROM jobs_archive WHERE dedupe_key = $1",
                                 Params().Add(spec.dedupe_key), what);
      if (archived.rows() > 0) return {archived.Int64(0, 0), false};
    }
    const double now = Now();
    // ON CONFLICT waits for a concurrent insert of the same key and then adds nothing, so the
    // key's existing job is found below whoever inserted it.
    auto r = conn_.Exec(
        "INSERT INTO jobs(kind, payload, priority, dedupe_key, state, max_attempts, backoff_s, "
        "created_unix_s, updated_unix_s, run_after_unix_s) "
        "VALUES($1, $2, $3, $4, 'queued', $5, $6, $7, $7, $8) "
        "ON CONFLICT(dedupe_key) WHERE dedupe_key != '' DO NOTHING RETURNING id",
        Params()
            .Add(spec.kind)
            .Add(payload)
            .Add(spec.priority)
            .Add(spec.dedupe_key)
            .Add(spec.max_attempts)
            .Add(spec.backoff_s)
            .Add(now)
            .Add(spec.run_after_unix_s == 0 ? now : spec.run_after_unix_s),
        what);
    if (r.rows() == 0) {
      auto existing = conn_.Exec("SELECT id FROM jobs WHERE dedupe_key = $1",
                                 Params().Add(spec.dedupe_key), what);
      if (existing.rows() == 0) throw StorageError(what + ": dedupe key conflict but no job");
      return {existing.Int64(0, 0), false};
    }
    const std::int64_t id = r.Int64(0, 0);
    Notify(spec.kind, what);
    tx.Commit();
    return {id, true};
  }

  std::optional<Job> ClaimJob(const ClaimRequest& req) override {
    constexpr std::string_view op = "ClaimJob";
    RequireNonEmpty(op, "worker", req.worker);
    RequirePositive(op, "lease_s", req.lease_s);
    for (std::size_t i = 0; i < req.kinds.size(); ++i) {
      RequireNonEmpty(op, "kinds[" + std::to_string(i) + "]", req.kinds[i]);
    }
    const std::string what = std::string(op) + "(" + req.worker + ")";
    std::string kinds_sql;
    for (std::size_t i = 0; i < req.kinds.size(); ++i) {
      kinds_sql += (i == 0 ? " AND kind IN ($" : ", $") + std::to_string(4 + i);
    }
    if (!kinds_sql.empty()) kinds_sql += ")";
    // SKIP LOCKED: a job another transaction holds (being claimed, completed, failed) is not a
    // candidate, so concurrent claimers neither wait nor collide.
    const std::string claim_sql =
        "UPDATE jobs SET state = 'running', attempts = attempts + 1, worker = $1, "
        "lease_token = nextval('job_tokens'), lease_until_unix_s = $2::float8 + $3::float8, "
        "heartbeat_unix_s = $2, updated_unix_s = $2 "
        "WHERE id IN (SELECT id FROM jobs WHERE "
        "((state IN ('queued', 'failed') AND run_after_unix_s <= $2) "
        "OR (state = 'running' AND lease_until_unix_s < $2))" +
        kinds_sql +
        " ORDER BY priority DESC, run_after_unix_s, id FOR UPDATE SKIP LOCKED LIMIT 1) "
        "RETURNING " +
        std::string(kJobColumns);

    Lock lock(mu_);
    Transaction tx(conn_, what);
    const double now = Now();
    // Jobs whose last allowed attempt was abandoned (the worker died or hung) are not rerun.
    conn_.Exec(
        "UPDATE jobs SET state = 'dead', updated_unix_s = $1, "
        "error = 'lease expired after ' || attempts || ' attempts' "
        "WHERE id IN (SELECT id FROM jobs WHERE state = 'running' AND lease_until_unix_s < $1 "
        "AND attempts >= max_attempts FOR UPDATE SKIP LOCKED)",
        Params().Add(now), what);
    std::optional<Job> claimed;
    // Each pass claims one job. A row that does not parse (written by something other than
    // this store) is buried as dead, so it cannot block the queue, and the next one is tried.
    while (!claimed) {
      Params p;
      p.Add(req.worker).Add(now).Add(req.lease_s);
      for (const auto& kind : req.kinds) p.Add(kind);
      auto r = conn_.Exec(claim_sql, p, what);
      if (r.rows() == 0) break;
      try {
        claimed = JobRow(r, 0, what);
      } catch (const StorageError& e) {
        conn_.Exec(
            "UPDATE jobs SET state = 'dead', error = $2, updated_unix_s = $3 WHERE id = $1",
            Params().Add(r.Int64(0, 0)).Add("unreadable row: " + std::string(e.what())).Add(now),
            what);
      }
    }
    tx.Commit();
    return claimed;
  }

  bool HeartbeatJob(const JobLease& lease, double lease_s) override {
    const std::string what = LeaseWhat("HeartbeatJob", lease);
    RequirePositive("HeartbeatJob", "lease_s", lease_s);
    Lock lock(mu_);
    Transaction tx(conn_, what);
    const double now = Now();
    auto r = conn_.Exec(
        "UPDATE jobs SET lease_until_unix_s = $3::float8 + $4::float8, heartbeat_unix_s = $3, "
        "updated_unix_s = $3 WHERE " +
            std::string(kLeaseHeld),
        Params().Add(lease.job_id).Add(lease.token).Add(now).Add(lease_s), what);
    const bool held = r.affected() > 0;
    tx.Commit();
    return held;
  }

  void CompleteJob(const JobLease& lease, const nlohmann::json& result,
                   const std::function<void()>& commit) override {
    const std::string what = LeaseWhat("CompleteJob", lease);
    const std::string result_text = DumpJson("CompleteJob", "result", result);
    Lock lock(mu_);
    Transaction tx(conn_, what);
    // LeaseProblem locks the job's row until the commit: no claim can come between the check
    // and the "done", however long `commit` takes.
    if (std::string why = LeaseProblem(lease, Now(), what); !why.empty()) {
      throw LeaseLostError(what + ": lease lost: " + why + "; the result is not stored");
    }
    if (commit) commit();
    conn_.Exec("UPDATE jobs SET state = 'done', result = $2, updated_unix_s = $3 WHERE id = $1",
               Params().Add(lease.job_id).Add(result_text).Add(Now()), what);
    tx.Commit();
  }

  std::optional<Job> FailJob(const JobLease& lease, const std::string& error,
                             bool permanent) override {
    const std::string what = LeaseWhat("FailJob", lease);
    Lock lock(mu_);
    Transaction tx(conn_, what);
    const double now = Now();
    auto held = conn_.Exec("SELECT attempts, max_attempts, backoff_s, kind FROM jobs WHERE " +
                               std::string(kLeaseHeld) + " FOR UPDATE",
                           Params().Add(lease.job_id).Add(lease.token).Add(now), what);
    if (held.rows() == 0) return std::nullopt;
    const int attempts = static_cast<int>(held.Int64(0, 0));
    const int max_attempts = static_cast<int>(held.Int64(0, 1));
    const double backoff_s = held.Double(0, 2);
    const bool retry = !permanent && attempts < max_attempts;
    // Retry n (after the n-th failed attempt) waits backoff_s * 2^(n-1); ldexp saturates to
    // inf for huge n, which the cap absorbs.
    const double delay_s = std::min(kMaxBackoffS, std::ldexp(backoff_s, std::max(attempts, 1) - 1));
    auto r = conn_.Exec(
        "UPDATE jobs SET state = $2, error = $3, updated_unix_s = $4, "
        "run_after_unix_s = CASE WHEN $2 = 'failed' THEN $4::float8 + $5::float8 "
        "ELSE run_after_unix_s END WHERE id = $1 RETURNING " +
            std::string(kJobColumns),
        Params().Add(lease.job_id).Add(retry ? "failed" : "dead").Add(error).Add(now).Add(delay_s),
        what);
    if (r.rows() == 0) throw StorageError(what + ": job vanished");
    Job job = JobRow(r, 0, what);
    if (retry) Notify(job.kind, what);
    tx.Commit();
    return job;
  }

  bool ReleaseJob(const JobLease& lease) override {
    const std::string what = LeaseWhat("ReleaseJob", lease);
    Lock lock(mu_);
    Transaction tx(conn_, what);
    const double now = Now();
    // run_after is kept, so the job keeps its place among the oldest.
    auto r = conn_.Exec(
        "UPDATE jobs SET state = 'queued', attempts = GREATEST(attempts - 1, 0), "
        "lease_until_unix_s = NULL, heartbeat_unix_s = NULL, updated_unix_s = $3 WHERE " +
            std::string(kLeaseHeld) + " RETURNING kind",
        Params().Add(lease.job_id).Add(lease.token).Add(now), what);
    const bool held = r.rows() > 0;
    if (held) Notify(r.Text(0, 0), what);
    tx.Commit();
    return held;
  }

  bool RetryJob(std::int64_t id) override {
    const std::string what = "RetryJob(" + std::to_string(id) + ")";
    Lock lock(mu_);
    Transaction tx(conn_, what);
    std::string state, kind;
    {
      auto q = conn_.Exec("SELECT state, kind FROM jobs WHERE id = $1 FOR UPDATE",
                          Params().Add(id), what);
      if (q.rows() > 0) state = q.Text(0, 0), kind = q.Text(0, 1);
    }
    if (state.empty()) {
      // An archived job moves back into the queue, under the archive lock.
      conn_.Exec("SELECT pg_advisory_xact_lock($1)", Params().Add(kArchiveLock), what);
      const std::string cols(kJobColumns);
      auto back = conn_.Exec(
          "WITH back AS (DELETE FROM jobs_archive WHERE id = $1 RETURNING " + cols +
              "), live AS (INSERT INTO jobs(" + cols + ") SELECT " + cols +
              " FROM back RETURNING state, kind), counted AS (UPDATE jobs_archive_counts "
              "SET n = n - 1 WHERE kind IN (SELECT kind FROM live)) SELECT state, kind FROM live",
          Params().Add(id), what);
      if (back.rows() == 0) return false;
      state = back.Text(0, 0), kind = back.Text(0, 1);
    }
    if (state == "queued" || state == "running") {
      throw std::invalid_argument(what + ": job is " + state +
                                  "; only failed, dead or done jobs can be retried");
    }
    conn_.Exec(
        "UPDATE jobs SET state = 'queued', attempts = 0, error = '', result = NULL, "
        "lease_until_unix_s = NULL, heartbeat_unix_s = NULL, run_after_unix_s = $2, "
        "updated_unix_s = $2 WHERE id = $1",
        Params().Add(id).Add(Now()), what);
    Notify(kind, what);
    tx.Commit();
    return true;
  }

  std::optional<Job> GetJob(std::int64_t id) override {
    const std::string what = "GetJob(" + std::to_string(id) + ")";
    Lock lock(mu_);
    auto r = conn_.Exec("SELECT " + std::string(kJobColumns) + " FROM jobs WHERE id = $1 " +
                            "UNION ALL SELECT " + std::string(kJobColumns) +
                            " FROM jobs_archive WHERE id = $1",
                        Params().Add(id), what);
    if (r.rows() == 0) return std::nullopt;
    return JobRow(r, 0, what);
  }

  std::vector<Job> ListJobs(const JobFilter& f) override {
    constexpr std::string_view op = "ListJobs";
    if (f.state) RequireOneOf(op, "state", *f.state, kJobStates);
    RequireNonNegative(op, "limit", f.limit);
    Lock lock(mu_);
    const std::string where =
        " WHERE ($1::text IS NULL OR state = $1) AND ($2::text IS NULL OR kind = $2) "
        "AND ($4::text IS NULL OR dedupe_key = $4)";
    auto r = conn_.Exec(
        "SELECT " + std::string(kJobColumns) + " FROM jobs" + where + " UNION ALL SELECT " +
            std::string(kJobColumns) + " FROM jobs_archive" + where +
            " ORDER BY id LIMIT $3::bigint",
        Params().Add(f.state).Add(f.kind).Add(LimitOrAll(f.limit)).Add(f.dedupe_key), op);
    std::vector<Job> out;
    for (int i = 0; i < r.rows(); ++i) out.push_back(JobRow(r, i, op));
    return out;
  }

  JobCounts CountJobs() override {
    constexpr std::string_view op = "CountJobs";
    Lock lock(mu_);
    auto r = conn_.Exec(
        "SELECT state, COUNT(*) FROM jobs GROUP BY state "
        "UNION ALL SELECT 'done', COALESCE(SUM(n), 0) FROM jobs_archive_counts",
        op);
    JobCounts c;
    for (int i = 0; i < r.rows(); ++i) AddJobCount(c, r.Text(i, 0), r.Int64(i, 1));
    return c;
  }

  std::map<std::string, JobCounts> CountJobsByKind() override {
    constexpr std::string_view op = "CountJobsByKind";
    Lock lock(mu_);
    auto r = conn_.Exec(
        "SELECT kind, state, COUNT(*) FROM jobs GROUP BY kind, state "
        "UNION ALL SELECT kind, 'done', n FROM jobs_archive_counts WHERE n > 0",
        op);
    std::map<std::string, JobCounts> by_kind;
    for (int i = 0; i < r.rows(); ++i)
      AddJobCount(by_kind[r.Text(i, 0)], r.Text(i, 1), r.Int64(i, 2));
    return by_kind;
  }

  std::int64_t ArchiveJobs(double finished_before_unix_s, std::int64_t limit) override {
    constexpr std::string_view op = "ArchiveJobs";
    RequireFinite(op, "finished_before_unix_s", finished_before_unix_s);
    RequireNonNegative(op, "limit", limit);
    Lock lock(mu_);
    Transaction tx(conn_, op);
    // Exclusive: an enqueue's dedupe check (shared) sees a job in one table or the other.
    conn_.Exec("SELECT pg_advisory_xact_lock($1)", Params().Add(kArchiveLock), op);
    const std::string cols(kJobColumns);
    auto r = conn_.Exec(
        "WITH moved AS (DELETE FROM jobs WHERE id IN (SELECT id FROM jobs WHERE state = 'done' "
        "AND updated_unix_s < $1 ORDER BY id LIMIT $2::bigint FOR UPDATE SKIP LOCKED) "
        "RETURNING " + cols + "), kept AS (INSERT INTO jobs_archive(" + cols + ") SELECT " + cols +
            " FROM moved RETURNING kind), counted AS (INSERT INTO jobs_archive_counts(kind, n) "
            "SELECT kind, COUNT(*) FROM kept GROUP BY kind ON CONFLICT(kind) DO UPDATE "
            "SET n = jobs_archive_counts.n + excluded.n) SELECT COUNT(*) FROM kept",
        Params().Add(finished_before_unix_s).Add(LimitOrAll(limit)), op);
    const std::int64_t moved = r.Int64(0, 0);
    tx.Commit();
    return moved;
  }

  // ---- Waiting for work ----

  JobWait WaitForJobs(std::span<const std::string> kinds, double timeout_s) override {
    RequireWaitTimeout(timeout_s);
    const auto deadline = std::chrono::steady_clock::now() + WaitDuration(timeout_s);
    std::unique_lock lock(listen_mu_, std::defer_lock);
    if (!lock.try_lock_until(deadline)) return JobWait::kTimedOut;
    if (TakeInterrupt()) return JobWait::kInterrupted;
    if (!listener_) {
      listener_ = std::make_unique<Listener>(uri_, "erz_jobs");
      return JobWait::kNotified;  // what came before it listened went unheard
    }
    const std::set<std::string, std::less<>> wanted(kinds.begin(), kinds.end());
    try {
      const auto woken = listener_->Wait(deadline, wake_fd_, [&](std::string_view kind) {
        return wanted.empty() || wanted.contains(kind);
      });
      if (woken == Listener::Woken::kNotified) return JobWait::kNotified;
      if (woken == Listener::Woken::kTimedOut) return JobWait::kTimedOut;
      TakeInterrupt();
      return JobWait::kInterrupted;
    } catch (const StorageError&) {
      listener_.reset();  // the next call listens again; meanwhile a job may have come unheard
      return JobWait::kNotified;
    }
  }

  void InterruptWaitForJobs() override {
    const std::uint64_t one = 1;
    // Only a counter at its maximum could refuse the write, and then a wake is pending anyway.
    [[maybe_unused]] const ssize_t n = ::write(wake_fd_, &one, sizeof one);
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
    Transaction tx(conn_, what);
    conn_.Exec(
        "INSERT INTO users(name, role, password_hash, created_unix_s) VALUES($1, $2, $3, $4)",
        Params()
            .Add(u.name)
            .Add(u.role)
            .Add(u.password_hash)
            .Add(u.created_unix_s == 0 ? Now() : u.created_unix_s),
        what);
    tx.Commit();
  }

  std::optional<User> GetUser(const std::string& name) override {
    Lock lock(mu_);
    auto r =
        conn_.Exec("SELECT name, role, password_hash, created_unix_s FROM users WHERE name = $1",
                   Params().Add(name), "GetUser");
    if (r.rows() == 0) return std::nullopt;
    return UserRow(r, 0);
  }

  std::vector<User> ListUsers() override {
    Lock lock(mu_);
    auto r = conn_.Exec("SELECT name, role, password_hash, created_unix_s FROM users ORDER BY name",
                        "ListUsers");
    std::vector<User> out;
    for (int i = 0; i < r.rows(); ++i) out.push_back(UserRow(r, i));
    return out;
  }

  bool DeleteUser(const std::string& name) override {
    const std::string what = "DeleteUser(" + name + ")";
    Lock lock(mu_);
    Transaction tx(conn_, what);
    conn_.Exec("DELETE FROM access_tokens WHERE subject = $1 AND kind = 'session'",
               Params().Add(name), what);
    auto r = conn_.Exec("DELETE FROM users WHERE name = $1", Params().Add(name), what);
    const bool changed = r.affected() > 0;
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
    Transaction tx(conn_, what);
    conn_.Exec(
        "INSERT INTO access_tokens(hash, kind, subject, role, created_unix_s, expires_unix_s) "
        "VALUES($1, $2, $3, $4, $5, $6)",
        Params()
            .Add(t.hash)
            .Add(t.kind)
            .Add(t.subject)
            .Add(t.role)
            .Add(t.created_unix_s == 0 ? Now() : t.created_unix_s)
            .Add(t.expires_unix_s),  // NaN is NULL: never expires
        what);
    tx.Commit();
  }

  std::optional<AccessToken> GetAccessToken(const std::string& hash) override {
    Lock lock(mu_);
    auto r = conn_.Exec(
        "SELECT hash, kind, subject, role, created_unix_s, expires_unix_s FROM access_tokens "
        "WHERE hash = $1",
        Params().Add(hash), "GetAccessToken");
    if (r.rows() == 0) return std::nullopt;
    return TokenRow(r, 0);
  }

  std::vector<AccessToken> ListAccessTokens() override {
    Lock lock(mu_);
    auto r = conn_.Exec(
        "SELECT hash, kind, subject, role, created_unix_s, expires_unix_s FROM access_tokens "
        "ORDER BY created_unix_s, hash",
        "ListAccessTokens");
    std::vector<AccessToken> out;
    for (int i = 0; i < r.rows(); ++i) out.push_back(TokenRow(r, i));
    return out;
  }

  bool DeleteAccessToken(const std::string& hash) override {
    const std::string what = "DeleteAccessToken";
    Lock lock(mu_);
    Transaction tx(conn_, what);
    auto r = conn_.Exec("DELETE FROM access_tokens WHERE hash = $1", Params().Add(hash), what);
    const bool changed = r.affected() > 0;
    tx.Commit();
    return changed;
  }

  std::int64_t DeleteExpiredAccessTokens(double now_unix_s) override {
    const std::string what = "DeleteExpiredAccessTokens";
    RequireFinite(what, "now_unix_s", now_unix_s);
    Lock lock(mu_);
    Transaction tx(conn_, what);
    auto r = conn_.Exec(
        "DELETE FROM access_tokens WHERE expires_unix_s IS NOT NULL AND expires_unix_s < $1",
        Params().Add(now_unix_s), what);
    const std::int64_t n = r.affected();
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
    Transaction tx(conn_, what);
    conn_.Exec(
        "INSERT INTO missions(id, robot_id, waypoints, dispatched_by, created_unix_s, state, "
        "updated_unix_s) VALUES($1, $2, $3, $4, $5, 'dispatched', $5)",
        Params().Add(m.id).Add(m.robot_id).Add(waypoints).Add(m.dispatched_by).Add(t), what);
    InsertMissionEvent({m.id, t, "dispatched", m.dispatched_by, ""}, what);
    tx.Commit();
  }

  std::optional<Mission> GetMission(const std::string& id) override {
    Lock lock(mu_);
    auto r =
        conn_.Exec(std::string(kMissionColumns) + " WHERE id = $1", Params().Add(id), "GetMission");
    if (r.rows() == 0) return std::nullopt;
    return MissionRow(r, 0);
  }

  std::vector<Mission> ListMissions(const std::optional<std::string>& robot_id,
                                    int limit) override {
    constexpr std::string_view op = "ListMissions";
    RequireNonNegative(op, "limit", limit);
    Lock lock(mu_);
    auto r = conn_.Exec(std::string(kMissionColumns) +
                            " WHERE $1::text IS NULL OR robot_id = $1 "
                            "ORDER BY created_unix_s DESC, id DESC LIMIT $2::bigint",
                        Params().Add(robot_id).Add(LimitOrAll(limit)), op);
    std::vector<Mission> out;
    for (int i = 0; i < r.rows(); ++i) out.push_back(MissionRow(r, i));
    return out;
  }

  bool UpdateMission(const std::string& id, const MissionReport& rep) override {
    constexpr std::string_view op = "UpdateMission";
    RequireOneOf(op, "state", rep.state, kMissionStates);
    if (rep.state == "dispatched") {
      throw std::invalid_argument(Where(op, "state") + " 'dispatched' is not a robot's report");
    }
    RequireFinite(op, "t_unix_s", rep.t_unix_s);
    const double t = rep.t_unix_s == 0 ? Now() : rep.t_unix_s;
    const std::string what = std::string(op) + "(" + id + ")";
    Lock lock(mu_);
    Transaction tx(conn_, what);
    auto q = conn_.Exec("SELECT state, robot_id FROM missions WHERE id = $1 FOR UPDATE",
                        Params().Add(id), what);
    if (q.rows() == 0) return false;
    const std::string state = q.Text(0, 0);
    const std::string robot = q.Text(0, 1);
    const int old_rank = MissionStateRank(state);
    if (old_rank == 3) return true;  // final: later reports are replays
    const bool advances = MissionStateRank(rep.state) > old_rank;
    conn_.Exec(
        "UPDATE missions SET state = $2, message = $3, policy = $4, waypoint_index = $5, "
        "progress = $6, distance_left_m = $7, updated_unix_s = $8 WHERE id = $1",
        Params()
            .Add(id)
            .Add(advances ? rep.state : state)
            .Add(rep.message)
            .Add(rep.policy)
            .Add(static_cast<std::int64_t>(rep.waypoint_index))
            .Add(rep.progress)
            .Add(rep.distance_left_m)
            .Add(t),
        what);
    if (advances) InsertMissionEvent({id, t, rep.state, robot, rep.message}, what);
    tx.Commit();
    return true;
  }

  bool AppendMissionEvent(const MissionEvent& e) override {
    constexpr std::string_view op = "AppendMissionEvent";
    RequireNonEmpty(op, "event", e.event);
    RequireFinite(op, "t_unix_s", e.t_unix_s);
    const std::string what = std::string(op) + "(" + e.mission_id + ")";
    Lock lock(mu_);
    Transaction tx(conn_, what);
    // FOR KEY SHARE: the mission cannot be deleted before the event is in.
    auto q = conn_.Exec("SELECT 1 FROM missions WHERE id = $1 FOR KEY SHARE",
                        Params().Add(e.mission_id), what);
    if (q.rows() == 0) return false;
    MissionEvent copy = e;
    if (copy.t_unix_s == 0) copy.t_unix_s = Now();
    InsertMissionEvent(copy, what);
    tx.Commit();
    return true;
  }

  std::vector<MissionEvent> ListMissionEvents(const std::string& mission_id) override {
    constexpr std::string_view op = "ListMissionEvents";
    Lock lock(mu_);
    auto r = conn_.Exec(
        "SELECT mission_id, t_unix_s, event, actor, message FROM mission_events "
        "WHERE mission_id = $1 ORDER BY seq",
        Params().Add(mission_id), op);
    std::vector<MissionEvent> out;
    for (int i = 0; i < r.rows(); ++i) {
      out.push_back({r.Text(i, 0), r.Double(i, 1), r.Text(i, 2), r.Text(i, 3), r.Text(i, 4)});
    }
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
    Transaction tx(conn_, what);
    auto r = conn_.Exec(
        "INSERT INTO audit(t_unix_s, actor, action, target, detail) VALUES($1, $2, $3, $4, $5) "
        "RETURNING id",
        Params()
            .Add(a.t_unix_s == 0 ? Now() : a.t_unix_s)
            .Add(a.actor)
            .Add(a.action)
            .Add(a.target)
            .Add(detail),
        what);
    const std::int64_t id = r.Int64(0, 0);
    tx.Commit();
    return id;
  }

  std::vector<AuditEntry> ListAudit(std::int64_t after_id, int limit) override {
    constexpr std::string_view op = "ListAudit";
    RequireNonNegative(op, "limit", limit);
    Lock lock(mu_);
    auto r = conn_.Exec(
        "SELECT id, t_unix_s, actor, action, target, detail FROM audit WHERE id > $1 "
        "ORDER BY id LIMIT $2::bigint",
        Params().Add(after_id).Add(LimitOrAll(limit)), op);
    std::vector<AuditEntry> out;
    for (int i = 0; i < r.rows(); ++i) {
      out.push_back({r.Int64(i, 0), r.Double(i, 1), r.Text(i, 2), r.Text(i, 3), r.Text(i, 4),
                     ParseJson(r.Text(i, 5), op, "detail")});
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
    Transaction tx(conn_, what);
    conn_.Exec(
        "INSERT INTO games(id, robot_id, player, created_unix_s, state, updated_unix_s) "
        "VALUES($1, $2, $3, $4, 'starting', $4)",
        Params().Add(g.id).Add(g.robot_id).Add(g.player).Add(t), what);
    tx.Commit();
  }

  std::optional<Game> GetGame(const std::string& id) override {
    Lock lock(mu_);
    auto r = conn_.Exec(std::string(kGameColumns) + " WHERE id = $1", Params().Add(id), "GetGame");
    if (r.rows() == 0) return std::nullopt;
    return GameRow(r, 0);
  }

  std::vector<Game> ListGames(int limit) override {
    return Games(" ORDER BY created_unix_s DESC, id DESC LIMIT $1::bigint", limit, "ListGames");
  }

  std::vector<Game> Leaderboard(int limit) override {
    return Games(" ORDER BY score DESC, duration_s ASC, id LIMIT $1::bigint", limit, "Leaderboard");
  }

  bool UpdateGame(const std::string& id, const Game& rep) override {
    constexpr std::string_view op = "UpdateGame";
    RequireOneOf(op, "state", rep.state, kGameStates);
    const std::string checkpoints = DumpJson(op, "checkpoints", rep.checkpoints);
    const std::string what = std::string(op) + "(" + id + ")";
    Lock lock(mu_);
    Transaction tx(conn_, what);
    auto q = conn_.Exec("SELECT state FROM games WHERE id = $1 FOR UPDATE", Params().Add(id), what);
    if (q.rows() == 0) return false;
    const std::string state = q.Text(0, 0);
    if (state == "won" || state == "ended" || state == "failed") return true;
    // A "starting" report after "playing" is one replayed late: the snapshot is older.
    if (state == "playing" && rep.state == "starting") return true;
    conn_.Exec(
        "UPDATE games SET state = $2, checkpoints = $3, total = $4, reached = $5, "
        "duration_s = $6, score = $7, message = $8, updated_unix_s = $9 WHERE id = $1",
        Params()
            .Add(id)
            .Add(rep.state)
            .Add(checkpoints)
            .Add(static_cast<std::int64_t>(rep.total))
            .Add(static_cast<std::int64_t>(rep.reached))
            .Add(rep.duration_s)
            .Add(rep.score)
            .Add(rep.message)
            .Add(Now()),
        what);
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
    Transaction tx(conn_, what);
    const std::int64_t pk = RequireEpisode(o.episode_id, what);
    conn_.Exec(
        "INSERT INTO stage_outputs(episode, stage, version, params, summary, data, "
        "created_unix_s, job_id) VALUES($1, $2, $3, $4, $5, $6, $7, $8) "
        "ON CONFLICT(episode, stage, version) DO UPDATE SET params = excluded.params, "
        "summary = excluded.summary, data = excluded.data, "
        "created_unix_s = excluded.created_unix_s, job_id = excluded.job_id",
        Params()
            .Add(pk)
            .Add(o.stage)
            .Add(o.version)
            .Add(params)
            .Add(summary)
            .AddBytes(o.data)
            .Add(o.created_unix_s == 0 ? Now() : o.created_unix_s)
            .Add(o.job_id),
        what);
    tx.Commit();
  }

  std::optional<StageOutput> GetStageOutput(const std::string& episode_id, const std::string& stage,
                                            std::optional<int> version) override {
    constexpr std::string_view op = "GetStageOutput";
    if (version) RequireVersion(op, *version);
    const std::string what = std::string(op) + "(" + episode_id + ", " + stage + ")";
    Lock lock(mu_);
    // $3 NULL: the highest version.
    auto r = conn_.Exec(
        "SELECT o.stage, o.version, o.params, o.summary, o.created_unix_s, o.job_id, o.data "
        "FROM stage_outputs o JOIN episodes e ON e.pk = o.episode WHERE e.id = $1 "
        "AND o.stage = $2 AND ($3::integer IS NULL OR o.version = $3) "
        "ORDER BY o.version DESC LIMIT 1",
        Params().Add(episode_id).Add(stage).Add(version), what);
    if (r.rows() == 0) return std::nullopt;
    StageOutput out = StageOutputRow(r, 0, episode_id, what);
    out.data = r.Bytes(0, 6);
    return out;
  }

  std::vector<StageOutput> ListStageOutputs(const std::string& episode_id) override {
    const std::string what = "ListStageOutputs(" + episode_id + ")";
    Lock lock(mu_);
    auto r = conn_.Exec(
        "SELECT o.stage, o.version, o.params, o.summary, o.created_unix_s, o.job_id "
        "FROM stage_outputs o JOIN episodes e ON e.pk = o.episode WHERE e.id = $1 "
        "ORDER BY o.stage, o.version",
        Params().Add(episode_id), what);
    std::vector<StageOutput> out;
    for (int i = 0; i < r.rows(); ++i) out.push_back(StageOutputRow(r, i, episode_id, what));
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

  static constexpr std::string_view kGameColumns =
      "SELECT id, robot_id, player, created_unix_s, state, checkpoints, total, reached, "
      "duration_s, score, message, updated_unix_s FROM games";

  // The columns JobRow reads, in its order.
  static constexpr std::string_view kJobColumns =
      "id, kind, payload, priority, dedupe_key, state, attempts, max_attempts, backoff_s, "
      "created_unix_s, updated_unix_s, run_after_unix_s, worker, lease_token, "
      "lease_until_unix_s, heartbeat_unix_s, error, result";
  // The advisory lock between ArchiveJobs (exclusive) and dedupe-keyed enqueues (shared).
  static constexpr std::int64_t kArchiveLock = 0x65727a'6a6f6273;  // "erzjobs"

  // The lease ($1 job id, $2 token) is held at time $3.
  static constexpr std::string_view kLeaseHeld =
      "id = $1 AND state = 'running' AND lease_token = $2 AND lease_until_unix_s >= $3::float8";

  static Mission MissionRow(const Result& r, int i) {
    Mission m;
    m.id = r.Text(i, 0);
    m.robot_id = r.Text(i, 1);
    m.waypoints = ParseJson(r.Text(i, 2), "mission " + m.id, "waypoints");
    m.dispatched_by = r.Text(i, 3);
    m.created_unix_s = r.Double(i, 4);
    m.state = r.Text(i, 5);
    m.message = r.Text(i, 6);
    m.policy = r.Text(i, 7);
    m.waypoint_index = r.Int64(i, 8);
    m.progress = r.Double(i, 9);
    m.distance_left_m = r.Double(i, 10);
    m.updated_unix_s = r.Double(i, 11);
    return m;
  }

  static Game GameRow(const Result& r, int i) {
    Game g;
    g.id = r.Text(i, 0);
    g.robot_id = r.Text(i, 1);
    g.player = r.Text(i, 2);
    g.created_unix_s = r.Double(i, 3);
    g.state = r.Text(i, 4);
    g.checkpoints = ParseJson(r.Text(i, 5), "game " + g.id, "checkpoints");
    g.total = r.Int64(i, 6);
    g.reached = r.Int64(i, 7);
    g.duration_s = r.Double(i, 8);
    g.score = r.Double(i, 9);
    g.message = r.Text(i, 10);
    g.updated_unix_s = r.Double(i, 11);
    return g;
  }

  static User UserRow(const Result& r, int i) {
    return {.name = r.Text(i, 0),
            .role = r.Text(i, 1),
            .password_hash = r.Text(i, 2),
            .created_unix_s = r.Double(i, 3)};
  }

  static AccessToken TokenRow(const Result& r, int i) {
    return {.hash = r.Text(i, 0),
            .kind = r.Text(i, 1),
            .subject = r.Text(i, 2),
            .role = r.Text(i, 3),
            .created_unix_s = r.Double(i, 4),
            .expires_unix_s = r.Double(i, 5)};
  }

  static Robot RobotRow(const Result& r, int i) {
    return Robot{r.Text(i, 0), r.Double(i, 1), ParseMeta(r.Text(i, 2), "robot meta")};
  }

  static Episode EpisodeRow(const Result& r, int i) {
    Episode e;
    e.id = r.Text(i, 0);
    e.robot_id = r.Text(i, 1);
    e.source = r.Text(i, 2);
    e.status = r.Text(i, 3);
    e.started_unix_s = r.Double(i, 4);
    e.ended_unix_s = r.Double(i, 5);
    e.duration_s = r.Double(i, 6);
    e.n_samples = r.Int64(i, 7);
    e.n_frames = r.Int64(i, 8);
    e.distance_m = r.Double(i, 9);
    e.meta = ParseMeta(r.Text(i, 10), "episode meta");
    return e;
  }

  static Job JobRow(const Result& r, int i, std::string_view what) {
    Job j;
    j.id = r.Int64(i, 0);
    const std::string where = std::string(what) + ": job " + std::to_string(j.id);
    j.kind = r.Text(i, 1);
    j.payload = ParseJson(r.Text(i, 2), where, "payload");
    j.priority = static_cast<int>(r.Int64(i, 3));
    j.dedupe_key = r.Text(i, 4);
    j.state = r.Text(i, 5);
    j.attempts = static_cast<int>(r.Int64(i, 6));
    j.max_attempts = static_cast<int>(r.Int64(i, 7));
    j.backoff_s = r.Double(i, 8);
    j.created_unix_s = r.Double(i, 9);
    j.updated_unix_s = r.Double(i, 10);
    j.run_after_unix_s = r.Double(i, 11);
    j.worker = r.Text(i, 12);
    j.lease_token = r.Int64(i, 13);
    j.lease_until_unix_s = r.Double(i, 14);
    j.heartbeat_unix_s = r.Double(i, 15);
    j.error = r.Text(i, 16);
    if (!r.IsNull(i, 17)) j.result = ParseJson(r.Text(i, 17), where, "result");
    return j;
  }

  static StageOutput StageOutputRow(const Result& r, int i, const std::string& episode_id,
                                    std::string_view what) {
    StageOutput o;
    o.episode_id = episode_id;
    o.stage = r.Text(i, 0);
    o.version = static_cast<int>(r.Int64(i, 1));
    o.params = ParseJson(r.Text(i, 2), what, "params");
    o.summary = ParseJson(r.Text(i, 3), what, "summary");
    o.created_unix_s = r.Double(i, 4);
    o.job_id = r.Int64(i, 5);
    return o;
  }

  // Inside the caller's transaction.
  void InsertMissionEvent(const MissionEvent& e, const std::string& what) {
    conn_.Exec(
        "INSERT INTO mission_events(mission_id, t_unix_s, event, actor, message) "
        "VALUES($1, $2, $3, $4, $5)",
        Params().Add(e.mission_id).Add(e.t_unix_s).Add(e.event).Add(e.actor).Add(e.message), what);
  }

  // Tells LISTENing workers (at commit) that a job of `kind` may be claimable.
  void Notify(const std::string& kind, const std::string& what) {
    conn_.Exec("SELECT pg_notify('erz_jobs', $1)", Params().Add(kind), what);
  }

  std::vector<Game> Games(std::string_view order, int limit, std::string_view op) {
    RequireNonNegative(op, "limit", limit);
    Lock lock(mu_);
    auto r = conn_.Exec(std::string(kGameColumns) + std::string(order),
                        Params().Add(LimitOrAll(limit)), op);
    std::vector<Game> out;
    for (int i = 0; i < r.rows(); ++i) out.push_back(GameRow(r, i));
    return out;
  }

  // Why `lease` is not held at `now`, or "" when it is. Locks the job's row for the caller's
  // transaction.
  std::string LeaseProblem(const JobLease& lease, double now, const std::string& what) {
    auto r = conn_.Exec(
        "SELECT state, lease_token, lease_until_unix_s FROM jobs WHERE id = $1 FOR UPDATE",
        Params().Add(lease.job_id), what);
    if (r.rows() == 0) return "no such job";
    const std::string state = r.Text(0, 0);
    const std::int64_t token = r.Int64(0, 1);
    const double until = r.Double(0, 2);
    if (token != lease.token) {
      return "claimed by another worker (token " + std::to_string(token) + ")";
    }
    if (state != "running") return "job is " + state;
    if (!(until >= now)) return "expired " + FormatSeconds(now - until) + " ago";
    return "";
  }

  bool RobotExists(const std::string& id) {
    return conn_.Exec("SELECT 1 FROM robots WHERE id = $1", Params().Add(id), "robot lookup")
               .rows() > 0;
  }

  std::optional<std::int64_t> EpisodePk(const std::string& id) {
    auto r =
        conn_.Exec("SELECT pk FROM episodes WHERE id = $1", Params().Add(id), "episode lookup");
    if (r.rows() == 0) return std::nullopt;
    return r.Int64(0, 0);
  }

  std::int64_t RequireEpisode(const std::string& id, const std::string& what) {
    auto pk = EpisodePk(id);
    if (!pk) throw NotFoundError(what + ": no episode '" + id + "'");
    return *pk;
  }

  // Inserts all rows in one transaction (or savepoint), kRowsPerInsert to a statement. `insert`
  // ends in VALUES; each row is the episode key and `columns` values bind_row adds. Caller has
  // validated the rows.
  template <typename Row, typename BindRow>
  void Append(std::string_view op, const std::string& episode_id, std::string_view insert,
              int columns, std::span<const Row> rows, BindRow bind_row) {
    const std::string what = std::string(op) + "(" + episode_id + ")";
    Lock lock(mu_);
    Transaction tx(conn_, what);
    const std::int64_t pk = RequireEpisode(episode_id, what);
    for (std::size_t begin = 0; begin < rows.size(); begin += kRowsPerInsert) {
      const std::size_t end = std::min(rows.size(), begin + kRowsPerInsert);
      std::string sql(insert);
      Params p;
      int n = 0;
      for (std::size_t i = begin; i < end; ++i) {
        sql += i == begin ? " (" : ", (";
        for (int c = 0; c <= columns; ++c) sql += (c ? ", $" : "$") + std::to_string(++n);
        sql += ")";
        p.Add(pk);
        bind_row(p, rows[i]);
      }
      conn_.Exec(sql, p, what);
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
    auto r = conn_.Exec(sql, Params().Add(*pk), op);
    out.reserve(static_cast<std::size_t>(r.rows()));
    for (int i = 0; i < r.rows(); ++i) out.push_back(read_row(r, i));
    return out;
  }

  // Consumes a pending InterruptWaitForJobs; true when there was one.
  bool TakeInterrupt() {
    std::uint64_t count = 0;
    return ::read(wake_fd_, &count, sizeof count) == static_cast<ssize_t>(sizeof count);
  }

  std::recursive_mutex mu_;
  std::string uri_;
  BlobStore blobs_;
  Conn conn_;
  int version_ = 0;
  std::function<double()> clock_;  // StoreOptions::clock or the wall clock
  double Now() const { return clock_(); }
  std::timed_mutex listen_mu_;          // WaitForJobs's, apart from mu_
  std::unique_ptr<Listener> listener_;  // guarded by listen_mu_; opened by the first wait
  int wake_fd_ = -1;                    // an eventfd: InterruptWaitForJobs writes, waits read
};

}  // namespace

std::unique_ptr<Store> OpenPgStore(const std::string& uri, const std::filesystem::path& blob_dir,
                                   const StoreOptions& options) {
  std::error_code ec;
  std::filesystem::create_directories(blob_dir, ec);
  if (ec) {
    throw StorageError("OpenStore: cannot create blob directory " + blob_dir.string() + ": " +
                       ec.message());
  }
  return std::make_unique<PgStore>(uri, blob_dir, options);
}

}  // namespace erz::storage::pg
