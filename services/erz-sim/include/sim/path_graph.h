// The world's path network as a weighted graph, and the one shortest-path search on it that the
// gamers (sim/gamer.h, to plan toward a checkpoint) and the evaluation's trials (eval/trials.h,
// to measure a goal's distance along the paths) share.
#pragma once

#include <Eigen/Core>
#include <limits>
#include <span>
#include <vector>

#include "sim/world.h"

namespace erz::sim {

// Nodes are World::nodes(), edges World::edges() (same indices), each edge weighted by the
// straight-line distance between its end nodes. A copy of the world's network: it does not
// refer to the world after construction. Immutable, so thread-safe to share.
class PathGraph {
 public:
  // One way out of a node: the node at the other end and the edge that leads there.
  struct Arc {
    int node = 0;
    int edge = 0;
  };

  explicit PathGraph(const World& world);

  int node_count() const { return static_cast<int>(nodes_.size()); }
  int edge_count() const { return static_cast<int>(edges_.size()); }
  const Eigen::Vector2d& node(int i) const { return nodes_[i]; }
  int a(int edge) const { return edges_[edge].a; }  // the edge's end nodes, as in PathEdge
  int b(int edge) const { return edges_[edge].b; }
  double length_m(int edge) const { return length_m_[edge]; }
  // The arcs out of `node`, in the order of the edges that make them (each edge k adds an arc
  // a -> b and one b -> a, in that order).
  const std::vector<Arc>& arcs(int node) const { return arcs_[node]; }

 private:
  struct Ends {
    int a, b;
  };
  std::vector<Eigen::Vector2d> nodes_;
  std::vector<Ends> edges_;
  std::vector<double> length_m_;
  std::vector<std::vector<Arc>> arcs_;
};

// Where a search enters or leaves the graph: a node, and the cost in metres of the way between
// that node and the search's true start or goal off the graph (for a point on an edge, the part
// of the edge to walk to reach this end of it).
struct PathEnd {
  int node = 0;
  double cost_m = 0;
};

// A shortest path through the graph: the nodes it visits, first to last, and its length
// (start cost + edge lengths + goal cost). No nodes and an infinite length when no goal is
// reachable from any start.
struct NodePath {
  std::vector<int> nodes;
  double length_m = std::numeric_limits<double>::infinity();
};

// The shortest path from any of `starts` to any of `goals` (Dijkstra, edge weights
// PathGraph::length_m). Deterministic, and so are its ties: a start is taken in list order
// when its cost is below the best cost already given for its node; a node's predecessor is the
// first one found to reach it at its final distance (nodes settle in increasing distance, equal
// distances in increasing node index); among goals of equal total length the first listed wins.
// Throws std::out_of_range when a start or goal names no node of the graph.
NodePath ShortestNodePath(const PathGraph& graph, std::span<const PathEnd> starts,
                          std::span<const PathEnd> goals);

}  // namespace erz::sim
