// The simulator-only HTTP API (never on a rover's SDK port): the fleet's rovers and their ports,
// ground truth, collision records, the world and a geo-referenced top-down map. Benchmarks,
// evaluation and tests use it to score what the rovers' own API can never tell them.
//
// GET /sim/rovers: {"rovers": [{"index", "id", "port", "url"}], "now_s", "unix_s", "lag_s",
//   "max_lag_s", "dropped_s", "realtime_factor", "world_seed"}
// GET /sim/truth?rover=i: {"rover", "t_s", "unix_s", "x_m", "y_m", "theta_rad",
//   "heading_compass_deg", "lat", "lon", "v_mps", "w_rps", "in_collision", "collisions",
//   "last_command"}; last_command is the last POST /control the rover's SDK received,
//   {"linear", "angular" (clipped to [-1, 1], before the rover's latency), "t_s", "unix_s" (when
//   it was received)}, or null before the first.
// GET /sim/fault?rover=i: the faults injected into rover i, {"rover", "camera_stall", "gps_off",
//   "sdk_error"}. POST /sim/fault?rover=i with any of {"camera_stall": bool, "gps_off": bool,
//   "sdk_error": bool} sets those (the others stay) and answers the same JSON; an unknown key or a
//   non-boolean answers 400. Effects (sim/rover.h RoverFaults): camera_stall: the rover's SDK
//   keeps answering /v2/front, /v2/rear and /v2/screenshot with the frame (and timestamp) of
//   the moment the stall began; gps_off: /data reports no fix (lat = lon = 1000, gps_signal 0)
//   at once and until cleared; sdk_error: every GET of the rover's SDK (/data, /v2/*, /status,
//   ...) answers 500, while POST /control keeps working so that a client's stop still lands.
// GET /sim/collisions?rover=i: {"rover", "collisions": [{"t_s", "x_m", "y_m", "theta_rad",
//   "kind", "index", "point": [x, y]}]}
// GET /sim/world: World::ToJson(). GET /sim/map.png, /sim/map.json: top-down map at 0.5 m/px
//   and its MapGeoRef.
// GET /sim/depth?rover=i: the front camera's metric depth at the rover's current pose (other
//   rovers included), rendered on request, as a 16-bit single-channel PNG of the front frame's
//   size: depth along the optical axis in millimetres, 0 for sky and for anything at or beyond
//   /sim/camera's depth_max_m (the haze range, at most 65.535 m).
// GET /sim/camera: the front camera for back-projection: {"fx", "fy", "cx", "cy" (pixels, pixel
//   centres at integer coordinates), "width", "height", "height_m" (lens above ground),
//   "forward_m" (lens ahead of the rover's centre), "yaw_offset_rad", "hfov_deg", "max_range_m",
//   "depth_unit_m" (0.001), "depth_max_m"}. The optical axis is horizontal: a pixel (u, v) with
//   depth z is at z * (u - cx) / fx to the right and z * (v - cy) / fy below the lens.
// A missing or bad ?rover= answers 400; unknown paths 404; methods other than GET (and POST on
// /sim/fault) 405.
#pragma once

#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include "common/http.h"
#include "sim/fleet.h"

namespace erz::sim {

struct SimRoverEndpoint {
  int index = 0;
  std::string id;  // "rover-<i>"
  uint16_t port = 0;
};

// Serializations shared with tests and tools.
nlohmann::json TruthJson(const World& world, const TruthSample& t, double epoch_unix_s);
nlohmann::json CollisionJson(const CollisionEvent& e);
// GET /sim/camera's body for a camera.
nlohmann::json CameraIntrinsicsJson(const CameraOptions& options);
// The depth PNG's encoding: depth_m (CV_32F metres) to CV_16U units of kDepthPngUnitM, 0 where
// infinite or at or beyond DepthPngMaxM(options).
inline constexpr double kDepthPngUnitM = 0.001;
double DepthPngMaxM(const CameraOptions& options);
cv::Mat DepthPng16(const cv::Mat& depth_m, const CameraOptions& options);

class SimServer {
 public:
  // `loop` and `fleet` must outlive the server. Nothing listens until Start().
  SimServer(http::EventLoop& loop, Fleet& fleet, std::vector<SimRoverEndpoint> rovers,
            http::ServerOptions options);
  ~SimServer();
  SimServer(const SimServer&) = delete;
  SimServer& operator=(const SimServer&) = delete;

  // Answers one request without the network (tests call it directly).
  http::Response Handle(const http::Request& request);
  // Binds and starts; throws std::runtime_error naming the address on failure.
  void Start();
  void Stop();
  uint16_t port() const;

 private:
  struct Impl;
  std::shared_ptr<Impl> impl_;
};

}  // namespace erz::sim
