// Tests for the generated world: determinism, file round trip, geo-anchoring, path network,
// start poses, walks, collision and clearance queries, and the map image's geo-reference.
#include "sim/world.h"

#include <gtest/gtest.h>

#include <cmath>
#include <deque>
#include <filesystem>
#include <fstream>
#include <opencv2/imgcodecs.hpp>
#include <random>

namespace erz::sim {
namespace {

// Small worlds keep the suite fast; one default-sized world checks the real configuration.
WorldOptions Small() {
  WorldOptions o;
  o.size_m = 200;
  o.buildings = 6;
  o.trees = 50;
  o.poles = 15;
  o.benches = 10;
  o.pedestrians = 8;
  return o;
}

const World& DefaultWorld() {
  static const World w = World::Generate(7);
  return w;
}

std::filesystem::path TempDir() {
  auto dir = std::filesystem::temp_directory_path() /
             ("world_test_" + std::to_string(std::random_device{}()));
  std::filesystem::create_directories(dir);
  return dir;
}

bool OnPath(const World& w, const Eigen::Vector2d& p) {
  const Surface s = w.SurfaceAt(p);
  return s == Surface::kPath || s == Surface::kPlaza;
}

TEST(WorldTest, SameSeedSameWorldDifferentSeedDifferentWorld) {
  const World a = World::Generate(11, Small());
  const World b = World::Generate(11, Small());
  const World c = World::Generate(12, Small());
  EXPECT_EQ(a.ToJson(), b.ToJson());
  EXPECT_NE(a.ToJson(), c.ToJson());
  EXPECT_EQ(cv::norm(a.ground_texture(), b.ground_texture(), cv::NORM_INF), 0.0);
}

TEST(WorldTest, DefaultWorldHasRequestedContent) {
  const World& w = DefaultWorld();
  const WorldOptions& o = w.options();
  EXPECT_EQ(static_cast<int>(w.buildings().size()), o.buildings);
  int trees = 0, poles = 0, benches = 0;
  for (const auto& p : w.props()) {
    trees += p.kind == PropKind::kTree;
    poles += p.kind == PropKind::kPole;
    benches += p.kind == PropKind::kBench;
  }
  EXPECT_GE(trees, o.trees * 9 / 10);
  EXPECT_GE(poles, o.poles * 9 / 10);
  EXPECT_GE(benches, o.benches * 9 / 10);
  EXPECT_EQ(static_cast<int>(w.pedestrians().size()), o.pedestrians);
  for (const auto& e : w.edges()) {
    EXPECT_GE(e.width_m, 1.5);
    EXPECT_LE(e.width_m, 4.0);
  }
  for (const auto& b : w.buildings()) {
    EXPECT_GE(b.height_m, 4.0);
    EXPECT_LE(b.height_m, 20.0);
  }
  const int n = static_cast<int>(std::lround(o.size_m / o.raster_m_per_px));
  EXPECT_EQ(w.ground_texture().rows, n);
  EXPECT_EQ(w.ground_texture().cols, n);
  EXPECT_GT(w.ground_pyramid().size(), 4u);
}

TEST(WorldTest, SaveLoadRoundTrip) {
  const World a = World::Generate(21, Small());
  const auto dir = TempDir();
  const auto file = dir / "world.json";
  a.Save(file);
  const World b = World::Load(file);
  EXPECT_EQ(a.ToJson(), b.ToJson());
  EXPECT_EQ(cv::norm(a.ground_texture(), b.ground_texture(), cv::NORM_INF), 0.0);
  EXPECT_EQ(a.PedestrianPosition(0, 12.5), b.PedestrianPosition(0, 12.5));
  std::filesystem::remove_all(dir);
}

TEST(WorldTest, LoadErrorsNameTheFileAndProblem) {
  const auto dir = TempDir();
  const auto bad = dir / "bad.json";
  { std::ofstream(bad) << "{ not json"; }
  try {
    World::Load(bad);
    FAIL() << "expected an exception";
  } catch (const std::runtime_error& e) {
    EXPECT_NE(std::string(e.what()).find("bad.json"), std::string::npos) << e.what();
  }
  const auto wrong = dir / "wrong.json";
  { std::ofstream(wrong) << R"({"nodes": [[0, 0], [5, 0]], "edges": [{"a": 0, "b": 9}]})"; }
  try {
    World::Load(wrong);
    FAIL() << "expected an exception";
  } catch (const std::runtime_error& e) {
    const std::string what = e.what();
    EXPECT_NE(what.find("wrong.json"), std::string::npos) << what;
    EXPECT_NE(what.find("edges[0]"), std::string::npos) << what;
  }
  EXPECT_THROW(World::Load(dir / "missing.json"), std::runtime_error);
  std::filesystem::remove_all(dir);
}

TEST(WorldTest, AnchorIsAValidLatLonAndSeedsPickDifferentPlaces) {
  std::set<long> places;
  for (uint64_t seed = 1; seed <= 6; ++seed) {
    WorldOptions o = Small();
    o.size_m = 60;
    o.buildings = o.trees = o.poles = o.benches = o.pedestrians = 0;
    o.raster_m_per_px = 0.5;
    const World w = World::Generate(seed, o);
    const auto& a = w.frame().origin();
    EXPECT_TRUE(geo::IsValidLatLon(a.lat_deg, a.lon_deg));
    EXPECT_GT(std::abs(a.lat_deg) + std::abs(a.lon_deg), 1.0);  // not the (0, 0) default
    places.insert(std::lround(a.lat_deg * 10) * 10000 + std::lround(a.lon_deg * 10));
  }
  EXPECT_GE(places.size(), 2u);
}

TEST(WorldTest, PathGraphIsConnected) {
  const World& w = DefaultWorld();
  ASSERT_FALSE(w.nodes().empty());
  std::vector<std::vector<int>> adj(w.nodes().size());
  for (const auto& e : w.edges()) adj[e.a].push_back(e.b), adj[e.b].push_back(e.a);
  std::vector<bool> seen(w.nodes().size(), false);
  std::deque<int> queue{0};
  seen[0] = true;
  size_t count = 1;
  while (!queue.empty()) {
    const int k = queue.front();
    queue.pop_front();
    for (int nb : adj[k]) {
      if (!seen[nb]) seen[nb] = true, ++count, queue.push_back(nb);
    }
  }
  EXPECT_EQ(count, w.nodes().size());
  // Path centre lines are path surface.
  for (const auto& e : w.edges()) {
    EXPECT_TRUE(OnPath(w, 0.5 * (w.nodes()[e.a].p + w.nodes()[e.b].p)));
  }
}

TEST(WorldTest, PathCentreLinesAreMostlyPassable) {
  const World& w = DefaultWorld();
  int samples = 0, blocked = 0;
  for (const auto& e : w.edges()) {
    for (double t = 0.05; t < 1.0; t += 0.1) {
      const Eigen::Vector2d p = w.nodes()[e.a].p + t * (w.nodes()[e.b].p - w.nodes()[e.a].p);
      ++samples;
      blocked += w.StaticClearance(p) < 0.3;
    }
  }
  EXPECT_LT(blocked, samples / 100) << blocked << " of " << samples;
}

TEST(WorldTest, StartPosesAreOnPathsClearAndDistinct) {
  const World& w = DefaultWorld();
  std::vector<Pose2> poses;
  for (int i = 0; i < 8; ++i) {
    const Pose2 p = w.StartPose(i);
    EXPECT_TRUE(OnPath(w, p.translation())) << i;
    EXPECT_FALSE(w.Collision(p.translation(), 0.4, 0.0).has_value()) << i;
    EXPECT_GT(w.StaticClearance(p.translation()), 0.5);
    for (const auto& q : poses) EXPECT_GT((q.translation() - p.translation()).norm(), 1.0);
    poses.push_back(p);
    // Heading along the path: a point 2 m ahead is still on a path.
    const Eigen::Vector2d ahead =
        p.translation() + 1.0 * Eigen::Vector2d(std::cos(p.theta_rad), std::sin(p.theta_rad));
    EXPECT_TRUE(OnPath(w, ahead)) << i;
  }
  const Pose2 again = w.StartPose(3);
  EXPECT_EQ(again.x_m, poses[3].x_m);
  EXPECT_EQ(again.theta_rad, poses[3].theta_rad);
}

TEST(WorldTest, PathWalkHasTheRequestedLengthAndStaysOnPaths) {
  const World& w = DefaultWorld();
  std::mt19937_64 rng(5);
  for (double want : {50.0, 300.0}) {
    const auto walk = w.PathWalk(w.StartPose(0).translation(), want, rng);
    ASSERT_GE(walk.size(), 2u);
    double len = 0;
    for (size_t k = 1; k < walk.size(); ++k) {
      const double step = (walk[k] - walk[k - 1]).norm();
      EXPECT_LE(step, 1.01);
      len += step;
    }
    EXPECT_NEAR(len, want, 0.1 * want);
    int off = 0;
    for (const auto& p : walk) off += !OnPath(w, p);
    EXPECT_EQ(off, 0);
  }
}

TEST(WorldTest, CollisionFindsObstaclesAndNotFreeSpace) {
  const World& w = DefaultWorld();
  ASSERT_FALSE(w.buildings().empty());
  Eigen::Vector2d centre = Eigen::Vector2d::Zero();
  for (const auto& v : w.buildings()[0].footprint) centre += v;
  centre /= static_cast<double>(w.buildings()[0].footprint.size());
  auto hit = w.Collision(centre, 0.3, 0);
  ASSERT_TRUE(hit.has_value());
  EXPECT_EQ(hit->kind, "building");
  EXPECT_EQ(hit->index, 0);
  EXPECT_LT(w.StaticClearance(centre), 0);

  int tree = -1;
  for (size_t i = 0; i < w.props().size() && tree < 0; ++i) {
    if (w.props()[i].kind == PropKind::kTree) tree = static_cast<int>(i);
  }
  ASSERT_GE(tree, 0);
  const Prop& t = w.props()[tree];
  hit = w.Collision(t.center + Eigen::Vector2d(t.radius_m + 0.2, 0), 0.3, 0);
  ASSERT_TRUE(hit.has_value());
  EXPECT_EQ(hit->kind, "tree");
  EXPECT_EQ(hit->index, tree);
  EXPECT_NEAR(w.StaticClearance(t.center + Eigen::Vector2d(0, t.radius_m + 0.1)), 0.1, 1e-6);

  for (double ts : {0.0, 37.0}) {
    const Eigen::Vector2d q = w.PedestrianPosition(2, ts);
    hit = w.Collision(q + Eigen::Vector2d(0.1, 0), 0.2, ts);
    ASSERT_TRUE(hit.has_value());
    EXPECT_EQ(hit->kind, "pedestrian");
  }
  // Pedestrians move, and along paths.
  EXPECT_GT((w.PedestrianPosition(2, 0) - w.PedestrianPosition(2, 10)).norm(), 3.0);
  for (double ts = 0; ts < 200; ts += 7) EXPECT_TRUE(OnPath(w, w.PedestrianPosition(1, ts)));

  const Pose2 start = w.StartPose(0);
  EXPECT_FALSE(w.Collision(start.translation(), 0.3, 0).has_value());
  const double half = 0.5 * w.options().size_m;
  hit = w.Collision({half - 0.1, 0}, 0.3, 0);
  ASSERT_TRUE(hit.has_value());
  EXPECT_EQ(hit->kind, "boundary");
}

TEST(WorldTest, ClearanceMatchesBruteForce) {
  const World w = World::Generate(3, Small());
  std::mt19937_64 rng(1);
  std::uniform_real_distribution<double> uni(-100, 100);
  for (int k = 0; k < 200; ++k) {
    const double y = uni(rng);  // one draw per statement, y first (common/random.h)
    const Eigen::Vector2d p(uni(rng), y);
    double best = 100 - std::max(std::abs(p.x()), std::abs(p.y()));
    for (const auto& pr : w.props()) {
      if (pr.kind != PropKind::kBench) best = std::min(best, (p - pr.center).norm() - pr.radius_m);
    }
    const double c = w.StaticClearance(p);
    EXPECT_LE(c, best + 1e-9);
    // A disc just smaller than the clearance is free of static obstacles.
    if (c > 0.05) {
      auto hit = w.Collision(p, c - 0.01, 1e9);
      EXPECT_TRUE(!hit || hit->kind == "pedestrian");
    }
  }
}

TEST(WorldTest, MapImageSizeAndGeoReference) {
  const World& w = DefaultWorld();
  MapGeoRef ref;
  const cv::Mat map = w.MapImage(0.5, &ref);
  EXPECT_EQ(map.cols, 800);
  EXPECT_EQ(map.rows, 800);
  EXPECT_EQ(ref.width_px, 800);
  EXPECT_EQ(ref.height_px, 800);
  EXPECT_DOUBLE_EQ(ref.west_m, -200);
  EXPECT_DOUBLE_EQ(ref.north_m, 200);
  const geo::Enu nw = w.frame().ToEnu(ref.north_west);
  const geo::Enu se = w.frame().ToEnu(ref.south_east);
  EXPECT_NEAR(nw.east_m, -200, 0.01);
  EXPECT_NEAR(nw.north_m, 200, 0.01);
  EXPECT_NEAR(se.east_m, 200, 0.01);
  EXPECT_NEAR(se.north_m, -200, 0.01);
  EXPECT_GT(ref.north_west.lat_deg, ref.south_east.lat_deg);
  EXPECT_LT(ref.north_west.lon_deg, ref.south_east.lon_deg);
  EXPECT_EQ(ref.ToJson()["width_px"], 800);
  // The first building's centre is drawn in its colour.
  const Building& b = w.buildings()[0];
  Eigen::Vector2d c = Eigen::Vector2d::Zero();
  for (const auto& v : b.footprint) c += v;
  c /= static_cast<double>(b.footprint.size());
  const cv::Vec3b px = map.at<cv::Vec3b>(static_cast<int>((200 - c.y()) / 0.5),
                                         static_cast<int>((c.x() + 200) / 0.5));
  EXPECT_LT(cv::norm(cv::Vec3i(px) - cv::Vec3i(b.color)), 3.0);
  cv::imwrite((std::filesystem::temp_directory_path() / "erz_world_map.png").string(), map);
}

}  // namespace
}  // namespace erz::sim
