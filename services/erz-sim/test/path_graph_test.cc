// Tests for the path graph and its shortest paths: arcs and lengths, start and goal costs, the
// documented tie-breaking, disconnected goals, bad node indices, and agreement with an
// all-pairs search on a generated world.
#include "sim/path_graph.h"

#include <gtest/gtest.h>

#include <cmath>
#include <limits>
#include <stdexcept>
#include <vector>

#include "sim/world.h"

namespace erz::sim {
namespace {

// A 10 m square 0-1-2-3 (edges 0..3 in that order around it) and, apart from it, the edge 4-5.
//   3 --- 2
//   |     |      4 --- 5
//   0 --- 1
World Square() {
  nlohmann::json j;
  j["seed"] = 1;
  j["options"] = {{"size_m", 60.0}, {"raster_m_per_px", 0.5}};
  j["nodes"] = {{0, 0}, {10, 0}, {10, 10}, {0, 10}, {20, 20}, {25, 20}};
  j["edges"] = nlohmann::json::array();
  for (const auto& [a, b] : {std::pair{0, 1}, {1, 2}, {2, 3}, {3, 0}, {4, 5}}) {
    j["edges"].push_back({{"a", a}, {"b", b}});
  }
  return World::FromJson(j);
}

TEST(PathGraphTest, CopiesNodesEdgesAndArcsInEdgeOrder) {
  const World world = Square();
  const PathGraph g(world);
  ASSERT_EQ(g.node_count(), 6);
  ASSERT_EQ(g.edge_count(), 5);
  EXPECT_EQ(g.node(2), Eigen::Vector2d(10, 10));
  EXPECT_EQ(g.a(3), 3);
  EXPECT_EQ(g.b(3), 0);
  EXPECT_DOUBLE_EQ(g.length_m(0), 10.0);
  EXPECT_DOUBLE_EQ(g.length_m(4), 5.0);
  // Node 0 is the a of edge 0 and the b of edge 3: arcs in edge order.
  ASSERT_EQ(g.arcs(0).size(), 2u);
  EXPECT_EQ(g.arcs(0)[0].node, 1);
  EXPECT_EQ(g.arcs(0)[0].edge, 0);
  EXPECT_EQ(g.arcs(0)[1].node, 3);
  EXPECT_EQ(g.arcs(0)[1].edge, 3);
}

TEST(PathGraphTest, StartAndGoalCostsCount) {
  const PathGraph g(Square());
  // From a point on edge 1-2, 3 m from node 1, to a point on edge 3-0, 4 m from node 3: out by
  // node 1 and in by node 0 (3 + 10 + 6 = 19) beats out by 2 and in by 3 (7 + 10 + 4 = 21).
  const PathEnd starts[] = {{1, 3.0}, {2, 7.0}};
  const PathEnd goals[] = {{3, 4.0}, {0, 6.0}};
  const NodePath p = ShortestNodePath(g, starts, goals);
  EXPECT_EQ(p.nodes, (std::vector<int>{1, 0}));
  EXPECT_DOUBLE_EQ(p.length_m, 19.0);
}

TEST(PathGraphTest, TiesGoToLowerNodesAndToTheFirstGoal) {
  const PathGraph g(Square());
  const PathEnd from0[] = {{0, 0.0}};
  // 0-1-2 and 0-3-2 are both 20 m: node 1 settles before node 3, so it reaches 2 first.
  const PathEnd to2[] = {{2, 0.0}};
  const NodePath p = ShortestNodePath(g, from0, to2);
  EXPECT_EQ(p.nodes, (std::vector<int>{0, 1, 2}));
  EXPECT_DOUBLE_EQ(p.length_m, 20.0);
  // Goals 1 and 3 are both 10 m away: the first listed wins.
  const PathEnd one_then_three[] = {{1, 0.0}, {3, 0.0}};
  const PathEnd three_then_one[] = {{3, 0.0}, {1, 0.0}};
  EXPECT_EQ(ShortestNodePath(g, from0, one_then_three).nodes, (std::vector<int>{0, 1}));
  EXPECT_EQ(ShortestNodePath(g, from0, three_then_one).nodes, (std::vector<int>{0, 3}));
}

TEST(PathGraphTest, SameNodeRepeatedStartsAndUnreachableGoals) {
  const PathGraph g(Square());
  const PathEnd start2[] = {{2, 1.5}};
  const PathEnd goal2[] = {{2, 2.5}};
  const NodePath same = ShortestNodePath(g, start2, goal2);
  EXPECT_EQ(same.nodes, (std::vector<int>{2}));
  EXPECT_DOUBLE_EQ(same.length_m, 4.0);

  // A node given twice as a start keeps its lower cost.
  const PathEnd twice[] = {{0, 5.0}, {0, 2.0}};
  const PathEnd goal1[] = {{1, 0.0}};
  EXPECT_DOUBLE_EQ(ShortestNodePath(g, twice, goal1).length_m, 12.0);

  // The edge 4-5 is not connected to the square.
  const PathEnd goal5[] = {{5, 0.0}};
  const NodePath none = ShortestNodePath(g, start2, goal5);
  EXPECT_TRUE(none.nodes.empty());
  EXPECT_TRUE(std::isinf(none.length_m));
  EXPECT_TRUE(ShortestNodePath(g, start2, {}).nodes.empty());
}

TEST(PathGraphTest, RejectsNodesOutsideTheGraph) {
  const PathGraph g(Square());
  const PathEnd bad[] = {{6, 0.0}};
  const PathEnd ok[] = {{0, 0.0}};
  const PathEnd negative[] = {{-1, 0.0}};
  EXPECT_THROW(ShortestNodePath(g, bad, ok), std::out_of_range);
  EXPECT_THROW(ShortestNodePath(g, ok, negative), std::out_of_range);
}

TEST(PathGraphTest, AgreesWithAllPairsOnAGeneratedWorld) {
  const World world = World::Generate(11);
  const PathGraph g(world);
  const int n = g.node_count();
  ASSERT_GT(n, 10);
  // Floyd-Warshall over the same edge lengths.
  const double inf = std::numeric_limits<double>::infinity();
  std::vector<double> d(static_cast<std::size_t>(n) * n, inf);
  auto at = [&](int i, int j) -> double& { return d[static_cast<std::size_t>(i) * n + j]; };
  for (int i = 0; i < n; ++i) at(i, i) = 0;
  for (int k = 0; k < g.edge_count(); ++k) {
    at(g.a(k), g.b(k)) = std::min(at(g.a(k), g.b(k)), g.length_m(k));
    at(g.b(k), g.a(k)) = std::min(at(g.b(k), g.a(k)), g.length_m(k));
  }
  for (int k = 0; k < n; ++k)
    for (int i = 0; i < n; ++i)
      for (int j = 0; j < n; ++j) at(i, j) = std::min(at(i, j), at(i, k) + at(k, j));

  for (int i = 0; i < n; i += 7) {
    for (int j = 0; j < n; j += 5) {
      const PathEnd s[] = {{i, 0.0}};
      const PathEnd t[] = {{j, 0.0}};
      const NodePath p = ShortestNodePath(g, s, t);
      if (std::isinf(at(i, j))) {
        EXPECT_TRUE(p.nodes.empty()) << i << " -> " << j;
        continue;
      }
      ASSERT_FALSE(p.nodes.empty()) << i << " -> " << j;
      EXPECT_NEAR(p.length_m, at(i, j), 1e-9) << i << " -> " << j;
      EXPECT_EQ(p.nodes.front(), i);
      EXPECT_EQ(p.nodes.back(), j);
      // The nodes are joined by edges whose lengths add up to the length.
      double sum = 0;
      for (std::size_t k = 1; k < p.nodes.size(); ++k) {
        double step = inf;
        for (const PathGraph::Arc& arc : g.arcs(p.nodes[k - 1])) {
          if (arc.node == p.nodes[k]) step = std::min(step, g.length_m(arc.edge));
        }
        sum += step;
      }
      EXPECT_NEAR(sum, p.length_m, 1e-9);
    }
  }
}

}  // namespace
}  // namespace erz::sim
