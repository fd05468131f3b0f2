// Trial generation (eval/trials.h): starts on paths, random walks along the path network and
// shortest paths between places on it.
#include "eval/trials.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <numbers>
#include <random>
#include <stdexcept>
#include <string>

#include "common/random.h"
#include "sim/path_graph.h"

namespace erz::eval {
namespace {

constexpr double kEndMarginM = 1.5;  // starts keep this far from an edge's ends
constexpr int kMaxDraws = 400;

// A place on the network: edge k at fraction t from node a to node b.
struct Place {
  int edge = 0;
  double t = 0;
};

// The path graph with places on its edges.
class Network {
 public:
  explicit Network(const sim::World& world) : graph_(world) {}

  int edges() const { return graph_.edge_count(); }
  double length(int k) const { return graph_.length_m(k); }
  Eigen::Vector2d node(int i) const { return graph_.node(i); }
  int a(int k) const { return graph_.a(k); }
  int b(int k) const { return graph_.b(k); }
  Eigen::Vector2d At(const Place& p) const {
    return node(a(p.edge)) + p.t * (node(b(p.edge)) - node(a(p.edge)));
  }
  const std::vector<sim::PathGraph::Arc>& neighbours(int n) const { return graph_.arcs(n); }

  // Shortest path between two places: its polyline (from, nodes..., to) and length.
  double ShortestPath(const Place& from, const Place& to,
                      std::vector<Eigen::Vector2d>* polyline) const {
    const Eigen::Vector2d p_from = At(from), p_to = At(to);
    // Along the shared edge directly (a straight segment: nothing around it is shorter).
    double best = std::numeric_limits<double>::infinity();
    if (from.edge == to.edge) best = std::abs(from.t - to.t) * length(from.edge);
    // Through the network, from either end of the start edge to either end of the goal edge.
    const sim::PathEnd starts[] = {{a(from.edge), from.t * length(from.edge)},
                                   {b(from.edge), (1 - from.t) * length(from.edge)}};
    const sim::PathEnd goals[] = {{a(to.edge), to.t * length(to.edge)},
                                  {b(to.edge), (1 - to.t) * length(to.edge)}};
    const sim::NodePath through = sim::ShortestNodePath(graph_, starts, goals);
    const double via = through.length_m;
    if (polyline) polyline->clear();
    if (best <= via) {
      if (polyline) *polyline = {p_from, p_to};
      return best;
    }
    if (!std::isfinite(via)) return via;
    if (polyline) {
      polyline->push_back(p_from);
      for (int u : through.nodes) polyline->push_back(node(u));
      polyline->push_back(p_to);
    }
    return via;
  }

 private:
  sim::PathGraph graph_;
};

// Clear of static obstacles and far enough inside the geofence.
bool ClearPlace(const sim::World& world, const Eigen::Vector2d& p, const TrialOptions& o) {
  const double h = 0.5 * world.options().size_m - o.geofence_margin_m - o.fence_clearance_m;
  return world.StaticClearance(p) >= o.start_clearance_m && std::abs(p.x()) <= h &&
         std::abs(p.y()) <= h;
}

// A start: a place on an edge, heading toward node b (toward_b) or a.
struct Start {
  Place place;
  bool toward_b = true;
  Pose2 pose;
};

std::optional<Start> DrawStart(const sim::World& world, const Network& net, const TrialOptions& o,
                               std::mt19937_64& rng) {
  std::vector<double> cum;
  for (int k = 0; k < net.edges(); ++k)
    cum.push_back((cum.empty() ? 0 : cum.back()) + net.length(k));
  for (int attempt = 0; attempt < 200; ++attempt) {
    const double s = rnd::Uniform(rng, 0, cum.back());
    const int k = static_cast<int>(std::min<std::ptrdiff_t>(
        std::lower_bound(cum.begin(), cum.end(), s) - cum.begin(), net.edges() - 1));
    const double len = net.length(k);
    if (len < 2 * kEndMarginM + 0.5) continue;
    Start st;
    st.place = {k, rnd::Uniform(rng, kEndMarginM / len, 1 - kEndMarginM / len)};
    st.toward_b = rnd::Chance(rng, 0.5);
    const Eigen::Vector2d p = net.At(st.place);
    const Eigen::Vector2d dir =
        (net.node(net.b(k)) - net.node(net.a(k))) * (st.toward_b ? 1.0 : -1.0);
    if (!ClearPlace(world, p, o)) continue;
    bool people_clear = true;
    for (std::size_t j = 0; j < world.pedestrians().size() && people_clear; ++j) {
      people_clear = (world.PedestrianPosition(static_cast<int>(j), 0.0) - p).norm() > 3.0;
    }
    if (!people_clear) continue;
    st.pose = {p.x(), p.y(), std::atan2(dir.y(), dir.x())};
    return st;
  }
  return std::nullopt;
}

// Walks `length_m` along the network from the start, first along its edge in its heading
// direction, then at each node to a random neighbour other than the one it came from (unless at
// a dead end). Returns the places at the given arc lengths (increasing, each <= length_m).
std::vector<Place> Walk(const Network& net, const Start& start, const std::vector<double>& at_m,
                        std::mt19937_64& rng) {
  std::vector<Place> out;
  std::size_t next = 0;
  double walked = 0;
  // The first piece: from the start to the node ahead.
  int edge = start.place.edge;
  double t0 = start.place.t;
  int to = start.toward_b ? net.b(edge) : net.a(edge);
  int from = start.toward_b ? net.a(edge) : net.b(edge);
  for (int guard = 0; next < at_m.size() && guard < 100000; ++guard) {
    const double len = net.length(edge);
    const double t_end = to == net.b(edge) ? 1.0 : 0.0;
    const double piece = std::abs(t_end - t0) * len;
    while (next < at_m.size() && at_m[next] <= walked + piece + 1e-9) {
      const double u = piece > 1e-12 ? (at_m[next] - walked) / piece : 1.0;
      out.push_back({edge, t0 + (t_end - t0) * std::clamp(u, 0.0, 1.0)});
      ++next;
    }
    walked += piece;
    // Next edge: any neighbour of `to` but back to `from` (unless nothing else).
    std::vector<sim::PathGraph::Arc> options;
    for (const auto& nb : net.neighbours(to)) {
      if (nb.node != from) options.push_back(nb);
    }
    if (options.empty()) options = net.neighbours(to);
    if (options.empty()) break;
    const auto [node, k] = options[rng() % options.size()];
    from = to;
    to = node;
    edge = k;
    t0 = net.a(k) == from ? 0.0 : 1.0;
  }
  return out;
}

std::vector<geo::LatLon> Geofence(const sim::World& world, double margin_m) {
  const double h = 0.5 * world.options().size_m - margin_m;
  std::vector<geo::LatLon> fence;
  for (const auto& [x, y] : {std::pair{-h, -h}, {h, -h}, {h, h}, {-h, h}}) {
    fence.push_back(world.frame().ToLatLon({x, y, 0}));
  }
  return fence;
}

Trial Finish(const sim::World& world, const TrialOptions& o, Trial t) {
  for (const Eigen::Vector2d& g : t.goals) {
    const geo::LatLon ll = world.frame().ToLatLon({g.x(), g.y(), 0});
    mission::MissionWaypoint w;
    w.lat_deg = ll.lat_deg;
    w.lon_deg = ll.lon_deg;
    t.waypoints.push_back(w);
  }
  t.path_length_m = PolylineLength(t.path);
  t.time_limit_s = o.time_limit_factor * t.path_length_m / o.limit_speed_mps;
  t.geofence = Geofence(world, o.geofence_margin_m);
  return t;
}

std::string TrialId(std::uint64_t world_seed, TrialKind kind, int index) {
  return "w" + std::to_string(world_seed) + "-" + TrialKindName(kind) + "-" + std::to_string(index);
}

Trial MakeGoalTrial(const sim::World& world, const Network& net, const TrialOptions& o, int index) {
  std::mt19937_64 rng(rnd::MixSeed(world.seed(), static_cast<uint64_t>(index), 0x60A1));
  std::optional<Start> start;
  for (int draw = 0; draw < kMaxDraws; ++draw) {
    if (draw % 20 == 0) start = DrawStart(world, net, o, rng);
    if (!start) continue;
    const double want = rnd::Uniform(rng, o.goal_min_m, o.goal_max_m);
    const std::vector<Place> end = Walk(net, *start, {want}, rng);
    if (end.empty()) continue;
    std::vector<Eigen::Vector2d> path;
    const double d = net.ShortestPath(start->place, end[0], &path);
    if (!(d >= o.goal_min_m && d <= o.goal_max_m)) continue;
    if (!ClearPlace(world, path.back(), o)) continue;
    Trial t;
    t.id = TrialId(world.seed(), TrialKind::kGoal, index);
    t.world_seed = world.seed();
    t.kind = TrialKind::kGoal;
    t.index = index;
    t.start = start->pose;
    t.goals = {path.back()};
    t.path = std::move(path);
    t.sensor_seed = rnd::MixSeed(world.seed(), static_cast<uint64_t>(index), 0x5E45);
    return Finish(world, o, std::move(t));
  }
  throw std::runtime_error("MakeTrials: world " + std::to_string(world.seed()) +
                           ": no goal trial " + std::to_string(index) +
                           " with a path distance in [" + std::to_string(o.goal_min_m) + ", " +
                           std::to_string(o.goal_max_m) + "] m found");
}

Trial MakeRouteTrial(const sim::World& world, const Network& net, const TrialOptions& o,
                     int index) {
  std::mt19937_64 rng(rnd::MixSeed(world.seed(), static_cast<uint64_t>(index), 0x4077E));
  const int n = std::max(1, static_cast<int>(std::lround(o.route_length_m / o.subgoal_spacing_m)));
  std::vector<double> at;
  for (int k = 1; k <= n; ++k) at.push_back(o.route_length_m * k / n);
  std::optional<Start> start;
  for (int draw = 0; draw < kMaxDraws; ++draw) {
    if (draw % 10 == 0) start = DrawStart(world, net, o, rng);
    if (!start) continue;
    const std::vector<Place> places = Walk(net, *start, at, rng);
    if (static_cast<int>(places.size()) != n) continue;
    Trial t;
    t.path = {net.At(start->place)};
    Place from = start->place;
    bool ok = true;
    for (const Place& p : places) {
      std::vector<Eigen::Vector2d> piece;
      const double d = net.ShortestPath(from, p, &piece);
      // A walk that doubled back gives a subgoal much nearer than the spacing: draw again.
      if (!(d >= 0.6 * o.route_length_m / n) || !ClearPlace(world, piece.back(), o)) {
        ok = false;
        break;
      }
      t.path.insert(t.path.end(), piece.begin() + 1, piece.end());
      t.goals.push_back(piece.back());
      from = p;
    }
    if (!ok || PolylineLength(t.path) < 0.7 * o.route_length_m) continue;
    t.id = TrialId(world.seed(), TrialKind::kRoute, index);
    t.world_seed = world.seed();
    t.kind = TrialKind::kRoute;
    t.index = index;
    t.start = start->pose;
    t.sensor_seed = rnd::MixSeed(world.seed(), static_cast<uint64_t>(index), 0x5E46);
    return Finish(world, o, std::move(t));
  }
  throw std::runtime_error("MakeTrials: world " + std::to_string(world.seed()) +
                           ": no route trial " + std::to_string(index) + " of about " +
                           std::to_string(o.route_length_m) + " m found");
}

}  // namespace

const char* TrialKindName(TrialKind kind) { return kind == TrialKind::kGoal ? "goal" : "route"; }

double PolylineLength(const std::vector<Eigen::Vector2d>& path) {
  double s = 0;
  for (std::size_t i = 1; i < path.size(); ++i) s += (path[i] - path[i - 1]).norm();
  return s;
}

void TrialOptions::Validate() const {
  auto fail = [](const std::string& m) { throw std::invalid_argument("trial options: " + m); };
  if (goals_per_world < 0 || routes_per_world < 0) fail("trial counts must not be negative");
  if (!(goal_min_m > 0) || !(goal_max_m >= goal_min_m)) {
    fail("goal distances need 0 < goal_min_m <= goal_max_m, got [" + std::to_string(goal_min_m) +
         ", " + std::to_string(goal_max_m) + "]");
  }
  if (!(route_length_m > 0) || !(subgoal_spacing_m > 0)) {
    fail("route_length_m and subgoal_spacing_m must be > 0");
  }
  if (!(start_clearance_m >= 0)) fail("start_clearance_m must be >= 0");
  if (!(time_limit_factor > 0) || !(limit_speed_mps > 0)) {
    fail("time_limit_factor and limit_speed_mps must be > 0");
  }
  if (!(geofence_margin_m >= 0) || !(fence_clearance_m >= 0)) {
    fail("geofence_margin_m and fence_clearance_m must be >= 0");
  }
}

nlohmann::json TrialOptions::ToJson() const {
  return {{"goals_per_world", goals_per_world},
          {"routes_per_world", routes_per_world},
          {"goal_min_m", goal_min_m},
          {"goal_max_m", goal_max_m},
          {"route_length_m", route_length_m},
          {"subgoal_spacing_m", subgoal_spacing_m},
          {"start_clearance_m", start_clearance_m},
          {"time_limit_factor", time_limit_factor},
          {"limit_speed_mps", limit_speed_mps},
          {"geofence_margin_m", geofence_margin_m},
          {"fence_clearance_m", fence_clearance_m}};
}

nlohmann::json Trial::ToJson() const {
  nlohmann::json goals_json = nlohmann::json::array();
  for (std::size_t i = 0; i < goals.size(); ++i) {
    goals_json.push_back({{"x_m", goals[i].x()},
                          {"y_m", goals[i].y()},
                          {"lat", waypoints[i].lat_deg},
                          {"lon", waypoints[i].lon_deg}});
  }
  return {{"id", id},
          {"world_seed", world_seed},
          {"kind", TrialKindName(kind)},
          {"index", index},
          {"start", {{"x_m", start.x_m}, {"y_m", start.y_m}, {"theta_rad", start.theta_rad}}},
          {"goals", goals_json},
          {"path_length_m", path_length_m},
          {"time_limit_s", time_limit_s},
          {"sensor_seed", sensor_seed}};
}

std::vector<Trial> MakeTrials(const sim::World& world, const TrialOptions& options) {
  options.Validate();
  if (world.edges().empty()) {
    throw std::runtime_error("MakeTrials: world " + std::to_string(world.seed()) + " has no paths");
  }
  const Network net(world);
  std::vector<Trial> trials;
  for (int i = 0; i < options.goals_per_world; ++i) {
    trials.push_back(MakeGoalTrial(world, net, options, i));
  }
  for (int i = 0; i < options.routes_per_world; ++i) {
    trials.push_back(MakeRouteTrial(world, net, options, i));
  }
  return trials;
}

}  // namespace erz::eval
