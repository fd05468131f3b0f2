// Tests of the simulated Earth Rovers SDK API through SdkService::Handle: field names and JSON
// types, /control validation and clipping, 404/401, and the missions' 15 m checkpoint rule.
#include "sim/sdk.h"

#include <gtest/gtest.h>

#include "common/geodesy.h"
#include "sim/fleet.h"

namespace erz::sim {
namespace {

using http::Json;

const World& TestWorld() {
  static const World world = [] {
    WorldOptions o;
    o.size_m = 240;
    o.buildings = 4;
    o.trees = 20;
    o.poles = 5;
    o.benches = 5;
    o.pedestrians = 0;
    return World::Generate(21, o);
  }();
  return world;
}

FleetOptions SmallFleet() {
  FleetOptions o;
  o.rovers = 2;
  o.seed = 5;
  o.epoch_unix_s = 1.7e9;
  o.front.width_px = 160;
  o.front.height_px = 90;
  o.rear.width_px = 120;
  o.rear.height_px = 80;
  return o;
}

http::Request Req(const std::string& method, const std::string& path, std::string body = {}) {
  http::Request r;
  r.method = method;
  r.target = path;
  r.path = path;
  r.body = std::move(body);
  return r;
}

Json Body(const http::Response& r) { return Json::parse(r.body); }

TEST(Sdk, DataHasEveryFieldWithSdkTypes) {
  Fleet fleet(TestWorld(), SmallFleet());
  SdkService sdk(fleet, 0, {});
  fleet.Step(1.0);
  const auto r = sdk.Handle(Req("GET", "/data"));
  ASSERT_EQ(r.status, 200);
  EXPECT_EQ(r.content_type, "application/json");
  const Json j = Body(r);
  for (const char* f : {"battery", "signal_level", "orientation", "lamp", "speed", "gps_signal",
                        "latitude", "longitude", "vibration", "timestamp"}) {
    ASSERT_TRUE(j.contains(f)) << f;
    EXPECT_TRUE(j[f].is_number()) << f << " is " << j[f].type_name();
  }
  EXPECT_GE(j["orientation"].get<double>(), 0.0);
  EXPECT_LT(j["orientation"].get<double>(), 360.0);
  EXPECT_NEAR(j["timestamp"].get<double>(), fleet.UnixTime(), 0.05);
  const std::pair<const char*, std::size_t> arrays[] = {
      {"accels", 4}, {"gyros", 4}, {"mags", 4}, {"rpms", 5}};
  for (const auto& [f, width] : arrays) {
    ASSERT_TRUE(j.contains(f)) << f;
    ASSERT_TRUE(j[f].is_array()) << f;
    ASSERT_FALSE(j[f].empty()) << f;
    for (const auto& row : j[f]) {
      ASSERT_TRUE(row.is_array()) << f;
      ASSERT_EQ(row.size(), width) << f;
      for (const auto& v : row) EXPECT_TRUE(v.is_number()) << f;
    }
    EXPECT_NEAR(j[f].back().back().get<double>(), fleet.UnixTime(), 1.5) << f << " t is unix s";
  }
}

TEST(Sdk, ControlAcceptsSdkBodyAndMovesAfterLatency) {
  Fleet fleet(TestWorld(), SmallFleet());
  SdkService sdk(fleet, 0, {});
  const auto r =
      sdk.Handle(Req("POST", "/control", R"({"command":{"linear":0.6,"angular":0,"lamp":1}})"));
  ASSERT_EQ(r.status, 200);
  EXPECT_EQ(Body(r), Json({{"message", "Command sent successfully"}}));
  const Pose2 start = fleet.Truth(0).pose;
  fleet.Step(2.5);
  const Pose2 now = fleet.Truth(0).pose;
  EXPECT_GT(std::hypot(now.x_m - start.x_m, now.y_m - start.y_m), 0.2);
  EXPECT_EQ(Body(sdk.Handle(Req("GET", "/data")))["lamp"], 1);
}

TEST(Sdk, MalformedControlIsRejectedAndRoverDoesNotMove) {
  Fleet fleet(TestWorld(), SmallFleet());
  SdkService sdk(fleet, 0, {});
  const char* bodies[] = {
      "not json",
      "",
      "[]",
      "{}",
      R"({"command":null})",
      R"({"command":"forward"})",
      R"({"command":[0.5,0]})",
      R"({"command":{"linear":0.5}})",
      R"({"command":{"angular":0.5}})",
      R"({"command":{"linear":"0.5","angular":0}})",
      R"({"command":{"linear":null,"angular":0}})",
      R"({"command":{"linear":[1],"angular":0}})",
      R"({"command":{"linear":true,"angular":0}})",
      R"({"command":{"linear":0.5,"angular":{}}})",
      R"({"command":{"linear":0.5,"angular":0,"lamp":"on"}})",
  };
  const Pose2 start = fleet.Truth(0).pose;
  for (const char* b : bodies) {
    const auto r = sdk.Handle(Req("POST", "/control", b));
    EXPECT_GE(r.status, 400) << b;
    EXPECT_LT(r.status, 500) << b;
    const Json j = Body(r);
    ASSERT_TRUE(j.contains("detail")) << b;
    EXPECT_FALSE(j["detail"].get<std::string>().empty()) << b;
  }
  EXPECT_NE(Body(sdk.Handle(
                Req("POST", "/control", R"({"command":{"linear":"0.5","angular":0}})")))["detail"]
                .get<std::string>()
                .find("linear"),
            std::string::npos)
      << "the message names the field";
  fleet.Step(3.0);
  const Pose2 now = fleet.Truth(0).pose;
  EXPECT_EQ(now.x_m, start.x_m);
  EXPECT_EQ(now.y_m, start.y_m);
  EXPECT_EQ(now.theta_rad, start.theta_rad);
}

TEST(Sdk, OutOfRangeCommandsAreClipped) {
  Fleet fleet(TestWorld(), SmallFleet());
  SdkService sdk(fleet, 1, {});
  ASSERT_EQ(sdk.Handle(Req("POST", "/control", R"({"command":{"linear":5,"angular":-7}})")).status,
            200);
  const RoverParams p = fleet.WithRover(1, [](Rover& r) { return r.params(); });
  double max_v = 0, min_w = 0;
  for (int k = 0; k < 20; ++k) {
    fleet.Step(0.1);
    const TruthSample t = fleet.Truth(1);
    if (t.in_collision) break;
    max_v = std::max(max_v, t.v_mps);
    min_w = std::min(min_w, t.w_rps);
  }
  EXPECT_LE(max_v, p.max_linear_mps + 1e-9);
  EXPECT_GE(min_w, -p.max_angular_rps - 1e-9);
  EXPECT_GT(max_v, 0.3);
  EXPECT_LT(min_w, -0.5);
}

TEST(Sdk, UnknownPathIs404AndWrongMethod405) {
  Fleet fleet(TestWorld(), SmallFleet());
  SdkService sdk(fleet, 0, {});
  EXPECT_EQ(sdk.Handle(Req("GET", "/nope")).status, 404);
  EXPECT_TRUE(Body(sdk.Handle(Req("GET", "/nope"))).contains("detail"));
  EXPECT_EQ(sdk.Handle(Req("GET", "/control")).status, 405);
  EXPECT_EQ(sdk.Handle(Req("POST", "/data")).status, 405);
}

TEST(Sdk, ApiKeyIsRequiredWhenSet) {
  Fleet fleet(TestWorld(), SmallFleet());
  const std::string key = "0123456789abcdef0123456789abcdef";
  SdkService sdk(fleet, 0, {.api_key = key});
  auto r = sdk.Handle(Req("GET", "/data"));
  EXPECT_EQ(r.status, 401);
  EXPECT_TRUE(Body(r).contains("detail"));
  auto req = Req("GET", "/data");
  req.headers["authorization"] = "Bearer wrong";
  EXPECT_EQ(sdk.Handle(req).status, 401);
  req.headers["authorization"] = "Bearer " + key;
  EXPECT_EQ(sdk.Handle(req).status, 200);
  // Only the Authorization header carries the key: the SDK knows no other.
  auto other_header = Req("GET", "/data");
  other_header.headers["x-api-key"] = key;
  EXPECT_EQ(sdk.Handle(other_header).status, 401);
  auto bare_key = Req("GET", "/data");
  bare_key.headers["authorization"] = key;
  EXPECT_EQ(sdk.Handle(bare_key).status, 401);
  auto control = Req("POST", "/control", R"({"command":{"linear":1,"angular":0}})");
  EXPECT_EQ(sdk.Handle(control).status, 401);
  const Pose2 start = fleet.Truth(0).pose;
  fleet.Step(2.5);
  EXPECT_EQ(fleet.Truth(0).pose.x_m, start.x_m) << "an unauthorized command does not drive";
  EXPECT_EQ(sdk.Handle(Req("GET", "/nope")).status, 401);
}

TEST(Sdk, FramesAndScreenshotAreBase64Jpeg) {
  Fleet fleet(TestWorld(), SmallFleet());
  SdkService sdk(fleet, 0, {});
  const Json front = Body(sdk.Handle(Req("GET", "/v2/front")));
  ASSERT_TRUE(front["front_frame"].is_string());
  EXPECT_EQ(front["front_frame"].get<std::string>().rfind("/9j/", 0), 0u) << "JPEG magic";
  EXPECT_TRUE(front["timestamp"].is_number());
  const Json rear = Body(sdk.Handle(Req("GET", "/v2/rear")));
  EXPECT_EQ(rear["rear_frame"].get<std::string>().rfind("/9j/", 0), 0u);
  EXPECT_TRUE(rear["timestamp"].is_number());
  const Json shot = Body(sdk.Handle(Req("GET", "/v2/screenshot")));
  for (const char* f : {"front_frame", "rear_frame"}) EXPECT_TRUE(shot[f].is_string()) << f;
  for (const char* f : {"front_timestamp", "rear_timestamp", "timestamp"}) {
    EXPECT_TRUE(shot[f].is_number()) << f;
  }
}

TEST(Sdk, StatusReportsHealth) {
  Fleet fleet(TestWorld(), SmallFleet());
  SdkService sdk(fleet, 0, {});
  // Before any frame was fetched, the capture loop already runs and its frames are fresh.
  fleet.Step(1.23);
  const Json before = Body(sdk.Handle(Req("GET", "/status")));
  for (const char* cam : {"front", "rear"}) {
    const Json& v = before["video"][cam];
    EXPECT_EQ(v["loop_running"], true) << cam;
    ASSERT_TRUE(v["latest_frame_age_s"].is_number()) << cam;
    EXPECT_GE(v["latest_frame_age_s"].get<double>(), 0.0) << cam;
    EXPECT_LT(v["latest_frame_age_s"].get<double>(), 1.0 / fleet.options().camera_fps) << cam;
    EXPECT_EQ(v["failures_total"], 0) << cam;
    EXPECT_TRUE(v["last_error"].is_null()) << cam;
  }
  EXPECT_TRUE(before["rtm"]["last_delivered_at"].is_null());
  sdk.Handle(Req("POST", "/control", R"({"command":{"linear":0,"angular":0}})"));
  sdk.Handle(Req("GET", "/v2/front"));
  const Json s = Body(sdk.Handle(Req("GET", "/status")));
  EXPECT_EQ(s["browser_ready"], true);
  EXPECT_TRUE(s["mission_started"].is_boolean());
  for (const char* f : {"dispatched", "delivered", "failed"}) {
    EXPECT_TRUE(s["rtm"][f].is_number()) << f;
  }
  EXPECT_TRUE(s["rtm"].contains("last_error"));
  EXPECT_EQ(s["rtm"]["dispatched"], 1);
  EXPECT_TRUE(s["rtm"]["last_delivered_at"].is_number());
  EXPECT_NEAR(s["video"]["front"]["latest_frame_age_s"].get<double>(), 0.0, 1e-9)
      << "the frame just fetched";
  // A long time without requests does not make the frames look stale.
  fleet.Step(30.0);
  const Json later = Body(sdk.Handle(Req("GET", "/status")));
  EXPECT_LT(later["video"]["front"]["latest_frame_age_s"].get<double>(), 0.1);
  EXPECT_TRUE(s["telemetry_age_s"].is_number());
}

// The distance the game server would measure between the rover's GPS and checkpoint `seq`.
double ReportedDistance(Fleet& fleet, const Json& list, int seq) {
  const auto pos = fleet.WithRover(0, [](Rover& r) { return r.ReportedPosition(); });
  if (!pos) return -1;
  for (const auto& c : list["checkpoints_list"]) {
    if (c["sequence"] == seq) {
      return geo::GeodesicDistanceM(*pos, {std::stod(c["latitude"].get<std::string>()),
                                           std::stod(c["longitude"].get<std::string>()), 0});
    }
  }
  return -1;
}

TEST(Sdk, MissionCheckpointsFollowTheFifteenMetreRule) {
  Fleet fleet(TestWorld(), SmallFleet());
  SdkService sdk(fleet, 0, {});
  EXPECT_EQ(sdk.Handle(Req("GET", "/checkpoints-list")).status, 400) << "no mission yet";

  const auto start = sdk.Handle(Req("POST", "/start-mission"));
  ASSERT_EQ(start.status, 200);
  const Json sj = Body(start);
  EXPECT_EQ(sj["message"], "Mission started successfully");
  const Json list = Body(sdk.Handle(Req("GET", "/checkpoints-list")));
  EXPECT_EQ(sj["checkpoints_list"], list);
  ASSERT_TRUE(list["checkpoints_list"].is_array());
  const std::size_t n = list["checkpoints_list"].size();
  EXPECT_GE(n, 4u);
  EXPECT_LE(n, 6u);
  EXPECT_EQ(list["latest_scanned_checkpoint"], 0);
  int expect_seq = 1;
  for (const auto& c : list["checkpoints_list"]) {
    EXPECT_TRUE(c["id"].is_number());
    EXPECT_EQ(c["sequence"], expect_seq++);
    ASSERT_TRUE(c["latitude"].is_string());
    ASSERT_TRUE(c["longitude"].is_string());
    EXPECT_TRUE(geo::IsValidLatLon(std::stod(c["latitude"].get<std::string>()),
                                   std::stod(c["longitude"].get<std::string>())));
  }

  // The first checkpoint is 25-60 m along the path: too far to claim from the start.
  const double d = ReportedDistance(fleet, list, 1);
  ASSERT_GT(d, 15.0);
  const auto far = sdk.Handle(Req("POST", "/checkpoint-reached"));
  EXPECT_EQ(far.status, 400);
  const Json fj = Body(far);
  EXPECT_EQ(fj["detail"]["error"], "Bot is not within 15 meters from the checkpoint");
  ASSERT_TRUE(fj["detail"]["proximate_distance_to_checkpoint"].is_number());
  EXPECT_NEAR(fj["detail"]["proximate_distance_to_checkpoint"].get<double>(), d, 1e-3);

  // The same GPS reading just inside / just outside a radius around that distance.
  SdkService inside(fleet, 0, {.checkpoint_radius_m = d + 0.5});
  SdkService outside(fleet, 0, {.checkpoint_radius_m = d - 0.5});
  ASSERT_EQ(Body(inside.Handle(Req("POST", "/start-mission")))["checkpoints_list"], list)
      << "a mission is deterministic";
  outside.Handle(Req("POST", "/start-mission"));
  EXPECT_EQ(outside.Handle(Req("POST", "/checkpoint-reached")).status, 400);
  const auto ok = inside.Handle(Req("POST", "/checkpoint-reached"));
  ASSERT_EQ(ok.status, 200);
  const Json oj = Body(ok);
  EXPECT_EQ(oj["message"], "Checkpoint reached successfully");
  EXPECT_EQ(oj["next_checkpoint_sequence"], 2);
  EXPECT_EQ(oj["mission_completed"], false);
  EXPECT_EQ(Body(inside.Handle(Req("GET", "/checkpoints-list")))["latest_scanned_checkpoint"], 1);

  // Completing every checkpoint ends the mission.
  SdkService everywhere(fleet, 0, {.checkpoint_radius_m = 1e7});
  everywhere.Handle(Req("POST", "/start-mission"));
  Json last;
  for (std::size_t k = 0; k < n; ++k) {
    const auto r = everywhere.Handle(Req("POST", "/checkpoint-reached"));
    ASSERT_EQ(r.status, 200);
    last = Body(r);
  }
  EXPECT_EQ(last["mission_completed"], true);
  EXPECT_EQ(everywhere.Handle(Req("GET", "/checkpoints-list")).status, 400);

  const auto end = sdk.Handle(Req("POST", "/end-mission"));
  EXPECT_EQ(end.status, 200);
  EXPECT_EQ(Body(end)["message"], "Mission ended successfully");
  EXPECT_EQ(Body(sdk.Handle(Req("GET", "/status")))["mission_started"], false);
}

}  // namespace
}  // namespace erz::sim
