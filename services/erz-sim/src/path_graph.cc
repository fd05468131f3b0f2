// The path network as a graph and its shortest paths (see sim/path_graph.h).
#include "sim/path_graph.h"

#include <algorithm>
#include <functional>
#include <queue>
#include <stdexcept>
#include <string>
#include <utility>

namespace erz::sim {

PathGraph::PathGraph(const World& world) {
  nodes_.reserve(world.nodes().size());
  for (const PathNode& n : world.nodes()) nodes_.push_back(n.p);
  arcs_.resize(nodes_.size());
  for (std::size_t k = 0; k < world.edges().size(); ++k) {
    const PathEdge& e = world.edges()[k];
    edges_.push_back({e.a, e.b});
    length_m_.push_back((nodes_[e.b] - nodes_[e.a]).norm());
    arcs_[e.a].push_back({e.b, static_cast<int>(k)});
    arcs_[e.b].push_back({e.a, static_cast<int>(k)});
  }
}

NodePath ShortestNodePath(const PathGraph& graph, std::span<const PathEnd> starts,
                          std::span<const PathEnd> goals) {
  const int n = graph.node_count();
  auto check = [n](const PathEnd& end, const char* what) {
    if (end.node < 0 || end.node >= n) {
      throw std::out_of_range(std::string("ShortestNodePath: ") + what + " node " +
                              std::to_string(end.node) + " is not in the graph of " +
                              std::to_string(n) + " nodes");
    }
  };
  for (const PathEnd& s : starts) check(s, "start");
  for (const PathEnd& g : goals) check(g, "goal");

  std::vector<double> dist(n, std::numeric_limits<double>::infinity());
  std::vector<int> prev(n, -1);
  using Item = std::pair<double, int>;  // (distance, node): equal distances pop by node index
  std::priority_queue<Item, std::vector<Item>, std::greater<>> open;
  for (const PathEnd& s : starts) {
    if (s.cost_m < dist[s.node]) {
      dist[s.node] = s.cost_m;
      open.push({s.cost_m, s.node});
    }
  }
  while (!open.empty()) {
    const auto [d, u] = open.top();
    open.pop();
    if (d > dist[u]) continue;  // a stale entry: u settled nearer already
    for (const PathGraph::Arc& arc : graph.arcs(u)) {
      const double nd = d + graph.length_m(arc.edge);
      if (nd < dist[arc.node]) {
        dist[arc.node] = nd;
        prev[arc.node] = u;
        open.push({nd, arc.node});
      }
    }
  }

  NodePath path;
  int best = -1;
  for (const PathEnd& g : goals) {
    const double total = dist[g.node] + g.cost_m;
    if (total < path.length_m) {
      path.length_m = total;
      best = g.node;
    }
  }
  if (best < 0) return path;
  for (int v = best; v >= 0; v = prev[v]) path.nodes.push_back(v);
  std::reverse(path.nodes.begin(), path.nodes.end());
  return path;
}

}  // namespace erz::sim
