// Scripted gamers: simulated people playing the FrodoBots game on a rover through the Earth
// Rovers SDK API, so that simulated rides carry the command habits of the crowd-sourced data.
//
// A gamer plays missions: POST /start-mission, GET /checkpoints-list, drive to the next
// checkpoint, POST /checkpoint-reached when the SDK's GPS (/data) puts the rover within its claim
// radius (about 10 m; a 400 "not within" answer is retried later), POST /end-mission after the
// last one, and start again. It streams POST /control at 10 Hz; those commands are the only thing
// it outputs.
//
// Steering emulates a person watching the video: the gamer follows the shortest path on the
// world's path graph toward the next checkpoint with pure pursuit, and steers around obstacles it
// "sees" ahead. What it sees is the *perceived pose*: the simulator's true pose (Fleet::Truth)
// delayed by the gamer's reaction time and offset by a slowly varying error (about 0.5-1 m and a
// few degrees). This stands in for the simulated human's eyes and is used only inside the gamer;
// no truth leaves it except through the rover's own response to its commands.
//
// Skill varies per gamer (GamerSkill::Draw): reaction delay 0.2-0.8 s, steering gain and braking
// (overshoot), oscillating corrections (zig-zag), pauses (stopped, or idling with tiny commands
// below 0.05), inattentive spells that ignore obstacles (bumps), and the input device (analog,
// joystick steps, or keyboard -1/0/+1).
//
// Time is the fleet's simulated time throughout: a gamer decides every 0.1 simulated seconds
// whatever the realtime factor, so the SDK's dead-man timeout (3 s) sees the same command rate
// as in a real ride.
//
// Teleop over DDS (DdsTeleopLink, erz-sim --teleop dds): the gamer's POST /control goes out as a
// TeleopCommand sample instead, which the rover's edge agent relays to the SDK (and records);
// every other call still goes to the SDK over HTTP, as a FrodoBots player's game client does.
#pragma once

#include <Eigen/Core>
#include <atomic>
#include <cstdint>
#include <deque>
#include <memory>
#include <mutex>
#include <nlohmann/json.hpp>
#include <optional>
#include <random>
#include <string>
#include <thread>
#include <utility>
#include <vector>

#include "common/dds.h"
#include "common/http.h"
#include "common/se2.h"
#include "sim/path_graph.h"

namespace erz::sim {

class Fleet;
class SdkService;
class World;

// Transport to one rover's SDK API. Implementations are not thread-safe: one user at a time.
class RoverLink {
 public:
  virtual ~RoverLink() = default;
  // Sends one request (`target` = path plus query; `body` is sent as JSON for POST, ignored for
  // GET) and returns the answer, error statuses included. Throws std::runtime_error only when
  // the transport fails (HTTP: connection refused, timeout).
  virtual http::ClientResponse Call(const std::string& method, const std::string& target,
                                    const nlohmann::json& body = nullptr) = 0;
};

// Talks HTTP to an SDK server at http://<host>:<port>, with "Authorization: Bearer <api_key>"
// when a key is given.
class HttpRoverLink final : public RoverLink {
 public:
  explicit HttpRoverLink(uint16_t port, std::string api_key = {},
                         const std::string& host = "127.0.0.1");
  ~HttpRoverLink() override;
  http::ClientResponse Call(const std::string& method, const std::string& target,
                            const nlohmann::json& body = nullptr) override;

 private:
  std::unique_ptr<http::Client> client_;
};

// Calls SdkService::Handle in-process with a built http::Request (batch generation, tests): the
// same answers as over HTTP, without sockets. `sdk` must outlive the link.
class DirectRoverLink final : public RoverLink {
 public:
  explicit DirectRoverLink(SdkService& sdk, std::string api_key = {});
  http::ClientResponse Call(const std::string& method, const std::string& target,
                            const nlohmann::json& body = nullptr) override;

 private:
  SdkService& sdk_;
  std::string api_key_;
};

// Sends POST /control as a TeleopCommand sample on the teleop topic (QoS preset kTeleopCommand)
// for `robot_id`, and every other call through `sdk` (the rover's SDK: /data, missions,
// checkpoints). The answer to /control is the SDK's 200 {"message": "Command sent successfully"}
// as soon as the sample is written: the command reaches the rover only through its edge agent,
// with the agent's and the network's real latency.
//
// Sessions: the first command opens session "<session_prefix>-0"; each further successful POST
// /start-mission (status 200) after commands were sent in the current session's mission opens
// the next one ("-1", "-2", ...), so that the agent records one episode per mission (the idle
// commands before the first mission belong to it, those between missions to the one before). seq
// starts at 1 in each session and increases by one per command; sent_unix_s is the wall clock when
// the sample is written; lamp is the body's command.lamp (0/1 or boolean).
//
// A /control body without numeric command.linear and command.angular is answered 400 with a
// {"detail"} and nothing is written, as the SDK would answer. Call throws std::runtime_error
// when the DDS write fails (a transport failure, counted by the gamer). Not thread-safe.
class DdsTeleopLink final : public RoverLink {
 public:
  using TeleopWriter = dds::Writer<erz_fleet_TeleopCommand>;
  // `writer` (fleet-wide, shared by the links of one process; Cyclone writers are thread-safe)
  // must be non-null, `robot_id` and `session_prefix` non-empty, `sdk` non-null; throws
  // std::invalid_argument otherwise. Makes robot_id's DDS writer in `writer` (AddRobot). The
  // writer's Participant must outlive the link.
  DdsTeleopLink(std::shared_ptr<TeleopWriter> writer, std::string robot_id,
                std::string session_prefix, std::unique_ptr<RoverLink> sdk);
  http::ClientResponse Call(const std::string& method, const std::string& target,
                            const nlohmann::json& body = nullptr) override;

  const std::string& robot_id() const { return robot_id_; }
  // The session of the last command written ("" before the first), and its last seq.
  const std::string& session_id() const { return session_id_; }
  uint32_t seq() const { return seq_; }
  int64_t commands_written() const { return commands_written_; }

 private:
  std::shared_ptr<TeleopWriter> writer_;
  std::string robot_id_;
  std::string session_prefix_;
  std::unique_ptr<RoverLink> sdk_;
  int session_number_ = 0;
  bool session_used_ = false;        // a command went out in the current session
  bool mission_in_session_ = false;  // the current session has started a mission
  std::string session_id_;
  uint32_t seq_ = 0;
  int64_t commands_written_ = 0;
};

enum class InputDevice : uint8_t {
  kAnalog = 0,    // any value in [-1, 1]
  kJoystick = 1,  // steps of 0.125
  kKeyboard = 2,  // keys: linear in {-1, 0, speed}, angular in {-turn, 0, +turn}
};

// How one simulated person plays. Commands are normalized [-1, 1].
struct GamerSkill {
  double reaction_s = 0.4;              // perception delay, 0.2-0.8 s
  double perception_offset_m = 0.7;     // std of the slowly varying position error
  double perception_heading_deg = 3.0;  // std of the slowly varying heading error
  double perception_tau_s = 20.0;       // correlation time of those errors
  double cruise = 0.7;                  // linear command on a straight path
  double steer_gain = 1.0;              // > 1 over-steers (with the delay: overshoot)
  double lookahead_m = 3.0;             // pure-pursuit look-ahead
  double brake_distance_m = 4.0;        // slows down this close to a checkpoint (small = late)
  double zigzag_amp = 0.0;              // amplitude of oscillating steering corrections
  double zigzag_period_s = 2.5;
  double pause_per_s = 1.0 / 120;  // rate of pauses
  double pause_mean_s = 6.0;
  double idle_jitter = 0.0;              // > 0: pauses send tiny commands of this size (< 0.05)
  double inattentive_per_s = 1.0 / 300;  // rate of spells that ignore obstacles
  double inattentive_mean_s = 4.0;
  double claim_radius_m = 10.0;  // claims a checkpoint when GPS says it is this close
  InputDevice device = InputDevice::kAnalog;
  double key_speed = 1.0;  // keyboard: the linear value of the forward key
  double key_turn = 1.0;   // keyboard: the angular value of a turn key

  // A skill drawn deterministically from (seed, gamer_index).
  static GamerSkill Draw(uint64_t seed, int gamer_index);
  nlohmann::json ToJson() const;
};

// What a gamer is doing, for logs and /status-like reports.
enum class GamerState : uint8_t {
  kStarting = 0,    // no mission yet: starting one
  kDriving = 1,     // following the path to the next checkpoint
  kPaused = 2,      // stopped or idling on purpose
  kRecovering = 3,  // backing off after a bump or being stuck
  kFinishing = 4,   // all checkpoints done: ending the mission
};
const char* GamerStateName(GamerState s);

// One command as the gamer sent it to POST /control.
struct SentCommand {
  double t_s = 0;  // simulated time of sending
  double linear = 0, angular = 0;
};

// Counters and command statistics of one gamer.
struct GamerStats {
  int ticks = 0;
  int commands_sent = 0;
  int sdk_errors = 0;  // transport failures and unexpected statuses
  int missions_started = 0;
  int missions_completed = 0;
  int checkpoints_reached = 0;  // confirmed by the SDK
  int claims_rejected = 0;      // 400 "not within" answers
  int pauses = 0;
  int inattentive_spells = 0;
  int recoveries = 0;
  double sum_abs_linear = 0, sum_abs_angular = 0;
  double sum_sq_angular = 0;
  int angular_sign_changes = 0;  // zig-zag measure
  int extreme_angular = 0;       // commands with |angular| >= 0.99
  int tiny_commands = 0;         // both |linear|, |angular| below 0.05 (pauses)

  double MeanAbsLinear() const { return commands_sent ? sum_abs_linear / commands_sent : 0; }
  double MeanAbsAngular() const { return commands_sent ? sum_abs_angular / commands_sent : 0; }
  nlohmann::json ToJson() const;
};

// One scripted gamer on one rover. Not thread-safe (GamerPool serializes).
class Gamer {
 public:
  // Drives rover `rover_index` of `fleet` through `link` (which must reach that rover's SDK).
  // `fleet` must outlive the gamer.
  Gamer(Fleet& fleet, int rover_index, std::unique_ptr<RoverLink> link, GamerSkill skill,
        uint64_t seed);
  ~Gamer();
  Gamer(Gamer&&) noexcept;

  // One decision at simulated time now_s (call about every 0.1 simulated s): updates perception,
  // may talk to the mission endpoints, and sends one POST /control. Timers and rates (pauses,
  // inattention, zig-zag) advance by the simulated time since the previous Tick, so an uneven
  // rate changes how often the gamer decides, not how it behaves per second. Returns the
  // command sent, or nullopt when none went out (transport failure). SDK errors are counted,
  // never thrown.
  std::optional<SentCommand> Tick(double now_s);

  int rover_index() const { return rover_index_; }
  const GamerSkill& skill() const { return skill_; }
  const GamerStats& stats() const { return stats_; }
  GamerState state() const { return state_; }

 private:
  // The perceived pose and the simulated time it shows (now_s - reaction_s, or the oldest view).
  struct Perception {
    Pose2 pose;
    double t_s = 0;
  };
  Perception Perceive(double now_s, double dt_s);
  void ManageMission(double now_s);
  void Replan(const Pose2& perceived);
  std::pair<double, double> Steer(const Perception& seen, double now_s, double dt_s);
  std::pair<double, double> Quantize(double linear, double angular);
  // Whether the way ahead of `perceived` is blocked, with pedestrians where they were at seen_s
  // (the person reacts to the same delayed video for the rover and for the people in it).
  bool ObstacleAhead(const Pose2& perceived, double seen_s, double* turn_sign) const;
  std::optional<http::ClientResponse> Call(const std::string& method, const std::string& target,
                                           const nlohmann::json& body = nullptr);

  Fleet* fleet_;
  const World* world_;
  int rover_index_;
  std::unique_ptr<RoverLink> link_;
  GamerSkill skill_;
  std::mt19937_64 rng_;
  GamerStats stats_;
  GamerState state_ = GamerState::kStarting;

  // Perception (the simulated human's eyes).
  struct Seen {
    double t_s;
    Pose2 pose;
    bool in_collision;
    int collisions;
  };
  std::deque<Seen> seen_;
  Eigen::Vector2d offset_m_{0, 0};
  double heading_offset_rad_ = 0;
  double last_tick_s_ = -1;

  // Mission.
  struct Checkpoint {
    int sequence = 0;
    Eigen::Vector2d p_m;  // ENU of its latitude/longitude
    double lat_deg = 0, lon_deg = 0;
  };
  std::vector<Checkpoint> checkpoints_;
  int next_index_ = 0;         // into checkpoints_
  double next_mission_s_ = 0;  // earliest time to (re)start a mission
  double next_data_s_ = 0;     // next GET /data (about 1 Hz, as a person glances at the map)
  double next_claim_s_ = 0;
  double checkpoint_since_s_ = 0;         // when the current checkpoint became the target
  std::optional<Eigen::Vector2d> gps_m_;  // latest GPS fix from /data, ENU

  // Path following on the world's path graph.
  PathGraph graph_;
  std::vector<Eigen::Vector2d> path_;
  std::size_t path_progress_ = 0;
  double next_replan_s_ = 0;

  // Behaviours.
  double pause_until_s_ = -1;
  double inattentive_until_s_ = -1;
  double recover_until_s_ = -1;
  double recover_turn_ = 0;
  int seen_collisions_ = 0;
  double zigzag_phase_ = 0;
  Eigen::Vector2d progress_anchor_{0, 0};
  double progress_anchor_s_ = 0;
  double last_angular_sent_ = 0;
  double key_angular_ = 0;  // keyboard: the turn key held now (-1, 0, +1)
  double key_error_ = 0;    // keyboard: wanted minus sent turn so far (sigma-delta)
  int key_hold_ticks_ = 0;
};

struct GamerPoolOptions {
  // Per gamer: when non-empty, gamer g talks HTTP to 127.0.0.1:http_ports[g]; otherwise each
  // gamer uses a DirectRoverLink to sdks[g].
  std::vector<uint16_t> http_ports;
  std::string api_key;  // sent as a bearer token when set
  // Teleop over DDS: when set, gamer g's /control goes out on this writer as TeleopCommands for
  // robot "rover-g" (a DdsTeleopLink over its HTTP link; http_ports is then required), with
  // sessions "rover-g-<seed>-<run stamp>-<n>" (the run stamp, the pool's start in Unix seconds,
  // keeps session ids of successive runs apart). Its Participant must outlive the pool.
  std::shared_ptr<DdsTeleopLink::TeleopWriter> teleop_writer;
  // Serving mode: gamer decisions per *simulated* second. The thread paces itself on
  // Fleet::now_s, sleeping about 1 / (tick_hz * realtime_factor) wall seconds between rounds.
  double tick_hz = 10.0;
};

// The gamers of a simulator: gamer g drives rover g (g < count). Thread-safe.
class GamerPool {
 public:
  // `sdks[g]` is the SdkService of rover g (may be null for gamers on HTTP links); sdks.size()
  // and fleet.size() must be >= count. Skills are GamerSkill::Draw(seed, g).
  // Throws std::invalid_argument when count exceeds the rovers, a direct link has no SDK, or
  // teleop_writer is set without http_ports.
  GamerPool(Fleet& fleet, std::vector<SdkService*> sdks, int count, uint64_t seed,
            GamerPoolOptions options = {});
  ~GamerPool();  // Stop()

  // Serving mode: a thread ticks every gamer each 1 / tick_hz simulated seconds of the fleet's
  // clock (Fleet::now_s; nothing happens while that clock stands still). When a round takes
  // longer than that (slow HTTP, many gamers), the next one starts at once with the current
  // time, never in a burst to catch up. Start twice is a no-op.
  void Start();
  void Stop();
  // Batch mode: ticks every gamer once at simulated time now_s (do not mix with Start).
  void Tick(double now_s);

  int size() const { return static_cast<int>(gamers_.size()); }
  GamerStats Stats(int g) const;
  GamerSkill Skill(int g) const;
  // {"gamers": [{"rover", "state", "skill", "stats"}, ...]}
  nlohmann::json ToJson() const;

 private:
  void Run();
  Fleet& fleet_;
  GamerPoolOptions options_;
  mutable std::mutex mutex_;
  std::vector<Gamer> gamers_;
  std::atomic<bool> running_{false};
  std::thread thread_;
};

}  // namespace erz::sim
