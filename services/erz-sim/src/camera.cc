// Camera rendering: sky gradient, the ground plane by inverse perspective (each row below the
// horizon is a line of constant depth on the ground; its texels come from the ground texture's
// mip level matching the pixel footprint, plus a fine periodic grain near the lens), then every
// vertical obstacle in view cast column by column with a per-pixel depth test, and haze with
// distance.
#include "sim/camera.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <numbers>
#include <opencv2/imgproc.hpp>
#include <stdexcept>

#include "world_geometry.h"

namespace erz::sim {

namespace {

using internal::Hash2;

constexpr float kInf = std::numeric_limits<float>::infinity();
const cv::Vec3f kHaze(215, 205, 195);   // BGR, pale blue-grey near the horizon
const cv::Vec3f kZenith(200, 140, 95);  // BGR, sky blue overhead
const Eigen::Vector2d kSunDir = Eigen::Vector2d(-0.55, 0.835).normalized();  // from the north-west

// Everything one Render call needs about the view, computed once per frame.
struct View {
  int w = 0, h = 0;
  double f = 0, cx = 0, cy = 0;
  double lens_h = 0;
  double max_range = 0;
  Eigen::Vector2d c, fwd, right;
  cv::Mat bgr, depth;

  // Ray through column u's centre, scaled so that its parameter is depth along the optical axis.
  Eigen::Vector2d ColumnDir(int u) const { return fwd + ((u + 0.5 - cx) / f) * right; }
  // Inclusive pixel rows whose centres lie between heights lo_m and hi_m at depth s.
  void Rows(double s, double lo_m, double hi_m, int* v0, int* v1) const {
    *v0 = std::max(0, static_cast<int>(std::ceil(cy - (hi_m - lens_h) * f / s - 0.5)));
    *v1 = std::min(h - 1, static_cast<int>(std::floor(cy + (lens_h - lo_m) * f / s - 0.5)));
  }
  // World height seen at row v at depth s.
  double HeightAt(int v, double s) const { return lens_h + (cy - (v + 0.5)) * s / f; }
  double Fog(double s) const {
    const double x = s / max_range;
    return std::min(1.0, x * x);
  }
  // Depth-tested write of one pixel, with haze.
  void Put(int v, int u, float s, const cv::Vec3f& colour, double fog) {
    float& d = depth.at<float>(v, u);
    if (!(s < d)) return;
    d = s;
    const cv::Vec3f c = colour * static_cast<float>(1 - fog) + kHaze * static_cast<float>(fog);
    bgr.at<cv::Vec3b>(v, u) =
        cv::Vec3b(cv::saturate_cast<uint8_t>(c[0]), cv::saturate_cast<uint8_t>(c[1]),
                  cv::saturate_cast<uint8_t>(c[2]));
  }
  // Columns a circle (centre q, radius r) can cover; false when wholly out of view or range.
  bool ColumnSpan(const Eigen::Vector2d& q, double r, int* u0, int* u1) const {
    const Eigen::Vector2d d = q - c;
    const double x = d.dot(fwd), y = d.dot(right);  // y: to the right of the optical axis
    const double dist = d.norm();
    if (dist - r > max_range || x < -r) return false;
    if (dist <= r * 1.02 || x - r <= 0.05) {
      *u0 = 0, *u1 = w - 1;
      return true;
    }
    const double phi = std::atan2(y, x), delta = std::asin(std::min(1.0, r / dist));
    const double lo = phi - delta, hi = phi + delta;
    if (lo <= -std::numbers::pi / 2 + 1e-3 || hi >= std::numbers::pi / 2 - 1e-3) {
      *u0 = 0, *u1 = w - 1;
      return true;
    }
    *u0 = std::max(0, static_cast<int>(std::floor(cx + f * std::tan(lo) - 0.5)));
    *u1 = std::min(w - 1, static_cast<int>(std::ceil(cx + f * std::tan(hi) - 0.5)));
    return *u0 <= *u1;
  }
};

double Shade(const Eigen::Vector2d& normal) {
  return 0.62 + 0.38 * std::max(0.0, normal.dot(kSunDir));
}

// Nearest entry of the ray c + s * dir into a circle; false when it misses or starts inside.
bool RayCircle(const Eigen::Vector2d& c, const Eigen::Vector2d& dir, const Eigen::Vector2d& q,
               double r, double* s, double* miss_m) {
  const Eigen::Vector2d m = c - q;
  const double a = dir.squaredNorm(), b = m.dot(dir), cc = m.squaredNorm() - r * r;
  if (cc <= 0) return false;
  const double disc = b * b - a * cc;
  if (disc < 0 || b > 0) return false;
  *s = (-b - std::sqrt(disc)) / a;
  if (miss_m) *miss_m = std::abs(internal::Cross(dir, m)) / std::sqrt(a);
  return *s > 0;
}

// Entry of the ray into a convex counter-clockwise polygon (Cyrus-Beck); returns the entry
// face index or -1.
int RayPolygon(const Eigen::Vector2d& c, const Eigen::Vector2d& dir,
               const std::vector<Eigen::Vector2d>& poly, double* s_out) {
  double s_in = -std::numeric_limits<double>::infinity(),
         s_out_max = std::numeric_limits<double>::infinity();
  int face = -1;
  const size_t n = poly.size();
  for (size_t i = 0; i < n; ++i) {
    const Eigen::Vector2d e = poly[(i + 1) % n] - poly[i];
    const Eigen::Vector2d nrm(e.y(), -e.x());  // outward for CCW
    const double num = nrm.dot(c - poly[i]), den = nrm.dot(dir);
    if (std::abs(den) < 1e-12) {
      if (num > 0) return -1;
      continue;
    }
    const double s = -num / den;
    if (den < 0) {
      if (s > s_in) s_in = s, face = static_cast<int>(i);
    } else {
      s_out_max = std::min(s_out_max, s);
    }
    if (s_in > s_out_max) return -1;
  }
  if (face < 0 || s_in <= 1e-4) return -1;  // no entry, or the lens is inside
  *s_out = s_in;
  return face;
}

// Smooth value noise in [-0.5, 0.5] on a lattice of `cell_m`, anchored to world coordinates
// (along a surface and up), so that foliage and bark move with the scene, not with the screen.
float Leafy(double along_m, double height_m, uint64_t salt, double cell_m) {
  const double x = along_m / cell_m, y = height_m / cell_m;
  const double fx = std::floor(x), fy = std::floor(y);
  const int64_t ix = static_cast<int64_t>(fx), iy = static_cast<int64_t>(fy);
  auto at = [&](int64_t a, int64_t b) {
    return static_cast<float>(Hash2(a, b, salt) & 0xff) / 255.0f - 0.5f;
  };
  auto smooth = [](double t) { return static_cast<float>(t * t * (3 - 2 * t)); };
  const float tx = smooth(x - fx), ty = smooth(y - fy);
  const float top = at(ix, iy) + tx * (at(ix + 1, iy) - at(ix, iy));
  const float bot = at(ix, iy + 1) + tx * (at(ix + 1, iy + 1) - at(ix, iy + 1));
  return top + ty * (bot - top);
}

void DrawBuilding(View& view, const Building& b, int index) {
  Eigen::Vector2d centre = Eigen::Vector2d::Zero();
  for (const auto& v : b.footprint) centre += v;
  centre /= static_cast<double>(b.footprint.size());
  double r = 0;
  for (const auto& v : b.footprint) r = std::max(r, (v - centre).norm());
  int u0, u1;
  if (!view.ColumnSpan(centre, r, &u0, &u1)) return;
  const cv::Vec3f wall(b.color[0], b.color[1], b.color[2]);
  const cv::Vec3f glass(120, 96, 72);
  const size_t n = b.footprint.size();
  for (int u = u0; u <= u1; ++u) {
    const Eigen::Vector2d dir = view.ColumnDir(u);
    double s;
    const int face = RayPolygon(view.c, dir, b.footprint, &s);
    if (face < 0 || s > view.max_range) continue;
    const Eigen::Vector2d a = b.footprint[face], e = b.footprint[(face + 1) % n] - a;
    const double face_len = e.norm();
    const Eigen::Vector2d nrm = Eigen::Vector2d(e.y(), -e.x()) / face_len;
    const double along = (view.c + s * dir - a).dot(e) / face_len;
    const float shade = static_cast<float>(Shade(nrm));
    const double fog = view.Fog(s);
    // Windows sit in bays about 3.2 m wide, centred on the face, one row per 3.3 m floor.
    const int bays = std::max(1, static_cast<int>(face_len / 3.2));
    const double bay_w = face_len / bays;
    const double in_bay = along - bay_w * std::floor(along / bay_w);
    const bool window_col = face_len > 3.0 && in_bay > 0.25 * bay_w && in_bay < 0.75 * bay_w;
    const bool corner = along < 0.2 || along > face_len - 0.2;
    int v0, v1;
    view.Rows(s, 0.0, b.height_m, &v0, &v1);
    for (int v = v0; v <= v1; ++v) {
      const double z = view.HeightAt(v, s);
      cv::Vec3f col = wall;
      const double in_floor = z - 3.3 * std::floor(z / 3.3);
      if (z > b.height_m - 0.45) {
        col *= 0.78f;  // parapet band
      } else if (window_col && in_floor > 1.0 && in_floor < 2.5 && z < b.height_m - 1.0) {
        const uint64_t h = Hash2(static_cast<int64_t>(along / bay_w), static_cast<int64_t>(z / 3.3),
                                 static_cast<uint64_t>(index));
        col = glass + cv::Vec3f(1, 1, 1) * (static_cast<float>(h & 0x3f) - 32.0f);
      } else if (corner) {
        col *= 0.85f;
      } else if (z < 0.35) {
        col *= 0.7f;  // plinth
      }
      view.Put(v, u, static_cast<float>(s), col * shade, fog);
    }
  }
}

void DrawCylinders(View& view, const Prop& p, int index) {
  const bool tree = p.kind == PropKind::kTree;
  const double crown_r = tree ? internal::TreeCrownRadius(p) : 0.0;
  const double crown_lo = tree ? internal::TreeCrownBottom(p) : 0.0;
  int u0, u1;
  if (!view.ColumnSpan(p.center, std::max(p.radius_m, crown_r), &u0, &u1)) return;
  const uint64_t salt = internal::Mix64(static_cast<uint64_t>(index) + 991);
  const cv::Vec3f leaf =
      cv::Vec3f(40, 112, 52) + cv::Vec3f(static_cast<float>(salt & 0x1f) - 16,
                                         static_cast<float>((salt >> 5) & 0x1f) - 16,
                                         static_cast<float>((salt >> 10) & 0x1f) - 16);
  for (int u = u0; u <= u1; ++u) {
    const Eigen::Vector2d dir = view.ColumnDir(u);
    double s;
    // Trunk or pole.
    if (RayCircle(view.c, dir, p.center, p.radius_m, &s, nullptr) && s < view.max_range) {
      const Eigen::Vector2d hit = view.c + s * dir;
      const Eigen::Vector2d nrm = (hit - p.center) / p.radius_m;
      const float shade = static_cast<float>(Shade(nrm));
      const double fog = view.Fog(s);
      const double top = tree ? crown_lo + 0.3 : p.height_m;
      int v0, v1;
      view.Rows(s, 0.0, top, &v0, &v1);
      for (int v = v0; v <= v1; ++v) {
        const double z = view.HeightAt(v, s);
        cv::Vec3f col;
        if (tree) {
          col = cv::Vec3f(38, 62, 88) *
                (1.0f + 0.5f * Leafy(std::atan2(nrm.y(), nrm.x()), z, salt, 0.12));
        } else {
          col = z > p.height_m - 0.3 ? cv::Vec3f(70, 70, 72) : cv::Vec3f(125, 125, 130);
        }
        view.Put(v, u, static_cast<float>(s), col * shade, fog);
      }
    }
    // Crown: an ellipsoid, so its vertical extent shrinks towards the silhouette edge.
    double miss;
    if (tree && RayCircle(view.c, dir, p.center, crown_r, &s, &miss) && s < view.max_range) {
      const double half_h = 0.5 * (p.height_m - crown_lo), mid = crown_lo + half_h;
      const double k = std::sqrt(std::max(0.0, 1.0 - (miss / crown_r) * (miss / crown_r)));
      const Eigen::Vector2d hit = view.c + s * dir;
      const Eigen::Vector2d nrm = (hit - p.center) / crown_r;
      const double around = std::atan2(nrm.y(), nrm.x()) * crown_r;
      const float shade = static_cast<float>(Shade(nrm));
      const double fog = view.Fog(s);
      int v0, v1;
      view.Rows(s, mid - half_h * k, mid + half_h * k, &v0, &v1);
      for (int v = v0; v <= v1; ++v) {
        const double z = view.HeightAt(v, s);
        const float vertical = static_cast<float>(0.8 + 0.35 * (z - crown_lo) / (2 * half_h));
        const float clumps =
            1.0f + 0.7f * Leafy(around, z, salt, 0.12) + 0.6f * Leafy(around, z, salt ^ 7, 0.45);
        view.Put(v, u, static_cast<float>(s), leaf * (shade * vertical * clumps), fog);
      }
    }
  }
}

void DrawBench(View& view, const Prop& p) {
  int u0, u1;
  if (!view.ColumnSpan(p.center, internal::PropBoundingRadius(p), &u0, &u1)) return;
  const double c = std::cos(p.heading_rad), sn = std::sin(p.heading_rad);
  std::vector<Eigen::Vector2d> poly;
  for (const auto& [lx, ly] :
       {std::pair{-0.5, -0.5}, std::pair{0.5, -0.5}, std::pair{0.5, 0.5}, std::pair{-0.5, 0.5}}) {
    const double x = lx * p.length_m, y = ly * p.width_m;
    poly.push_back(p.center + Eigen::Vector2d(c * x - sn * y, sn * x + c * y));
  }
  for (int u = u0; u <= u1; ++u) {
    const Eigen::Vector2d dir = view.ColumnDir(u);
    double s;
    const int face = RayPolygon(view.c, dir, poly, &s);
    if (face < 0 || s > view.max_range) continue;
    const Eigen::Vector2d e = poly[(face + 1) % 4] - poly[face];
    const float shade = static_cast<float>(Shade(Eigen::Vector2d(e.y(), -e.x()).normalized()));
    const double fog = view.Fog(s);
    int v0, v1;
    view.Rows(s, 0.0, p.height_m, &v0, &v1);
    for (int v = v0; v <= v1; ++v) {
      const double z = view.HeightAt(v, s);
      const bool gap = z < 0.4 || std::fmod(z, 0.13) < 0.03;  // legs below the seat, slat gaps
      const cv::Vec3f col = gap ? cv::Vec3f(28, 45, 62) : cv::Vec3f(40, 82, 128);
      view.Put(v, u, static_cast<float>(s), col * shade, fog);
    }
  }
}

void DrawPedestrian(View& view, const Pedestrian& ped, const Eigen::Vector2d& q, int index) {
  const double head_r = 0.4 * ped.radius_m;
  int u0, u1;
  if (!view.ColumnSpan(q, ped.radius_m, &u0, &u1)) return;
  const uint64_t h = internal::Mix64(static_cast<uint64_t>(index) + 4242);
  static const cv::Vec3f kSkin[] = {
      {150, 180, 225}, {110, 150, 200}, {70, 105, 160}, {45, 70, 110}};
  static const cv::Vec3f kLegs[] = {{90, 50, 30}, {35, 35, 35}, {110, 150, 170}, {130, 80, 50}};
  const cv::Vec3f skin = kSkin[h % 4], legs = kLegs[(h >> 4) % 4];
  const cv::Vec3f hair = (h >> 8) % 3 == 0 ? cv::Vec3f(60, 110, 160) : cv::Vec3f(25, 30, 40);
  const cv::Vec3f shirt(ped.color[0], ped.color[1], ped.color[2]);
  const double neck = 0.86 * ped.height_m, hip = 0.47 * ped.height_m;
  for (int u = u0; u <= u1; ++u) {
    const Eigen::Vector2d dir = view.ColumnDir(u);
    double s;
    if (RayCircle(view.c, dir, q, ped.radius_m, &s, nullptr) && s < view.max_range) {
      const float shade = static_cast<float>(Shade((view.c + s * dir - q) / ped.radius_m));
      const double fog = view.Fog(s);
      int v0, v1;
      view.Rows(s, 0.0, neck, &v0, &v1);
      for (int v = v0; v <= v1; ++v) {
        const double z = view.HeightAt(v, s);
        view.Put(v, u, static_cast<float>(s), (z < hip ? legs : shirt) * shade, fog);
      }
    }
    if (RayCircle(view.c, dir, q, head_r, &s, nullptr) && s < view.max_range) {
      const float shade = static_cast<float>(Shade((view.c + s * dir - q) / head_r));
      const double fog = view.Fog(s);
      int v0, v1;
      view.Rows(s, neck, ped.height_m, &v0, &v1);
      for (int v = v0; v <= v1; ++v) {
        const double z = view.HeightAt(v, s);
        view.Put(v, u, static_cast<float>(s), (z > ped.height_m - 0.05 ? hair : skin) * shade, fog);
      }
    }
  }
}

// Another rover: a box centred on its pose, long side along its heading. Its lid is lower than
// a lens at the ERZ's own height, so the lid is drawn too: without it a rover seen from close by
// would show as a bare front face with a hole above it.
void DrawRover(View& view, const Pose2& pose) {
  constexpr double kHalfL = 0.5 * kRoverBodyLengthM, kHalfW = 0.5 * kRoverBodyWidthM;
  constexpr double kTopM = kRoverBodyHeightM, kWheelsM = 0.07;
  const cv::Vec3f body(20, 110, 240), dark(32, 32, 34);  // BGR: FrodoBots orange, tyres
  int u0, u1;
  if (!view.ColumnSpan(pose.translation(), std::hypot(kHalfL, kHalfW), &u0, &u1)) return;
  const double ch = std::cos(pose.theta_rad), sh = std::sin(pose.theta_rad);
  const Eigen::Vector2d d0 = view.c - pose.translation();
  const Eigen::Vector2d c_local(ch * d0.x() + sh * d0.y(), -sh * d0.x() + ch * d0.y());
  const double half[2] = {kHalfL, kHalfW};
  for (int u = u0; u <= u1; ++u) {
    const Eigen::Vector2d dir = view.ColumnDir(u);
    const Eigen::Vector2d d_local(ch * dir.x() + sh * dir.y(), -sh * dir.x() + ch * dir.y());
    // Slab test in the box frame; the parameter stays depth along the optical axis.
    double s_in = -std::numeric_limits<double>::infinity();
    double s_out = std::numeric_limits<double>::infinity();
    int face_axis = 0;
    bool miss = false;
    for (int k = 0; k < 2 && !miss; ++k) {
      if (std::abs(d_local[k]) < 1e-12) {
        miss = std::abs(c_local[k]) > half[k];
        continue;
      }
      double a = (-half[k] - c_local[k]) / d_local[k], b = (half[k] - c_local[k]) / d_local[k];
      if (a > b) std::swap(a, b);
      if (a > s_in) s_in = a, face_axis = k;
      s_out = std::min(s_out, b);
      miss = s_in > s_out;
    }
    if (miss || s_in <= 1e-4 || s_in > view.max_range) continue;  // lens inside: not drawn
    Eigen::Vector2d n_local = Eigen::Vector2d::Zero();
    n_local[face_axis] = d_local[face_axis] > 0 ? -1.0 : 1.0;
    const Eigen::Vector2d nrm(ch * n_local.x() - sh * n_local.y(),
                              sh * n_local.x() + ch * n_local.y());
    const float shade = static_cast<float>(Shade(nrm));
    const double fog = view.Fog(s_in);
    int v0, v1;
    view.Rows(s_in, 0.0, kTopM, &v0, &v1);
    for (int v = v0; v <= v1; ++v) {
      const double z = view.HeightAt(v, s_in);
      view.Put(v, u, static_cast<float>(s_in), (z < kWheelsM ? dark : body) * shade, fog);
    }
    // The lid: row v sees height kTopM at depth (lens_h - kTopM) * f / (v + 0.5 - cy).
    const double drop = view.lens_h - kTopM;
    if (drop <= 0) continue;
    const int t0 = std::max(0, static_cast<int>(std::ceil(view.cy + drop * view.f / s_out - 0.5)));
    const int t1 =
        std::min(view.h - 1, static_cast<int>(std::floor(view.cy + drop * view.f / s_in - 0.5)));
    for (int v = t0; v <= t1; ++v) {
      const double s = drop * view.f / (v + 0.5 - view.cy);
      view.Put(v, u, static_cast<float>(s), body * 1.08f, view.Fog(s));
    }
  }
}

// The world's edge is a hedge, so that the geofence is visible and nothing beyond it shows.
void DrawHedge(View& view, double half_m) {
  constexpr double kHedgeM = 0.9;
  for (int u = 0; u < view.w; ++u) {
    const Eigen::Vector2d dir = view.ColumnDir(u);
    double s = std::numeric_limits<double>::infinity();
    int axis = 0;
    for (int k = 0; k < 2; ++k) {
      if (std::abs(dir[k]) < 1e-12) continue;
      const double sk = ((dir[k] > 0 ? half_m : -half_m) - view.c[k]) / dir[k];
      if (sk < s) s = sk, axis = k;
    }
    if (!(s > 1e-3) || s > view.max_range) continue;
    const Eigen::Vector2d hit = view.c + s * dir;
    Eigen::Vector2d nrm = Eigen::Vector2d::Zero();
    nrm[axis] = dir[axis] > 0 ? -1 : 1;
    const float shade = static_cast<float>(Shade(nrm));
    const double along = hit[1 - axis];
    const double fog = view.Fog(s);
    int v0, v1;
    view.Rows(s, 0.0, kHedgeM, &v0, &v1);
    for (int v = v0; v <= v1; ++v) {
      const double z = view.HeightAt(v, s);
      const float l = 1.0f + 0.6f * Leafy(along, z, 31337, 0.15);
      view.Put(v, u, static_cast<float>(s), cv::Vec3f(30, 80, 35) * (l * shade), fog);
    }
  }
}

// Bilinear sample of a BGR image at continuous pixel coordinates (pixel centres at integers).
inline cv::Vec3f Bilinear(const cv::Mat& img, double x, double y) {
  x = std::clamp(x, 0.0, img.cols - 1.001);
  y = std::clamp(y, 0.0, img.rows - 1.001);
  const int x0 = static_cast<int>(x), y0 = static_cast<int>(y);
  const float fx = static_cast<float>(x - x0), fy = static_cast<float>(y - y0);
  const cv::Vec3b* r0 = img.ptr<cv::Vec3b>(y0) + x0;
  const cv::Vec3b* r1 = img.ptr<cv::Vec3b>(y0 + 1) + x0;
  cv::Vec3f out;
  for (int k = 0; k < 3; ++k) {
    const float top = r0[0][k] + fx * (r0[1][k] - r0[0][k]);
    const float bot = r1[0][k] + fx * (r1[1][k] - r1[0][k]);
    out[k] = top + fy * (bot - top);
  }
  return out;
}

// Bilinear sample of a periodic power-of-two CV_32F tile.
inline float TileSample(const cv::Mat& tile, double x, double y) {
  const int mask = tile.cols - 1;
  const double fx0 = std::floor(x), fy0 = std::floor(y);
  const int x0 = static_cast<int>(static_cast<int64_t>(fx0) & mask),
            y0 = static_cast<int>(static_cast<int64_t>(fy0) & mask);
  const int x1 = (x0 + 1) & mask, y1 = (y0 + 1) & mask;
  const float fx = static_cast<float>(x - fx0), fy = static_cast<float>(y - fy0);
  const float* r0 = tile.ptr<float>(y0);
  const float* r1 = tile.ptr<float>(y1);
  const float top = r0[x0] + fx * (r0[x1] - r0[x0]);
  const float bot = r1[x0] + fx * (r1[x1] - r1[x0]);
  return top + fy * (bot - top);
}

constexpr double kDetailMPerPx = 0.004;  // level 0 of the grain tile
constexpr int kDetailSize = 512;         // period: about 2 m

}  // namespace

Camera::Camera(const World& world, CameraOptions options) : world_(world), options_(options) {
  const CameraOptions& o = options_;
  if (o.width_px < 8 || o.height_px < 8 || o.width_px > 8192 || o.height_px > 8192) {
    throw std::invalid_argument("CameraOptions: width_px and height_px must be in [8, 8192]");
  }
  if (!(o.hfov_deg > 10 && o.hfov_deg < 170)) {
    throw std::invalid_argument("CameraOptions.hfov_deg must be in (10, 170)");
  }
  if (!(o.height_m > 0.01) || !(o.horizon_frac > 0.05 && o.horizon_frac < 0.95) ||
      !(o.max_range_m > 1)) {
    throw std::invalid_argument(
        "CameraOptions: height_m must be > 0.01, horizon_frac in (0.05, 0.95), max_range_m > 1");
  }
  // The grain tile: two octaves of smoothed noise, periodic so that it can wrap; its levels
  // are exact 2x2 averages, so each stays periodic.
  cv::RNG rng(0x6772616e);
  cv::Mat fine(kDetailSize, kDetailSize, CV_32F), coarse(kDetailSize / 8, kDetailSize / 8, CV_32F);
  rng.fill(fine, cv::RNG::NORMAL, 0, 1);
  rng.fill(coarse, cv::RNG::NORMAL, 0, 1);
  cv::Mat fine_big, coarse_big;
  cv::repeat(fine, 3, 3, fine_big);
  cv::GaussianBlur(fine_big, fine_big, cv::Size(0, 0), 1.2);
  cv::repeat(coarse, 3, 3, coarse_big);
  cv::resize(coarse_big, coarse_big, fine_big.size(), 0, 0, cv::INTER_CUBIC);
  const cv::Rect mid(kDetailSize, kDetailSize, kDetailSize, kDetailSize);
  cv::Mat tile = fine_big(mid) * 2.2 + coarse_big(mid) * 0.6;
  detail_levels_.push_back(tile.clone());
  while (detail_levels_.back().cols > 8) {
    cv::Mat half;
    cv::resize(detail_levels_.back(), half, cv::Size(), 0.5, 0.5, cv::INTER_AREA);
    detail_levels_.push_back(half);
  }
}

CameraFrame Camera::Render(const Pose2& rover_pose, double t_s, bool want_depth,
                           const std::vector<Pose2>* other_rovers) const {
  const CameraOptions& o = options_;
  View view;
  view.w = o.width_px;
  view.h = o.height_px;
  view.f = 0.5 * view.w / std::tan(0.5 * o.hfov_deg * std::numbers::pi / 180.0);
  view.cx = 0.5 * view.w;
  view.cy = o.horizon_frac * view.h;
  view.lens_h = o.height_m;
  view.max_range = o.max_range_m;
  const double psi = rover_pose.theta_rad + o.yaw_offset_rad;
  view.fwd = {std::cos(psi), std::sin(psi)};
  view.right = {std::sin(psi), -std::cos(psi)};
  view.c = rover_pose.translation() + o.forward_m * view.fwd;
  view.bgr.create(view.h, view.w, CV_8UC3);
  view.depth.create(view.h, view.w, CV_32F);

  const std::vector<cv::Mat>& levels = world_.ground_pyramid();
  const double mpp = world_.ground_m_per_px();
  const double half = 0.5 * world_.options().size_m;
  const int n_levels = static_cast<int>(levels.size());
  const int n_detail = static_cast<int>(detail_levels_.size());

  for (int v = 0; v < view.h; ++v) {
    cv::Vec3b* out = view.bgr.ptr<cv::Vec3b>(v);
    float* dep = view.depth.ptr<float>(v);
    const double dv = v + 0.5 - view.cy;
    if (dv <= 0) {  // sky
      const double t = std::pow(std::min(1.0, -dv / std::max(view.cy, 1.0)), 0.7);
      const cv::Vec3f c = kHaze * static_cast<float>(1 - t) + kZenith * static_cast<float>(t);
      std::fill(out, out + view.w,
                cv::Vec3b(cv::saturate_cast<uint8_t>(c[0]), cv::saturate_cast<uint8_t>(c[1]),
                          cv::saturate_cast<uint8_t>(c[2])));
      std::fill(dep, dep + view.w, kInf);
      continue;
    }
    const double z = view.lens_h * view.f / dv;
    std::fill(dep, dep + view.w, static_cast<float>(z));
    if (z >= view.max_range || levels.empty()) {
      std::fill(out, out + view.w,
                cv::Vec3b(static_cast<uint8_t>(kHaze[0]), static_cast<uint8_t>(kHaze[1]),
                          static_cast<uint8_t>(kHaze[2])));
      continue;
    }
    // Footprint of one pixel on the ground: z / f across, z / dv along the view; the texture
    // level follows their geometric mean (a compromise between blur and aliasing).
    const double across = z / view.f, along = z / dv;
    const double foot = std::sqrt(across * std::max(across, along));
    const int level =
        std::clamp(static_cast<int>(std::floor(std::log2(foot / mpp) + 0.5)), 0, n_levels - 1);
    const cv::Mat& tex = levels[level];
    const double scale = 1.0 / (mpp * std::ldexp(1.0, level));
    const Eigen::Vector2d p0 = view.c + z * view.fwd + z * ((0.5 - view.cx) / view.f) * view.right;
    const Eigen::Vector2d dp = across * view.right;
    // Texture coordinates are linear along the row.
    double tx = ((p0.x() + half) / mpp - 0.5) * (mpp * scale),
           ty = ((half - p0.y()) / mpp - 0.5) * (mpp * scale);
    const double dtx = dp.x() * scale, dty = -dp.y() * scale;
    const float fog = static_cast<float>(view.Fog(z));
    const float detail_w = static_cast<float>(std::clamp(1.0 - foot / mpp, 0.0, 1.0)) * 30.0f;
    const int dlevel = std::clamp(
        static_cast<int>(std::floor(std::log2(std::max(foot, 1e-9) / kDetailMPerPx) + 0.5)), 0,
        n_detail - 1);
    const cv::Mat& dtile = detail_levels_[dlevel];
    const double dscale = 1.0 / (kDetailMPerPx * std::ldexp(1.0, dlevel));
    double gx = p0.x() * dscale, gy = -p0.y() * dscale;
    const double dgx = dp.x() * dscale, dgy = -dp.y() * dscale;
    const cv::Vec3f haze_part = kHaze * fog;
    for (int u = 0; u < view.w; ++u) {
      cv::Vec3f c = Bilinear(tex, tx, ty);
      if (detail_w > 0) {
        const float g = detail_w * TileSample(dtile, gx, gy);
        c += cv::Vec3f(g, g, g);
      }
      c = c * (1.0f - fog) + haze_part;
      out[u] = cv::Vec3b(cv::saturate_cast<uint8_t>(c[0]), cv::saturate_cast<uint8_t>(c[1]),
                         cv::saturate_cast<uint8_t>(c[2]));
      tx += dtx, ty += dty, gx += dgx, gy += dgy;
    }
  }

  // Obstacles: the grid index gives everything near the lens; each draws only the columns its
  // bounding circle covers.
  const double reach = view.max_range + 4.0;
  std::vector<int> buildings, props;
  world_.StaticObstaclesInBox(view.c.array() - reach, view.c.array() + reach, &buildings, &props);
  for (int i : buildings) DrawBuilding(view, world_.buildings()[i], i);
  for (int i : props) {
    const Prop& p = world_.props()[i];
    if (p.kind == PropKind::kBench)
      DrawBench(view, p);
    else
      DrawCylinders(view, p, i);
  }
  for (int i = 0; i < static_cast<int>(world_.pedestrians().size()); ++i) {
    DrawPedestrian(view, world_.pedestrians()[i], world_.PedestrianPosition(i, t_s), i);
  }
  if (other_rovers) {
    for (const Pose2& r : *other_rovers) DrawRover(view, r);
  }
  DrawHedge(view, half);

  CameraFrame frame;
  frame.bgr = view.bgr;
  if (want_depth) frame.depth_m = view.depth;
  return frame;
}

}  // namespace erz::sim
