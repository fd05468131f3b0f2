// Tests of the simulator-only API through SimServer::Handle: the front camera's depth as a 16-bit
// PNG and the intrinsics that back-project it.
#include "sim/sim_server.h"

#include <gtest/gtest.h>

#include <cmath>
#include <opencv2/imgcodecs.hpp>

namespace erz::sim {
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

}  // namespace
}  // namespace erz::sim
