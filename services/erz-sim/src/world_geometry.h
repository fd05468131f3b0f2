// Small 2-D geometry helpers shared by the world's generator, its spatial queries and the camera:
// distances between points, segments, convex polygons and oriented boxes, and ray casts against
// them. Private to erz-sim (not an installed header).
#pragma once

#include <Eigen/Core>
#include <algorithm>
#include <cmath>
#include <cstdint>
#include <limits>
#include <vector>

#include "common/random.h"
#include "sim/world.h"

namespace erz::sim::internal {

inline double Cross(const Eigen::Vector2d& a, const Eigen::Vector2d& b) {
  return a.x() * b.y() - a.y() * b.x();
}

// Closest point to p on the segment [a, b].
inline Eigen::Vector2d ClosestOnSegment(const Eigen::Vector2d& p, const Eigen::Vector2d& a,
                                        const Eigen::Vector2d& b) {
  const Eigen::Vector2d ab = b - a;
  const double len2 = ab.squaredNorm();
  const double t = len2 > 0 ? std::clamp((p - a).dot(ab) / len2, 0.0, 1.0) : 0.0;
  return a + t * ab;
}

inline double SegmentDistance(const Eigen::Vector2d& p, const Eigen::Vector2d& a,
                              const Eigen::Vector2d& b) {
  return (p - ClosestOnSegment(p, a, b)).norm();
}

// True when p is inside (or on) the convex counter-clockwise polygon.
inline bool InsideConvex(const std::vector<Eigen::Vector2d>& poly, const Eigen::Vector2d& p) {
  const size_t n = poly.size();
  for (size_t i = 0; i < n; ++i) {
    if (Cross(poly[(i + 1) % n] - poly[i], p - poly[i]) < 0) return false;
  }
  return n >= 3;
}

// Signed distance from p to a convex polygon's boundary (negative inside); `closest` receives
// the nearest boundary point when non-null.
inline double PolygonSignedDistance(const std::vector<Eigen::Vector2d>& poly,
                                    const Eigen::Vector2d& p, Eigen::Vector2d* closest = nullptr) {
  double best = std::numeric_limits<double>::infinity();
  Eigen::Vector2d best_q = p;
  const size_t n = poly.size();
  for (size_t i = 0; i < n; ++i) {
    const Eigen::Vector2d q = ClosestOnSegment(p, poly[i], poly[(i + 1) % n]);
    const double d = (p - q).norm();
    if (d < best) best = d, best_q = q;
  }
  if (closest) *closest = best_q;
  return InsideConvex(poly, p) ? -best : best;
}

// Whether segments [a, b] and [c, d] intersect (proper or touching).
inline bool SegmentsIntersect(const Eigen::Vector2d& a, const Eigen::Vector2d& b,
                              const Eigen::Vector2d& c, const Eigen::Vector2d& d) {
  const double d1 = Cross(b - a, c - a), d2 = Cross(b - a, d - a);
  const double d3 = Cross(d - c, a - c), d4 = Cross(d - c, b - c);
  return ((d1 > 0) != (d2 > 0) || d1 == 0 || d2 == 0) &&
         ((d3 > 0) != (d4 > 0) || d3 == 0 || d4 == 0) &&
         std::min(a.x(), b.x()) <= std::max(c.x(), d.x()) &&
         std::min(c.x(), d.x()) <= std::max(a.x(), b.x()) &&
         std::min(a.y(), b.y()) <= std::max(c.y(), d.y()) &&
         std::min(c.y(), d.y()) <= std::max(a.y(), b.y());
}

// Distance between the segment [a, b] and a convex polygon (0 when they touch or overlap).
inline double SegmentPolygonDistance(const Eigen::Vector2d& a, const Eigen::Vector2d& b,
                                     const std::vector<Eigen::Vector2d>& poly) {
  if (InsideConvex(poly, a) || InsideConvex(poly, b)) return 0.0;
  double best = std::numeric_limits<double>::infinity();
  const size_t n = poly.size();
  for (size_t i = 0; i < n; ++i) {
    const Eigen::Vector2d& c = poly[i];
    const Eigen::Vector2d& d = poly[(i + 1) % n];
    if (SegmentsIntersect(a, b, c, d)) return 0.0;
    best = std::min(
        {best, SegmentDistance(c, a, b), SegmentDistance(a, c, d), SegmentDistance(b, c, d)});
  }
  return best;
}

// A bench's footprint as a point in its own frame: x along the long side, y across.
inline Eigen::Vector2d ToBenchFrame(const Prop& bench, const Eigen::Vector2d& p) {
  const double c = std::cos(bench.heading_rad), s = std::sin(bench.heading_rad);
  const Eigen::Vector2d d = p - bench.center;
  return {c * d.x() + s * d.y(), -s * d.x() + c * d.y()};
}

// Signed distance from p to a bench's rectangle (negative inside); closest point optional.
inline double BenchSignedDistance(const Prop& bench, const Eigen::Vector2d& p,
                                  Eigen::Vector2d* closest = nullptr) {
  const Eigen::Vector2d q = ToBenchFrame(bench, p);
  const double hx = 0.5 * bench.length_m, hy = 0.5 * bench.width_m;
  const double dx = std::abs(q.x()) - hx, dy = std::abs(q.y()) - hy;
  double dist;
  Eigen::Vector2d local;
  if (dx <= 0 && dy <= 0) {
    dist = std::max(dx, dy);
    local = q;
    if (dx > dy)
      local.x() = std::copysign(hx, q.x());
    else
      local.y() = std::copysign(hy, q.y());
  } else {
    dist = std::hypot(std::max(dx, 0.0), std::max(dy, 0.0));
    local = {std::clamp(q.x(), -hx, hx), std::clamp(q.y(), -hy, hy)};
  }
  if (closest) {
    const double c = std::cos(bench.heading_rad), s = std::sin(bench.heading_rad);
    *closest = bench.center +
               Eigen::Vector2d(c * local.x() - s * local.y(), s * local.x() + c * local.y());
  }
  return dist;
}

// Signed distance from p to a prop's collision footprint (negative inside).
inline double PropSignedDistance(const Prop& prop, const Eigen::Vector2d& p,
                                 Eigen::Vector2d* closest = nullptr) {
  if (prop.kind == PropKind::kBench) return BenchSignedDistance(prop, p, closest);
  const Eigen::Vector2d d = p - prop.center;
  const double n = d.norm();
  if (closest) {
    *closest = n > 1e-12 ? Eigen::Vector2d(prop.center + d * (prop.radius_m / n))
                         : Eigen::Vector2d(prop.center + Eigen::Vector2d(prop.radius_m, 0));
  }
  return n - prop.radius_m;
}

// Radius of a circle around a prop's centre that contains its footprint.
inline double PropBoundingRadius(const Prop& prop) {
  if (prop.kind == PropKind::kBench) return 0.5 * std::hypot(prop.length_m, prop.width_m);
  return prop.radius_m;
}

// A tree's crown is drawn wider than its trunk; both renderer and map use these proportions.
inline double TreeCrownRadius(const Prop& tree) {
  return std::clamp(0.28 * tree.height_m, 1.0, 3.2);
}
inline double TreeCrownBottom(const Prop& tree) { return 0.38 * tree.height_m; }

// Deterministic procedural noise hashes on splitmix64.
inline uint64_t Mix64(uint64_t x) { return rnd::SplitMix64(x); }
inline uint64_t Hash2(int64_t a, int64_t b, uint64_t salt) {
  return Mix64(static_cast<uint64_t>(a) * 0x100000001b3ULL ^
               Mix64(static_cast<uint64_t>(b) ^ salt));
}

}  // namespace erz::sim::internal
