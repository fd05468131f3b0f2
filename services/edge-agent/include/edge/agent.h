// The edge agent: runs beside one rover's Earth Rovers SDK and connects it to the fleet.
//
// What it does, each on its own thread:
//   telemetry  GET /data at state_hz; publishes RobotState (heading converted once from the SDK
//              compass, fix from gps_signal and the lat = lon = 1000 no-fix sentinel; mode teleop
//              while a session is active, mission while one is underway, error while the e-stop
//              is latched; mission_id, model_version and issues: SDK errors, the mission's
//              safety hold, the e-stop, model sync problems); while an episode records, appends
//              the answer as a kTelemetry record. It also keeps the sensors missions use: the
//              latest GPS fix (its time: when the position last changed, on the agent's clock:
//              the SDK's timestamp is the time of its latest update of any sensor, not of the
//              fix) and the compass heading. After each GET /data it also runs the checkpoint
//              game (below), whose SDK calls it makes.
//   camera     GET /v2/front at camera_hz (frame_hz while recording, mission_frame_hz while a
//              mission runs); resizes each frame to frame_width x frame_height, publishes
//              CameraFrame at camera_hz and, while recording, appends kFrame records at
//              frame_hz. Every frame whose SDK timestamp is newer than the last one is also
//              added (nav::Frame96 of the resized image, timed by its SDK timestamp) to the
//              frame history missions read: a camera that repeats an old frame adds nothing,
//              so it goes stale.
//   control    takes TeleopCommand samples for robot_id and relays them through TeleopRelay to
//              POST /control every control period (repeating the latest); dead-man stop on
//              silence; begins and ends episodes with sessions; appends kControl records.
//              Takes MissionCommand samples for robot_id and runs missions (below) through
//              MissionSupervisor (edge/mission_supervisor.h, the state machine without I/O);
//              every control period it steps it and POSTs the running MissionRunner's command.
//   model sync ModelSync's thread (edge/model_sync.h): registry polls, downloads, preparation.
//   upload     sends the spool's sealed chunks as EpisodeChunk samples once a reader is matched,
//              deletes a chunk on a ChunkAck accepted/duplicate, keeps a rejected one and retries
//              it with exponential backoff, resends an unacked one after ack_timeout_s. Chunks
//              left by an earlier run are sent too (resume).
//
// Missions (MissionCommand, acted on once each: see "Commands once" below):
//   START      creates a MissionRunner with the active model's policy (or the GPS fallback)
//              and the mission options. While a teleop session is active the mission is queued
//              (MISSION_QUEUED, "waiting for teleop session ... to end") and starts when the
//              session ends. A START for another mission while one runs or is queued is refused:
//              a MISSION_FAILED status for the new mission says which one is in the way (abort
//              it first); a START for the running or queued mission id is a duplicate and
//              ignored. Refused as well: while the e-stop is latched, a START sent more than
//              mission_max_age_s ago (by sent_unix_s, the operator's clock), invalid waypoints.
//   ABORT      cancels the named mission (running or queued): 0/0 at once, MISSION_CANCELED.
//   PAUSE      holds the named running mission: 0/0 at once and on every tick, the runner is not
//              stepped (its timers, max_hold_s included, stand still), state stays underway with
//              message "paused by the operator". RESUME continues it. No timeout: the operator
//              resumes or aborts.
//   ESTOP      latches the e-stop: 0/0 at once (before anything else is done), the running and
//              queued missions are canceled ("e-stop"), the teleop session is ended and teleop
//              commands are ignored; 0/0 is sent every control period while latched; missions
//              are refused. ESTOP_CLEAR releases it. The latch survives a restart.
//   A teleop session that begins while a mission runs takes over: the mission is canceled
//   ("teleop session ... took over"). Between missions (none running or queued) the agent
//   activates a model ModelSync prepared; a mission that fails with model_failed() marks its
//   model bad (rollback). MissionStatus is published on every change of state, waypoint, hold,
//   pause or message and at mission_status_hz while a mission is queued or underway.
//   Sensors given to the runner: GPS as above (none without a fix), the compass heading,
//   sdk_error when the latest GET /data, GET /v2/front or POST /control failed or /data has not
//   answered for 1 s, and, for the GPS fallback (whose runner does not check the camera), a
//   front camera older than mission.camera_stale_s as well: the agent never drives
//   autonomously blind.
// Checkpoint games (GameCommand for robot_id, each acted on once: the key (game_id, op,
// sent_unix_s) of each is kept in <spool>/games.json with the running game, like missions'):
// GameRunner (edge/game_runner.h, the state machine without I/O) starts the SDK's checkpoint
// mission on GAME_START (a START for another game ends the running one first), claims each
// checkpoint with POST /checkpoint-reached when the latest GET /data fix is within reach (at most
// once a second; a 400 "not within" is tried again later) and ends the SDK mission when all are
// reached, on GAME_END and when the agent stops. It runs on the telemetry thread, after each
// GET /data, so that a slow game server delays a /data poll, never a teleop command; the game
// never drives (the gamer does, by teleop). GameStatus is published on every change and every
// game.status_interval_s while a game runs. A game that was running when the agent stopped
// without ending it (a crash) is reported ended after the restart, and its SDK mission ended.
//
// Commands once: the key (mission_id, op, sent_unix_s) of every command acted on is kept in
// <spool>/missions.json (the last 256, with the e-stop latch and the running mission), written
// atomically before the agent acts on anything but an ESTOP (whose stop goes out first). After a
// restart the transient-local replay of old commands finds them there and ignores them; a
// mission that was running when the agent stopped is reported failed ("the agent restarted")
// and not resumed.
//
// Errors: the constructor throws (std::runtime_error, std::invalid_argument, erz::dds::DdsError)
// with a message naming the bad option, the spool path or the failing DDS call; SDK failures at
// run time are logged (and shown in RobotState.issues) and retried, never fatal.
// Thread safety: Start/Stop/stats from one thread; the agent's threads share the spool under a
// mutex.
#pragma once

#include <array>
#include <cstdint>
#include <filesystem>
#include <functional>
#include <memory>
#include <string>

#include "common/clock.h"
#include "common/dds.h"
#include "edge/game_runner.h"
#include "edge/model_sync.h"
#include "edge/spool.h"
#include "mission/mission.h"

namespace erz::edge {

struct AgentOptions {
  std::string robot_id;             // required; the DDS key of every sample
  std::string sdk_url;              // required, e.g. "http://127.0.0.1:8000"
  std::string api_key;              // sent as "Authorization: Bearer KEY" when not empty
  std::filesystem::path spool_dir;  // required
  // A CYCLONEDDS_URI value for the agent's own domain; "" joins the process's domain as
  // configured by the environment (or one another participant of this process created).
  std::string dds_config;
  double state_hz = 10;   // GET /data and RobotState
  double camera_hz = 3;   // CameraFrame
  double frame_hz = 10;   // kFrame records while recording
  int frame_width = 320;  // recorded and published frame size
  int frame_height = 180;
  int jpeg_quality = 80;
  double control_hz = 10;      // POST /control while a session is active
  double deadman_s = 0.5;      // stop after this much teleop silence
  double session_end_s = 5;    // end the session (episode) after this much silence
  double ack_timeout_s = 10;   // resend a chunk not acknowledged within this time
  double retry_backoff_s = 1;  // first retry delay of a rejected chunk (doubles, up to 60 s)
  int max_chunks_in_flight = 32;
  double sdk_timeout_s = 2;  // per SDK HTTP request
  // At start the SDK may not listen yet: until it has answered once, "cannot connect" within
  // this time is logged at debug level only; after it, once, as a warning.
  double sdk_startup_grace_s = 15;
  SpoolOptions spool;

  // Missions. The runner's options: geofence, subgoal_switch_m, gps_stale_s, camera_stale_s,
  // max_hold_s, controller.max_command, ... (mission/mission.h).
  mission::MissionOptions mission;
  double mission_frame_hz = 10;    // GET /v2/front rate while a mission is queued or underway
  double mission_status_hz = 2;    // MissionStatus rate while queued or underway
  double mission_max_age_s = 300;  // a START sent longer ago than this is refused

  // Checkpoint games: claim radius, claim rate, GameStatus rate, command age limit, ...
  GameRunnerOptions game;

  // Model sync (edge/model_sync.h). model_sync.robot_id is set from robot_id; an empty
  // model_sync.models_dir becomes <spool_dir>/../models. Without registry_url only what
  // active.json names is used.
  ModelSyncOptions model_sync;
  // Loads a model as a policy; the default runs LogoNav with libtorch (empty without it: the GPS
  // fallback drives). Tests inject their own.
  PolicyLoader policy_loader = DefaultPolicyLoader();

  // Where every decision reads the time: dead-man, session end, the control period, ack
  // timeouts, retry backoff, mission staleness (GPS, camera, /data silence), MissionStatus rate,
  // a START's age, the SDK start-up grace, record and status times. The threads' own loop
  // periods (GET /data, GET /v2/front, CameraFrame, the upload scan) wait on real time. Also
  // given to model sync (model_sync.clock is set from it). Tests pass an erz::ManualClock and
  // advance it instead of sleeping. Must not be null.
  std::shared_ptr<const Clock> clock = MakeRealClock();

  // Called on the control thread at every pass of its loop (at least every 20 ms while it runs):
  // proof that the loop that drives the rover still turns. The main feeds systemd's watchdog
  // from it (common/systemd_notify.h). Must be cheap and must not throw; empty: nothing.
  std::function<void()> on_control_pass;
};

// Counters since Start(), and when two threads last ran (on the agent's clock), for tests and
// logs.
struct AgentStats {
  int64_t control_ticks = 0;     // control periods run
  double last_control_s = -1e9;  // the clock when the latest control period ran
  double last_data_s = -1e9;     // the clock when the latest GET /data ended (answered or not)
  int64_t controls_sent = 0;     // successful POST /control calls (drive and stop)
  int64_t deadman_stops = 0;
  int64_t episodes_started = 0;
  int64_t telemetry_records = 0;
  int64_t frame_records = 0;
  int64_t states_published = 0;
  int64_t frames_published = 0;
  int64_t chunks_sent = 0;   // EpisodeChunk writes, resends included
  int64_t chunks_acked = 0;  // deleted after accepted/duplicate
  int64_t chunks_rejected = 0;
  int64_t mission_commands = 0;  // MissionCommand samples acted on (duplicates not counted)
  int64_t missions_started = 0;  // runners created (queued ones when they start)
  int64_t missions_completed = 0;
  int64_t missions_failed = 0;  // refused STARTs included
  int64_t missions_canceled = 0;
  int64_t mission_statuses = 0;   // MissionStatus samples published
  int64_t estops = 0;             // ESTOP commands acted on
  int64_t model_activations = 0;  // ModelSync::ApplyPending swaps
  int64_t game_commands = 0;      // GameCommand samples acted on (duplicates not counted)
  int64_t game_statuses = 0;      // GameStatus samples published
  int64_t checkpoint_claims = 0;  // POST /checkpoint-reached calls (refused ones included)
  int64_t checkpoints_reached = 0;
  // Upload times of acknowledged chunks (first send to ack, ChunkUploader::UploadSeconds), as
  // a histogram: chunk_upload_le[i] counts those within kChunkUploadBucketsS[i] seconds.
  std::array<int64_t, 10> chunk_upload_le{};
  int64_t chunk_upload_count = 0;
  double chunk_upload_seconds_sum = 0;
};
inline constexpr std::array<double, 10> kChunkUploadBucketsS = {0.05, 0.1, 0.25, 0.5, 1,
                                                                2.5,  5,   10,   30,  120};

class Agent {
 public:
  // Validates the options, opens the spool (recovering after a crash) and creates the DDS
  // entities. Throws as described above. Does not contact the SDK.
  explicit Agent(AgentOptions options);
  ~Agent();  // Stop()
  Agent(const Agent&) = delete;
  Agent& operator=(const Agent&) = delete;

  // Starts the threads. Call once.
  void Start();
  // Stops the threads; an active session is stopped on the rover (0/0) and its episode ended.
  // Idempotent.
  void Stop();

  AgentStats stats() const;
  // The model sync (its status: active version, pending, bad). Valid for the agent's lifetime.
  const ModelSync& model_sync() const;
  // The agent's DDS participant (its TopicTraffic, for metrics). Valid for the agent's lifetime.
  const dds::Participant& participant() const;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace erz::edge
