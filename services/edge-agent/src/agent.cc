// The edge agent's threads: telemetry (and checkpoint games), camera, teleop relay and missions
// with recording, chunk upload, model sync (see edge/agent.h).
#include "edge/agent.h"

#include <spdlog/spdlog.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <condition_variable>
#include <map>
#include <mutex>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <optional>
#include <random>
#include <stdexcept>
#include <thread>
#include <utility>
#include <vector>

#include "common/base64.h"
#include "common/clock.h"
#include "common/files.h"
#include "common/geodesy.h"
#include "common/http.h"
#include "common/json_number.h"
#include "common/sha256.h"
#include "edge/chunk_uploader.h"
#include "edge/dds_commands.h"
#include "edge/game_runner.h"
#include "edge/mission_ledger.h"
#include "edge/mission_supervisor.h"
#include "edge/sdk_data.h"
#include "edge/teleop_relay.h"
#include "nav/model_store.h"

namespace erz::edge {
namespace {

using Json = nlohmann::json;
using SteadyClock = std::chrono::steady_clock;

// The machine's steady time, for the periods of the threads' own loops only: every decision
// reads the agent's Clock (AgentOptions::clock).
double LoopNowS() {
  return std::chrono::duration<double>(SteadyClock::now().time_since_epoch()).count();
}

// An episode id never used before: robot id (restricted to the spool's alphabet), unix ms and a
// random suffix.
std::string NewEpisodeId(const std::string& robot_id, double now_unix_s) {
  std::string id;
  for (char c : robot_id) {
    const bool ok = std::isalnum(static_cast<unsigned char>(c)) != 0 || c == '-' || c == '_';
    id.push_back(ok ? c : '_');
  }
  static std::mt19937_64 rng(std::random_device{}());
  const auto ms = static_cast<int64_t>(now_unix_s * 1000);
  char suffix[16];
  std::snprintf(suffix, sizeof suffix, "%04x", static_cast<unsigned>(rng() & 0xffff));
  return id + "_" + std::to_string(ms) + "_" + suffix;
}

// /data not answered for this long counts as an SDK error for a running mission.
constexpr double kSdkSilenceS = 1.0;
// Longer teleop session ids are ignored (they go into the episode's metadata).
// SDK calls of the game per GET /data at most (an end, a start and its list go out together).
constexpr int kMaxGameCallsPerPoll = 4;
static_assert(kMaxGameCheckpoints == dds::kMaxGameCheckpoints,
              "a game carries what GameStatus carries");

erz_fleet_GameState ToDdsGameState(GameState state) {
  switch (state) {
    case GameState::kStarting:
      return erz_fleet_GAME_STARTING;
    case GameState::kPlaying:
      return erz_fleet_GAME_PLAYING;
    case GameState::kWon:
      return erz_fleet_GAME_WON;
    case GameState::kEnded:
      return erz_fleet_GAME_ENDED;
    case GameState::kFailed:
      return erz_fleet_GAME_FAILED;
  }
  return erz_fleet_GAME_FAILED;
}

erz_fleet_MissionState ToDdsState(mission::MissionPhase phase) {
  switch (phase) {
    case mission::MissionPhase::kQueued:
      return erz_fleet_MISSION_QUEUED;
    case mission::MissionPhase::kUnderway:
      return erz_fleet_MISSION_UNDERWAY;
    case mission::MissionPhase::kCompleted:
      return erz_fleet_MISSION_COMPLETED;
    case mission::MissionPhase::kFailed:
      return erz_fleet_MISSION_FAILED;
    case mission::MissionPhase::kCanceled:
      return erz_fleet_MISSION_CANCELED;
  }
  return erz_fleet_MISSION_FAILED;
}

}  // namespace

// The agent's I/O for the mission supervisor is Impl's: it is the supervisor's Host.
struct Agent::Impl final : MissionSupervisor::Host {
  explicit Impl(AgentOptions o)
      : options(std::move(o)),
        clock(options.clock),
        spool(options.spool_dir, options.spool),
        participant(dds::ParticipantOptions{0, options.dds_config}),
        // Every robot-scoped entity in this robot's own partition (common/dds.h), the only
        // one its DDS permissions let it use; model releases come in the default partition.
        state_writer(participant, dds::ForRobot{options.robot_id}),
        frame_writer(participant, dds::ForRobot{options.robot_id}),
        teleop_reader(participant, dds::ForRobot{options.robot_id}),
        chunk_writer(participant, dds::ForRobot{options.robot_id}),
        ack_reader(participant, dds::ForRobot{options.robot_id}),
        mission_reader(participant, dds::ForRobot{options.robot_id}),
        status_writer(participant, dds::ForRobot{options.robot_id}),
        release_reader(participant),
        game_reader(participant, dds::ForRobot{options.robot_id}),
        game_writer(participant, dds::ForRobot{options.robot_id}),
        relay(RelayOptions{options.deadman_s, options.session_end_s}),
        model_sync(options.model_sync, options.policy_loader),
        ledger_path(options.spool_dir / "missions.json"),
        ledger(MissionLedger::Load(ledger_path, &ledger_error)),
        supervisor(MissionSupervisorOptions{.mission = options.mission,
                                            .status_hz = options.mission_status_hz,
                                            .max_age_s = options.mission_max_age_s},
                   this),
        game(options.game),
        game_ledger_path(options.spool_dir / "games.json"),
        game_ledger(LoadGameLedger(game_ledger_path)) {
    estop = ledger.estop;
    if (!ledger_error.empty()) {
      // Kept aside for a look; the new ledger (with the latch) replaces it.
      std::error_code ec;
      std::filesystem::rename(ledger_path, ledger_path.string() + ".unreadable", ec);
      spdlog::error("{}; e-stop latched until ESTOP_CLEAR", ledger_error);
      SetIssue("ledger", ledger_error + ": e-stop latched (send ESTOP_CLEAR)");
      SaveLedger();
    } else if (estop) {
      spdlog::warn("the e-stop is latched (from before the restart): send ESTOP_CLEAR");
    }
  }

  AgentOptions options;
  const std::shared_ptr<const Clock> clock;  // every decision's time
  double NowS() const { return clock->SteadyS(); }
  double UnixS() const { return clock->UnixS(); }
  std::mutex spool_mu;  // guards spool
  Spool spool;
  dds::Participant participant;
  dds::Writer<erz_fleet_RobotState> state_writer;
  dds::Writer<erz_fleet_CameraFrame> frame_writer;
  dds::Reader<erz_fleet_TeleopCommand> teleop_reader;
  dds::Writer<erz_fleet_EpisodeChunk> chunk_writer;
  dds::Reader<erz_fleet_ChunkAck> ack_reader;
  dds::Reader<erz_fleet_MissionCommand> mission_reader;
  dds::Writer<erz_fleet_MissionStatus> status_writer;
  dds::Reader<erz_fleet_ModelRelease> release_reader;
  dds::Reader<erz_fleet_GameCommand> game_reader;
  dds::Writer<erz_fleet_GameStatus> game_writer;
  TeleopRelay relay;  // control thread only
  ModelSync model_sync;
  std::string ledger_error;  // why missions.json was unreadable at start ("" when it was fine)

  // Agent problems reported in RobotState.issues, by source ("ledger", "spool"); "" clears.
  std::mutex issues_mu;
  std::map<std::string, std::string> agent_issues;
  void SetIssue(const std::string& source, const std::string& text) {
    std::lock_guard<std::mutex> lock(issues_mu);
    if (text.empty()) {
      agent_issues.erase(source);
    } else {
      agent_issues[source] = text;
    }
  }

  std::atomic<bool> session_active{false};
  // Start-up: the SDK (or the simulator) may start after the agent. Until it has answered once,
  // "cannot connect" (http::TransportError) in the first sdk_startup_grace_s is logged at debug
  // level; after that it is a warning ("still not answering"). An SDK that answers badly
  // (StatusError, BadBodyError) is a warning at once.
  const double started_s = NowS();
  std::atomic<bool> sdk_answered{false};
  // Logs an SDK failure of `part` once per distinct message (`last` holds the previous one).
  void LogSdkFailure(const char* part, const std::exception& e, std::string* last) const {
    const bool away = dynamic_cast<const http::TransportError*>(&e) != nullptr;
    if (away && !sdk_answered.load() && NowS() - started_s < options.sdk_startup_grace_s) {
      spdlog::debug("{} {}: {} (waiting for the SDK to start)", part, options.sdk_url, e.what());
      return;
    }
    if (*last == e.what()) return;
    if (away && !sdk_answered.load()) {
      spdlog::warn("{} {}: still not answering {:.0f} s after start: {}", part, options.sdk_url,
                   NowS() - started_s, e.what());
    } else {
      spdlog::warn("{} {}: {}", part, options.sdk_url, e.what());
    }
    *last = e.what();
  }
  std::atomic<bool> recording{false};
  std::atomic<bool> mission_active{false};  // a mission is queued or underway: fast camera
  std::atomic<bool> estop{false};           // the operator's e-stop is latched

  // What the telemetry and camera threads know, for missions (steady seconds, the agent's clock).
  struct Sensors {
    std::optional<geo::LatLon> gps;  // the latest fix; nullopt without one
    double gps_t_s = -1e9;           // when the reported position last changed
    double last_lat = NAN, last_lon = NAN;
    double heading_rad = NAN;  // NaN: the compass gave no valid heading
    double data_ok_s = -1e9, data_fail_s = -1e9;
    std::string data_error;
    double front_ok_s = -1e9, front_fail_s = -1e9;
    std::string front_error;
  };
  std::mutex sensors_mu;  // guards sensors, frames, last_frame_sdk_unix_s
  Sensors sensors;
  mission::FrameHistory frames;
  double last_frame_sdk_unix_s = -1e18;

  // What the control thread tells the telemetry thread (RobotState).
  std::mutex view_mu;
  MissionView view;

  // Control thread only.
  std::filesystem::path ledger_path;
  MissionLedger ledger;
  MissionSupervisor supervisor;         // the mission state machine (edge/mission_supervisor.h)
  http::Client* control_sdk = nullptr;  // the control thread's SDK client, while it runs
  bool mission_drove = false;           // the supervisor sent a command (reset by its caller)
  double control_ok_s = -1e9, control_fail_s = -1e9;

  // Telemetry thread only: the checkpoint game and its ledger (<spool>/games.json: the game
  // commands acted on and the running game; its e-stop field is not used).
  GameRunner game;
  std::filesystem::path game_ledger_path;
  MissionLedger game_ledger;
  std::string logged_game;  // the game and state the log last told of
  GameState logged_game_state = GameState::kStarting;

  std::mutex run_mu;
  std::condition_variable run_cv;
  bool running = false;
  bool started = false;
  std::vector<std::thread> threads;

  mutable std::mutex stats_mu;
  AgentStats stats;

  void Count(int64_t AgentStats::*field, int64_t n = 1) {
    std::lock_guard<std::mutex> lock(stats_mu);
    stats.*field += n;
  }

  void ObserveUpload(double seconds) {
    std::lock_guard<std::mutex> lock(stats_mu);
    for (std::size_t i = 0; i < kChunkUploadBucketsS.size(); ++i) {
      if (seconds <= kChunkUploadBucketsS[i]) ++stats.chunk_upload_le[i];
    }
    ++stats.chunk_upload_count;
    stats.chunk_upload_seconds_sum += seconds;
  }

  // Sleeps until `deadline` (LoopNowS() seconds); false when the agent is stopping.
  bool SleepUntil(double deadline_s) {
    std::unique_lock<std::mutex> lock(run_mu);
    const auto until = SteadyClock::time_point(std::chrono::duration_cast<SteadyClock::duration>(
        std::chrono::duration<double>(deadline_s)));
    run_cv.wait_until(lock, until, [&] { return !running; });
    return running;
  }
  bool Running() {
    std::lock_guard<std::mutex> lock(run_mu);
    return running;
  }

  http::Client MakeSdkClient() const {
    http::ClientOptions co;
    const auto timeout =
        std::chrono::milliseconds(static_cast<int64_t>(options.sdk_timeout_s * 1000));
    co.connect_timeout = timeout;
    co.request_timeout = timeout;
    if (!options.api_key.empty()) co.default_headers["Authorization"] = "Bearer " + options.api_key;
    return http::Client(options.sdk_url, co);
  }

  // Appends to the open episode, if any; returns whether it did.
  bool AppendIfRecording(RecordType type, double t_unix_s, std::string_view payload) {
    std::lock_guard<std::mutex> lock(spool_mu);
    // Not after its session ended: an episode whose sealing failed waits for RetrySeal whole.
    if (!recording.load() || spool.open_episode().empty()) return false;
    spool.Append(type, t_unix_s, payload);
    return true;
  }

  // ---- telemetry ------------------------------------------------------------------------------
  void TelemetryLoop() {
    http::Client sdk = MakeSdkClient();
    const double period_s = 1.0 / options.state_hz;
    std::string last_error;
    Json last;  // the latest good /data answer
    double next_s = LoopNowS();
    ReportInterruptedGame();
    while (Running()) {
      std::vector<std::string> issues;
      double data_s = 0;  // when this GET /data ended (the time its sensors are given)
      bool data_ok = false;
      try {
        const http::ClientResponse r = sdk.Get("/data");
        sdk_answered = true;  // whatever it said, it is up
        r.Expect("GET /data");
        Json j = r.JsonBody();
        if (!j.is_object()) throw http::BadBodyError("GET /data answered a non-object");
        data_s = UpdateSensors(j);
        data_ok = true;
        last = j;
        if (!last_error.empty()) spdlog::info("SDK /data is back");
        last_error.clear();
        if (AppendIfRecording(RecordType::kTelemetry, NumberOr(j, "timestamp", UnixS()), r.body)) {
          Count(&AgentStats::telemetry_records);
        }
      } catch (const std::exception& e) {
        LogSdkFailure("SDK", e, &last_error);
        issues.push_back(std::string("sdk: ") + e.what());
        std::lock_guard<std::mutex> lock(sensors_mu);
        sensors.data_fail_s = NowS();
        sensors.data_error = e.what();
        data_s = sensors.data_fail_s;
      }
      {
        std::lock_guard<std::mutex> lock(stats_mu);
        stats.last_data_s = data_s;
      }
      PublishState(last, issues);
      StepGame(sdk, data_ok);
      next_s = std::max(next_s + period_s, LoopNowS());
      if (!SleepUntil(next_s)) break;
    }
    // One try at ending the SDK mission: the agent is stopping.
    game.End("the agent stopped", NowS(), UnixS());
    MakeGameCalls(sdk);
    PublishGameStatuses();
    if (!game_ledger.running.empty()) {
      game_ledger.running.clear();
      SaveGameLedger();
    }
  }

  // ---- checkpoint games (telemetry thread) ------------------------------------------------------
  // The state machine is GameRunner's (edge/game_runner.h); this thread does its I/O: commands in
  // (once each, by the game ledger), the fix of the GET /data just made, the SDK's game
  // endpoints, GameStatus out.
  static MissionLedger LoadGameLedger(const std::filesystem::path& path) {
    std::string error;
    MissionLedger l = MissionLedger::Load(path, &error);
    if (!error.empty()) {
      // Only game commands are at stake (a replay within game.max_command_age_s may be acted on
      // again): no latch, a fresh ledger.
      spdlog::error("{}; starting a new game ledger", error);
      return MissionLedger{};
    }
    return l;
  }
  void SaveGameLedger() {
    try {
      game_ledger.Save(game_ledger_path);
    } catch (const std::exception& e) {
      spdlog::error("cannot write {}: {}", game_ledger_path.string(), e.what());
    }
  }

  void ReportInterruptedGame() {
    if (game_ledger.running.empty()) return;
    spdlog::warn("game '{}' was running when the agent stopped: reported ended",
                 game_ledger.running);
    game.Interrupted(game_ledger.running, NowS(), UnixS());
    game_ledger.running.clear();
    SaveGameLedger();
  }

  void StepGame(http::Client& sdk, bool data_ok) {
    TakeGameCommands();
    if (data_ok) {
      std::optional<geo::LatLon> fix;
      {
        std::lock_guard<std::mutex> lock(sensors_mu);
        fix = sensors.gps;
      }
      game.Fix(fix, NowS());
    }
    MakeGameCalls(sdk);
    PublishGameStatuses();
    if (game.game_id() != game_ledger.running) {
      game_ledger.running = game.game_id();
      SaveGameLedger();
    }
  }

  void TakeGameCommands() {
    std::vector<dds::Sample<erz_fleet_GameCommand>> samples;
    try {
      samples = game_reader.Take();
    } catch (const std::exception& e) {
      spdlog::warn("game reader: {}", e.what());
      return;
    }
    for (auto& c : samples) {
      if (dds::View(c->robot_id) != options.robot_id) continue;
      try {
        dds::Validate(*c);  // the reader does not validate; a writer elsewhere may not have either
      } catch (const std::invalid_argument& e) {
        spdlog::warn("game command dropped: {}", e.what());
        continue;
      }
      GameCommandValue v;
      v.game_id = std::string(dds::View(c->game_id));
      v.op = c->op == erz_fleet_GAME_END     ? GameOp::kEnd
             : c->op == erz_fleet_GAME_CLAIM ? GameOp::kClaim
                                             : GameOp::kStart;
      v.player = std::string(dds::View(c->player));
      v.sent_unix_s = c->sent_unix_s;
      const MissionLedger::Key key{v.game_id, static_cast<int>(c->op), v.sent_unix_s};
      if (game_ledger.Handled(key)) {
        spdlog::debug("game command {} '{}' of {} handled before: ignored", dds::ToString(c->op),
                      v.game_id, v.sent_unix_s);
        continue;
      }
      Count(&AgentStats::game_commands);
      game_ledger.Add(key);
      SaveGameLedger();
      switch (game.Command(v, NowS(), UnixS())) {
        case GameRunner::Verdict::kStarted:
        case GameRunner::Verdict::kReplaced:
        case GameRunner::Verdict::kEnded:
          break;  // the status says it, and the log with it
        case GameRunner::Verdict::kDuplicate:
          spdlog::info("game '{}' runs already: START ignored", v.game_id);
          break;
        case GameRunner::Verdict::kNotRunning:
          spdlog::info("game '{}' does not run: {} ignored", v.game_id, dds::ToString(c->op));
          break;
        case GameRunner::Verdict::kClaimed:
          spdlog::info("game '{}': the player claims the next checkpoint", v.game_id);
          break;
        case GameRunner::Verdict::kTooOld:
          spdlog::warn("game command {} '{}' sent {:.0f} s ago: ignored", dds::ToString(c->op),
                       v.game_id, UnixS() - v.sent_unix_s);
          break;
      }
    }
  }

  // The SDK calls the game asks for now, made one after the other.
  void MakeGameCalls(http::Client& sdk) {
    for (int i = 0; i < kMaxGameCallsPerPoll; ++i) {
      const std::optional<GameCall> call = game.NextCall(NowS());
      if (!call) return;
      GameAnswer answer;
      try {
        const http::ClientResponse r = *call == GameCall::kCheckpointsList
                                           ? sdk.Get(Path(*call))
                                           : sdk.Post(Path(*call), Json::object());
        sdk_answered = true;
        answer = {r.status, r.body};
      } catch (const std::exception& e) {
        answer = {0, e.what()};
      }
      if (*call == GameCall::kCheckpointReached) {
        Count(&AgentStats::checkpoint_claims);
        if (answer.status == 200) Count(&AgentStats::checkpoints_reached);
      }
      if (answer.status != 200 &&
          !(*call == GameCall::kCheckpointReached && answer.status == 400)) {
        spdlog::warn("game: {} {}: {}", Method(*call), Path(*call),
                     answer.status == 0
                         ? answer.body
                         : std::to_string(answer.status) + " " + answer.body.substr(0, 200));
      }
      game.Answer(*call, answer, NowS(), UnixS());
    }
  }

  void PublishGameStatuses() {
    for (const GameStatusView& v : game.TakeStatuses(NowS())) {
      if (v.game_id != logged_game || v.state != logged_game_state) {
        logged_game = v.game_id;
        logged_game_state = v.state;
        spdlog::info("game '{}': {} ({})", v.game_id, ToString(v.state), v.message);
      }
      dds::Owned<erz_fleet_GameStatus> s;
      dds::Assign(s->robot_id, options.robot_id);
      dds::Assign(s->game_id, v.game_id);
      dds::Assign(s->player, v.player);
      s->state = ToDdsGameState(v.state);
      std::vector<erz_fleet_GameCheckpoint> cps;
      cps.reserve(v.checkpoints.size());
      for (const GameCheckpointView& c : v.checkpoints) {
        cps.push_back({c.seq, c.lat_deg, c.lon_deg, c.reached, c.reached_unix_s});
      }
      dds::Assign(s->checkpoints, std::span<const erz_fleet_GameCheckpoint>(cps));
      s->reached = v.reached;
      s->started_unix_s = v.started_unix_s;
      s->t_unix_s = UnixS();
      dds::Assign(s->message, v.message);
      try {
        game_writer.Write(*s);
        Count(&AgentStats::game_statuses);
      } catch (const std::exception& e) {
        spdlog::warn("publishing GameStatus: {}", e.what());
      }
    }
  }

  // The mission's view of a good /data answer: a fix is new when its position changed (the SDK
  // repeats the last fix between GPS updates, and its timestamp is that of any sensor). Returns
  // the time it gave the answer.
  double UpdateSensors(const Json& data) {
    const double now_s = NowS();
    const SdkReading r = ReadSdkData(data);
    std::lock_guard<std::mutex> lock(sensors_mu);
    sensors.data_ok_s = now_s;
    if (r.fix == erz_fleet_FIX_NONE) {
      sensors.gps.reset();
    } else {
      if (r.lat_deg != sensors.last_lat || r.lon_deg != sensors.last_lon || !sensors.gps) {
        sensors.gps_t_s = now_s;
        sensors.last_lat = r.lat_deg;
        sensors.last_lon = r.lon_deg;
      }
      sensors.gps = geo::LatLon{r.lat_deg, r.lon_deg, 0.0};
    }
    sensors.heading_rad = r.heading_rad;
    return now_s;
  }

  void PublishState(const Json& data, std::vector<std::string> issues) {
    dds::Owned<erz_fleet_RobotState> s;
    dds::Assign(s->robot_id, options.robot_id);
    s->t_unix_s = UnixS();
    const SdkReading r = ReadSdkData(data);
    s->fix = r.fix;
    s->lat_deg = r.lat_deg;
    s->lon_deg = r.lon_deg;
    s->heading_rad = std::isfinite(r.heading_rad) ? r.heading_rad : 0.0;
    s->battery_pct = r.battery_pct;
    s->speed_mps = r.speed_mps;
    s->teleop_latency_s = NowS() - teleop_latency_at_s.load() < 10 ? teleop_latency_s.load() : -1;
    s->cmd_linear = cmd_linear.load();
    s->cmd_angular = cmd_angular.load();
    MissionView v;
    {
      std::lock_guard<std::mutex> lock(view_mu);
      v = view;
    }
    if (estop.load()) {
      s->mode = erz_fleet_MODE_ERROR;
      issues.push_back("e-stop latched (send ESTOP_CLEAR to release it)");
    } else if (v.underway) {
      s->mode = erz_fleet_MODE_MISSION;
    } else {
      s->mode = session_active.load() ? erz_fleet_MODE_TELEOP : erz_fleet_MODE_IDLE;
    }
    if (!v.hold.empty()) issues.push_back("mission hold: " + v.hold);
    const ModelSyncStatus ms = model_sync.status();
    if (!ms.issue.empty()) issues.push_back("model: " + ms.issue);
    {
      std::lock_guard<std::mutex> lock(issues_mu);
      for (const auto& [source, text] : agent_issues) issues.push_back(source + ": " + text);
    }
    dds::Assign(s->mission_id, v.mission_id);
    dds::Assign(s->model_version, ms.active);
    dds::Assign(s->issues, issues);
    try {
      state_writer.Write(*s);
      Count(&AgentStats::states_published);
    } catch (const std::exception& e) {
      spdlog::warn("publishing RobotState: {}", e.what());
    }
  }

  // ---- camera ---------------------------------------------------------------------------------
  void CameraLoop() {
    http::Client sdk = MakeSdkClient();
    const double publish_period_s = 1.0 / options.camera_hz;
    double last_publish_s = -1e9;
    uint32_t seq = 0;
    std::string last_error;
    const std::vector<int> params = {cv::IMWRITE_JPEG_QUALITY, options.jpeg_quality};
    double next_s = LoopNowS();
    while (Running()) {
      const bool rec = recording.load();
      double hz = rec ? std::max(options.frame_hz, options.camera_hz) : options.camera_hz;
      if (mission_active.load()) hz = std::max(hz, options.mission_frame_hz);
      const double period_s = 1.0 / hz;
      try {
        const http::ClientResponse r = sdk.Get("/v2/front");
        sdk_answered = true;
        r.Expect("GET /v2/front");
        const Json j = r.JsonBody();
        const std::string jpeg = Base64DecodeLenient(j.at("front_frame").get<std::string>());
        const double t_unix_s = NumberOr(j, "timestamp", UnixS());
        const cv::Mat raw(1, static_cast<int>(jpeg.size()), CV_8UC1,
                          const_cast<char*>(jpeg.data()));
        cv::Mat image = cv::imdecode(raw, cv::IMREAD_COLOR);
        if (image.empty()) throw std::runtime_error("GET /v2/front: front_frame is not a JPEG");
        if (image.cols != options.frame_width || image.rows != options.frame_height) {
          cv::Mat resized;
          cv::resize(image, resized, cv::Size(options.frame_width, options.frame_height), 0, 0,
                     cv::INTER_AREA);
          image = resized;
        }
        AddMissionFrame(t_unix_s, image);
        const double now_s = LoopNowS();  // CameraFrame at camera_hz: the loop's own period
        const bool publish = now_s - last_publish_s >= publish_period_s * 0.95;
        if (publish || rec) {  // else a frame for the mission alone
          std::vector<uchar> out;
          if (!cv::imencode(".jpg", image, out, params)) {
            throw std::runtime_error("JPEG encoding of the front frame failed");
          }
          const std::string_view bytes(reinterpret_cast<const char*>(out.data()), out.size());
          if (rec && AppendIfRecording(RecordType::kFrame, t_unix_s, bytes)) {
            Count(&AgentStats::frame_records);
          }
          if (publish) {
            last_publish_s = now_s;
            dds::Owned<erz_fleet_CameraFrame> f;
            dds::Assign(f->robot_id, options.robot_id);
            f->camera = erz_fleet_CAMERA_FRONT;
            f->t_unix_s = t_unix_s;
            f->seq = seq++;
            f->width = static_cast<uint16_t>(image.cols);
            f->height = static_cast<uint16_t>(image.rows);
            dds::Assign(f->jpeg, bytes);
            frame_writer.Write(*f);
            Count(&AgentStats::frames_published);
          }
        }
        last_error.clear();
      } catch (const std::exception& e) {
        LogSdkFailure("camera", e, &last_error);
        std::lock_guard<std::mutex> lock(sensors_mu);
        sensors.front_fail_s = NowS();
        sensors.front_error = e.what();
      }
      next_s = std::max(next_s + period_s, LoopNowS());
      if (!SleepUntil(next_s)) break;
    }
  }

  // A decoded front frame for the missions' history, timed on the steady clock by its SDK
  // timestamp (the SDK runs on this machine, so its clock is ours; a timestamp ahead of us counts
  // as now). A frame whose timestamp is not newer than the last one is the same capture again.
  void AddMissionFrame(double sdk_unix_s, const cv::Mat& image) {
    const double now_s = NowS();
    const double age_s = std::clamp(UnixS() - sdk_unix_s, 0.0, 60.0);
    {
      std::lock_guard<std::mutex> lock(sensors_mu);
      sensors.front_ok_s = now_s;
      if (!(sdk_unix_s > last_frame_sdk_unix_s)) return;
      last_frame_sdk_unix_s = sdk_unix_s;
    }
    const nav::Frame96Pixels frame = nav::Frame96(image);
    std::lock_guard<std::mutex> lock(sensors_mu);
    frames.Add(now_s - age_s, frame);
  }

  // ---- teleop relay and recording ---------------------------------------------------------------
  int64_t episode_commands = 0;

  void BeginEpisode(const TeleopValue& c) {
    const std::string id = NewEpisodeId(options.robot_id, UnixS());
    const Json meta = {{"robot_id", options.robot_id},       {"session_id", c.session_id},
                       {"started_unix_s", UnixS()},          {"source", "teleop"},
                       {"frame_width", options.frame_width}, {"frame_height", options.frame_height},
                       {"frame_hz", options.frame_hz}};
    try {
      std::lock_guard<std::mutex> lock(spool_mu);
      spool.BeginEpisode(id, meta);
    } catch (const std::exception& e) {
      // The session still drives; it is not recorded.
      spdlog::error("teleop session '{}': cannot begin recording: {}", c.session_id, e.what());
      SetIssue("spool", std::string("recording failed: ") + e.what());
      return;
    }
    SetIssue("spool", "");
    episode_commands = 0;
    recording = true;
    Count(&AgentStats::episodes_started);
    spdlog::info("teleop session '{}' began: recording episode {}", c.session_id, id);
  }

  void EndEpisode(const std::string& reason, const std::string& session_id) {
    std::string id;
    try {
      std::lock_guard<std::mutex> lock(spool_mu);
      id = spool.open_episode();
      if (id.empty()) {
        unsealed.reset();
        return;
      }
      spool.EndEpisode({{"reason", reason},
                        {"session_id", session_id},
                        {"commands", episode_commands},
                        {"ended_unix_s", UnixS()}});
    } catch (const std::exception& e) {
      // A disk error must not stop the control thread (nor the e-stop that may be calling);
      // RetrySeal tries again until the disk has room.
      recording = false;
      {
        std::lock_guard<std::mutex> lock(spool_mu);
        unsealed = {reason, session_id};
      }
      spdlog::error("teleop session '{}': sealing episode {} failed (retried every {:.0f} s): {}",
                    session_id, id, kSealRetryS, e.what());
      SetIssue("spool", std::string("sealing an episode failed: ") + e.what());
      return;
    }
    {
      std::lock_guard<std::mutex> lock(spool_mu);
      unsealed.reset();
    }
    recording = false;
    spdlog::info("teleop session '{}' ended ({}): episode {} sealed", session_id, reason, id);
  }

  // Seals the episode whose sealing failed (a full spool disk), at most every kSealRetryS, once
  // no session records; a new session seals it first anyway (EndEpisode("new_session")).
  static constexpr double kSealRetryS = 1.0;
  std::optional<std::pair<std::string, std::string>> unsealed;  // reason, session; spool_mu
  double next_seal_retry_s = 0;
  void RetrySeal(double now_s) {
    if (session_active.load() || now_s < next_seal_retry_s) return;
    std::optional<std::pair<std::string, std::string>> pending;
    {
      std::lock_guard<std::mutex> lock(spool_mu);
      pending = unsealed;
    }
    if (!pending) return;
    next_seal_retry_s = now_s + kSealRetryS;
    EndEpisode(pending->first, pending->second);
  }

  // POST /control; records a kControl when it succeeded.
  void SendControl(http::Client& sdk, const TeleopValue& c, const char* source) {
    const Json body = {
        {"command", {{"linear", c.linear}, {"angular", c.angular}, {"lamp", c.lamp ? 1 : 0}}}};
    try {
      const http::ClientResponse r = sdk.Post("/control", body);
      const double applied_unix_s = UnixS();
      sdk_answered = true;
      r.Expect("POST /control");
      Count(&AgentStats::controls_sent);
      ++episode_commands;
      const Json rec = {{"session_id", c.session_id},
                        {"seq", c.seq},
                        {"sent_unix_s", c.sent_unix_s},
                        {"applied_unix_s", applied_unix_s},
                        {"linear", c.linear},
                        {"angular", c.angular},
                        {"lamp", c.lamp},
                        {"source", source}};
      AppendIfRecording(RecordType::kControl, applied_unix_s, rec.dump());
      // The command-to-applied latency of each teleop command, at its first application (the
      // relay repeats the latest command every tick), for RobotState.
      if (std::string_view(source) == "teleop" &&
          (c.seq != latency_seq || c.session_id != latency_session) && c.sent_unix_s > 0) {
        latency_seq = c.seq;
        latency_session = c.session_id;
        teleop_latency_s = applied_unix_s - c.sent_unix_s;
        teleop_latency_at_s = NowS();
      }
      cmd_linear = c.linear;
      cmd_angular = c.angular;
      control_error.clear();
      control_ok_s = NowS();
    } catch (const std::exception& e) {
      LogSdkFailure("SDK control", e, &control_error);
      control_fail_s = NowS();
    }
  }
  void SendDrive(http::Client& sdk, double linear, double angular, const char* source) {
    TeleopValue v;
    v.linear = linear;
    v.angular = angular;
    SendControl(sdk, v, source);
  }
  std::string control_error;
  // The latest teleop command's latency (control thread writes, telemetry thread reads).
  std::uint32_t latency_seq = 0;
  std::string latency_session;
  std::atomic<double> teleop_latency_s{-1};
  std::atomic<double> teleop_latency_at_s{-1e9};
  // The latest command the SDK accepted (control thread writes, telemetry thread reads).
  std::atomic<double> cmd_linear{0}, cmd_angular{0};
  std::string rejected_session;  // the last over-long teleop session id (logged once)

  // What the supervisor's calls need to know of the agent now.
  MissionSituation Situation() const {
    return MissionSituation{estop.load(), relay.active() ? relay.session_id() : std::string()};
  }

  void ControlLoop() {
    http::Client sdk = MakeSdkClient();
    control_sdk = &sdk;
    const double period_s = 1.0 / options.control_hz;
    // The control period is timed on the agent's clock (dead-man, session end and the
    // mission's steps are decided at its ticks; the first is at once); the loop itself polls at
    // least every 20 ms.
    double next_tick_s = NowS();
    ReportInterruptedMission();
    while (Running()) {
      if (options.on_control_pass) options.on_control_pass();
      const double wait_s = std::clamp(next_tick_s - NowS(), 0.0, 0.02);
      try {
        teleop_reader.WaitForData(std::chrono::microseconds(static_cast<int64_t>(wait_s * 1e6)));
      } catch (const std::exception& e) {
        spdlog::warn("teleop reader: {}", e.what());
      }
      TakeModelReleases();
      bool send_now = TakeMissionCommands(sdk);
      for (auto& s : teleop_reader.Take()) {
        if (dds::View(s->robot_id) != options.robot_id) continue;
        std::string why;
        const std::optional<TeleopValue> value = TeleopFromSample(*s, &why);
        if (!value) {
          // Never a session; said once per distinct id.
          const std::string id(dds::View(s->session_id));
          if (!id.empty() && id != rejected_session) {
            rejected_session = id;
            spdlog::warn("teleop: ignored {}", why);
          }
          continue;
        }
        const TeleopValue& v = *value;
        if (estop.load()) continue;  // latched: teleop is ignored until ESTOP_CLEAR
        const std::string previous = relay.active() ? relay.session_id() : "";
        switch (relay.Offer(v, NowS())) {
          case TeleopRelay::Verdict::kNewSession:
            EndEpisode("new_session", previous);
            BeginEpisode(v);
            session_active = true;
            send_now = true;
            supervisor.TeleopSessionBegan(NowS(), Situation());
            break;
          case TeleopRelay::Verdict::kAccepted:
            send_now = true;
            break;
          case TeleopRelay::Verdict::kOutOfOrder:
            spdlog::debug("teleop: ignored stale seq {} of session '{}'", v.seq, v.session_id);
            break;
          case TeleopRelay::Verdict::kClosedSession:
            spdlog::debug("teleop: ignored command of closed session '{}'", v.session_id);
            break;
        }
      }
      const double now_s = NowS();
      if (!send_now && now_s < next_tick_s) continue;
      next_tick_s = now_s + period_s;
      const TeleopRelay::Step step = relay.Tick(now_s);
      if (step.deadman_tripped) {
        Count(&AgentStats::deadman_stops);
        spdlog::warn("dead-man: no teleop command of session '{}' for {:.1f} s, stopping the rover",
                     step.command.session_id, options.deadman_s);
      }
      if (step.kind == TeleopRelay::Step::Kind::kDrive) {
        SendControl(sdk, step.command, "teleop");
      } else if (step.kind == TeleopRelay::Step::Kind::kStop) {
        SendControl(sdk, step.command, "deadman");
      }
      if (step.session_ended) {
        session_active = false;
        EndEpisode("silence", step.command.session_id);
      }
      RetrySeal(now_s);
      supervisor.Step(now_s, Situation());
      {
        std::lock_guard<std::mutex> lock(stats_mu);
        ++stats.control_ticks;
        stats.last_control_s = now_s;
      }
    }
    if (relay.active()) {
      TeleopValue stop;
      stop.session_id = relay.session_id();
      SendControl(sdk, stop, "shutdown");
      const std::string session = relay.session_id();
      relay.EndSession();
      session_active = false;
      EndEpisode("shutdown", session);
    }
    supervisor.Cancel("the agent stopped", NowS(), Situation());
    control_sdk = nullptr;
  }

  // ---- missions (control thread) ----------------------------------------------------------------
  // The state machine is MissionSupervisor's (edge/mission_supervisor.h); this thread does its
  // I/O: commands in (once each, by the ledger), POST /control, MissionStatus out.
  void SaveLedger() {
    try {
      ledger.Save(ledger_path);
    } catch (const std::exception& e) {
      spdlog::error("cannot write {}: {}", ledger_path.string(), e.what());
    }
  }

  // A mission that the ledger says was running when the agent last stopped: reported failed
  // once (it is not resumed; its START was handled).
  void ReportInterruptedMission() {
    if (ledger.running.empty()) return;
    supervisor.ReportInterrupted(ledger.running, NowS());
    ledger.running.clear();
    SaveLedger();
  }

  void TakeModelReleases() {
    try {
      for (auto& r : release_reader.Take()) {
        const std::string_view robot = dds::View(r->robot_id);
        if (robot != "*" && robot != options.robot_id) continue;
        if (dds::View(r->channel) != model_sync.options().channel) continue;
        spdlog::info("model release {} on '{}' announced: syncing now", dds::View(r->version),
                     dds::View(r->channel));
        model_sync.Wake();
      }
    } catch (const std::exception& e) {
      spdlog::warn("model release reader: {}", e.what());
    }
  }

  // Acts on new MissionCommand samples for this robot; true when a command was sent to the SDK.
  bool TakeMissionCommands(http::Client& sdk) {
    std::vector<dds::Sample<erz_fleet_MissionCommand>> samples;
    try {
      samples = mission_reader.Take();
    } catch (const std::exception& e) {
      spdlog::warn("mission reader: {}", e.what());
      return false;
    }
    bool sent = false;
    for (auto& c : samples) {
      if (dds::View(c->robot_id) != options.robot_id) continue;
      // The reader does not validate; a writer elsewhere may not have either.
      try {
        dds::Validate(*c);
      } catch (const std::invalid_argument& e) {
        if (c->op != erz_fleet_MISSION_ESTOP) {
          spdlog::warn("mission command dropped: {}", e.what());
          continue;
        }
        // An e-stop is obeyed whatever else is wrong with it; without a finite time it cannot be
        // told from a repeat, so it is not recorded as handled.
        spdlog::warn("malformed ESTOP ({}): latching anyway", e.what());
        if (!std::isfinite(c->sent_unix_s)) {
          Count(&AgentStats::mission_commands);
          SendDrive(sdk, 0, 0, "estop");
          sent = true;
          estop = true;
          ledger.estop = true;
          EStop();
          continue;
        }
      }
      MissionLedger::Key key{std::string(dds::View(c->mission_id)), static_cast<int>(c->op),
                             c->sent_unix_s};
      if (ledger.Handled(key)) {
        spdlog::debug("mission command {} '{}' of {} handled before: ignored", dds::ToString(c->op),
                      key.mission_id, key.sent_unix_s);
        continue;
      }
      Count(&AgentStats::mission_commands);
      if (c->op == erz_fleet_MISSION_ESTOP) {
        SendDrive(sdk, 0, 0, "estop");  // before anything else, the file write included
        sent = true;
        // Latched before the ledger records the command handled: a crash between the two must
        // not leave it handled without the latch.
        estop = true;
        ledger.estop = true;
      }
      ledger.Add(key);
      SaveLedger();
      mission_drove = false;
      switch (c->op) {
        case erz_fleet_MISSION_ESTOP:
          EStop();
          break;
        case erz_fleet_MISSION_ESTOP_CLEAR:
          if (estop.exchange(false)) spdlog::warn("e-stop released by the operator");
          ledger.estop = false;
          SetIssue("ledger", "");
          SaveLedger();
          break;
        case erz_fleet_MISSION_START: {
          MissionStart start;
          start.mission_id = key.mission_id;
          start.sent_unix_s = c->sent_unix_s;
          start.deadline_s = c->deadline_s;  // 0: the agent's default
          try {
            start.waypoints = WaypointsFromDds(c->waypoints);
          } catch (const std::exception& e) {
            start.invalid = e.what();
          }
          supervisor.Start(start, NowS(), UnixS(), Situation());
          break;
        }
        case erz_fleet_MISSION_ABORT:
          supervisor.Abort(key.mission_id, NowS(), Situation());  // 0/0 at once (unless queued)
          break;
        case erz_fleet_MISSION_PAUSE:
          supervisor.Pause(key.mission_id, NowS(), Situation());
          break;
        case erz_fleet_MISSION_RESUME:
          supervisor.Resume(key.mission_id, NowS(), Situation());
          break;
        default:
          spdlog::warn("mission command with unknown op {}: ignored", int(c->op));
          break;
      }
      sent = sent || mission_drove;
    }
    return sent;
  }

  void EStop() {
    Count(&AgentStats::estops);
    estop = true;
    ledger.estop = true;
    spdlog::warn("e-stop latched by the operator");
    supervisor.Cancel("e-stop", NowS(), Situation());  // while the session is still active
    if (relay.active()) {
      const std::string session = relay.session_id();
      relay.EndSession();
      session_active = false;
      EndEpisode("estop", session);
    }
    SaveLedger();
  }

  // ---- MissionSupervisor::Host (control thread) ------------------------------------------------
  void Drive(const mission::DriveCommand& cmd, MissionSupervisor::DriveSource source) override {
    mission_drove = true;
    if (control_sdk == nullptr) return;  // not on the control thread: nothing to drive
    SendDrive(*control_sdk, cmd.linear, cmd.angular,
              source == MissionSupervisor::DriveSource::kEStop ? "estop" : "mission");
  }

  void Publish(const MissionStatusView& v) override {
    dds::Owned<erz_fleet_MissionStatus> s;
    dds::Assign(s->robot_id, options.robot_id);
    dds::Assign(s->mission_id, v.mission_id);
    s->state = ToDdsState(v.phase);
    s->waypoint_index = v.waypoint_index;
    s->distance_left_m = v.distance_left_m;
    s->progress = v.progress;
    dds::Assign(s->message, v.message);
    dds::Assign(s->policy, v.policy);
    s->holds = v.holds;
    s->t_unix_s = UnixS();
    s->deadline_s = v.deadline_s;
    s->elapsed_s = v.elapsed_s;
    s->speed_cap_mps = v.speed_cap_mps;
    try {
      status_writer.Write(*s);
      Count(&AgentStats::mission_statuses);
    } catch (const std::exception& e) {
      spdlog::warn("publishing MissionStatus: {}", e.what());
    }
  }

  void Count(MissionSupervisor::Counter counter) override {
    using C = MissionSupervisor::Counter;
    switch (counter) {
      case C::kStarted:
        return Count(&AgentStats::missions_started);
      case C::kCompleted:
        return Count(&AgentStats::missions_completed);
      case C::kFailed:
        return Count(&AgentStats::missions_failed);
      case C::kCanceled:
        return Count(&AgentStats::missions_canceled);
      case C::kModelActivation:
        return Count(&AgentStats::model_activations);
    }
  }

  void MissionChanged(const MissionView& v) override {
    if (v.mission_id != ledger.running) {
      ledger.running = v.mission_id;
      SaveLedger();
    }
    mission_active = !v.mission_id.empty();
    std::lock_guard<std::mutex> lock(view_mu);
    view = v;
  }

  void ReadSensors(double now_s, mission::NavSensors* n, mission::FrameHistory* history) override {
    std::vector<std::string> errors;
    {
      std::lock_guard<std::mutex> lock(sensors_mu);
      n->gps = sensors.gps;
      n->gps_t_s = sensors.gps_t_s;
      // The compass is read through /data: its heading is as fresh as the last good answer.
      const bool data_fresh =
          sensors.data_ok_s >= sensors.data_fail_s && now_s - sensors.data_ok_s <= kSdkSilenceS;
      n->heading_rad = data_fresh ? sensors.heading_rad : NAN;
      if (sensors.data_fail_s > sensors.data_ok_s) {
        errors.push_back("GET /data: " + sensors.data_error);
      } else if (sensors.data_ok_s < 0) {
        errors.push_back("GET /data: no answer yet");
      } else if (now_s - sensors.data_ok_s > kSdkSilenceS) {
        // (an int of the milliseconds overflowed, undefined behaviour, before the first answer)
        errors.push_back("GET /data: no answer for " +
                         std::to_string(std::llround((now_s - sensors.data_ok_s) * 1000)) + " ms");
      }
      if (sensors.front_fail_s > sensors.front_ok_s) {
        errors.push_back("GET /v2/front: " + sensors.front_error);
      }
      *history = frames;  // shared frame pixels: a cheap copy
    }
    if (control_fail_s > control_ok_s) errors.push_back("POST /control: " + control_error);
    for (std::size_t i = 0; i < errors.size(); ++i) {
      n->sdk_error += (i ? "; " : "") + errors[i];
    }
  }

  bool ApplyPendingModel() override { return model_sync.ApplyPending(); }
  std::shared_ptr<nav::WaypointPolicy> ActivePolicy() override { return model_sync.policy(); }
  std::string ActiveModelVersion() override { return model_sync.active_version(); }
  void ReportModelFailure(const std::string& version, const std::string& reason) override {
    model_sync.ReportFailure(version, reason);
  }

  // ---- upload -----------------------------------------------------------------------------------
  // The bookkeeping is ChunkUploader's (edge/chunk_uploader.h); this thread does its I/O: acks
  // in, the spool, chunks out.
  void UploadLoop() {
    ChunkUploader uploader({.ack_timeout_s = options.ack_timeout_s,
                            .retry_backoff_s = options.retry_backoff_s,
                            .max_backoff_s = std::max(60.0, options.retry_backoff_s),
                            .max_chunks_in_flight = options.max_chunks_in_flight});
    double next_scan_s = 0;  // the loop's own period (LoopNowS); ack timeouts and backoff: NowS
    while (Running()) {
      try {
        ack_reader.WaitForData(std::chrono::milliseconds(50));
        HandleAcks(uploader);
        if (LoopNowS() >= next_scan_s) {
          next_scan_s = LoopNowS() + 0.1;
          SendPending(uploader, NowS());
        }
      } catch (const std::exception& e) {
        spdlog::warn("upload: {}", e.what());
        if (!SleepUntil(LoopNowS() + 0.5)) break;
      }
    }
  }

  void HandleAcks(ChunkUploader& uploader) {
    for (auto& a : ack_reader.Take()) {
      if (dds::View(a->robot_id) != options.robot_id) continue;
      const std::string episode(dds::View(a->episode_id));
      const bool accepted =
          a->status == erz_fleet_CHUNK_ACCEPTED || a->status == erz_fleet_CHUNK_DUPLICATE;
      const double now_s = NowS();
      const std::optional<double> took_s = uploader.UploadSeconds(episode, a->seq, now_s);
      const double backoff_s = uploader.OnAck(episode, a->seq, accepted, now_s);
      if (accepted) {
        bool deleted = false;
        {
          std::lock_guard<std::mutex> lock(spool_mu);
          deleted = spool.Ack(episode, a->seq);
        }
        if (deleted) {
          Count(&AgentStats::chunks_acked);
          if (took_s) ObserveUpload(*took_s);
          spdlog::debug("chunk {}#{} acknowledged ({})", episode, a->seq, dds::ToString(a->status));
        }
      } else {
        Count(&AgentStats::chunks_rejected);
        spdlog::warn("chunk {}#{} rejected by ingest: '{}'; kept, retry in {:.1f} s", episode,
                     a->seq, dds::View(a->reason), backoff_s);
      }
    }
  }

  void SendPending(ChunkUploader& uploader, double now_s) {
    std::vector<SealedChunk> pending;
    {
      std::lock_guard<std::mutex> lock(spool_mu);
      pending = spool.Pending();
    }
    const bool ingest_listens = chunk_writer.MatchedReaders() > 0;
    for (const ChunkUploader::Due& due : uploader.DueNow(pending, ingest_listens, now_s)) {
      const SealedChunk& c = due.chunk;
      if (due.resend) {
        spdlog::info("chunk {}#{} not acknowledged within {:.0f} s: sending again", c.episode_id,
                     c.seq, options.ack_timeout_s);
      }
      std::string bytes;
      {
        std::lock_guard<std::mutex> lock(spool_mu);
        bytes = spool.ReadChunk(c);
      }
      dds::Owned<erz_fleet_EpisodeChunk> s;
      dds::Assign(s->robot_id, options.robot_id);
      dds::Assign(s->episode_id, c.episode_id);
      s->seq = c.seq;
      s->last = c.last;
      s->total_chunks = c.last ? c.seq + 1 : 0;  // known only on the last chunk
      dds::Assign(s->sha256, Sha256Hex(bytes));
      dds::Assign(s->payload, std::string_view(bytes));
      try {
        chunk_writer.Write(*s);
      } catch (const dds::DdsError& e) {
        spdlog::debug("chunk {}#{}: {} (writer busy, later)", c.episode_id, c.seq, e.what());
        break;
      }
      uploader.Sent(c, now_s);
      Count(&AgentStats::chunks_sent);
      spdlog::debug("chunk {}#{} sent ({} bytes{})", c.episode_id, c.seq, bytes.size(),
                    c.last ? ", last" : "");
    }
  }
};

Agent::Agent(AgentOptions options) {
  if (options.robot_id.empty()) throw std::invalid_argument("edge agent: --robot-id is required");
  if (options.sdk_url.empty()) throw std::invalid_argument("edge agent: --sdk-url is required");
  if (options.spool_dir.empty()) throw std::invalid_argument("edge agent: --spool is required");
  auto positive = [](double v, const char* name) {
    if (!(v > 0) || !std::isfinite(v)) {
      throw std::invalid_argument(std::string("edge agent: ") + name + " must be positive, got " +
                                  std::to_string(v));
    }
  };
  positive(options.state_hz, "--state-hz");
  positive(options.camera_hz, "--camera-hz");
  positive(options.frame_hz, "--frame-hz");
  positive(options.control_hz, "control rate");
  positive(options.deadman_s, "dead-man time");
  positive(options.session_end_s, "session end time");
  positive(options.ack_timeout_s, "ack timeout");
  positive(options.retry_backoff_s, "chunk retry backoff");
  if (!(options.sdk_startup_grace_s >= 0) || !std::isfinite(options.sdk_startup_grace_s)) {
    throw std::invalid_argument("edge agent: the SDK start-up grace must be >= 0");
  }
  if (options.max_chunks_in_flight <= 0) {
    throw std::invalid_argument("edge agent: max chunks in flight must be positive");
  }
  if (options.frame_width <= 0 || options.frame_height <= 0 || options.frame_width > 65535 ||
      options.frame_height > 65535) {
    throw std::invalid_argument("edge agent: --frame-size must be WxH with positive sides");
  }
  if (options.session_end_s < options.deadman_s) {
    throw std::invalid_argument(
        "edge agent: the session end time must not be below the dead-man time");
  }
  positive(options.mission_frame_hz, "--mission-frame-hz");
  positive(options.mission_status_hz, "mission status rate");
  positive(options.mission_max_age_s, "mission command age limit");
  try {
    GameRunner check(options.game);
  } catch (const std::invalid_argument& e) {
    throw std::invalid_argument(std::string("edge agent: game options: ") + e.what());
  }
  {
    // The runner checks its options; a mission that could never start is a bad flag now.
    mission::MissionWaypoint probe;
    probe.lat_deg = 0;
    probe.lon_deg = 0;
    try {
      mission::MissionRunner check("options-check", {probe}, options.mission, nullptr);
    } catch (const std::invalid_argument& e) {
      throw std::invalid_argument(std::string("edge agent: mission options: ") + e.what());
    }
  }
  if (!options.clock) throw std::invalid_argument("edge agent: the clock is null");
  options.model_sync.robot_id = options.robot_id;
  options.model_sync.clock = options.clock;
  if (options.model_sync.models_dir.empty()) {
    std::filesystem::path spool = std::filesystem::absolute(options.spool_dir).lexically_normal();
    if (spool.filename().empty()) spool = spool.parent_path();
    options.model_sync.models_dir = spool.parent_path() / "models";
  }
  impl_ = std::make_unique<Impl>(std::move(options));
}

Agent::~Agent() { Stop(); }

void Agent::Start() {
  std::lock_guard<std::mutex> lock(impl_->run_mu);
  if (impl_->started) throw std::logic_error("Agent::Start called twice");
  impl_->started = true;
  impl_->running = true;
  impl_->model_sync.Start();  // restores the active model before missions can start
  Impl* p = impl_.get();
  impl_->threads.emplace_back([p] { p->TelemetryLoop(); });
  impl_->threads.emplace_back([p] { p->CameraLoop(); });
  impl_->threads.emplace_back([p] { p->ControlLoop(); });
  impl_->threads.emplace_back([p] { p->UploadLoop(); });
}

void Agent::Stop() {
  {
    std::lock_guard<std::mutex> lock(impl_->run_mu);
    impl_->running = false;
  }
  impl_->run_cv.notify_all();
  for (std::thread& t : impl_->threads) {
    if (t.joinable()) t.join();
  }
  impl_->threads.clear();
  impl_->model_sync.Stop();
}

const ModelSync& Agent::model_sync() const { return impl_->model_sync; }

const dds::Participant& Agent::participant() const { return impl_->participant; }

AgentStats Agent::stats() const {
  std::lock_guard<std::mutex> lock(impl_->stats_mu);
  return impl_->stats;
}

}  // namespace erz::edge
