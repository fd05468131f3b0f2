// The simulator-only HTTP API: ground truth, collisions, world, map, depth and camera intrinsics
// (see sim_server.h).
#include "sim/sim_server.h"

#include <cmath>
#include <mutex>
#include <numbers>
#include <opencv2/imgcodecs.hpp>

namespace erz::sim {

using http::Json;
using http::Request;
using http::Response;

nlohmann::json TruthJson(const World& world, const TruthSample& t, double epoch_unix_s) {
  const geo::LatLon ll = world.frame().ToLatLon({t.pose.x_m, t.pose.y_m, 0.0});
  return {{"t_s", t.t_s},
          {"unix_s", epoch_unix_s + t.t_s},
          {"x_m", t.pose.x_m},
          {"y_m", t.pose.y_m},
          {"theta_rad", t.pose.theta_rad},
          {"heading_compass_deg", geo::EnuRadToCompassDeg(t.pose.theta_rad)},
          {"lat", ll.lat_deg},
          {"lon", ll.lon_deg},
          {"v_mps", t.v_mps},
          {"w_rps", t.w_rps},
          {"in_collision", t.in_collision},
          {"collisions", t.collisions}};
}

nlohmann::json CameraIntrinsicsJson(const CameraOptions& o) {
  const double f = 0.5 * o.width_px / std::tan(0.5 * o.hfov_deg * std::numbers::pi / 180.0);
  // The renderer puts pixel (u, v)'s centre at (u + 0.5, v + 0.5); consumers (OpenCV and most
  // others) put it at (u, v), hence the half-pixel shift.
  return {{"fx", f},
          {"fy", f},
          {"cx", 0.5 * o.width_px - 0.5},
          {"cy", o.horizon_frac * o.height_px - 0.5},
          {"width", o.width_px},
          {"height", o.height_px},
          {"height_m", o.height_m},
          {"forward_m", o.forward_m},
          {"yaw_offset_rad", o.yaw_offset_rad},
          {"hfov_deg", o.hfov_deg},
          {"max_range_m", o.max_range_m},
          {"depth_unit_m", kDepthPngUnitM},
          {"depth_max_m", DepthPngMaxM(o)}};
}

double DepthPngMaxM(const CameraOptions& o) {
  return std::min(o.max_range_m, 65535 * kDepthPngUnitM);
}

cv::Mat DepthPng16(const cv::Mat& depth_m, const CameraOptions& o) {
  const double max_m = DepthPngMaxM(o);
  cv::Mat out(depth_m.size(), CV_16U);
  for (int v = 0; v < depth_m.rows; ++v) {
    const float* in = depth_m.ptr<float>(v);
    uint16_t* row = out.ptr<uint16_t>(v);
    for (int u = 0; u < depth_m.cols; ++u) {
      const double d = in[u];
      // Sky (+inf) and ground in the haze beyond range carry no usable depth.
      row[u] = std::isfinite(d) && d > 0 && d < max_m
                   ? static_cast<uint16_t>(std::lround(std::max(1.0, d / kDepthPngUnitM)))
                   : 0;
    }
  }
  return out;
}

nlohmann::json CollisionJson(const CollisionEvent& e) {
  return {{"t_s", e.t_s},
          {"x_m", e.pose.x_m},
          {"y_m", e.pose.y_m},
          {"theta_rad", e.pose.theta_rad},
          {"kind", e.contact.kind},
          {"index", e.contact.index},
          {"point", {e.contact.point.x(), e.contact.point.y()}}};
}

struct SimServer::Impl {
  Fleet& fleet;
  std::vector<SimRoverEndpoint> rovers;
  http::Server server;
  std::mutex map_mutex;  // the map is rendered once, on first request
  std::string map_png;
  Json map_georef;

  Impl(http::EventLoop& loop, Fleet& f, std::vector<SimRoverEndpoint> r, http::ServerOptions o)
      : fleet(f), rovers(std::move(r)), server(loop, std::move(o)) {}

  int RoverParam(const Request& req) const {
    auto it = req.query.find("rover");
    if (it == req.query.end()) throw http::BadRequest("missing query parameter ?rover=<index>");
    int i = -1;
    try {
      std::size_t used = 0;
      i = std::stoi(it->second, &used);
      if (used != it->second.size()) i = -1;
    } catch (const std::exception&) {
      i = -1;
    }
    if (i < 0 || i >= fleet.size()) {
      throw http::BadRequest("rover must be an index in [0, " + std::to_string(fleet.size()) +
                             "), got '" + it->second + "'");
    }
    return i;
  }

  static Json FaultsJson(int rover, const RoverFaults& f) {
    return {{"rover", rover},
            {"camera_stall", f.camera_stall},
            {"gps_off", f.gps_off},
            {"sdk_error", f.sdk_error}};
  }

  // GET /sim/fault?rover=i, POST /sim/fault?rover=i {"camera_stall"?, "gps_off"?, "sdk_error"?}.
  Response Fault(const Request& req) {
    if (req.method != "GET" && req.method != "POST") {
      return Response::Error(405, "Method Not Allowed");
    }
    const int i = RoverParam(req);
    RoverFaults faults = fleet.WithRover(i, [](Rover& r) { return r.faults(); });
    if (req.method == "POST") {
      Json body;
      try {
        body = Json::parse(req.body);
      } catch (const Json::exception&) {  // parse_error, or out_of_range (1e400)
        throw http::BadRequest("body is not JSON; expected {\"camera_stall\": bool, ...}");
      }
      if (!body.is_object()) throw http::BadRequest("body must be a JSON object");
      for (const auto& [key, value] : body.items()) {
        bool* field = key == "camera_stall" ? &faults.camera_stall
                      : key == "gps_off"    ? &faults.gps_off
                      : key == "sdk_error"  ? &faults.sdk_error
                                            : nullptr;
        if (field == nullptr) {
          throw http::BadRequest("unknown fault '" + key +
                                 "'; expected camera_stall, gps_off or sdk_error");
        }
        if (!value.is_boolean()) throw http::BadRequest("fault '" + key + "' must be a boolean");
        *field = value.get<bool>();
      }
      fleet.WithRover(i, [&](Rover& r) { r.SetFaults(faults); });
    }
    return Response::MakeJson(FaultsJson(i, faults));
  }

  void EnsureMap() {
    std::lock_guard lock(map_mutex);
    if (!map_png.empty()) return;
    MapGeoRef georef;
    const cv::Mat img = fleet.world().MapImage(0.5, &georef);
    std::vector<uchar> buf;
    if (!cv::imencode(".png", img, buf)) throw std::runtime_error("PNG encoding of the map failed");
    map_png.assign(buf.begin(), buf.end());
    map_georef = georef.ToJson();
  }
};

SimServer::SimServer(http::EventLoop& loop, Fleet& fleet, std::vector<SimRoverEndpoint> rovers,
                     http::ServerOptions options)
    : impl_(std::make_shared<Impl>(loop, fleet, std::move(rovers), std::move(options))) {
  for (const char* path :
       {"/sim/rovers", "/sim/truth", "/sim/collisions", "/sim/world", "/sim/map.png",
        "/sim/map.json", "/sim/depth", "/sim/camera", "/sim/fault"}) {
    impl_->server.Route("GET", path, [this](const Request& r) { return Handle(r); });
  }
  impl_->server.Route("POST", "/sim/fault", [this](const Request& r) { return Handle(r); });
}

SimServer::~SimServer() { impl_->server.Stop(); }

void SimServer::Start() { impl_->server.Start(); }
void SimServer::Stop() { impl_->server.Stop(); }
uint16_t SimServer::port() const { return impl_->server.port(); }

Response SimServer::Handle(const Request& req) {
  Impl& s = *impl_;
  try {
    const std::string& p = req.path;
    if (p == "/sim/fault") return s.Fault(req);
    if (req.method != "GET") return Response::Error(405, "Method Not Allowed");
    if (p == "/sim/rovers") {
      Json list = Json::array();
      for (const auto& r : s.rovers) {
        list.push_back({{"index", r.index},
                        {"id", r.id},
                        {"port", r.port},
                        {"url", "http://127.0.0.1:" + std::to_string(r.port)}});
      }
      return Response::MakeJson({{"rovers", list},
                                 {"now_s", s.fleet.now_s()},
                                 {"unix_s", s.fleet.UnixTime()},
                                 {"realtime_factor", s.fleet.options().realtime_factor},
                                 {"lag_s", s.fleet.lag_s()},
                                 {"max_lag_s", s.fleet.max_lag_s()},
                                 {"dropped_s", s.fleet.dropped_s()},
                                 {"world_seed", s.fleet.world().seed()}});
    }
    if (p == "/sim/truth") {
      const int i = s.RoverParam(req);
      Json j = TruthJson(s.fleet.world(), s.fleet.Truth(i), s.fleet.epoch_unix_s());
      j["rover"] = i;
      const ReceivedCommand c = s.fleet.WithRover(i, [](Rover& r) { return r.last_command(); });
      j["last_command"] = c.any ? Json{{"linear", c.linear},
                                       {"angular", c.angular},
                                       {"t_s", c.t_s},
                                       {"unix_s", s.fleet.epoch_unix_s() + c.t_s}}
                                : Json(nullptr);
      return Response::MakeJson(j);
    }
    if (p == "/sim/collisions") {
      const int i = s.RoverParam(req);
      Json list = Json::array();
      for (const auto& e : s.fleet.Collisions(i)) list.push_back(CollisionJson(e));
      return Response::MakeJson({{"rover", i}, {"collisions", list}});
    }
    if (p == "/sim/depth") {
      const int i = s.RoverParam(req);
      const CameraOptions& o = s.fleet.options().front;
      const CameraFrame frame = s.fleet.RenderFront(i, o);
      std::vector<uchar> buf;
      if (!cv::imencode(".png", DepthPng16(frame.depth_m, o), buf)) {
        return Response::Error(503, "PNG encoding of rover " + std::to_string(i) + " depth failed");
      }
      return Response::Bytes(std::string(buf.begin(), buf.end()), "image/png");
    }
    if (p == "/sim/camera") {
      return Response::MakeJson(CameraIntrinsicsJson(s.fleet.options().front));
    }
    if (p == "/sim/world") return Response::MakeJson(s.fleet.world().ToJson());
    if (p == "/sim/map.png") {
      s.EnsureMap();
      return Response::Bytes(s.map_png, "image/png");
    }
    if (p == "/sim/map.json") {
      s.EnsureMap();
      return Response::MakeJson(s.map_georef);
    }
    return Response::Error(404, "Not Found");
  } catch (const http::BadRequest& e) {
    return Response::Error(400, e.what());
  } catch (const std::exception& e) {
    return Response::Error(500, e.what());
  }
}

}  // namespace erz::sim
