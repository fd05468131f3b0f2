// World generation from a seed (paths, plazas, buildings, props, pedestrians), start poses and
// random walks along the path network.
#include "sim/world.h"

#include <algorithm>
#include <array>
#include <cmath>
#include <numbers>
#include <numeric>
#include <stdexcept>

#include "world_geometry.h"

namespace erz::sim {

using internal::PolygonSignedDistance;
using internal::PropBoundingRadius;
using internal::PropSignedDistance;
using internal::SegmentDistance;
using internal::SegmentPolygonDistance;

namespace {

// Our own uniform helpers on top of mt19937_64: the standard distributions are
// implementation-defined, and a world must be the same on every standard library.
class Rng {
 public:
  explicit Rng(uint64_t seed) : g_(seed) {}
  double Uniform(double lo, double hi) {
    return lo + (hi - lo) * (static_cast<double>(g_() >> 11) * 0x1.0p-53);
  }
  int Int(int n) { return n <= 0 ? 0 : static_cast<int>(g_() % static_cast<uint64_t>(n)); }
  bool Chance(double p) { return Uniform(0, 1) < p; }

 private:
  std::mt19937_64 g_;
};

// Real places in cities where Earth Rover Zero rovers are driven (campus and park areas); the
// seed picks one and jitters it by a few hundred metres.
struct Site {
  const char* name;
  double lat_deg, lon_deg, alt_m;
};
constexpr std::array<Site, 7> kSites = {{
    {"Berkeley, UC Berkeley campus", 37.8719, -122.2585, 90},
    {"San Francisco, Golden Gate Park", 37.7694, -122.4862, 40},
    {"London, Hyde Park", 51.5073, -0.1657, 70},
    {"Singapore, Kent Ridge", 1.2966, 103.7764, 30},
    {"Taipei, Daan Forest Park", 25.0300, 121.5358, 30},
    {"Wuhan, Wuhan University", 30.5405, 114.3610, 40},
    {"Tokyo, Yoyogi Park", 35.6717, 139.6949, 75},
}};

// BGR wall colours: brick, beige, cream, concrete, blue-grey, terracotta, white, dark brown,
// light yellow, pink.
constexpr std::array<std::array<int, 3>, 10> kWallColours = {{{60, 70, 150},
                                                              {160, 195, 215},
                                                              {195, 222, 235},
                                                              {160, 160, 155},
                                                              {150, 128, 105},
                                                              {70, 110, 190},
                                                              {222, 226, 228},
                                                              {50, 65, 100},
                                                              {140, 205, 225},
                                                              {170, 160, 215}}};

// BGR clothing colours, saturated so that people stand out from the scene.
constexpr std::array<std::array<int, 3>, 10> kClothes = {{{40, 40, 200},
                                                          {200, 80, 30},
                                                          {30, 160, 230},
                                                          {150, 40, 150},
                                                          {30, 30, 30},
                                                          {230, 230, 230},
                                                          {60, 160, 40},
                                                          {120, 40, 20},
                                                          {0, 200, 255},
                                                          {100, 0, 180}}};

struct UnionFind {
  std::vector<int> parent;
  explicit UnionFind(int n) : parent(n) { std::iota(parent.begin(), parent.end(), 0); }
  int Find(int x) { return parent[x] == x ? x : parent[x] = Find(parent[x]); }
  bool Unite(int a, int b) {
    a = Find(a), b = Find(b);
    if (a == b) return false;
    parent[a] = b;
    return true;
  }
};

// Builds geometry into plain vectors; World::Generate moves them into the world.
class Generator {
 public:
  Generator(uint64_t seed, const WorldOptions& o) : rng_(internal::Mix64(seed ^ 0x5eedULL)), o_(o) {
    half_ = 0.5 * o.size_m;
  }

  void Paths();
  void Plazas();
  void Buildings();
  void Trees();
  void Poles();
  void Benches();
  void Pedestrians();

  Rng rng_;
  const WorldOptions& o_;
  double half_ = 0;
  std::vector<PathNode> nodes;
  std::vector<PathEdge> edges;
  std::vector<Plaza> plazas;
  std::vector<Building> buildings;
  std::vector<Prop> props;
  std::vector<Pedestrian> pedestrians;

 private:
  std::vector<int> grid_degree_;  // per node: degree in the coarse grid (0 for curve nodes)
  std::vector<std::vector<int>> adj_;

  int AddNode(const Eigen::Vector2d& p) {
    nodes.push_back({p});
    grid_degree_.push_back(0);
    return static_cast<int>(nodes.size()) - 1;
  }
  // Min over edges of (distance to centre line - half width): > 0 means off every path.
  double PathExcess(const Eigen::Vector2d& p) const {
    double best = std::numeric_limits<double>::infinity();
    for (const auto& e : edges) {
      best = std::min(best, SegmentDistance(p, nodes[e.a].p, nodes[e.b].p) - 0.5 * e.width_m);
    }
    return best;
  }
  double PlazaExcess(const Eigen::Vector2d& p) const {
    double best = std::numeric_limits<double>::infinity();
    for (const auto& z : plazas) best = std::min(best, (p - z.center).norm() - z.radius_m);
    return best;
  }
  double BuildingDistance(const Eigen::Vector2d& p) const {
    double best = std::numeric_limits<double>::infinity();
    for (const auto& b : buildings) best = std::min(best, PolygonSignedDistance(b.footprint, p));
    return best;
  }
  double InsetDistance(const Eigen::Vector2d& p) const {
    return half_ - std::max(std::abs(p.x()), std::abs(p.y()));
  }
  // Distance from a new footprint of bounding radius r at p to existing props' footprints.
  bool PropsClear(const Eigen::Vector2d& p, double r, double gap_m, double tree_gap_m,
                  bool is_tree) const {
    for (const auto& q : props) {
      const double need =
          (is_tree && q.kind == PropKind::kTree ? tree_gap_m : gap_m) + r + PropBoundingRadius(q);
      if ((p - q.center).squaredNorm() < need * need) return false;
    }
    return true;
  }
  // A point beside a random path edge (chosen by length): offset_m from the centre line.
  // A uniform point of the square, at least `margin_m` inside its edge. y is drawn first: the
  // order GCC gave these two draws when they were a constructor's (unsequenced) arguments, so
  // worlds stay what they were, now on every compiler (common/random.h).
  Eigen::Vector2d UniformPoint(double margin_m = 0) {
    const double y = rng_.Uniform(-half_ + margin_m, half_ - margin_m);
    const double x = rng_.Uniform(-half_ + margin_m, half_ - margin_m);
    return {x, y};
  }

  Eigen::Vector2d BesidePath(double offset_m, double* heading_rad, double end_gap_m) {
    if (edge_cum_.empty()) {
      for (const auto& e : edges) {
        edge_cum_.push_back((edge_cum_.empty() ? 0.0 : edge_cum_.back()) +
                            (nodes[e.b].p - nodes[e.a].p).norm());
      }
    }
    const double s = rng_.Uniform(0, edge_cum_.back());
    const size_t k = std::min<size_t>(
        std::lower_bound(edge_cum_.begin(), edge_cum_.end(), s) - edge_cum_.begin(),
        edges.size() - 1);
    const PathEdge& e = edges[k];
    const Eigen::Vector2d a = nodes[e.a].p, b = nodes[e.b].p;
    const double len = (b - a).norm();
    const double lo = std::min(0.5, end_gap_m / std::max(len, 1e-9));
    const double t = rng_.Uniform(lo, 1.0 - lo);
    const Eigen::Vector2d d = (b - a) / std::max(len, 1e-9);
    const Eigen::Vector2d left(-d.y(), d.x());
    const double side = rng_.Chance(0.5) ? 1.0 : -1.0;
    if (heading_rad) *heading_rad = std::atan2(d.y(), d.x());
    return a + t * (b - a) + side * (0.5 * e.width_m + offset_m) * left;
  }
  std::vector<double> edge_cum_;
};

void Generator::Paths() {
  const double margin = std::clamp(0.06 * o_.size_m, 10.0, 25.0);
  const double span = o_.size_m - 2 * margin;
  const double target = rng_.Uniform(45, 65);
  const int n = std::max(2, static_cast<int>(std::lround(span / target)) + 1);
  const double step = span / (n - 1);
  auto id = [n](int i, int j) { return j * n + i; };
  for (int j = 0; j < n; ++j) {
    for (int i = 0; i < n; ++i) {
      AddNode({-half_ + margin + i * step + rng_.Uniform(-0.18, 0.18) * step,
               -half_ + margin + j * step + rng_.Uniform(-0.18, 0.18) * step});
    }
  }
  std::vector<bool> avenue_x(n), avenue_y(n);  // wide main paths along some grid lines
  for (int i = 0; i < n; ++i) avenue_x[i] = rng_.Chance(0.3), avenue_y[i] = rng_.Chance(0.3);

  struct GridEdge {
    int a, b;
    bool avenue;
    double key;
  };
  std::vector<GridEdge> grid;
  for (int j = 0; j < n; ++j) {
    for (int i = 0; i < n; ++i) {
      if (i + 1 < n) grid.push_back({id(i, j), id(i + 1, j), avenue_y[j], rng_.Uniform(0, 1)});
      if (j + 1 < n) grid.push_back({id(i, j), id(i, j + 1), avenue_x[i], rng_.Uniform(0, 1)});
    }
  }
  // A random spanning tree keeps the network connected; extra edges give loops and choices.
  std::sort(grid.begin(), grid.end(),
            [](const GridEdge& x, const GridEdge& y) { return x.key < y.key; });
  UnionFind uf(n * n);
  std::vector<GridEdge> keep;
  for (const auto& g : grid) {
    const bool tree_edge = uf.Unite(g.a, g.b);
    if (tree_edge || g.avenue || rng_.Chance(0.55)) keep.push_back(g);
  }
  for (int j = 0; j + 1 < n; ++j) {
    for (int i = 0; i + 1 < n; ++i) {
      if (!rng_.Chance(0.12)) continue;
      if (rng_.Chance(0.5))
        keep.push_back({id(i, j), id(i + 1, j + 1), false, 0});
      else
        keep.push_back({id(i + 1, j), id(i, j + 1), false, 0});
    }
  }
  for (const auto& g : keep) {
    ++grid_degree_[g.a];
    ++grid_degree_[g.b];
    const double width = g.avenue ? rng_.Uniform(3.0, 4.0) : rng_.Uniform(1.5, 3.0);
    const Eigen::Vector2d a = nodes[g.a].p, b = nodes[g.b].p;
    const double len = (b - a).norm();
    const Eigen::Vector2d left = Eigen::Vector2d(-(b - a).y(), (b - a).x()) / len;
    // Gentle curves: a smooth lateral bend that vanishes at both junctions.
    const double bend = g.avenue ? 0.3 : 1.0;
    const double a1 = bend * rng_.Uniform(-0.07, 0.07) * len;
    const double a2 = bend * rng_.Uniform(-0.03, 0.03) * len;
    const int pieces = std::max(1, static_cast<int>(std::lround(len / 12.0)));
    int prev = g.a;
    for (int k = 1; k <= pieces; ++k) {
      int next = g.b;
      if (k < pieces) {
        const double t = static_cast<double>(k) / pieces;
        next =
            AddNode(a + t * (b - a) + left * (a1 * std::sin(kPi * t) + a2 * std::sin(2 * kPi * t)));
      }
      edges.push_back({prev, next, width});
      prev = next;
    }
  }
}

void Generator::Plazas() {
  const int want = 1 + static_cast<int>(o_.size_m / 200.0);
  for (int attempt = 0; attempt < 200 && static_cast<int>(plazas.size()) < want; ++attempt) {
    const int k = rng_.Int(static_cast<int>(nodes.size()));
    if (grid_degree_[k] < 3) continue;
    const Plaza z{nodes[k].p, rng_.Uniform(6.0, 11.0)};
    if (InsetDistance(z.center) < z.radius_m + 5) continue;
    bool ok = true;
    for (const auto& q : plazas)
      ok = ok && (q.center - z.center).norm() > q.radius_m + z.radius_m + 10;
    if (ok) plazas.push_back(z);
  }
}

void Generator::Buildings() {
  for (int attempt = 0; attempt < 400 * std::max(1, o_.buildings) &&
                        static_cast<int>(buildings.size()) < o_.buildings;
       ++attempt) {
    const Eigen::Vector2d c = UniformPoint(15);
    const double w = rng_.Uniform(10, 32), d = rng_.Uniform(9, 26);
    double angle = rng_.Uniform(0, kPi);
    if (rng_.Chance(0.7)) {  // most buildings line up with the nearest path
      double best = 1e18;
      for (const auto& e : edges) {
        const double dist = SegmentDistance(c, nodes[e.a].p, nodes[e.b].p);
        if (dist < best) {
          best = dist;
          const Eigen::Vector2d v = nodes[e.b].p - nodes[e.a].p;
          angle = std::atan2(v.y(), v.x());
        }
      }
    }
    // A rectangle, sometimes with chamfered corners (still convex, counter-clockwise).
    std::vector<Eigen::Vector2d> local;
    const std::array<Eigen::Vector2d, 4> corners = {
        Eigen::Vector2d(-w / 2, -d / 2), Eigen::Vector2d(w / 2, -d / 2),
        Eigen::Vector2d(w / 2, d / 2), Eigen::Vector2d(-w / 2, d / 2)};
    const bool chamfer = rng_.Chance(0.35);
    const double cut = rng_.Uniform(1.5, 0.3 * std::min(w, d));
    for (int k = 0; k < 4; ++k) {
      const bool cut_this = chamfer && (k % 2 == 0 || rng_.Chance(0.5));
      if (!cut_this) {
        local.push_back(corners[k]);
        continue;
      }
      const Eigen::Vector2d prev = corners[(k + 3) % 4], next = corners[(k + 1) % 4];
      local.push_back(corners[k] + cut * (prev - corners[k]).normalized());
      local.push_back(corners[k] + cut * (next - corners[k]).normalized());
    }
    Building b;
    const double cs = std::cos(angle), sn = std::sin(angle);
    bool ok = true;
    for (const auto& v : local) {
      const Eigen::Vector2d p =
          c + Eigen::Vector2d(cs * v.x() - sn * v.y(), sn * v.x() + cs * v.y());
      ok = ok && InsetDistance(p) > 6;
      b.footprint.push_back(p);
    }
    if (!ok) continue;
    for (const auto& e : edges) {
      if (SegmentPolygonDistance(nodes[e.a].p, nodes[e.b].p, b.footprint) < 0.5 * e.width_m + 3.5) {
        ok = false;
        break;
      }
    }
    for (size_t i = 0; ok && i < plazas.size(); ++i) {
      ok = PolygonSignedDistance(b.footprint, plazas[i].center) > plazas[i].radius_m + 3;
    }
    for (size_t i = 0; ok && i < buildings.size(); ++i) {
      for (const auto& v : b.footprint)
        ok = ok && PolygonSignedDistance(buildings[i].footprint, v) > 5;
      for (const auto& v : buildings[i].footprint)
        ok = ok && PolygonSignedDistance(b.footprint, v) > 5;
    }
    if (!ok) continue;
    b.height_m = 4.0 + 16.0 * std::pow(rng_.Uniform(0, 1), 1.4);
    const auto& base = kWallColours[rng_.Int(static_cast<int>(kWallColours.size()))];
    for (int ch = 0; ch < 3; ++ch) {
      b.color[ch] = static_cast<uint8_t>(
          std::clamp(base[ch] + static_cast<int>(rng_.Uniform(-12, 12)), 0, 255));
    }
    buildings.push_back(std::move(b));
  }
}

void Generator::Trees() {
  int placed = 0;
  for (int attempt = 0; attempt < 60 * std::max(1, o_.trees) && placed < o_.trees; ++attempt) {
    Prop t;
    t.kind = PropKind::kTree;
    t.radius_m = rng_.Uniform(0.15, 0.3);
    t.height_m = rng_.Uniform(4.0, 11.0);
    // Most trees line the paths, the rest stand in the grass.
    t.center = rng_.Chance(0.6)
                   ? BesidePath(rng_.Uniform(1.2, 3.5), nullptr, 2.0)
                   : UniformPoint();
    if (InsetDistance(t.center) < 2.0 || PathExcess(t.center) < t.radius_m + 0.8 ||
        PlazaExcess(t.center) < t.radius_m + 1.0 || BuildingDistance(t.center) < 1.5 ||
        !PropsClear(t.center, t.radius_m, 1.0, 2.5, true)) {
      continue;
    }
    props.push_back(t);
    ++placed;
  }
}

void Generator::Poles() {
  int placed = 0;
  for (int attempt = 0; attempt < 60 * std::max(1, o_.poles) && placed < o_.poles; ++attempt) {
    Prop p;
    p.kind = PropKind::kPole;
    p.radius_m = rng_.Uniform(0.05, 0.09);
    p.height_m = rng_.Uniform(3.0, 6.0);
    p.center = BesidePath(rng_.Uniform(0.3, 0.7), nullptr, 1.0);
    if (InsetDistance(p.center) < 1.0 || PathExcess(p.center) < p.radius_m + 0.2 ||
        PlazaExcess(p.center) < p.radius_m + 0.2 || BuildingDistance(p.center) < 1.0 ||
        !PropsClear(p.center, p.radius_m, 1.5, 1.5, false)) {
      continue;
    }
    props.push_back(p);
    ++placed;
  }
}

void Generator::Benches() {
  int placed = 0;
  for (int attempt = 0; attempt < 60 * std::max(1, o_.benches) && placed < o_.benches; ++attempt) {
    Prop b;
    b.kind = PropKind::kBench;
    b.length_m = rng_.Uniform(1.4, 2.0);
    b.width_m = rng_.Uniform(0.5, 0.65);
    b.height_m = rng_.Uniform(0.75, 0.95);
    b.radius_m = 0.5 * b.width_m;
    b.center = BesidePath(rng_.Uniform(0.35, 0.6) + 0.5 * b.width_m, &b.heading_rad, 3.0);
    bool ok = InsetDistance(b.center) > 2.0 && PlazaExcess(b.center) > 1.5 &&
              BuildingDistance(b.center) > 2.0 &&
              PropsClear(b.center, PropBoundingRadius(b), 1.0, 1.0, false) &&
              PathExcess(b.center) > 0.5 * b.width_m + 0.3;
    const double c = std::cos(b.heading_rad), s = std::sin(b.heading_rad);
    for (int k = 0; ok && k < 4; ++k) {
      const double lx = (k & 1 ? 0.5 : -0.5) * b.length_m, ly = (k & 2 ? 0.5 : -0.5) * b.width_m;
      ok = PathExcess(b.center + Eigen::Vector2d(c * lx - s * ly, s * lx + c * ly)) > 0.25;
    }
    if (!ok) continue;
    props.push_back(b);
    ++placed;
  }
}

void Generator::Pedestrians() {
  adj_.assign(nodes.size(), {});
  for (const auto& e : edges) adj_[e.a].push_back(e.b), adj_[e.b].push_back(e.a);
  auto walk_length = [&](const std::vector<int>& loop) {
    double len = 0;
    for (size_t k = 0; k < loop.size(); ++k) {
      len += (nodes[loop[(k + 1) % loop.size()]].p - nodes[loop[k]].p).norm();
    }
    return len;
  };
  for (int i = 0; i < o_.pedestrians && !edges.empty(); ++i) {
    Pedestrian ped;
    // A random walk that never turns straight back (except at dead ends) until it closes on
    // itself; the closed part is the loop. Too short or too long: try again.
    for (int tries = 0; tries < 30 && ped.loop.empty(); ++tries) {
      int cur = edges[rng_.Int(static_cast<int>(edges.size()))].a, prev = -1;
      std::vector<int> walk{cur};
      std::vector<int> seen_at(nodes.size(), -1);
      seen_at[cur] = 0;
      for (int step = 0; step < 600; ++step) {
        std::vector<int> options;
        for (int nb : adj_[cur])
          if (nb != prev) options.push_back(nb);
        if (options.empty()) options = adj_[cur];
        const int next = options[rng_.Int(static_cast<int>(options.size()))];
        if (seen_at[next] >= 0) {
          std::vector<int> loop(walk.begin() + seen_at[next], walk.end());
          const double len = walk_length(loop);
          if (loop.size() >= 2 && len >= 60 && len <= 700) {
            ped.loop = std::move(loop);
            break;
          }
        }
        seen_at[next] = static_cast<int>(walk.size());
        walk.push_back(next);
        prev = cur;
        cur = next;
      }
      if (ped.loop.empty() && tries == 29) {
        // Out and back along the start of the walk.
        const int m = std::min<int>(static_cast<int>(walk.size()) - 1, 10);
        ped.loop.assign(walk.begin(), walk.begin() + m + 1);
        for (int k = m - 1; k >= 1; --k) ped.loop.push_back(walk[k]);
      }
    }
    ped.speed_mps = rng_.Uniform(0.8, 1.6);
    ped.phase_m = rng_.Uniform(0, walk_length(ped.loop));
    ped.radius_m = rng_.Uniform(0.25, 0.35);
    ped.height_m = rng_.Uniform(1.5, 1.9);
    const auto& c = kClothes[rng_.Int(static_cast<int>(kClothes.size()))];
    ped.color = cv::Vec3b(static_cast<uint8_t>(c[0]), static_cast<uint8_t>(c[1]),
                          static_cast<uint8_t>(c[2]));
    pedestrians.push_back(std::move(ped));
  }
}

}  // namespace

World World::Generate(uint64_t seed, const WorldOptions& options) {
  if (!(options.size_m >= 50.0 && options.size_m <= 5000.0)) {
    throw std::invalid_argument("WorldOptions.size_m must be in [50, 5000] m, got " +
                                std::to_string(options.size_m));
  }
  if (!(options.raster_m_per_px >= 0.02 && options.raster_m_per_px <= 2.0)) {
    throw std::invalid_argument("WorldOptions.raster_m_per_px must be in [0.02, 2], got " +
                                std::to_string(options.raster_m_per_px));
  }
  if (options.buildings < 0 || options.trees < 0 || options.poles < 0 || options.benches < 0 ||
      options.pedestrians < 0) {
    throw std::invalid_argument("WorldOptions counts must not be negative");
  }
  Generator g(seed, options);
  const Site& site = kSites[g.rng_.Int(static_cast<int>(kSites.size()))];
  const double lat = site.lat_deg + g.rng_.Uniform(-0.003, 0.003);
  const double lon = site.lon_deg + g.rng_.Uniform(-0.003, 0.003) / std::cos(lat * kPi / 180);
  g.Paths();
  g.Plazas();
  g.Buildings();
  g.Trees();
  g.Poles();
  g.Benches();
  g.Pedestrians();

  World w;
  w.seed_ = seed;
  w.options_ = options;
  w.frame_ = geo::LocalFrame(geo::LatLon{lat, lon, site.alt_m});
  w.nodes_ = std::move(g.nodes);
  w.edges_ = std::move(g.edges);
  w.plazas_ = std::move(g.plazas);
  w.buildings_ = std::move(g.buildings);
  w.props_ = std::move(g.props);
  w.pedestrians_ = std::move(g.pedestrians);
  w.BuildIndex();
  w.Rasterize();
  return w;
}

Pose2 World::StartPose(int rover_index) const {
  if (rover_index < 0) throw std::invalid_argument("StartPose: negative rover index");
  if (edges_.empty()) return Pose2{};
  std::vector<double> cum;
  for (const auto& e : edges_) {
    cum.push_back((cum.empty() ? 0.0 : cum.back()) + (nodes_[e.b].p - nodes_[e.a].p).norm());
  }
  // Poses 0..i are drawn in order, each from its own stream, so pose i never depends on how
  // many poses a caller asked for before, and each keeps its distance from the earlier ones.
  std::vector<Pose2> poses;
  for (int i = 0; i <= rover_index; ++i) {
    Rng rng(internal::Mix64(seed_ * 0x9e3779b97f4a7c15ULL + static_cast<uint64_t>(i) + 1));
    Pose2 chosen{};
    bool found = false;
    for (int attempt = 0; attempt < 2000 && !found; ++attempt) {
      const bool relax = attempt >= 1000;  // crowded small worlds: drop the spacing rule
      const double s = rng.Uniform(0, cum.back());
      const size_t k = std::min<size_t>(std::lower_bound(cum.begin(), cum.end(), s) - cum.begin(),
                                        edges_.size() - 1);
      const Eigen::Vector2d a = nodes_[edges_[k].a].p, b = nodes_[edges_[k].b].p;
      const double len = (b - a).norm();
      if (len < 1e-6) continue;
      const double t = rng.Uniform(std::min(0.5, 1.5 / len), std::max(0.5, 1.0 - 1.5 / len));
      const Eigen::Vector2d p = a + t * (b - a);
      double heading = std::atan2(b.y() - a.y(), b.x() - a.x());
      if (rng.Chance(0.5)) heading = WrapAngle(heading + kPi);
      if (StaticClearance(p) < 0.8) continue;
      bool people_clear = true;
      for (size_t j = 0; j < pedestrians_.size(); ++j) {
        people_clear = people_clear && (PedestrianPosition(static_cast<int>(j), 0.0) - p).norm() >
                                           2.0 + pedestrians_[j].radius_m;
      }
      if (!people_clear) continue;
      bool spaced = true;
      for (const auto& q : poses) spaced = spaced && (q.translation() - p).norm() > 4.0;
      if (!spaced && !relax) continue;
      chosen = Pose2{p.x(), p.y(), heading};
      found = true;
    }
    if (!found) {
      throw std::runtime_error("StartPose: no clear spot on the paths for rover " +
                               std::to_string(i));
    }
    poses.push_back(chosen);
  }
  return poses.back();
}

std::vector<Eigen::Vector2d> World::PathWalk(const Eigen::Vector2d& from, double length_m,
                                             std::mt19937_64& rng) const {
  std::vector<Eigen::Vector2d> out;
  if (nodes_.empty()) return out;
  std::vector<std::vector<int>> adj(nodes_.size());
  for (const auto& e : edges_) adj[e.a].push_back(e.b), adj[e.b].push_back(e.a);
  int cur = 0;
  for (size_t i = 1; i < nodes_.size(); ++i) {
    if ((nodes_[i].p - from).squaredNorm() < (nodes_[cur].p - from).squaredNorm())
      cur = static_cast<int>(i);
  }
  out.push_back(nodes_[cur].p);
  int prev = -1;
  double remaining = length_m;
  while (remaining > 1e-9 && !adj[cur].empty()) {
    std::vector<int> options;
    for (int nb : adj[cur])
      if (nb != prev) options.push_back(nb);
    if (options.empty()) options = adj[cur];  // dead end: the only way is back
    const int next = options[rng() % options.size()];
    const Eigen::Vector2d a = nodes_[cur].p, b = nodes_[next].p;
    const double len = (b - a).norm();
    const double go = std::min(len, remaining);
    const int steps = std::max(1, static_cast<int>(std::ceil(go / 1.0)));
    for (int k = 1; k <= steps; ++k)
      out.push_back(a + (b - a) * (go * k / steps / std::max(len, 1e-12)));
    remaining -= go;
    prev = cur;
    cur = next;
  }
  return out;
}

}  // namespace erz::sim
