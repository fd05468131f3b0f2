// The storage interface every service and fleetctl uses, and how to open one.
//
// A Store keeps robots, episodes, chunks, sensor streams, frames and pipeline work (records.h),
// and owns the BlobStore that holds the bytes of frames and chunks. The embedded default is a
// data directory (`--data DIR`):
//   DIR/fleet.db       SQLite (WAL journal, foreign keys on, schema migrated on open)
//   DIR/blobs/         the content-addressed BlobStore
//   DIR/eval_truth.db  simulator ground truth, only through EvalTruthStore (eval_truth.h)
// The scale-out alternative is PostgreSQL (a libpq URI, `--store postgresql://...`) with the
// blobs in a directory of their own (`--blobs DIR`): StoreLocation and storage/README.md. Both
// backends keep the same contract below; nothing in this header depends on either.
//
//   auto store = erz::storage::OpenStore(data_dir);
//   store->UpsertRobot({.id = "erz-1"});
//   store->WithTransaction([&] {
//     store->CreateEpisode(episode);
//     store->AppendControl(episode.id, control);
//     store->AppendFrames(episode.id, frames);
//   });  // all of it, or (on an exception or a crash) none of it
//
// Errors: std::invalid_argument (naming the field) for bad arguments, before anything is
// written; StorageError and its subclasses (errors.h) for everything else. A failed operation
// changes nothing: each write is one transaction (or a savepoint inside WithTransaction).
//
// Thread safety: a Store may be shared by any number of threads; its operations are
// serialized by one lock per Store (one database connection each). WithTransaction holds that lock
// until `fn` returns, so other threads' calls on the same Store wait for the whole transaction.
// Several processes (or several Stores) may open the same DIR: writers then take turns, waiting up
// to StoreOptions::busy_timeout_ms for each other before a StorageError ("database is locked"). On
// PostgreSQL writers only wait for the rows they both touch (lock_timeout is busy_timeout_ms), and
// job claims skip rows other claims hold (FOR UPDATE SKIP LOCKED).
#pragma once

#include <cstdint>
#include <filesystem>
#include <functional>
#include <map>
#include <memory>
#include <optional>
#include <span>
#include <string>
#include <string_view>
#include <vector>

#include "storage/blob_store.h"
#include "storage/errors.h"
#include "storage/records.h"

namespace erz::storage {

struct StoreOptions {
  // How long a write waits for another process's write transaction (PostgreSQL: a row lock)
  // before failing.
  int busy_timeout_ms = 10000;
  // The store's clock (unix seconds) for every time it stamps: job leases, heartbeats, backoff,
  // created/updated times. Empty: the wall clock (erz::NowUnixS). Tests pass one they advance
  // instead of sleeping; every process sharing a database must agree on the time.
  std::function<double()> clock;
};

class Store {
 public:
  virtual ~Store() = default;
  Store(const Store&) = delete;
  Store& operator=(const Store&) = delete;

  // The blob store for frame and chunk bytes (DIR/blobs). Lives as long as the Store.
  virtual BlobStore& blobs() = 0;

  // The schema version of the open database (the latest migration applied).
  virtual int schema_version() = 0;

  // ---- Transactions ----

  // Runs `fn` in one transaction: every store call `fn` makes on this Store (from this thread)
  // commits together when `fn` returns, or not at all when it throws (the exception is
  // rethrown after the rollback) or the process dies. Nests: an inner WithTransaction is a
  // savepoint that rolls back alone when its `fn` throws. Blobs written meanwhile are not
  // rolled back (they are content-addressed and harmless). Throws StorageError when the
  // transaction cannot begin or commit.
  virtual void WithTransaction(const std::function<void()>& fn) = 0;

  // ---- Robots ----

  // Inserts the robot, or replaces the meta of an existing one (keeping its created_unix_s).
  // created_unix_s 0 means "now". Throws std::invalid_argument on an empty id or a
  // non-finite time.
  virtual void UpsertRobot(const Robot& robot) = 0;
  virtual std::optional<Robot> GetRobot(const std::string& id) = 0;
  // All robots, ordered by id.
  virtual std::vector<Robot> ListRobots() = 0;

  // ---- Episodes ----

  // Inserts a new episode. Throws AlreadyExistsError when the id is taken, NotFoundError when
  // the robot does not exist, std::invalid_argument on an empty id or robot_id, an unknown
  // source or status, a non-finite started_unix_s or negative counts.
  virtual void CreateEpisode(const Episode& episode) = 0;
  // The episode, or nullopt when there is none with this id.
  virtual std::optional<Episode> GetEpisode(const std::string& id) = 0;
  // Episodes matching `filter`, newest first (by started_unix_s, then id).
  virtual std::vector<Episode> ListEpisodes(const EpisodeFilter& filter = {}) = 0;
  // Applies `update`; returns false (changing nothing) when there is no such episode.
  // Throws std::invalid_argument on an unknown status or a negative count.
  virtual bool UpdateEpisode(const std::string& id, const EpisodeUpdate& update) = 0;
  // Deletes the episode with its chunks, samples, frames, pipeline work and stage outputs (their
  // blobs stay).
  // Returns false when there was no such episode.
  virtual bool DeleteEpisode(const std::string& id) = 0;

  // ---- Chunks ----

  // Records a received chunk, idempotently (see PutChunkResult). Outside WithTransaction the
  // record is fsync'ed before this returns (synchronous=FULL), so a chunk can be acked to the
  // robot, which then deletes it from its spool. Put the payload in blobs() first: a new
  // chunk whose blob is missing is refused. Throws NotFoundError when the episode or (for a
  // new chunk) the blob does not exist, std::invalid_argument on a bad field.
  virtual PutChunkResult PutChunk(const Chunk& chunk) = 0;
  // The episode's chunks ordered by seq (empty when the episode has none or does not exist).
  virtual std::vector<Chunk> ListChunks(const std::string& episode_id) = 0;

  // ---- Sensor streams and frames ----

  // Appends rows to an episode, all in one transaction (none are stored when any is bad or
  // the write fails). Rows need not be sorted; duplicates in time are kept (raw data).
  // Frames' blobs must be in blobs() already. Throws NotFoundError when the episode (or a
  // frame's blob) does not exist, std::invalid_argument naming the row
  // index and field of the first bad row (a non-finite t_unix_s, an unknown kind/camera/media,
  // a malformed blob hash), AlreadyExistsError for a frame whose (camera, seq) is stored.
  virtual void AppendControl(const std::string& episode_id,
                             std::span<const ControlSample> samples) = 0;
  virtual void AppendGps(const std::string& episode_id, std::span<const GpsSample> samples) = 0;
  virtual void AppendImu(const std::string& episode_id, std::span<const ImuSample> samples) = 0;
  virtual void AppendFrames(const std::string& episode_id, std::span<const Frame> frames) = 0;

  // An episode's rows ordered by t_unix_s (ties in the order they were appended; frames: ties
  // by camera, then seq). Empty when the episode has none or does not exist.
  virtual std::vector<ControlSample> ReadControl(const std::string& episode_id) = 0;
  virtual std::vector<GpsSample> ReadGps(const std::string& episode_id) = 0;
  virtual std::vector<ImuSample> ReadImu(const std::string& episode_id) = 0;
  virtual std::vector<Frame> ReadFrames(const std::string& episode_id) = 0;

  // ---- Pipeline work ----

  // Records work for (episode, stage), or updates its state when it exists already (keeping
  // its created_unix_s). Throws NotFoundError when the episode does not exist,
  // std::invalid_argument on an empty stage, an unknown state or a non-finite time.
  virtual void RecordPipelineWork(const PipelineWork& work) = 0;
  // Work for one episode (or all, when episode_id is empty), ordered by created_unix_s, then
  // episode id, then stage; only rows in `state` when it is given.
  virtual std::vector<PipelineWork> ListPipelineWork(
      const std::string& episode_id = "", const std::optional<std::string>& state = {}) = 0;

  // ---- Job queue (records.h) ----
  //
  // Claims are atomic across threads and processes: ClaimJob takes the database's write lock
  // (BEGIN IMMEDIATE) and marks the job with one UPDATE ... RETURNING, so no job is held by two
  // workers at once. A lease lasts lease_s from the claim or the last heartbeat; a running job
  // whose lease has passed is claimed again by the next ClaimJob (a crashed worker's job is
  // rerun), or goes "dead" when it has used max_attempts. Fencing: every claim gets a new,
  // larger token, and HeartbeatJob, CompleteJob, FailJob and ReleaseJob act only while the job
  // is "running" under that token with its lease not yet passed; otherwise the lease is lost:
  // they change nothing (Complete throws LeaseLostError, so a worker that lost its lease cannot
  // commit its result).

  // Adds a job. With a non-empty dedupe_key already used by any job, adds nothing and returns
  // that job's id (created = false). Throws std::invalid_argument on an empty kind, a payload
  // that is not an object, max_attempts < 1, a negative or non-finite backoff_s.
  virtual EnqueueResult EnqueueJob(const JobSpec& spec) = 0;
  // Claims the highest-priority claimable job (queued, or failed with run_after passed, or
  // running with its lease passed), oldest first among equals; nullopt when there is none.
  // The returned Job is in state "running" with attempts counted and lease_token set.
  // Running jobs whose lease passed on their last allowed attempt go "dead" first (error "lease
  // expired after N attempts"); a job row this store cannot read (its payload is not JSON) is
  // made "dead" rather than handed out, so it cannot block the queue. Throws
  // std::invalid_argument on an empty worker or kind, or a lease_s that is not finite and > 0.
  virtual std::optional<Job> ClaimJob(const ClaimRequest& request) = 0;
  // Extends the lease to now + lease_s. False when the lease is lost (see above). Throws
  // std::invalid_argument when lease_s is not finite and > 0.
  virtual bool HeartbeatJob(const JobLease& lease, double lease_s) = 0;
  // Marks the job done with `result`, after running `commit` (may be empty) in the same
  // transaction: the stage's outputs and the follow-up jobs it enqueues land together with the
  // "done", or not at all. Throws LeaseLostError (changing nothing, `commit` not run) when the
  // lease is lost; rethrows what `commit` throws, after rolling everything back.
  virtual void CompleteJob(const JobLease& lease, const nlohmann::json& result,
                           const std::function<void()>& commit = {}) = 0;
  // Records a failed attempt: "failed" with run_after = now + backoff when attempts remain and
  // `permanent` is false, otherwise "dead". Returns the job as it is now, or nullopt (changing
  // nothing) when the lease is lost.
  virtual std::optional<Job> FailJob(const JobLease& lease, const std::string& error,
                                     bool permanent = false) = 0;
  // Gives the job back unfinished (a worker shutting down): "queued" again, this claim not
  // counted as an attempt. False when the lease is lost.
  virtual bool ReleaseJob(const JobLease& lease) = 0;
  // An operator's retry: a "failed", "dead" or "done" job goes back to "queued" with attempts
  // 0, no error and no result, claimable now. Returns false when there is no such job; throws
  // std::invalid_argument when it is "queued" or "running".
  virtual bool RetryJob(std::int64_t id) = 0;
  // The job, or nullopt when there is none. GetJob and ListJobs throw StorageError on a row
  // whose payload or result is not JSON.
  virtual std::optional<Job> GetJob(std::int64_t id) = 0;
  // Jobs matching `filter`, by id ascending. Throws std::invalid_argument on an unknown state or
  // a negative limit.
  virtual std::vector<Job> ListJobs(const JobFilter& filter = {}) = 0;
  virtual JobCounts CountJobs() = 0;
  // Jobs per state for each kind that has any job, by kind (one GROUP BY, for metrics).
  virtual std::map<std::string, JobCounts> CountJobsByKind() = 0;
  // Moves "done" jobs last updated before `finished_before_unix_s` (at most `limit` of them,
  // oldest first; 0: all) from the live jobs table into the archive (jobs_archive), so the
  // queue's table and indexes hold the work in flight and recent history only, however long
  // the fleet runs. Archived jobs keep every field and stay answerable: GetJob and ListJobs
  // return them, CountJobs and CountJobsByKind count them as done (the archive keeps counts per
  // kind, so counting does not scan it), EnqueueJob with an archived job's dedupe key returns
  // that job (created = false), and RetryJob moves one back into the queue. Returns the number
  // moved. Throws std::invalid_argument on a non-finite time or a negative limit.
  virtual std::int64_t ArchiveJobs(double finished_before_unix_s, std::int64_t limit = 0) = 0;

  // ---- Waiting for work ----

  enum class JobWait {
    kNotified,     // a job of one of the kinds may have become claimable: claim again
    kTimedOut,     // timeout_s passed without a sign of one
    kInterrupted,  // InterruptWaitForJobs() was called
  };
  // Blocks until a job of one of `kinds` (any kind when empty) may have become claimable, for
  // at most timeout_s, or until InterruptWaitForJobs(). kNotified is a hint, never a promise:
  // the caller claims, and another worker may have been first.
  //   PostgreSQL: a dedicated connection of this Store LISTENs on erz_jobs, which every
  //     enqueue, release, retry and retryable failure NOTIFYs at commit (payload: the kind).
  //     The first call opens it and answers kNotified at once (what was enqueued before it
  //     listened went unheard); after that a notification is never lost between calls (the
  //     server queues them on the connection). A lost connection also answers kNotified (the
  //     next call reconnects). Jobs that become claimable by time alone (a retry's backoff, a
  //     passed lease) send nothing: timeout_s is the bound on those.
  //   SQLite: no notification crosses processes, so this waits out timeout_s: polling stays
  //     the way SQLite workers find work.
  // One caller at a time per Store (it does not take the Store's lock, so other threads keep
  // using the Store meanwhile); a second caller waits its turn within its own timeout. Throws
  // std::invalid_argument when timeout_s is negative or not finite, StorageError when the
  // listening connection cannot be opened.
  virtual JobWait WaitForJobs(std::span<const std::string> kinds, double timeout_s) = 0;
  // Makes the current WaitForJobs return kInterrupted, or the next one when none is waiting
  // (so a stop cannot slip in between a caller's check and its wait). Thread-safe, never
  // blocks, never throws.
  virtual void InterruptWaitForJobs() = 0;

  // ---- Users and access tokens (records.h) ----

  // Inserts a user. Throws AlreadyExistsError when the name is taken, std::invalid_argument on
  // an empty name or password_hash, an unknown role or a non-finite time.
  virtual void CreateUser(const User& user) = 0;
  virtual std::optional<User> GetUser(const std::string& name) = 0;
  // All users, by name.
  virtual std::vector<User> ListUsers() = 0;
  // Deletes the user and the sessions it signed in with; false when there was no such user.
  virtual bool DeleteUser(const std::string& name) = 0;
  // Stores a token by its hash. Throws AlreadyExistsError for a hash stored before,
  // std::invalid_argument for a hash that is not 64 lower-case hex digits, an unknown kind or
  // role, an empty subject, or a non-finite created time.
  virtual void CreateAccessToken(const AccessToken& token) = 0;
  // The token with this hash, expired or not (the caller compares expires_unix_s with its own
  // clock); nullopt when there is none.
  virtual std::optional<AccessToken> GetAccessToken(const std::string& hash) = 0;
  // Every token, oldest first (hashes only: the tokens themselves are not stored).
  virtual std::vector<AccessToken> ListAccessTokens() = 0;
  // Deletes one token; false when there was none.
  virtual bool DeleteAccessToken(const std::string& hash) = 0;
  // Deletes the tokens that expired before now_unix_s; returns how many.
  virtual std::int64_t DeleteExpiredAccessTokens(double now_unix_s) = 0;

  // ---- Missions and the audit log (records.h) ----

  // Inserts a mission and its first history event ("dispatched" by dispatched_by). Throws
  // AlreadyExistsError for a known id, std::invalid_argument on an empty id, robot_id or
  // dispatched_by, waypoints that are not a non-empty array, or a state other than "dispatched".
  virtual void CreateMission(const Mission& mission) = 0;
  virtual std::optional<Mission> GetMission(const std::string& id) = 0;
  // Missions, newest first; only `robot_id`'s when it is given; at most `limit` (0: all).
  virtual std::vector<Mission> ListMissions(const std::optional<std::string>& robot_id,
                                            int limit) = 0;
  // Records a robot's report: progress fields always, the state only forward (a report of
  // "underway" after "completed" is history replayed late and changes nothing). A state change
  // appends a history event (actor: the robot). Returns false when there is no such mission.
  // Throws std::invalid_argument on an unknown state.
  virtual bool UpdateMission(const std::string& id, const MissionReport& report) = 0;
  // Appends an event to a mission's history; false when there is no such mission.
  virtual bool AppendMissionEvent(const MissionEvent& event) = 0;
  // A mission's history, oldest first.
  virtual std::vector<MissionEvent> ListMissionEvents(const std::string& mission_id) = 0;

  // Appends to the audit log and returns the entry's id. Throws std::invalid_argument on an
  // empty actor or action, a non-object detail or a non-finite time.
  virtual std::int64_t AppendAudit(const AuditEntry& entry) = 0;
  // Audit entries with id > after_id, oldest first, at most `limit` (0: all).
  virtual std::vector<AuditEntry> ListAudit(std::int64_t after_id, int limit) = 0;

  // ---- Checkpoint games (records.h) ----

  // Inserts a game in state "starting". Throws AlreadyExistsError for a known id,
  // std::invalid_argument on an empty id, robot_id or player.
  virtual void CreateGame(const Game& game) = 0;
  virtual std::optional<Game> GetGame(const std::string& id) = 0;
  // Games, newest first; at most `limit` (0: all).
  virtual std::vector<Game> ListGames(int limit) = 0;
  // Records a robot's report (state, checkpoints, total, reached, duration_s, score, message of
  // `report`, a snapshot; id and the rest are ignored). A final game takes no more reports, and
  // a playing one no "starting" report (a late replay). False when there is no such game. Throws
  // std::invalid_argument on an unknown state.
  virtual bool UpdateGame(const std::string& id, const Game& report) = 0;
  // The best games by score (ties: the shorter), at most `limit`.
  virtual std::vector<Game> Leaderboard(int limit) = 0;

  // ---- Stage outputs (records.h) ----

  // Stores the output, replacing the row of the same (episode, stage, version). Throws
  // NotFoundError when the episode does not exist, std::invalid_argument on an empty stage,
  // version < 1, params/summary not objects.
  virtual void PutStageOutput(const StageOutput& output) = 0;
  // The output of (episode, stage) at `version`, or at the highest version stored when version
  // is empty; nullopt when there is none (or no such episode). Throws std::invalid_argument on
  // a version < 1.
  virtual std::optional<StageOutput> GetStageOutput(const std::string& episode_id,
                                                    const std::string& stage,
                                                    std::optional<int> version = {}) = 0;
  // Every output of the episode without its data bytes (data left empty), by stage then
  // version; empty when the episode has none or does not exist.
  virtual std::vector<StageOutput> ListStageOutputs(const std::string& episode_id) = 0;

 protected:
  Store() = default;
};

// Opens the store in the data directory `data_dir`, creating it (and fleet.db, blobs/) when
// missing and migrating the schema to the latest version. Throws SchemaTooNewError when the
// database was written by a newer build, StorageError when it cannot be opened or migrated.
std::unique_ptr<Store> OpenStore(const std::filesystem::path& data_dir,
                                 const StoreOptions& options = {});

// Where a store lives: a data directory (SQLite, as above) or a PostgreSQL database.
struct StoreLocation {
  // A data directory, or a libpq connection URI starting with "postgresql://" or "postgres://",
  // e.g. "postgresql:///fleet?host=/run/postgresql&user=fleet".
  std::string store;
  // The BlobStore's directory. Empty: DIR/blobs for a data directory; required with a URI
  // (every process sharing the database must see the same blob directory).
  std::filesystem::path blobs;
};

// True when `store` is a PostgreSQL connection URI (see StoreLocation::store).
bool IsPostgresUri(std::string_view store);

// Opens the store at `location`: OpenStore(data_dir) for a directory; for a URI, connects,
// creates the blob directory when missing and migrates the database's schema (the same
// versions as SQLite's). Throws std::invalid_argument when `store` is empty or a URI comes
// without a blob directory, SchemaTooNewError when the database is newer than this build,
// StorageError when the URI is malformed, the server cannot be reached ("cannot connect:
// ...", the password masked) or the schema cannot be migrated.
std::unique_ptr<Store> OpenStore(const StoreLocation& location, const StoreOptions& options = {});

// The location a service's flags name: `--data DIR` (the store in DIR), or `--store DIR|URI`
// with `--blobs DIR` (required with a URI; with a directory it moves the blobs out of
// DIR/blobs). --store wins over --data, which services that keep other files in DIR (models,
// evaluations) still take beside it. Throws std::invalid_argument naming the flags when neither
// --data nor --store is given, --blobs comes without --store, or a URI without --blobs.
StoreLocation StoreLocationFromFlags(const std::string& data_dir, const std::string& store,
                                     const std::string& blobs);

}  // namespace erz::storage
