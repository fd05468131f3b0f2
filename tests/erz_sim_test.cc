// Integration test of the erz-sim binary: starts build/bin/erz-sim on loopback with a random port
// base, talks to every SDK endpoint with the common HTTP client, checks the simulator-only API on
// its own port, and stops the process with SIGTERM expecting a clean exit.
#include <gtest/gtest.h>

#include <chrono>
#include <opencv2/imgcodecs.hpp>
#include <random>
#include <string>
#include <thread>
#include <vector>

#include "child_process.h"
#include "common/base64.h"
#include "common/http.h"
#include "test_ports.h"

namespace erz::it::erz_sim_test {
namespace {

using Json = erz::http::Json;
using Clock = std::chrono::steady_clock;
using erz::testing::ChildOptions;
using erz::testing::ChildProcess;
using namespace std::chrono_literals;

// build/bin/erz-sim with `args`.
std::vector<std::string> SimArgs(std::vector<std::string> args) {
  args.insert(args.begin(), std::string(ERZ_BIN_DIR) + "/erz-sim");
  return args;
}

// erz-sim's stdout on a pipe (its stderr shows in the test log).
ChildOptions SimOptions() {
  ChildOptions options;
  options.capture_stdout = true;
  return options;
}

TEST(ErzSim, ServesTheSdkApiAndStopsCleanly) {
  const std::string key = "integration-test-key-0123456789abcdef";
  ChildProcess sim(SimArgs({"serve", "--rovers", "2", "--http-port-base", "0",
                            "--seed", "3", "--front-size", "320x180", "--api-key", key,
                            "--realtime-factor", "2", "--log-level", "warn"}),
                   SimOptions());
  std::string out;
  ASSERT_TRUE(sim.WaitForLine("erz-sim ready", 30s, &out)) << out;
  // --http-port-base 0: the OS picked the ports, erz-sim printed them.
  const erz::testing::SimPorts ports = erz::testing::ParseSimPorts(out);
  ASSERT_EQ(ports.rovers.size(), 2u) << out;
  EXPECT_NE(ports.rovers[0], ports.rovers[1]);
  const int sim_port = ports.sim;

  erz::http::ClientOptions co;
  co.default_headers["Authorization"] = "Bearer " + key;
  erz::http::Client rover(ports.RoverUrl(0), co);
  erz::http::Client anonymous(ports.RoverUrl(0));
  EXPECT_EQ(anonymous.Get("/data").status, 401);
  EXPECT_EQ(rover.Get("/no-such-endpoint").status, 404);

  // /data
  auto data = rover.Get("/data");
  ASSERT_EQ(data.status, 200) << data.body;
  const Json d = data.JsonBody();
  for (const char* f : {"battery", "signal_level", "orientation", "lamp", "speed", "gps_signal",
                        "latitude", "longitude", "vibration", "timestamp"}) {
    EXPECT_TRUE(d.contains(f) && d[f].is_number()) << f;
  }
  for (const char* f : {"accels", "gyros", "mags", "rpms"}) {
    ASSERT_TRUE(d[f].is_array()) << f;
    ASSERT_FALSE(d[f].empty()) << f;
    EXPECT_TRUE(d[f][0].is_array()) << f;
  }

  // /control, then the rover moves (sim truth on the sim port only).
  erz::http::Client simapi("http://127.0.0.1:" + std::to_string(sim_port));
  const Json t0 = simapi.Get("/sim/truth?rover=0").JsonBody();
  for (int k = 0; k < 15; ++k) {
    auto c =
        rover.Post("/control", Json{{"command", {{"linear", 0.5}, {"angular", 0.0}, {"lamp", 0}}}});
    ASSERT_EQ(c.status, 200) << c.body;
    EXPECT_EQ(c.JsonBody()["message"], "Command sent successfully");
    std::this_thread::sleep_for(std::chrono::milliseconds(100));
  }
  EXPECT_EQ(rover.Post("/control", Json{{"command", {{"linear", "fast"}}}}).status, 400);
  const Json t1 = simapi.Get("/sim/truth?rover=0").JsonBody();
  for (const char* f : {"t_s", "x_m", "y_m", "theta_rad", "v_mps", "w_rps", "collisions"}) {
    EXPECT_TRUE(t1[f].is_number()) << f;
  }
  EXPECT_TRUE(t1["in_collision"].is_boolean());
  EXPECT_GT(t1["t_s"].get<double>(), t0["t_s"].get<double>() + 2.0) << "2x realtime for 1.5 s";
  EXPECT_GT(std::hypot(t1["x_m"].get<double>() - t0["x_m"].get<double>(),
                       t1["y_m"].get<double>() - t0["y_m"].get<double>()),
            0.1)
      << "rover 0 drove";
  EXPECT_EQ(rover.Get("/sim/truth?rover=0").status, 404) << "no truth on the SDK port";
  EXPECT_EQ(simapi.Get("/sim/truth?rover=9").status, 400);
  EXPECT_TRUE(simapi.Get("/sim/collisions?rover=1").JsonBody()["collisions"].is_array());
  const Json rovers = simapi.Get("/sim/rovers").JsonBody();
  ASSERT_EQ(rovers["rovers"].size(), 2u);
  EXPECT_EQ(rovers["rovers"][1]["port"], ports.rovers[1]);
  EXPECT_EQ(simapi.Get("/sim/map.png").headers["content-type"], "image/png");
  EXPECT_TRUE(simapi.Get("/sim/map.json").JsonBody().is_object());

  // Frames.
  const Json front = rover.Get("/v2/front").JsonBody();
  ASSERT_TRUE(front["front_frame"].is_string());
  EXPECT_TRUE(front["timestamp"].is_number());
  const std::string jpeg = erz::Base64Decode(front["front_frame"].get<std::string>());
  const cv::Mat img = cv::imdecode(std::vector<uchar>(jpeg.begin(), jpeg.end()), cv::IMREAD_COLOR);
  ASSERT_FALSE(img.empty());
  EXPECT_EQ(img.cols, 320);
  EXPECT_EQ(img.rows, 180);
  const Json rear = rover.Get("/v2/rear").JsonBody();
  EXPECT_TRUE(rear["rear_frame"].is_string());
  EXPECT_TRUE(rear["timestamp"].is_number());
  const Json shot = rover.Get("/v2/screenshot").JsonBody();
  for (const char* f : {"front_frame", "rear_frame"}) EXPECT_TRUE(shot[f].is_string()) << f;
  for (const char* f : {"front_timestamp", "rear_timestamp", "timestamp"}) {
    EXPECT_TRUE(shot[f].is_number()) << f;
  }

  // /status and missions.
  const Json status = rover.Get("/status").JsonBody();
  for (const char* f : {"browser_ready", "mission_started", "rtm", "video", "telemetry_age_s"}) {
    EXPECT_TRUE(status.contains(f)) << f;
  }
  EXPECT_TRUE(status["video"]["front"]["latest_frame_age_s"].is_number());
  const Json& rtm = status["rtm"];
  for (const char* f : {"dispatched", "delivered", "failed"}) {
    EXPECT_TRUE(rtm[f].is_number_integer()) << f;
  }
  EXPECT_GE(rtm["dispatched"].get<int>(), 15);
  EXPECT_TRUE(rtm["last_error"].is_null() || rtm["last_error"].is_string());
  EXPECT_TRUE(rtm["last_delivered_at"].is_number()) << "commands were delivered";
  auto started = rover.Post("/start-mission", Json::object());
  ASSERT_EQ(started.status, 200) << started.body;
  const Json list = rover.Get("/checkpoints-list").JsonBody();
  ASSERT_GE(list["checkpoints_list"].size(), 4u);
  EXPECT_TRUE(list["latest_scanned_checkpoint"].is_number());
  for (const auto& c : list["checkpoints_list"]) {
    EXPECT_TRUE(c["id"].is_number_integer()) << c;
    EXPECT_TRUE(c["sequence"].is_number_integer()) << c;
    EXPECT_TRUE(c["latitude"].is_string()) << c;
    EXPECT_TRUE(c["longitude"].is_string()) << c;
  }
  // The first checkpoint is at least 25 m along the path from the rover: too far to claim.
  const auto claim = rover.Post("/checkpoint-reached", Json::object());
  ASSERT_EQ(claim.status, 400) << claim.body;
  const Json detail = claim.JsonBody()["detail"];
  ASSERT_TRUE(detail.is_object()) << claim.body;
  EXPECT_TRUE(detail["error"].is_string());
  const Json& distance = detail["proximate_distance_to_checkpoint"];
  if (distance.is_string()) {
    EXPECT_EQ(distance, "Unknown") << "only during a GPS dropout";
  } else {
    ASSERT_TRUE(distance.is_number()) << claim.body;
    EXPECT_GT(distance.get<double>(), 15.0);
  }
  EXPECT_EQ(rover.Post("/end-mission", Json::object()).status, 200);

  EXPECT_EQ(sim.Terminate(10s), 0) << "clean exit on SIGTERM";
}

TEST(ErzSim, DeadManStopsARoverThatHearsNothing) {
  // 4x realtime: the 3 s watchdog and the command latency pass in about 1.6 s of wall time.
  ChildProcess sim(
      SimArgs({"serve", "--rovers", "1", "--http-port-base", "0", "--seed", "3",
               "--front-size", "160x90", "--realtime-factor", "4", "--log-level", "warn"}),
      SimOptions());
  std::string out;
  ASSERT_TRUE(sim.WaitForLine("erz-sim ready", 30s, &out)) << out;
  const erz::testing::SimPorts ports = erz::testing::ParseSimPorts(out);
  erz::http::Client rover(ports.RoverUrl(0));
  erz::http::Client simapi(ports.SimUrl());
  auto truth = [&] { return simapi.Get("/sim/truth?rover=0").JsonBody(); };
  // Polls the truth until simulated time t_s; returns the highest speed seen on the way.
  auto speed_until = [&](double t_s, Json* last) {
    double max_v = 0;
    const auto deadline = Clock::now() + std::chrono::seconds(10);
    do {
      *last = truth();
      max_v = std::max(max_v, std::abs(last->at("v_mps").get<double>()));
      std::this_thread::sleep_for(std::chrono::milliseconds(20));
    } while (last->at("t_s").get<double>() < t_s && Clock::now() < deadline);
    return max_v;
  };

  const double t0 = truth()["t_s"];
  ASSERT_EQ(
      rover.Post("/control", Json{{"command", {{"linear", 0.5}, {"angular", 0.0}, {"lamp", 0}}}})
          .status,
      200);
  // One command keeps the rover going: after the latency (at most 1.3 s) it drives, and it
  // still drives just before the watchdog fires at 3 s.
  Json last;
  EXPECT_GT(speed_until(t0 + 2.8, &last), 0.2) << "the command was applied";
  EXPECT_GT(std::abs(last["v_mps"].get<double>()), 0.2) << "still driving at 2.8 s";
  // The watchdog's stop travels the same delayed link (at most 1.3 s), then the motors spin
  // down (well under 1 s); 1.2 s more of margin.
  speed_until(t0 + 3.0 + 1.3 + 1.0 + 1.2, &last);
  EXPECT_GE(last["t_s"].get<double>(), t0 + 6.5);
  EXPECT_NEAR(last["v_mps"].get<double>(), 0.0, 0.01) << "stopped by the dead-man watchdog";
  EXPECT_NEAR(last["w_rps"].get<double>(), 0.0, 0.01);
  EXPECT_EQ(sim.Terminate(10s), 0);
}

TEST(ErzSim, RejectsBadFlags) {
  ChildProcess zero(SimArgs({"--rovers", "0", "--http-port-base", "23456"}), SimOptions());
  EXPECT_EQ(zero.WaitExit(10s), 1) << "--rovers 0 is refused";
  ChildProcess size(SimArgs({"--front-size", "wide", "--http-port-base", "23456"}), SimOptions());
  EXPECT_EQ(size.WaitExit(10s), 1) << "a bad --front-size is refused";
}

}  // namespace
}  // namespace erz::it::erz_sim_test
