// Test doubles shared by the edge agent's unit tests: a fake Earth Rovers SDK (an http::Server
// on 127.0.0.1:0 with settable /data, a JPEG /v2/front, injectable failures, a record of its
// POST /control calls, timed by a settable clock, and a checkpoint game of settable checkpoints
// judged by its own GPS with the SDK's 15 m rule), the fleet's side of DDS on its own discovery
// Tag, Advance (a ManualClock moved on, and the agent caught up with it) and LogCapture (the log
// as a test reads it). Waits are for conditions, with a deadline (wait_until.h).
#pragma once

#include <gtest/gtest.h>
#include <spdlog/sinks/ringbuffer_sink.h>
#include <spdlog/spdlog.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <filesystem>
#include <functional>
#include <mutex>
#include <opencv2/imgcodecs.hpp>
#include <optional>
#include <random>
#include <string>
#include <string_view>
#include <thread>
#include <utility>
#include <vector>

#include "common/base64.h"
#include "common/clock.h"
#include "common/dds.h"
#include "common/geodesy.h"
#include "common/http.h"
#include "edge/agent.h"
#include "wait_until.h"

namespace erz::edge::test_support {

using namespace std::chrono_literals;
using Json = nlohmann::json;
namespace fs = std::filesystem;

inline double UnixNow() {
  return std::chrono::duration<double>(std::chrono::system_clock::now().time_since_epoch()).count();
}

// Moves `clock` (the agent's) on by `seconds` (at least a control period) and waits until the
// agent has acted on the new time: its control thread ran a period at it (what that period sent
// to the SDK is recorded by then) and, with `sensors`, its telemetry thread answered /data
// again, so that what a mission sees of the SDK is as fresh as it would be in real time.
// Returns false when that did not happen within 5 s.
inline bool Advance(ManualClock& clock, const Agent& agent, double seconds, bool sensors = false) {
  clock.Advance(seconds);
  const double now_s = clock.SteadyS();
  return WaitUntil(
      [&] {
        const AgentStats st = agent.stats();
        return st.last_control_s >= now_s && (!sensors || st.last_data_s >= now_s);
      },
      std::chrono::milliseconds(5000));
}
// The agent's control loop runs (its first period is at once).
inline bool ControlLoopRuns(const Agent& agent) {
  return WaitUntil([&] { return agent.stats().control_ticks > 0; },
                   std::chrono::milliseconds(5000));
}

// Replaces the default logger (at debug level) with one that keeps the last messages in memory,
// for the lifetime of the object.
class LogCapture {
 public:
  LogCapture()
      : sink_(std::make_shared<spdlog::sinks::ringbuffer_sink_mt>(4096)),
        previous_(spdlog::default_logger()) {
    auto logger = std::make_shared<spdlog::logger>("edge-test", sink_);
    logger->set_level(spdlog::level::debug);
    spdlog::set_default_logger(logger);
  }
  ~LogCapture() { spdlog::set_default_logger(previous_); }
  LogCapture(const LogCapture&) = delete;
  LogCapture& operator=(const LogCapture&) = delete;

  // How many kept messages at `level` contain `text`.
  int Count(spdlog::level::level_enum level, std::string_view text) const {
    int n = 0;
    for (const auto& m : sink_->last_raw()) {
      n += m.level == level && std::string_view(m.payload.data(), m.payload.size()).find(text) !=
                                   std::string_view::npos;
    }
    return n;
  }
  bool Has(spdlog::level::level_enum level, std::string_view text) const {
    return Count(level, text) > 0;
  }

 private:
  std::shared_ptr<spdlog::sinks::ringbuffer_sink_mt> sink_;
  std::shared_ptr<spdlog::logger> previous_;
};

struct ControlCall {
  double t_unix_s;
  double linear;
  double angular;
};

// A fake Earth Rovers SDK: /data with settable fields, /v2/front with a 640x360 JPEG, and
// POST /control recorded. Its timestamps (of /data, of each frame, of each recorded control)
// come from UseClock's clock (the real one by default): a test that gives the agent a
// ManualClock gives it to the SDK too, as the real SDK shares the robot's clock. Frame
// timestamps always increase (a live camera), even while a ManualClock stands still.
class FakeSdk {
 public:
  FakeSdk() : loop_(2), server_(loop_, http::ServerOptions{}) {
    cv::Mat img(360, 640, CV_8UC3, cv::Scalar(40, 160, 90));
    std::vector<uchar> jpeg;
    cv::imencode(".jpg", img, jpeg);
    frame_b64_ =
        Base64Encode(std::string_view(reinterpret_cast<const char*>(jpeg.data()), jpeg.size()));
    data_ = {{"battery", 87},
             {"signal_level", 4},
             {"orientation", 90.0},
             {"lamp", 0},
             {"speed", 0.4},
             {"gps_signal", 80},
             {"latitude", 37.77},
             {"longitude", -122.41},
             {"vibration", 0.01},
             {"timestamp", UnixNow()},
             {"accels", Json::array()},
             {"rpms", Json::array()}};
    server_.Route("GET", "/data", [this](const http::Request&) {
      std::lock_guard<std::mutex> lock(mu_);
      if (data_status_ != 200) return http::Response::Error(data_status_, "fake SDK failure");
      data_["timestamp"] = clock_->UnixS();
      if (gps_wobble_) {
        // A live receiver's fix moves a little between updates (noise); a stale one does not.
        wobble_ = !wobble_;
        data_["latitude"] = gps_lat_ + (wobble_ ? 1e-7 : 0.0);
      }
      return http::Response::MakeJson(data_);
    });
    server_.Route("GET", "/v2/front", [this](const http::Request&) {
      std::lock_guard<std::mutex> lock(mu_);
      if (front_status_ != 200) return http::Response::Error(front_status_, "fake camera failure");
      last_frame_unix_s_ = std::max(clock_->UnixS(), last_frame_unix_s_ + 1e-6);
      return http::Response::MakeJson(
          {{"front_frame", frame_b64_}, {"timestamp", last_frame_unix_s_}});
    });
    server_.Route("POST", "/control", [this](const http::Request& r) {
      const Json j = r.JsonBody();
      std::lock_guard<std::mutex> lock(mu_);
      controls_.push_back({clock_->UnixS(), j.at("command").at("linear").get<double>(),
                           j.at("command").at("angular").get<double>()});
      return http::Response::MakeJson({{"message", "Command sent successfully"}});
    });
    // The game endpoints, in the SDK's shapes (as erz-sim's sdk.cc answers them).
    server_.Route("POST", "/start-mission", [this](const http::Request&) {
      std::lock_guard<std::mutex> lock(mu_);
      game_calls_.push_back("/start-mission");
      if (checkpoints_.empty()) return http::Response::Error(500, "no checkpoints near the rover");
      if (!mission_active_) scanned_ = 0;
      mission_active_ = true;
      return http::Response::MakeJson({{"message", "Mission started successfully"}});
    });
    server_.Route("GET", "/checkpoints-list", [this](const http::Request&) {
      std::lock_guard<std::mutex> lock(mu_);
      game_calls_.push_back("/checkpoints-list");
      if (!mission_active_) {
        return http::Response::Error(400, "Call /start-mission endpoint to start a mission");
      }
      Json list = Json::array();
      for (std::size_t i = 0; i < checkpoints_.size(); ++i) {
        list.push_back({{"id", 100 + i},
                        {"sequence", i + 1},
                        {"latitude", std::to_string(checkpoints_[i].first)},
                        {"longitude", std::to_string(checkpoints_[i].second)}});
      }
      return http::Response::MakeJson(
          {{"checkpoints_list", list}, {"latest_scanned_checkpoint", scanned_}});
    });
    server_.Route("POST", "/checkpoint-reached", [this](const http::Request&) {
      std::lock_guard<std::mutex> lock(mu_);
      game_calls_.push_back("/checkpoint-reached");
      if (!mission_active_) {
        return http::Response::Error(400, "Call /start-mission endpoint to start a mission");
      }
      const auto& [lat, lon] = checkpoints_.at(static_cast<std::size_t>(scanned_));
      const double d =
          geo::GeodesicDistanceM({gps_lat_, data_["longitude"].get<double>(), 0}, {lat, lon, 0});
      if (d > 15) {
        return http::Response::MakeJson(
            {{"detail",
              {{"error", "Bot is not within 15 meters from the checkpoint"},
               {"proximate_distance_to_checkpoint", d}}}},
            400);
      }
      ++scanned_;
      const bool completed = scanned_ == static_cast<int>(checkpoints_.size());
      if (completed) mission_active_ = false;
      return http::Response::MakeJson({{"message", "Checkpoint reached successfully"},
                                       {"next_checkpoint_sequence", scanned_ + 1},
                                       {"mission_completed", completed}});
    });
    server_.Route("POST", "/end-mission", [this](const http::Request&) {
      std::lock_guard<std::mutex> lock(mu_);
      game_calls_.push_back("/end-mission");
      mission_active_ = false;
      return http::Response::MakeJson({{"message", "Mission ended successfully"}});
    });
    server_.Start();
  }
  std::string url() const { return "http://127.0.0.1:" + std::to_string(server_.port()); }
  void UseClock(std::shared_ptr<const Clock> clock) {
    std::lock_guard<std::mutex> lock(mu_);
    clock_ = std::move(clock);
  }
  std::vector<ControlCall> controls() {
    std::lock_guard<std::mutex> lock(mu_);
    return controls_;
  }
  void Set(const std::string& key, Json value) {
    std::lock_guard<std::mutex> lock(mu_);
    data_[key] = std::move(value);
  }
  // GPS fix at (lat, lon) that changes slightly on every /data (a live receiver) or not at all.
  void SetGps(double lat, double lon, bool wobble) {
    std::lock_guard<std::mutex> lock(mu_);
    gps_lat_ = lat;
    data_["latitude"] = lat;
    data_["longitude"] = lon;
    gps_wobble_ = wobble;
  }
  void SetDataStatus(int status) {
    std::lock_guard<std::mutex> lock(mu_);
    data_status_ = status;
  }
  void SetFrontStatus(int status) {
    std::lock_guard<std::mutex> lock(mu_);
    front_status_ = status;
  }
  // The checkpoints /start-mission lays (lat, lon); none: it answers 500.
  void SetCheckpoints(std::vector<std::pair<double, double>> checkpoints) {
    std::lock_guard<std::mutex> lock(mu_);
    checkpoints_ = std::move(checkpoints);
  }
  // The game endpoints called so far, in order.
  std::vector<std::string> game_calls() {
    std::lock_guard<std::mutex> lock(mu_);
    return game_calls_;
  }
  bool mission_active() {
    std::lock_guard<std::mutex> lock(mu_);
    return mission_active_;
  }
  // The latest POST /control, or nullopt before any.
  std::optional<ControlCall> last_control() {
    std::lock_guard<std::mutex> lock(mu_);
    if (controls_.empty()) return std::nullopt;
    return controls_.back();
  }

 private:
  http::EventLoop loop_;
  http::Server server_;
  std::string frame_b64_;
  std::mutex mu_;
  Json data_;
  std::vector<ControlCall> controls_;
  double gps_lat_ = 37.77;
  bool gps_wobble_ = false, wobble_ = false;
  int data_status_ = 200, front_status_ = 200;
  std::shared_ptr<const Clock> clock_ = MakeRealClock();
  double last_frame_unix_s_ = 0;
  std::vector<std::pair<double, double>> checkpoints_;
  bool mission_active_ = false;
  int scanned_ = 0;
  std::vector<std::string> game_calls_;
};

inline std::string UniqueTag() {
  static std::atomic<int> n{0};
  return "edge-ut-" + std::to_string(::getpid()) + "-" + std::to_string(n++) + "-" +
         std::to_string(std::random_device{}() % 100000);
}

// The fleet side of DDS in this process: a participant that owns the domain (own Tag), and the
// readers and writers a test needs. Commands are sent at UseClock's time (real by default).
struct FleetSide {
  FleetSide()
      : participant(dds::ParticipantOptions{
            0, dds::CycloneUri(fs::path(ERZ_SOURCE_DIR) / "deploy/dds/loopback.xml", UniqueTag())}),
        teleop(participant),
        chunks(participant),
        acks(participant),
        states(participant),
        missions(participant),
        statuses(participant) {
    // Fleet-wide writers, as a service's; the agents under test are robot kRobot.
    teleop.AddRobot(kRobot);
    acks.AddRobot(kRobot);
    missions.AddRobot(kRobot);
  }
  static constexpr const char* kRobot = "rover-7";

  void Teleop(const std::string& robot, const std::string& session, uint32_t seq, double linear,
              double angular) {
    dds::Owned<erz_fleet_TeleopCommand> c;
    dds::Assign(c->robot_id, robot);
    dds::Assign(c->session_id, session);
    c->seq = seq;
    c->sent_unix_s = clock->UnixS();
    c->linear = linear;
    c->angular = angular;
    teleop.Write(*c);
  }
  void Ack(const std::string& robot, const std::string& episode, uint32_t seq,
           erz_fleet_ChunkStatus status) {
    dds::Owned<erz_fleet_ChunkAck> a;
    dds::Assign(a->robot_id, robot);
    dds::Assign(a->episode_id, episode);
    a->seq = seq;
    a->status = status;
    dds::Assign(a->reason, status == erz_fleet_CHUNK_REJECTED ? "test says no" : "");
    acks.Write(*a);
  }
  // Waits for the next chunk sample, up to `timeout`.
  std::optional<dds::Sample<erz_fleet_EpisodeChunk>> NextChunk(std::chrono::milliseconds timeout) {
    const auto deadline = std::chrono::steady_clock::now() + timeout;
    while (std::chrono::steady_clock::now() < deadline) {
      auto got = chunks.Take(1);
      if (!got.empty()) return std::move(got.front());
      chunks.WaitForData(20ms);
    }
    return std::nullopt;
  }

  // A MissionCommand; `waypoints` only for START. Returns its sent_unix_s.
  double Mission(const std::string& robot, const std::string& id, erz_fleet_MissionOp op,
                 const std::vector<std::pair<double, double>>& waypoints = {},
                 std::optional<double> sent_unix_s = std::nullopt) {
    dds::Owned<erz_fleet_MissionCommand> c;
    dds::Assign(c->robot_id, robot);
    dds::Assign(c->mission_id, id);
    c->op = op;
    c->sent_unix_s = sent_unix_s.value_or(clock->UnixS());
    std::vector<erz_fleet_Waypoint> wps;
    for (const auto& [lat, lon] : waypoints) {
      erz_fleet_Waypoint w{};
      w.lat_deg = lat;
      w.lon_deg = lon;
      w.radius_m = 1;  // the agent's subgoal_switch_m (larger) decides
      wps.push_back(w);
    }
    dds::Assign(c->waypoints, wps);
    missions.Write(*c);
    return c->sent_unix_s;
  }

  struct Status {
    std::string mission_id;
    erz_fleet_MissionState state;
    std::string message, policy;
    uint32_t holds;
  };
  // Waits until a MissionStatus of `mission_id` satisfies `pred`; keeps every status seen.
  std::optional<Status> WaitStatus(const std::string& mission_id,
                                   const std::function<bool(const Status&)>& pred,
                                   std::chrono::milliseconds timeout) {
    const auto deadline = std::chrono::steady_clock::now() + timeout;
    while (true) {
      for (auto& s : statuses.Take()) {
        Status st{std::string(dds::View(s->mission_id)), s->state,
                  std::string(dds::View(s->message)), std::string(dds::View(s->policy)), s->holds};
        seen_statuses.push_back(st);
        if (st.mission_id == mission_id && pred(st)) return st;
      }
      if (std::chrono::steady_clock::now() >= deadline) return std::nullopt;
      statuses.WaitForData(20ms);
    }
  }
  std::optional<Status> WaitState(const std::string& mission_id, erz_fleet_MissionState state,
                                  std::chrono::milliseconds timeout) {
    return WaitStatus(
        mission_id, [state](const Status& s) { return s.state == state; }, timeout);
  }
  // Waits for a RobotState that satisfies `pred`.
  bool WaitRobotState(const std::function<bool(const erz_fleet_RobotState&)>& pred,
                      std::chrono::milliseconds timeout) {
    const auto deadline = std::chrono::steady_clock::now() + timeout;
    while (std::chrono::steady_clock::now() < deadline) {
      for (auto& s : states.Take()) {
        if (pred(*s)) return true;
      }
      states.WaitForData(20ms);
    }
    return false;
  }

  void UseClock(std::shared_ptr<const Clock> c) { clock = std::move(c); }

  std::shared_ptr<const Clock> clock = MakeRealClock();
  dds::Participant participant;
  dds::Writer<erz_fleet_TeleopCommand> teleop;
  dds::Reader<erz_fleet_EpisodeChunk> chunks;
  dds::Writer<erz_fleet_ChunkAck> acks;
  dds::Reader<erz_fleet_RobotState> states;
  dds::Writer<erz_fleet_MissionCommand> missions;
  dds::Reader<erz_fleet_MissionStatus> statuses;
  std::vector<Status> seen_statuses;
};

}  // namespace erz::edge::test_support
