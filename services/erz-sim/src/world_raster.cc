// Rasterizes the world's ground: the Surface class per pixel (for SurfaceAt) and a textured
// colour image (grass noise and clumps, worn path edges, path grain and pebbles, plaza paving)
// that the camera maps onto the ground plane. The texture must carry fine detail at every scale
// the camera sees, or a learned model could not see the rover's own motion.
#include <algorithm>
#include <cmath>
#include <opencv2/imgproc.hpp>

#include "sim/world.h"
#include "world_geometry.h"

namespace erz::sim {

namespace {

// A smooth random field with features about `feature_m` across, as CV_8U around 128.
cv::Mat SmoothNoise(int size_px, double m_per_px, double feature_m, cv::RNG& rng) {
  const int small = std::max(2, static_cast<int>(std::ceil(size_px * m_per_px / feature_m)) + 1);
  cv::Mat coarse(small, small, CV_8U);
  rng.fill(coarse, cv::RNG::UNIFORM, 0, 256);
  cv::Mat out;
  cv::resize(coarse, out, cv::Size(size_px, size_px), 0, 0, cv::INTER_CUBIC);
  return out;
}

uint8_t Sat(double v) { return static_cast<uint8_t>(std::clamp(v, 0.0, 255.0)); }

}  // namespace

void World::Rasterize() {
  const double mpp = options_.raster_m_per_px;
  const double half = 0.5 * options_.size_m;
  const int n = static_cast<int>(std::ceil(options_.size_m / mpp - 1e-9));
  constexpr int kShift = 4;
  constexpr double kScale = 1 << kShift;
  auto px = [&](const Eigen::Vector2d& p) {
    return cv::Point(static_cast<int>(std::lround(((p.x() + half) / mpp - 0.5) * kScale)),
                     static_cast<int>(std::lround(((half - p.y()) / mpp - 0.5) * kScale)));
  };
  auto thick = [&](double m) { return std::max(1, static_cast<int>(std::lround(m / mpp))); };
  auto radius = [&](double m) {
    return std::max(1, static_cast<int>(std::lround(m / mpp * kScale)));
  };

  // Surface classes, plus two masks: `core` (path interior, without its worn edge strip) and
  // `worn` (a band of trampled grass just outside every path and plaza).
  surface_ = cv::Mat(n, n, CV_8U, cv::Scalar(static_cast<int>(Surface::kGrass)));
  cv::Mat core(n, n, CV_8U, cv::Scalar(0)), worn(n, n, CV_8U, cv::Scalar(0));
  for (const auto& e : edges_) {
    const cv::Point a = px(nodes_[e.a].p), b = px(nodes_[e.b].p);
    cv::line(worn, a, b, cv::Scalar(255), thick(e.width_m + 0.6), cv::LINE_8, kShift);
    cv::line(surface_, a, b, cv::Scalar(static_cast<int>(Surface::kPath)), thick(e.width_m),
             cv::LINE_8, kShift);
    cv::line(core, a, b, cv::Scalar(255), thick(std::max(0.3, e.width_m - 0.36)), cv::LINE_8,
             kShift);
  }
  for (const auto& z : plazas_) {
    cv::circle(worn, px(z.center), radius(z.radius_m + 0.3), cv::Scalar(255), cv::FILLED,
               cv::LINE_8, kShift);
    cv::circle(surface_, px(z.center), radius(z.radius_m),
               cv::Scalar(static_cast<int>(Surface::kPlaza)), cv::FILLED, cv::LINE_8, kShift);
    cv::circle(core, px(z.center), radius(std::max(0.3, z.radius_m - 0.25)), cv::Scalar(255),
               cv::FILLED, cv::LINE_8, kShift);
  }
  for (const auto& b : buildings_) {
    std::vector<cv::Point> pts;
    for (const auto& v : b.footprint) pts.push_back(px(v));
    cv::fillConvexPoly(surface_, pts, cv::Scalar(static_cast<int>(Surface::kBuilding)), cv::LINE_8,
                       kShift);
  }

  cv::RNG rng(internal::Mix64(seed_ ^ 0x67726f756e64ULL));  // "ground"
  const cv::Mat tone = SmoothNoise(n, mpp, 14.0, rng);      // lush vs dry lawn
  const cv::Mat patch = SmoothNoise(n, mpp, 1.2, rng);      // clumps and stains
  const cv::Mat clump = SmoothNoise(n, mpp, 0.35, rng);     // tufts
  const uint64_t salt = internal::Mix64(seed_ + 17);

  ground_ = cv::Mat(n, n, CV_8UC3);
  for (int r = 0; r < n; ++r) {
    const uint8_t* srow = surface_.ptr<uint8_t>(r);
    const uint8_t* crow = core.ptr<uint8_t>(r);
    const uint8_t* wrow = worn.ptr<uint8_t>(r);
    const uint8_t* trow = tone.ptr<uint8_t>(r);
    const uint8_t* prow = patch.ptr<uint8_t>(r);
    const uint8_t* krow = clump.ptr<uint8_t>(r);
    cv::Vec3b* out = ground_.ptr<cv::Vec3b>(r);
    const double wy = half - (r + 0.5) * mpp;
    for (int c = 0; c < n; ++c) {
      const uint64_t h = internal::Hash2(c, r, salt);
      const double grain = static_cast<double>(h & 0xff) / 255.0 - 0.5;  // per-pixel, [-0.5, 0.5]
      const int speck = static_cast<int>((h >> 8) % 1000);
      const double p = prow[c] - 128.0, k = krow[c] - 128.0;
      double b, g, rr;
      switch (static_cast<Surface>(srow[c])) {
        case Surface::kPath:
          if (crow[c]) {
            const double l = 0.12 * p + 34 * grain + (speck < 12 ? 40 : speck < 30 ? -35 : 0);
            b = 150 + l, g = 162 + l, rr = 172 + l;
          } else {  // worn, darker edge strip: the boundary a gamer (and a model) steers by
            const double l = 0.15 * p + 24 * grain;
            b = 92 + l, g = 108 + l, rr = 122 + l;
          }
          break;
        case Surface::kPlaza: {
          const double wx = -half + (c + 0.5) * mpp;
          constexpr double kTile = 0.9;
          const double fx = wx / kTile - std::floor(wx / kTile),
                       fy = wy / kTile - std::floor(wy / kTile);
          const uint64_t tile = internal::Hash2(static_cast<int64_t>(std::floor(wx / kTile)),
                                                static_cast<int64_t>(std::floor(wy / kTile)), salt);
          const double l = static_cast<double>(tile & 0x1f) - 16 + 18 * grain + 0.08 * p;
          const bool grout = fx < 0.07 || fy < 0.07;
          if (!crow[c])
            b = 190 + l, g = 195 + l, rr = 200 + l;  // kerb
          else if (grout)
            b = 105 + l, g = 112 + l, rr = 120 + l;
          else
            b = 150 + l, g = 165 + l, rr = 192 + l;
          break;
        }
        case Surface::kBuilding: {
          const double l = 20 * grain;
          b = 88 + l, g = 90 + l, rr = 95 + l;
          break;
        }
        case Surface::kGrass:
        default: {
          const double t = trow[c] / 255.0;
          const double l = 0.28 * p + 0.32 * k + 40 * grain;
          b = 45 + 25 * t + l, g = 118 + 28 * t + l, rr = 55 + 65 * t + l;
          if (wrow[c]) {  // trampled: browner, patchy
            const double m = 0.45 + 0.002 * p;
            b = (1 - m) * b + m * (72 + l), g = (1 - m) * g + m * (104 + l),
            rr = (1 - m) * rr + m * (118 + l);
          }
          if (speck < 4)
            b = 210, g = 225, rr = 235;  // daisies
          else if (speck < 7)
            b = 40, g = 200, rr = 230;  // dandelions
          else if (speck < 40)
            b *= 0.6, g *= 0.6, rr *= 0.6;  // shadowed blades
          break;
        }
      }
      out[c] = cv::Vec3b(Sat(b), Sat(g), Sat(rr));
    }
  }

  // Mip levels for distant ground: without them the far field would alias into shimmering noise.
  ground_levels_.clear();
  ground_levels_.push_back(ground_);
  while (std::min(ground_levels_.back().rows, ground_levels_.back().cols) >= 32 &&
         ground_levels_.size() < 12) {
    cv::Mat next;
    cv::pyrDown(ground_levels_.back(), next);
    ground_levels_.push_back(next);
  }
}

}  // namespace erz::sim
