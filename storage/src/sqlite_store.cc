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
#include <cmath>
#include <mutex>
#include <set>
#include <stdexcept>
#include <string>

#include "sqlite_db.h"
#include "storage/store.h"

namespace erz::storage {
namespace {

using internal::Db;
using internal::WriteScope;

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
};

// ---- Validation at the boundary: std::invalid_argument naming the field. ----

std::string Where(std::string_view op, std::string_view field, std::ptrdiff_t row = -1) {
  std::string s(op);
  if (row >= 0) s += ": row " + std::to_string(row);
  return s + ": " + std::string(field);
}

void RequireNonEmpty(std::string_view op, std::string_view field, const std::string& v) {
  if (v.empty()) throw std::invalid_argument(Where(op, field) + " must not be empty");
}

void RequireFinite(std::string_view op, std::string_view field, double v, std::ptrdiff_t row = -1) {
  if (!std::isfinite(v)) {
    throw std::invalid_argument(Where(op, field, row) + " must be finite, got " +
                                std::to_string(v));
  }
}

void RequireNonNegative(std::string_view op, std::string_view field, std::int64_t v,
                        std::ptrdiff_t row = -1) {
  if (v < 0) {
    throw std::invalid_argument(Where(op, field, row) + " must be >= 0, got " + std::to_string(v));
  }
}

void RequireOneOf(std::string_view op, std::string_view field, const std::string& v,
                  std::initializer_list<std::string_view> allowed, std::ptrdiff_t row = -1) {
  for (auto a : allowed) {
    if (v == a) return;
  }
  std::string list;
  for (auto a : allowed) list += (list.empty() ? "" : ", ") + std::string(a);
  throw std::invalid_argument(Where(op, field, row) + " is '" + v + "'; expected one of " + list);
}

const std::initializer_list<std::string_view> kSources = {"teleop", "frodobots", "sim"};
const std::initializer_list<std::string_view> kStatuses = {"receiving", "complete", "failed"};
const std::initializer_list<std::string_view> kWorkStates = {"queued", "underway", "completed",
                                                             "failed", "canceled"};

nlohmann::json ParseMeta(const std::string& text, std::string_view op) {
  try {
    return nlohmann::json::parse(text);
  } catch (const nlohmann::json::exception& e) {
    throw StorageError(std::string(op) + ": stored meta is not JSON: " + e.what());
  }
}

class SqliteStore final : public Store {
 public:
  SqliteStore(const std::filesystem::path& dir, const StoreOptions& options)
      : blobs_(dir / "blobs"), db_(dir / "fleet.db", options.busy_timeout_ms) {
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
    s->Bind(2, robot.created_unix_s == 0 ? internal::NowUnixS() : robot.created_unix_s);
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
           "INSERT INTO control_samples(episode, t_unix_s, linear, angular, rpm_1, rpm_2, rpm_3, "
           "rpm_4, sent_unix_s, applied_unix_s) VALUES(?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10)",
           rows, [](internal::Stmt& s, const ControlSample& r) {
             s.Bind(2, r.t_unix_s);
             s.Bind(3, r.linear);
             s.Bind(4, r.angular);
             for (int k = 0; k < 4; ++k) s.Bind(5 + k, r.rpm[static_cast<std::size_t>(k)]);
             s.Bind(9, r.sent_unix_s);
             s.Bind(10, r.applied_unix_s);
           });
  }

  void AppendGps(const std::string& episode_id, std::span<const GpsSample> rows) override {
    constexpr std::string_view op = "AppendGps";
    for (std::size_t i = 0; i < rows.size(); ++i) {
      RequireFinite(op, "t_unix_s", rows[i].t_unix_s, static_cast<std::ptrdiff_t>(i));
    }
    Append(op, episode_id,
           "INSERT INTO gps_samples(episode, t_unix_s, lat_deg, lon_deg, signal) "
           "VALUES(?1, ?2, ?3, ?4, ?5)",
           rows, [](internal::Stmt& s, const GpsSample& r) {
             s.Bind(2, r.t_unix_s);
             s.Bind(3, r.lat_deg);
             s.Bind(4, r.lon_deg);
             s.Bind(5, r.signal);
           });
  }

  void AppendImu(const std::string& episode_id, std::span<const ImuSample> rows) override {
    constexpr std::string_view op = "AppendImu";
    for (std::size_t i = 0; i < rows.size(); ++i) {
      auto row = static_cast<std::ptrdiff_t>(i);
      RequireFinite(op, "t_unix_s", rows[i].t_unix_s, row);
      RequireOneOf(op, "kind", rows[i].kind, {"accel", "gyro", "mag", "compass"}, row);
    }
    Append(op, episode_id,
           "INSERT INTO imu_samples(episode, t_unix_s, kind, x, y, z) "
           "VALUES(?1, ?2, ?3, ?4, ?5, ?6)",
           rows, [](internal::Stmt& s, const ImuSample& r) {
             s.Bind(2, r.t_unix_s);
             s.Bind(3, r.kind);
             s.Bind(4, r.x);
             s.Bind(5, r.y);
             s.Bind(6, r.z);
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
      RequireOneOf(op, "media", f.media, {"jpeg", "hls-segment"}, row);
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
           "width, height) VALUES(?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9)",
           rows, [](internal::Stmt& s, const Frame& f) {
             s.Bind(2, f.camera);
             s.Bind(3, f.seq);
             s.Bind(4, f.t_unix_s);
             s.Bind(5, f.blob_sha256);
             s.Bind(6, f.media);
             s.Bind(7, f.index_in_blob);
             s.Bind(8, f.width);
             s.Bind(9, f.height);
           });
  }

  std::vector<ControlSample> ReadControl(const std::string& episode_id) override {
    return Read<ControlSample>(
        "ReadControl", episode_id,
        "SELECT t_unix_s, linear, angular, rpm_1, rpm_2, rpm_3, rpm_4, sent_unix_s, "
        "applied_unix_s FROM control_samples WHERE episode = ?1 ORDER BY t_unix_s, rowid",
        [](internal::Stmt& s) {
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
        [](internal::Stmt& s) {
          return GpsSample{s.Double(0), s.Double(1), s.Double(2), s.Double(3)};
        });
  }

  std::vector<ImuSample> ReadImu(const std::string& episode_id) override {
    return Read<ImuSample>(
        "ReadImu", episode_id,
        "SELECT t_unix_s, kind, x, y, z FROM imu_samples WHERE episode = ?1 "
        "ORDER BY t_unix_s, rowid",
        [](internal::Stmt& s) {
          return ImuSample{s.Double(0), s.Text(1), s.Double(2), s.Double(3), s.Double(4)};
        });
  }

  std::vector<Frame> ReadFrames(const std::string& episode_id) override {
    return Read<Frame>(
        "ReadFrames", episode_id,
        "SELECT camera, seq, t_unix_s, blob_sha256, media, index_in_blob, width, height "
        "FROM frames WHERE episode = ?1 ORDER BY t_unix_s, camera, seq",
        [](internal::Stmt& s) {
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
    s->Bind(5, internal::NowUnixS());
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

 private:
  using Lock = std::lock_guard<std::recursive_mutex>;

  static constexpr std::string_view kEpisodeSelect =
      "SELECT id, robot_id, source, status, started_unix_s, ended_unix_s, duration_s, "
      "n_samples, n_frames, distance_m, meta FROM episodes";

  static Robot RobotRow(internal::Stmt& s) {
    return Robot{s.Text(0), s.Double(1), ParseMeta(s.Text(2), "robot meta")};
  }

  static Episode EpisodeRow(internal::Stmt& s) {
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

  // Inserts all rows in one transaction (or savepoint). Caller has validated them.
  template <typename Row, typename BindRow>
  void Append(std::string_view op, const std::string& episode_id, const std::string& sql,
              std::span<const Row> rows, BindRow bind_row) {
    const std::string what = std::string(op) + "(" + episode_id + ")";
    Lock lock(mu_);
    WriteScope tx(db_, what);
    std::int64_t pk = RequireEpisode(episode_id, what);
    auto s = db_.Prepare(sql, what);
    for (const Row& r : rows) {
      s->Bind(1, pk);
      bind_row(*s, r);
      s->Run(what);
      sqlite3_reset(s->raw());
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
  BlobStore blobs_;
  Db db_;
  int version_ = 0;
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
  return std::make_unique<SqliteStore>(data_dir, options);
}

}  // namespace erz::storage
