// The world's spatial queries: a uniform grid index over static obstacles (buildings and props),
// the pedestrians' walking polylines, and the collision, clearance and surface look-ups that the
// physics (50 Hz per rover) and the camera call.
#include <algorithm>
#include <cmath>
#include <limits>
#include <stdexcept>
#include <unordered_map>

#include "sim/world.h"
#include "world_geometry.h"

namespace erz::sim {

using internal::PolygonSignedDistance;
using internal::PropBoundingRadius;
using internal::PropSignedDistance;

struct World::Index {
  // Grid over the world square [-half, half]^2; cell (cx, cy) spans
  // x in [-half + cx * cell, ...), y likewise (y grows north, like ENU).
  double half_m = 0;
  double cell_m = 4.0;
  int n = 1;
  std::vector<int> cell_start;  // CSR offsets, n * n + 1
  std::vector<int> entries;     // code = 2 * prop_index, or 2 * building_index + 1

  // A pedestrian's closed walking line (offset to the right of the path centre line).
  struct Loop {
    std::vector<Eigen::Vector2d> points;
    std::vector<double> cum_m;  // arc length at each point; cum_m.back() is the closing length
    double length_m = 0;
  };
  std::vector<Loop> loops;

  int CellOf(double v) const {
    return std::clamp(static_cast<int>(std::floor((v + half_m) / cell_m)), 0, n - 1);
  }
};

namespace {

// Offset polyline of a closed walk along path edges, on the walker's right-hand side, so that
// pedestrians keep to one side of the path like people do and meet rovers head-on or overtake.
std::vector<Eigen::Vector2d> WalkLine(const std::vector<Eigen::Vector2d>& centre,
                                      const std::vector<double>& offset_m) {
  const size_t k = centre.size();
  std::vector<Eigen::Vector2d> dir(k), nrm(k);
  for (size_t i = 0; i < k; ++i) {
    Eigen::Vector2d d = centre[(i + 1) % k] - centre[i];
    const double len = d.norm();
    d = len > 1e-9 ? Eigen::Vector2d(d / len) : Eigen::Vector2d(1, 0);
    dir[i] = d;
    nrm[i] = {d.y(), -d.x()};  // right of travel
  }
  std::vector<Eigen::Vector2d> out;
  for (size_t i = 0; i < k; ++i) {
    const size_t prev = (i + k - 1) % k;
    const Eigen::Vector2d a_prev = centre[prev] + offset_m[prev] * nrm[prev];
    const Eigen::Vector2d b_prev = centre[i] + offset_m[prev] * nrm[prev];
    const Eigen::Vector2d a_next = centre[i] + offset_m[i] * nrm[i];
    const double cos_turn = dir[prev].dot(dir[i]);
    const double denom = internal::Cross(dir[prev], dir[i]);
    if (cos_turn > 0.5 && std::abs(denom) > 1e-6) {
      // Mitre (gentle turns only, so it stays within the path): where the offset lines meet.
      const double s = internal::Cross(a_next - a_prev, dir[i]) / denom;
      out.push_back(a_prev + s * dir[prev]);
    } else if (std::abs(denom) <= 1e-6 && cos_turn > 0) {
      out.push_back(a_next);  // straight on
    } else {
      // Sharp turn or U-turn: step across instead of overshooting a mitre.
      out.push_back(b_prev);
      if ((b_prev - a_next).norm() > 0.05) out.push_back(a_next);
    }
  }
  return out;
}

uint64_t EdgeKey(int a, int b) {
  if (a > b) std::swap(a, b);
  return (static_cast<uint64_t>(static_cast<uint32_t>(a)) << 32) | static_cast<uint32_t>(b);
}

}  // namespace

void World::BuildIndex() {
  auto idx = std::make_shared<Index>();
  const double half = 0.5 * options_.size_m;
  idx->half_m = half;
  idx->n = std::max(1, static_cast<int>(std::ceil(options_.size_m / idx->cell_m)));
  const int n = idx->n;

  // Two passes (count, fill) build the compressed cell lists.
  std::vector<std::vector<int>> cells(static_cast<size_t>(n) * n);
  auto insert = [&](int code, Eigen::Vector2d lo, Eigen::Vector2d hi) {
    const int x0 = idx->CellOf(lo.x()), x1 = idx->CellOf(hi.x());
    const int y0 = idx->CellOf(lo.y()), y1 = idx->CellOf(hi.y());
    for (int cy = y0; cy <= y1; ++cy)
      for (int cx = x0; cx <= x1; ++cx) cells[static_cast<size_t>(cy) * n + cx].push_back(code);
  };
  for (size_t i = 0; i < buildings_.size(); ++i) {
    Eigen::Vector2d lo = buildings_[i].footprint.front(), hi = lo;
    for (const auto& v : buildings_[i].footprint) lo = lo.cwiseMin(v), hi = hi.cwiseMax(v);
    insert(static_cast<int>(2 * i + 1), lo, hi);
  }
  for (size_t i = 0; i < props_.size(); ++i) {
    const double r = PropBoundingRadius(props_[i]);
    insert(static_cast<int>(2 * i), props_[i].center.array() - r, props_[i].center.array() + r);
  }
  idx->cell_start.assign(cells.size() + 1, 0);
  for (size_t c = 0; c < cells.size(); ++c)
    idx->cell_start[c + 1] = idx->cell_start[c] + static_cast<int>(cells[c].size());
  idx->entries.reserve(idx->cell_start.back());
  for (const auto& c : cells) idx->entries.insert(idx->entries.end(), c.begin(), c.end());

  std::unordered_map<uint64_t, int> edge_of;
  for (size_t e = 0; e < edges_.size(); ++e)
    edge_of[EdgeKey(edges_[e].a, edges_[e].b)] = static_cast<int>(e);
  for (size_t i = 0; i < pedestrians_.size(); ++i) {
    const Pedestrian& ped = pedestrians_[i];
    std::vector<Eigen::Vector2d> centre;
    std::vector<double> offset;
    for (size_t k = 0; k < ped.loop.size(); ++k) {
      const int a = ped.loop[k], b = ped.loop[(k + 1) % ped.loop.size()];
      const auto it = edge_of.find(EdgeKey(a, b));
      if (it == edge_of.end()) {
        throw std::runtime_error("pedestrian " + std::to_string(i) + ": loop step " +
                                 std::to_string(a) + " -> " + std::to_string(b) +
                                 " is not a path edge");
      }
      centre.push_back(nodes_[a].p);
      offset.push_back(std::max(0.0, 0.5 * edges_[it->second].width_m - ped.radius_m - 0.2));
    }
    Index::Loop loop;
    loop.points = WalkLine(centre, offset);
    loop.cum_m.push_back(0);
    for (size_t k = 0; k < loop.points.size(); ++k) {
      loop.cum_m.push_back(loop.cum_m.back() +
                           (loop.points[(k + 1) % loop.points.size()] - loop.points[k]).norm());
    }
    loop.length_m = loop.cum_m.back();
    idx->loops.push_back(std::move(loop));
  }
  index_ = std::move(idx);
}

Surface World::SurfaceAt(const Eigen::Vector2d& p) const {
  const double half = 0.5 * options_.size_m, mpp = options_.raster_m_per_px;
  const int col = static_cast<int>(std::floor((p.x() + half) / mpp));
  const int row = static_cast<int>(std::floor((half - p.y()) / mpp));
  if (surface_.empty() || col < 0 || row < 0 || col >= surface_.cols || row >= surface_.rows) {
    return Surface::kGrass;
  }
  return static_cast<Surface>(surface_.at<uint8_t>(row, col));
}

Eigen::Vector2d World::PedestrianPosition(int i, double t_s) const {
  if (i < 0 || i >= static_cast<int>(pedestrians_.size())) {
    throw std::out_of_range("PedestrianPosition: no pedestrian " + std::to_string(i));
  }
  const Index::Loop& loop = index_->loops[i];
  if (loop.length_m <= 1e-9) return loop.points.front();
  const Pedestrian& ped = pedestrians_[i];
  double s = std::fmod(ped.phase_m + ped.speed_mps * t_s, loop.length_m);
  if (s < 0) s += loop.length_m;
  const size_t k = static_cast<size_t>(std::upper_bound(loop.cum_m.begin(), loop.cum_m.end(), s) -
                                       loop.cum_m.begin());
  const size_t seg = std::clamp<size_t>(k, 1, loop.points.size()) - 1;
  const Eigen::Vector2d& a = loop.points[seg];
  const Eigen::Vector2d& b = loop.points[(seg + 1) % loop.points.size()];
  const double seg_len = loop.cum_m[seg + 1] - loop.cum_m[seg];
  const double u = seg_len > 1e-12 ? (s - loop.cum_m[seg]) / seg_len : 0.0;
  return a + std::clamp(u, 0.0, 1.0) * (b - a);
}

std::optional<Contact> World::Collision(const Eigen::Vector2d& p, double radius_m,
                                        double t_s) const {
  const double half = 0.5 * options_.size_m;
  if (std::abs(p.x()) + radius_m > half || std::abs(p.y()) + radius_m > half) {
    const Eigen::Vector2d q(std::clamp(p.x(), -half, half), std::clamp(p.y(), -half, half));
    Eigen::Vector2d wall = q;
    if (half - std::abs(q.x()) < half - std::abs(q.y()))
      wall.x() = std::copysign(half, q.x());
    else
      wall.y() = std::copysign(half, q.y());
    return Contact{"boundary", -1, wall};
  }
  if (!index_) return std::nullopt;  // a default-constructed, empty world
  const Index& idx = *index_;
  const int x0 = idx.CellOf(p.x() - radius_m), x1 = idx.CellOf(p.x() + radius_m);
  const int y0 = idx.CellOf(p.y() - radius_m), y1 = idx.CellOf(p.y() + radius_m);
  for (int cy = y0; cy <= y1; ++cy) {
    for (int cx = x0; cx <= x1; ++cx) {
      const int c = cy * idx.n + cx;
      for (int e = idx.cell_start[c]; e < idx.cell_start[c + 1]; ++e) {
        const int code = idx.entries[e];
        Eigen::Vector2d q;
        if (code & 1) {
          const int b = code >> 1;
          if (PolygonSignedDistance(buildings_[b].footprint, p, &q) < radius_m) {
            return Contact{"building", b, q};
          }
        } else {
          const int k = code >> 1;
          if (PropSignedDistance(props_[k], p, &q) < radius_m) {
            static constexpr const char* kNames[] = {"tree", "pole", "bench"};
            return Contact{kNames[static_cast<int>(props_[k].kind)], k, q};
          }
        }
      }
    }
  }
  for (size_t i = 0; i < pedestrians_.size(); ++i) {
    const Eigen::Vector2d c = PedestrianPosition(static_cast<int>(i), t_s);
    const Eigen::Vector2d d = p - c;
    const double n = d.norm();
    if (n < radius_m + pedestrians_[i].radius_m) {
      const Eigen::Vector2d q =
          n > 1e-12 ? Eigen::Vector2d(c + d * (pedestrians_[i].radius_m / n)) : c;
      return Contact{"pedestrian", static_cast<int>(i), q};
    }
  }
  return std::nullopt;
}

double World::StaticClearance(const Eigen::Vector2d& p) const {
  if (!index_) return 0.5 * options_.size_m - std::max(std::abs(p.x()), std::abs(p.y()));
  const Index& idx = *index_;
  double best = idx.half_m - std::max(std::abs(p.x()), std::abs(p.y()));
  const int pcx = idx.CellOf(p.x()), pcy = idx.CellOf(p.y());
  // Ring r holds cells at Chebyshev distance r from p's cell; everything outside ring r is at
  // least r cells away, so once best is under that bound the search is complete.
  for (int r = 0; r <= idx.n; ++r) {
    if (best <= (r - 1) * idx.cell_m) break;
    for (int cy = pcy - r; cy <= pcy + r; ++cy) {
      if (cy < 0 || cy >= idx.n) continue;
      const bool edge_row = (cy == pcy - r || cy == pcy + r);
      for (int cx = pcx - r; cx <= pcx + r; cx += (edge_row ? 1 : 2 * r)) {
        if (cx >= 0 && cx < idx.n) {
          const int c = cy * idx.n + cx;
          for (int e = idx.cell_start[c]; e < idx.cell_start[c + 1]; ++e) {
            const int code = idx.entries[e];
            const double d = (code & 1) ? PolygonSignedDistance(buildings_[code >> 1].footprint, p)
                                        : PropSignedDistance(props_[code >> 1], p);
            best = std::min(best, d);
          }
        }
        if (r == 0) break;
      }
    }
  }
  return best;
}

void World::StaticObstaclesInBox(const Eigen::Vector2d& lo, const Eigen::Vector2d& hi,
                                 std::vector<int>* building_indices,
                                 std::vector<int>* prop_indices) const {
  if (building_indices) building_indices->clear();
  if (prop_indices) prop_indices->clear();
  if (!index_) return;
  const Index& idx = *index_;
  const int x0 = idx.CellOf(lo.x()), x1 = idx.CellOf(hi.x());
  const int y0 = idx.CellOf(lo.y()), y1 = idx.CellOf(hi.y());
  for (int cy = y0; cy <= y1; ++cy) {
    for (int cx = x0; cx <= x1; ++cx) {
      const int c = cy * idx.n + cx;
      for (int e = idx.cell_start[c]; e < idx.cell_start[c + 1]; ++e) {
        const int code = idx.entries[e];
        std::vector<int>* out = (code & 1) ? building_indices : prop_indices;
        if (out) out->push_back(code >> 1);
      }
    }
  }
  for (std::vector<int>* v : {building_indices, prop_indices}) {
    if (!v) continue;
    std::sort(v->begin(), v->end());
    v->erase(std::unique(v->begin(), v->end()), v->end());
  }
}

}  // namespace erz::sim
