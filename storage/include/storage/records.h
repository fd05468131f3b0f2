// The rows the store keeps: robots, episodes, chunks, sensor streams, camera frames, pipeline work.
//
// Plain structs, units in the names. Times are Unix seconds (double, UTC wall clock; the
// FrodoBots-2K millisecond columns are converted at import). Optional times are NaN when
// unknown and come back NaN. String-valued kinds (source, status, camera, ...) must be one of
// the values listed; the store throws std::invalid_argument naming the field otherwise.
#pragma once

#include <array>
#include <cstdint>
#include <limits>
#include <nlohmann/json.hpp>
#include <optional>
#include <string>
#include <utility>
#include <vector>

namespace erz::storage {

inline constexpr double kUnknownTime = std::numeric_limits<double>::quiet_NaN();

struct Robot {
  std::string id;             // non-empty, e.g. "erz-0007" or a FrodoBots bot id
  double created_unix_s = 0;  // set on first UpsertRobot; later upserts keep the first value
  nlohmann::json meta = nlohmann::json::object();  // free-form (model, city, owner, ...)
};

// One recorded drive of one robot.
struct Episode {
  std::string id;        // non-empty, unique across the store (e.g. "ride_16446_20240115093000")
  std::string robot_id;  // must name a robot already stored (UpsertRobot first)
  std::string source;    // "teleop" (recorded by our edge agent), "frodobots" (imported), "sim"
  std::string status;    // "receiving" (chunks/rows still arriving), "complete", "failed"
  double started_unix_s = 0;           // finite
  double ended_unix_s = kUnknownTime;  // NaN while unknown
  // Summary fields, written by whoever fills the episode (importer, ingest); not recomputed by
  // the store.
  double duration_s = 0;
  std::int64_t n_samples = 0;  // control samples
  std::int64_t n_frames = 0;   // camera frames, all cameras
  double distance_m = 0;
  nlohmann::json meta = nlohmann::json::object();  // free-form: import report, fault counts, ...
};

// Changes UpdateEpisode applies; fields left empty are kept.
struct EpisodeUpdate {
  std::optional<std::string> status;
  std::optional<double> ended_unix_s;  // NaN clears it
  std::optional<double> duration_s;
  std::optional<std::int64_t> n_samples;
  std::optional<std::int64_t> n_frames;
  std::optional<double> distance_m;
  std::optional<nlohmann::json> meta;  // replaces the whole object
  std::optional<double> started_unix_s;  // finite; ingest learns it late when chunk 0 comes last
};

// Which episodes ListEpisodes returns; empty fields match everything.
struct EpisodeFilter {
  std::optional<std::string> robot_id;
  std::optional<std::string> source;
  std::optional<std::string> status;
  std::int64_t limit = 0;  // at most this many (0: no limit)
};

// One received piece of an episode upload. The payload itself is a blob in the BlobStore,
// named by sha256_hex.
struct Chunk {
  std::string episode_id;
  std::int64_t seq = 0;         // >= 0, unique per episode
  std::string sha256_hex;       // 64 lowercase hex digits
  std::int64_t size_bytes = 0;  // >= 0
  double received_unix_s = 0;   // finite
};

enum class PutChunkResult {
  kStored,     // new (episode, seq): recorded
  kDuplicate,  // the same (episode, seq, sha256) was recorded before: nothing changed; ack again
  kConflict,   // (episode, seq) was recorded with a different sha256: nothing changed
};

// A teleop command and the wheel speeds at that time (FrodoBots control_data, ~10 Hz).
struct ControlSample {
  double t_unix_s = 0;                   // finite
  double linear = 0;                     // normalized [-1, 1], +1 forward
  double angular = 0;                    // normalized [-1, 1], +1 left (counter-clockwise)
  std::array<double, 4> rpm{};           // front-left, front-right, rear-left, rear-right
  double sent_unix_s = kUnknownTime;     // when the gamer sent it; NaN when unknown
  double applied_unix_s = kUnknownTime;  // when the robot applied it; NaN when unknown
};

// A GPS fix (~1 Hz). Raw values are kept as recorded: no-fix rows (lat = lon = 1000) and NaN
// coordinates are stored and come back unchanged; filtering is the pipeline's job.
struct GpsSample {
  double t_unix_s = 0;  // finite
  double lat_deg = 0;
  double lon_deg = 0;
  double signal = kUnknownTime;  // the SDK's gps_signal; NaN when unknown
};

// One IMU record, at its own rate (accelerometer ~100 Hz, gyro and magnetometer ~1 Hz), in the
// sensor's raw axes and units as documented in shared/reference/frodobots-2k-format.md.
struct ImuSample {
  double t_unix_s = 0;  // finite
  std::string kind;     // "accel" (g), "gyro" (deg/s), "mag" (raw counts), "compass" (x = heading
                        // in degrees clockwise from north as the SDK reports it; y, z NaN)
  double x = 0;
  double y = 0;
  double z = 0;
};

// One camera frame. Its bytes live in the BlobStore: a JPEG blob of its own (media "jpeg",
// index_in_blob 0), the index_in_blob-th frame of an HLS segment blob (media "hls-segment"), or
// the JPEG of the index_in_blob-th frame record (0-based, counting frame records only) of an
// episode chunk blob (media "chunk": edge/chunk.h, what ingest stores; the frames are not
// written a second time).
struct Frame {
  std::string camera;              // "front" or "rear"
  std::int64_t seq = 0;            // frame id, unique per (episode, camera)
  double t_unix_s = 0;             // finite
  std::string blob_sha256;         // 64 lowercase hex digits
  std::string media;               // "jpeg", "hls-segment" or "chunk"
  std::int64_t index_in_blob = 0;  // >= 0
  std::int32_t width = 0;          // pixels, 0 when unknown
  std::int32_t height = 0;
};

// Where each pipeline stage of an episode stands (stage "filter", "smooth", "labels"), for
// display: the worker updates it in the same transaction as the job it runs. The work itself is
// scheduled through the job queue below.
struct PipelineWork {
  std::string episode_id;
  std::string stage;          // non-empty
  std::string state;          // "queued", "underway", "completed", "failed", "canceled"
  double created_unix_s = 0;  // finite
};

// ---- The job queue ----
//
// A job is one unit of background work (a pipeline stage for one episode, a training run, ...).
// States: "queued" (waiting to be claimed), "running" (claimed by a worker holding a lease),
// "done", "failed" (the last attempt failed; it is claimed again once run_after passes),
// "dead" (attempts exhausted, or failed permanently: the dead-letter state; only RetryJob
// brings it back).

// What EnqueueJob is given.
struct JobSpec {
  std::string kind;                                   // non-empty, e.g. "filter"
  nlohmann::json payload = nlohmann::json::object();  // kind-specific, e.g. {"episode": "ride_1"}
  int priority = 0;          // higher is claimed first
  std::string dedupe_key;    // optional; at most one job per non-empty key, whatever its state
  int max_attempts = 3;      // >= 1; after this many failed or abandoned attempts: "dead"
  double backoff_s = 5.0;    // >= 0; retry n waits backoff_s * 2^(n-1), at most 600 s
  double run_after_unix_s = 0;  // not claimed before this time (0: now)
};

struct Job {
  std::int64_t id = 0;
  std::string kind;
  nlohmann::json payload = nlohmann::json::object();
  int priority = 0;
  std::string dedupe_key;
  std::string state;  // "queued", "running", "done", "failed", "dead"
  int attempts = 0;   // claims so far (a released claim does not count)
  int max_attempts = 3;
  double backoff_s = 5.0;
  double created_unix_s = 0;
  double updated_unix_s = 0;
  double run_after_unix_s = 0;
  // The current or last lease.
  std::string worker;             // who holds (or last held) it; empty when never claimed
  std::int64_t lease_token = 0;   // fencing token: strictly increases with every claim
  double lease_until_unix_s = kUnknownTime;
  double heartbeat_unix_s = kUnknownTime;
  std::string error;              // the last failure's message ("" when none)
  nlohmann::json result;          // what CompleteJob stored (null until done)
};

struct EnqueueResult {
  std::int64_t id = 0;
  bool created = false;  // false: a job with the same dedupe_key existed; it is left unchanged
};

// What a claiming worker holds: the job and the fencing token of its claim.
struct JobLease {
  std::int64_t job_id = 0;
  std::int64_t token = 0;
};

struct ClaimRequest {
  std::string worker;               // non-empty, e.g. "host:pid:thread"
  std::vector<std::string> kinds;   // claim only these kinds (empty: any kind)
  double lease_s = 30;              // > 0; the lease ends this long after the claim/heartbeat
};

struct JobFilter {
  std::optional<std::string> state;
  std::optional<std::string> kind;
  std::optional<std::string> dedupe_key;  // the one job with this key
  std::int64_t limit = 0;  // 0: no limit
};

// Jobs per state (all kinds).
struct JobCounts {
  std::int64_t queued = 0, running = 0, done = 0, failed = 0, dead = 0;

  // The counts with their states' names, in the order above (metrics label each by state).
  std::array<std::pair<const char*, std::int64_t>, 5> ByState() const {
    return {{{"queued", queued}, {"running", running}, {"done", done}, {"failed", failed},
             {"dead", dead}}};
  }
};

// ---- Stage outputs ----
//
// What a pipeline stage made for one episode, kept per (episode, stage, version): a rerun with
// the same version replaces its own row; a new parameter version is stored beside the old one,
// so results stay comparable. `data` is stage-defined bytes (the pipeline stores a columnar
// table, pipeline/table.h).
struct StageOutput {
  std::string episode_id;
  std::string stage;    // non-empty: "filter", "smooth", "labels", ...
  int version = 1;      // >= 1: the stage's parameter version
  nlohmann::json params = nlohmann::json::object();   // the parameters the stage ran with
  nlohmann::json summary = nlohmann::json::object();  // counts and figures, shown by fleetctl
  std::vector<std::uint8_t> data;
  double created_unix_s = 0;  // 0: now
  std::int64_t job_id = 0;    // the job that made it (0: none)
};

// ---- Users and access tokens (fleetd's sign-in; auth/auth.h hashes and checks them) ----
//
// Roles, most to least allowed: "admin" (users, audit), "operator" (missions, e-stop, rollout),
// "gamer" (teleop, games), "viewer" (reads).

// A person who signs in. password_hash is auth::HashPassword's encoding; the password itself is
// never stored.
struct User {
  std::string name;  // non-empty
  std::string role;
  std::string password_hash;
  double created_unix_s = 0;  // 0: now
};

// A bearer token, kept only as the SHA-256 of the token (64 hex digits): an "api" token made
// for a script (`fleetctl tokens create`) or a "session" a login gave a user. `subject` is the
// user (session) or the name the script's token was made under (api).
struct AccessToken {
  std::string hash;
  std::string kind;  // "api" | "session"
  std::string subject;
  std::string role;
  double created_unix_s = 0;             // 0: now
  double expires_unix_s = kUnknownTime;  // NaN: never
};

// A GPS waypoint mission an operator dispatched through fleetd, with the state its robot last
// reported. States: "dispatched" (sent, the robot has not answered yet), then the robot's
// "queued", "underway", and one of the terminal "completed", "failed", "canceled".
struct Mission {
  std::string id;        // non-empty, unique
  std::string robot_id;  // non-empty
  nlohmann::json waypoints = nlohmann::json::array();  // [{"lat", "lon", ...}], as dispatched
  std::string dispatched_by;                           // the user or token that sent it
  double created_unix_s = 0;                           // 0: now
  std::string state = "dispatched";
  std::string message;  // the robot's latest message (why it failed, what it does)
  std::string policy;   // "logonav <version>" or "gps-fallback", once reported
  std::int64_t waypoint_index = 0;
  double progress = 0;                      // 0..1
  double distance_left_m = kUnknownTime;    // NaN until reported
  double updated_unix_s = kUnknownTime;     // the latest state change or report; NaN: none
};

// What a robot reported about a mission (Store::UpdateMission).
struct MissionReport {
  std::string state;  // one of the Mission states but "dispatched"
  std::string message, policy;
  std::int64_t waypoint_index = 0;
  double progress = 0;
  double distance_left_m = kUnknownTime;
  double t_unix_s = 0;  // 0: now
};

// One entry of a mission's history: a state it entered, or an operator's act on it ("abort
// requested").
struct MissionEvent {
  std::string mission_id;
  double t_unix_s = 0;  // 0: now
  std::string event;    // a Mission state, or what was done ("abort requested")
  std::string actor;    // who: a user, a token's name, or the robot's id
  std::string message;
};

// One entry of the append-only audit log: who did what to what. The store refuses to change
// or delete entries.
struct AuditEntry {
  std::int64_t id = 0;  // set by the store, increasing
  double t_unix_s = 0;  // 0: now
  std::string actor;    // non-empty: a user, a token's name, "fleetctl" for local commands
  std::string action;   // non-empty, e.g. "mission.dispatch", "robot.estop", "user.add"
  std::string target;   // what it acted on (a robot, a mission, a user), may be empty
  nlohmann::json detail = nlohmann::json::object();
};

// A checkpoint game (the SDK's checkpoint mission, played by a gamer driving by teleop) as
// fleetd keeps it. States: "starting", "playing", and one of the final "won", "ended",
// "failed". score = 100 per checkpoint reached, plus, when won, the seconds left of 600.
struct Game {
  std::string id;        // non-empty, unique
  std::string robot_id;  // non-empty
  std::string player;    // non-empty
  double created_unix_s = 0;  // 0: now
  std::string state = "starting";
  nlohmann::json checkpoints = nlohmann::json::array();  // [{"seq", "lat", "lon", "reached"}]
  std::int64_t total = 0;    // checkpoints in the game
  std::int64_t reached = 0;
  double duration_s = 0;     // from the agent's start to the last report (or the end)
  double score = 0;
  std::string message;
  double updated_unix_s = kUnknownTime;
};

}  // namespace erz::storage
