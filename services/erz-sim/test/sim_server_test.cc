// Tests of the simulator-only API through SimServer::Handle: the front camera's depth as a 16-bit
// PNG and the intrinsics that back-project it; the last received command in /sim/truth; fault
// injection (/sim/fault) and what the rover's SDK answers under each fault.
#include "sim/sim_server.h"

#include "sim/sdk.h"

#include <gtest/gtest.h>

#include <cmath>
#include <opencv2/imgcodecs.hpp>

namespace erz::sim::sim_server_test {
namespace {

using http::Json;

// One straight path and nothing else, in a world wide enough that its hedge is out of range:
// whatever a rover on the path sees ahead is ground.
const World& OpenWorld() {
  static const World world = World::FromJson(
      {{"format", "erz-sim-world"},
       {"version", 1},
       {"seed", 1},
       {"options", {{"size_m", 400}, {"raster_m_per_px", 0.4}}},
       {"anchor", {{"lat_deg", 37.8719}, {"lon_deg", -122.2585}, {"alt_m", 90}}},
       {"nodes", {{-30, 0}, {30, 0}}},
       {"edges", {{{"a", 0}, {"b", 1}, {"width_m", 3.0}}}}});
  return world;
}

http::Request Post(const std::string& path, const std::string& rover, std::string body) {
  http::Request r;
  r.method = "POST";
  r.path = path;
  r.target = path + "?rover=" + rover;
  r.query["rover"] = rover;
  r.body = std::move(body);
  return r;
}

http::Request Get(const std::string& path, const std::string& rover = {}) {
  http::Request r;
  r.method = "GET";
  r.path = path;
  r.target = rover.empty() ? path : path + "?rover=" + rover;
  if (!rover.empty()) r.query["rover"] = rover;
  return r;
}

TEST(SimServer, DepthPngBackProjectsOntoTheGround) {
  FleetOptions o;
  o.front.width_px = 320;
  o.front.height_px = 180;
  Fleet fleet(OpenWorld(), o);
  http::EventLoop loop(1);
  SimServer sim(loop, fleet, {{0, "rover-0", 0}}, http::ServerOptions{});

  const auto cam_r = sim.Handle(Get("/sim/camera"));
  ASSERT_EQ(cam_r.status, 200);
  const Json cam = Json::parse(cam_r.body);
  for (const char* f : {"fx", "fy", "cx", "cy", "width", "height", "height_m"}) {
    ASSERT_TRUE(cam[f].is_number()) << f;
  }
  EXPECT_EQ(cam["width"], 320);
  EXPECT_EQ(cam["height"], 180);
  EXPECT_EQ(cam["fx"], cam["fy"]);
  EXPECT_DOUBLE_EQ(cam["cx"].get<double>(), 159.5);
  EXPECT_DOUBLE_EQ(cam["height_m"].get<double>(), o.front.height_m);
  const double fy = cam["fy"], cy = cam["cy"], lens_m = cam["height_m"];
  const double max_m = cam["depth_max_m"];
  EXPECT_LE(max_m, 65.535);

  const auto r = sim.Handle(Get("/sim/depth", "0"));
  ASSERT_EQ(r.status, 200) << r.body;
  EXPECT_EQ(r.content_type, "image/png");
  const cv::Mat depth =
      cv::imdecode(std::vector<uchar>(r.body.begin(), r.body.end()), cv::IMREAD_UNCHANGED);
  ASSERT_FALSE(depth.empty());
  ASSERT_EQ(depth.type(), CV_16UC1);
  ASSERT_EQ(depth.cols, 320);
  ASSERT_EQ(depth.rows, 180);

  int sky_nonzero = 0, ground = 0, ground_nonzero = 0;
  for (int v = 0; v < depth.rows; ++v) {
    for (int u = 0; u < depth.cols; ++u) {
      const bool nonzero = depth.at<uint16_t>(v, u) != 0;
      if (v < cy) {
        sky_nonzero += nonzero;
      } else if (lens_m * fy / (v - cy) < max_m) {
        ++ground;
        ground_nonzero += nonzero;
      }
    }
  }
  EXPECT_EQ(sky_nonzero, 0) << "sky has no depth";
  ASSERT_GT(ground, 320 * 80);
  EXPECT_EQ(ground_nonzero, ground) << "open ground in range has depth everywhere";

  // Straight ahead: each ground pixel back-projects to the lens height below the lens.
  const int u = 160;
  int checked = 0;
  for (int v = static_cast<int>(std::ceil(cy)) + 1; v < depth.rows; ++v) {
    const double want_m = lens_m * fy / (v - cy);
    if (want_m > 20) continue;
    const double z_m = depth.at<uint16_t>(v, u) * 0.001;
    EXPECT_NEAR(z_m, want_m, 0.001 + 1e-4 * want_m) << "row " << v;
    EXPECT_NEAR(z_m * (v - cy) / fy, lens_m, 0.005) << "row " << v;
    ++checked;
  }
  EXPECT_GT(checked, 50);

  EXPECT_EQ(sim.Handle(Get("/sim/depth")).status, 400);
  EXPECT_EQ(sim.Handle(Get("/sim/depth", "1")).status, 400);
}

TEST(SimServer, TruthCarriesTheLastReceivedCommand) {
  FleetOptions o;
  o.front.width_px = 160;
  o.front.height_px = 90;
  o.epoch_unix_s = 1.7e9;
  Fleet fleet(OpenWorld(), o);
  http::EventLoop loop(1);
  SimServer sim(loop, fleet, {{0, "rover-0", 0}}, http::ServerOptions{});
  SdkService sdk(fleet, 0, {});
  EXPECT_TRUE(Json::parse(sim.Handle(Get("/sim/truth", "0")).body)["last_command"].is_null());
  fleet.Step(1.0);
  http::Request control = Post("/control", "0", R"({"command": {"linear": 0.4, "angular": -2}})");
  ASSERT_EQ(sdk.Handle(control).status, 200);
  const Json c = Json::parse(sim.Handle(Get("/sim/truth", "0")).body)["last_command"];
  ASSERT_TRUE(c.is_object()) << c;
  EXPECT_DOUBLE_EQ(c["linear"].get<double>(), 0.4);
  EXPECT_DOUBLE_EQ(c["angular"].get<double>(), -1.0) << "clipped as the rover takes it";
  EXPECT_NEAR(c["t_s"].get<double>(), 1.0, 1e-9);
  EXPECT_NEAR(c["unix_s"].get<double>(), 1.7e9 + 1.0, 1e-6);
}

TEST(SimServer, InjectedFaultsChangeWhatTheSdkAnswers) {
  FleetOptions o;
  o.front.width_px = 160;
  o.front.height_px = 90;
  o.rear.width_px = 120;
  o.rear.height_px = 80;
  o.epoch_unix_s = 1.7e9;
  Fleet fleet(OpenWorld(), o);
  http::EventLoop loop(1);
  SimServer sim(loop, fleet, {{0, "rover-0", 0}}, http::ServerOptions{});
  SdkService sdk(fleet, 0, {});
  auto sdk_get = [&](const std::string& path) {
    http::Request r;
    r.method = "GET";
    r.path = r.target = path;
    return sdk.Handle(r);
  };
  const Json none = Json::parse(sim.Handle(Get("/sim/fault", "0")).body);
  EXPECT_EQ(none, (Json{{"rover", 0}, {"camera_stall", false}, {"gps_off", false},
                        {"sdk_error", false}}));
  fleet.Step(1.5);
  ASSERT_LT(Json::parse(sdk_get("/data").body)["latitude"].get<double>(), 90) << "a fix first";

  // GPS off: no fix at once, and after further GPS updates.
  auto r = sim.Handle(Post("/sim/fault", "0", R"({"gps_off": true})"));
  ASSERT_EQ(r.status, 200) << r.body;
  EXPECT_TRUE(Json::parse(r.body)["gps_off"].get<bool>());
  Json data = Json::parse(sdk_get("/data").body);
  EXPECT_EQ(data["latitude"], 1000.0);
  EXPECT_EQ(data["longitude"], 1000.0);
  EXPECT_EQ(data["gps_signal"], 0.0);
  fleet.Step(2.5);
  EXPECT_EQ(Json::parse(sdk_get("/data").body)["latitude"], 1000.0);
  ASSERT_EQ(sim.Handle(Post("/sim/fault", "0", R"({"gps_off": false})")).status, 200);
  fleet.Step(1.5);
  EXPECT_LT(Json::parse(sdk_get("/data").body)["latitude"].get<double>(), 90) << "fix is back";

  // Camera stall: the same frame and timestamp while time goes on; fresh ones after it clears.
  const double t0 = Json::parse(sdk_get("/v2/front").body)["timestamp"];
  ASSERT_EQ(sim.Handle(Post("/sim/fault", "0", R"({"camera_stall": true})")).status, 200);
  const Json stalled = Json::parse(sdk_get("/v2/front").body);
  fleet.Step(1.0);
  const Json still = Json::parse(sdk_get("/v2/front").body);
  EXPECT_EQ(still["timestamp"], stalled["timestamp"]);
  EXPECT_EQ(still["front_frame"], stalled["front_frame"]);
  EXPECT_GE(stalled["timestamp"].get<double>(), t0);
  ASSERT_EQ(sim.Handle(Post("/sim/fault", "0", R"({"camera_stall": false})")).status, 200);
  fleet.Step(0.2);
  EXPECT_GT(Json::parse(sdk_get("/v2/front").body)["timestamp"].get<double>(),
            stalled["timestamp"].get<double>() + 0.5);

  // SDK error: reads answer 500, a stop still reaches the rover.
  ASSERT_EQ(sim.Handle(Post("/sim/fault", "0", R"({"sdk_error": true})")).status, 200);
  EXPECT_EQ(sdk_get("/data").status, 500);
  EXPECT_EQ(sdk_get("/v2/front").status, 500);
  EXPECT_EQ(sdk.Handle(Post("/control", "0", R"({"command": {"linear": 0, "angular": 0}})")).status,
            200);
  ASSERT_EQ(sim.Handle(Post("/sim/fault", "0", R"({"sdk_error": false})")).status, 200);
  EXPECT_EQ(sdk_get("/data").status, 200);

  // Bad requests.
  EXPECT_EQ(sim.Handle(Post("/sim/fault", "0", R"({"gps": true})")).status, 400);
  EXPECT_EQ(sim.Handle(Post("/sim/fault", "0", R"({"gps_off": 1})")).status, 400);
  EXPECT_EQ(sim.Handle(Post("/sim/fault", "0", "not json")).status, 400);
  EXPECT_EQ(sim.Handle(Post("/sim/fault", "3", "{}")).status, 400);
  EXPECT_EQ(sim.Handle(Post("/sim/truth", "0", "{}")).status, 405);
}

}  // namespace
}  // namespace erz::sim::sim_server_test
