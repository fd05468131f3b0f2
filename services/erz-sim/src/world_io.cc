// World files (JSON with the full geometry; rasters are regenerated on load) and the top-down
// map image with its geo-reference.
#include <cmath>
#include <fstream>
#include <opencv2/imgproc.hpp>
#include <sstream>
#include <stdexcept>

#include "sim/world.h"
#include "world_geometry.h"

namespace erz::sim {

namespace {

constexpr const char* kFormat = "erz-sim-world";
constexpr int kVersion = 1;

using nlohmann::json;

json Vec(const Eigen::Vector2d& p) { return json::array({p.x(), p.y()}); }
json Colour(const cv::Vec3b& c) { return json::array({c[0], c[1], c[2]}); }

[[noreturn]] void Fail(const std::string& where, const std::string& what) {
  throw std::runtime_error(where + ": " + what);
}

Eigen::Vector2d ReadVec(const json& j, const std::string& where) {
  if (!j.is_array() || j.size() != 2 || !j[0].is_number() || !j[1].is_number()) {
    Fail(where, "expected [x, y] in metres");
  }
  const Eigen::Vector2d p(j[0].get<double>(), j[1].get<double>());
  if (!p.allFinite()) Fail(where, "coordinates must be finite");
  return p;
}

cv::Vec3b ReadColour(const json& j, const std::string& where) {
  if (!j.is_array() || j.size() != 3) Fail(where, "expected [b, g, r] with values 0-255");
  cv::Vec3b c;
  for (int k = 0; k < 3; ++k) {
    const int v = j[k].get<int>();
    if (v < 0 || v > 255) Fail(where, "colour channel out of 0-255");
    c[k] = static_cast<uint8_t>(v);
  }
  return c;
}

double ReadPositive(const json& j, const char* key, double fallback, const std::string& where) {
  const double v = j.value(key, fallback);
  if (!(v > 0) || !std::isfinite(v)) Fail(where + "." + key, "must be a positive number");
  return v;
}

const char* KindName(PropKind k) {
  switch (k) {
    case PropKind::kTree:
      return "tree";
    case PropKind::kPole:
      return "pole";
    case PropKind::kBench:
      return "bench";
  }
  return "tree";
}

}  // namespace

json MapGeoRef::ToJson() const {
  return json{{"m_per_px", m_per_px},
              {"west_m", west_m},
              {"north_m", north_m},
              {"width_px", width_px},
              {"height_px", height_px},
              {"north_west", {{"lat_deg", north_west.lat_deg}, {"lon_deg", north_west.lon_deg}}},
              {"south_east", {{"lat_deg", south_east.lat_deg}, {"lon_deg", south_east.lon_deg}}}};
}

json World::ToJson() const {
  json j;
  j["format"] = kFormat;
  j["version"] = kVersion;
  j["seed"] = seed_;
  j["options"] = {{"size_m", options_.size_m},
                  {"buildings", options_.buildings},
                  {"trees", options_.trees},
                  {"poles", options_.poles},
                  {"benches", options_.benches},
                  {"pedestrians", options_.pedestrians},
                  {"raster_m_per_px", options_.raster_m_per_px}};
  const geo::LatLon& o = frame_.origin();
  j["anchor"] = {{"lat_deg", o.lat_deg}, {"lon_deg", o.lon_deg}, {"alt_m", o.alt_m}};
  json nodes = json::array();
  for (const auto& n : nodes_) nodes.push_back(Vec(n.p));
  j["nodes"] = std::move(nodes);
  json edges = json::array();
  for (const auto& e : edges_) edges.push_back({{"a", e.a}, {"b", e.b}, {"width_m", e.width_m}});
  j["edges"] = std::move(edges);
  json plazas = json::array();
  for (const auto& z : plazas_)
    plazas.push_back({{"center", Vec(z.center)}, {"radius_m", z.radius_m}});
  j["plazas"] = std::move(plazas);
  json buildings = json::array();
  for (const auto& b : buildings_) {
    json fp = json::array();
    for (const auto& v : b.footprint) fp.push_back(Vec(v));
    buildings.push_back(
        {{"footprint", std::move(fp)}, {"height_m", b.height_m}, {"color_bgr", Colour(b.color)}});
  }
  j["buildings"] = std::move(buildings);
  json props = json::array();
  for (const auto& p : props_) {
    props.push_back({{"kind", KindName(p.kind)},
                     {"center", Vec(p.center)},
                     {"radius_m", p.radius_m},
                     {"height_m", p.height_m},
                     {"heading_rad", p.heading_rad},
                     {"length_m", p.length_m},
                     {"width_m", p.width_m}});
  }
  j["props"] = std::move(props);
  json peds = json::array();
  for (const auto& p : pedestrians_) {
    peds.push_back({{"loop", p.loop},
                    {"speed_mps", p.speed_mps},
                    {"phase_m", p.phase_m},
                    {"radius_m", p.radius_m},
                    {"height_m", p.height_m},
                    {"color_bgr", Colour(p.color)}});
  }
  j["pedestrians"] = std::move(peds);
  return j;
}

World World::FromJson(const json& j) {
  World w;
  try {
    if (!j.is_object()) Fail("world", "expected a JSON object");
    if (j.contains("format") && j["format"] != kFormat) {
      Fail("format", "expected \"" + std::string(kFormat) + "\", got " + j["format"].dump());
    }
    if (j.value("version", kVersion) != kVersion) {
      Fail("version", "unsupported version " + j["version"].dump() + " (this build reads " +
                          std::to_string(kVersion) + ")");
    }
    w.seed_ = j.value("seed", uint64_t{0});
    const json opts = j.value("options", json::object());
    WorldOptions& o = w.options_;
    o.size_m = ReadPositive(opts, "size_m", o.size_m, "options");
    o.raster_m_per_px = ReadPositive(opts, "raster_m_per_px", o.raster_m_per_px, "options");
    if (o.size_m < 10 || o.size_m > 5000) Fail("options.size_m", "must be in [10, 5000] m");
    if (o.raster_m_per_px < 0.02 || o.raster_m_per_px > 2)
      Fail("options.raster_m_per_px", "must be in [0.02, 2]");
    o.buildings = opts.value("buildings", o.buildings);
    o.trees = opts.value("trees", o.trees);
    o.poles = opts.value("poles", o.poles);
    o.benches = opts.value("benches", o.benches);
    o.pedestrians = opts.value("pedestrians", o.pedestrians);

    const json anchor = j.value("anchor", json::object());
    geo::LatLon origin = w.frame_.origin();
    origin.lat_deg = anchor.value("lat_deg", origin.lat_deg);
    origin.lon_deg = anchor.value("lon_deg", origin.lon_deg);
    origin.alt_m = anchor.value("alt_m", origin.alt_m);
    if (!geo::IsValidLatLon(origin.lat_deg, origin.lon_deg)) {
      Fail("anchor", "not a valid latitude/longitude (" + std::to_string(origin.lat_deg) + ", " +
                         std::to_string(origin.lon_deg) + ")");
    }
    w.frame_ = geo::LocalFrame(origin);

    for (const auto& n : j.value("nodes", json::array())) {
      const std::string where = "nodes[" + std::to_string(w.nodes_.size()) + "]";
      w.nodes_.push_back({ReadVec(n, where)});
    }
    const int n_nodes = static_cast<int>(w.nodes_.size());
    for (const auto& e : j.value("edges", json::array())) {
      const std::string where = "edges[" + std::to_string(w.edges_.size()) + "]";
      PathEdge edge{e.at("a").get<int>(), e.at("b").get<int>(),
                    ReadPositive(e, "width_m", 2.5, where)};
      if (edge.a < 0 || edge.a >= n_nodes || edge.b < 0 || edge.b >= n_nodes) {
        Fail(where, "node index out of range (there are " + std::to_string(n_nodes) + " nodes)");
      }
      if ((w.nodes_[edge.a].p - w.nodes_[edge.b].p).norm() < 1e-6) Fail(where, "zero-length edge");
      w.edges_.push_back(edge);
    }
    for (const auto& z : j.value("plazas", json::array())) {
      const std::string where = "plazas[" + std::to_string(w.plazas_.size()) + "]";
      w.plazas_.push_back(
          {ReadVec(z.at("center"), where + ".center"), ReadPositive(z, "radius_m", 8, where)});
    }
    for (const auto& b : j.value("buildings", json::array())) {
      const std::string where = "buildings[" + std::to_string(w.buildings_.size()) + "]";
      Building building;
      for (const auto& v : b.at("footprint"))
        building.footprint.push_back(ReadVec(v, where + ".footprint"));
      const size_t n = building.footprint.size();
      if (n < 3) Fail(where, "footprint needs at least 3 vertices");
      for (size_t k = 0; k < n; ++k) {
        const auto& p0 = building.footprint[k];
        const auto& p1 = building.footprint[(k + 1) % n];
        const auto& p2 = building.footprint[(k + 2) % n];
        if (internal::Cross(p1 - p0, p2 - p1) < -1e-9) {
          Fail(where, "footprint must be convex and counter-clockwise");
        }
      }
      building.height_m = ReadPositive(b, "height_m", building.height_m, where);
      if (b.contains("color_bgr"))
        building.color = ReadColour(b["color_bgr"], where + ".color_bgr");
      w.buildings_.push_back(std::move(building));
    }
    for (const auto& p : j.value("props", json::array())) {
      const std::string where = "props[" + std::to_string(w.props_.size()) + "]";
      Prop prop;
      const std::string kind = p.value("kind", std::string("tree"));
      if (kind == "tree")
        prop.kind = PropKind::kTree;
      else if (kind == "pole")
        prop.kind = PropKind::kPole;
      else if (kind == "bench")
        prop.kind = PropKind::kBench;
      else
        Fail(where + ".kind", "unknown kind \"" + kind + "\" (tree, pole or bench)");
      prop.center = ReadVec(p.at("center"), where + ".center");
      prop.radius_m = ReadPositive(p, "radius_m", prop.radius_m, where);
      prop.height_m = ReadPositive(p, "height_m", prop.height_m, where);
      prop.heading_rad = p.value("heading_rad", 0.0);
      prop.length_m = p.value("length_m", 0.0);
      prop.width_m = p.value("width_m", 0.0);
      if (prop.kind == PropKind::kBench && !(prop.length_m > 0 && prop.width_m > 0)) {
        Fail(where, "a bench needs positive length_m and width_m");
      }
      w.props_.push_back(prop);
    }
    for (const auto& p : j.value("pedestrians", json::array())) {
      const std::string where = "pedestrians[" + std::to_string(w.pedestrians_.size()) + "]";
      Pedestrian ped;
      ped.loop = p.at("loop").get<std::vector<int>>();
      if (ped.loop.size() < 2) Fail(where + ".loop", "needs at least 2 nodes");
      for (int k : ped.loop) {
        if (k < 0 || k >= n_nodes)
          Fail(where + ".loop", "node index " + std::to_string(k) + " out of range");
      }
      ped.speed_mps = p.value("speed_mps", ped.speed_mps);
      ped.phase_m = p.value("phase_m", ped.phase_m);
      ped.radius_m = ReadPositive(p, "radius_m", ped.radius_m, where);
      ped.height_m = ReadPositive(p, "height_m", ped.height_m, where);
      if (p.contains("color_bgr")) ped.color = ReadColour(p["color_bgr"], where + ".color_bgr");
      w.pedestrians_.push_back(std::move(ped));
    }
    w.BuildIndex();
  } catch (const json::exception& e) {
    throw std::runtime_error(std::string("world JSON: ") + e.what());
  } catch (const std::invalid_argument& e) {
    throw std::runtime_error(std::string("world JSON: ") + e.what());
  }
  w.Rasterize();
  return w;
}

void World::Save(const std::filesystem::path& file) const {
  std::ofstream out(file);
  if (!out) throw std::runtime_error(file.string() + ": cannot open for writing");
  out << ToJson().dump(1) << '\n';
  if (!out) throw std::runtime_error(file.string() + ": write failed");
}

World World::Load(const std::filesystem::path& file) {
  std::ifstream in(file);
  if (!in) throw std::runtime_error(file.string() + ": cannot open world file");
  json j;
  try {
    j = json::parse(in);
  } catch (const json::exception& e) {
    throw std::runtime_error(file.string() + ": not valid JSON: " + e.what());
  }
  try {
    return FromJson(j);
  } catch (const std::exception& e) {
    throw std::runtime_error(file.string() + ": " + e.what());
  }
}

cv::Mat World::MapImage(double m_per_px, MapGeoRef* georef) const {
  if (!(m_per_px > 0) || options_.size_m / m_per_px > 20000) {
    throw std::invalid_argument("MapImage: m_per_px must be positive and give at most 20000 px");
  }
  const double half = 0.5 * options_.size_m;
  const int size_px = static_cast<int>(std::ceil(options_.size_m / m_per_px - 1e-9));
  cv::Mat img(size_px, size_px, CV_8UC3, cv::Scalar(80, 150, 90));
  constexpr int kShift = 4;  // sub-pixel drawing
  constexpr double kScale = 1 << kShift;
  auto px = [&](const Eigen::Vector2d& p) {
    return cv::Point(static_cast<int>(std::lround(((p.x() + half) / m_per_px - 0.5) * kScale)),
                     static_cast<int>(std::lround(((half - p.y()) / m_per_px - 0.5) * kScale)));
  };
  auto len_px = [&](double m) { return static_cast<int>(std::lround(m / m_per_px * kScale)); };
  for (const auto& z : plazas_) {
    cv::circle(img, px(z.center), len_px(z.radius_m), cv::Scalar(175, 190, 205), cv::FILLED,
               cv::LINE_AA, kShift);
  }
  for (const auto& e : edges_) {
    const int thick = std::max(1, static_cast<int>(std::lround(e.width_m / m_per_px)));
    cv::line(img, px(nodes_[e.a].p), px(nodes_[e.b].p), cv::Scalar(185, 200, 212), thick,
             cv::LINE_AA, kShift);
  }
  for (const auto& b : buildings_) {
    std::vector<cv::Point> pts;
    for (const auto& v : b.footprint) pts.push_back(px(v));
    cv::fillConvexPoly(img, pts, cv::Scalar(b.color[0], b.color[1], b.color[2]), cv::LINE_AA,
                       kShift);
    cv::polylines(img, pts, true, cv::Scalar(40, 40, 40), 1, cv::LINE_AA, kShift);
  }
  for (const auto& p : props_) {
    switch (p.kind) {
      case PropKind::kTree:
        cv::circle(img, px(p.center), std::max(len_px(internal::TreeCrownRadius(p)), 16),
                   cv::Scalar(35, 105, 40), cv::FILLED, cv::LINE_AA, kShift);
        cv::circle(img, px(p.center), std::max(len_px(p.radius_m), 8), cv::Scalar(30, 60, 90),
                   cv::FILLED, cv::LINE_AA, kShift);
        break;
      case PropKind::kPole:
        cv::circle(img, px(p.center), std::max(len_px(p.radius_m), 12), cv::Scalar(60, 60, 60),
                   cv::FILLED, cv::LINE_AA, kShift);
        break;
      case PropKind::kBench: {
        const double c = std::cos(p.heading_rad), s = std::sin(p.heading_rad);
        std::vector<cv::Point> pts;
        for (int k = 0; k < 4; ++k) {
          const double lx = (k == 0 || k == 3 ? -0.5 : 0.5) * p.length_m;
          const double ly = (k < 2 ? -0.5 : 0.5) * p.width_m;
          pts.push_back(px(p.center + Eigen::Vector2d(c * lx - s * ly, s * lx + c * ly)));
        }
        cv::fillConvexPoly(img, pts, cv::Scalar(40, 80, 130), cv::LINE_AA, kShift);
        break;
      }
    }
  }
  if (georef) {
    georef->m_per_px = m_per_px;
    georef->west_m = -half;
    georef->north_m = half;
    georef->width_px = size_px;
    georef->height_px = size_px;
    georef->north_west = frame_.ToLatLon(geo::Enu{-half, half, 0});
    georef->south_east =
        frame_.ToLatLon(geo::Enu{-half + size_px * m_per_px, half - size_px * m_per_px, 0});
  }
  return img;
}

}  // namespace erz::sim
