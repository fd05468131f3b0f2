// Tests of filter.h: synthetic episodes with each known fault injected, checked against what the
// rover really did.
#include "pipeline/filter.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <functional>
#include <limits>
#include <numbers>
#include <random>
#include <stdexcept>
#include <utility>
#include <vector>

#include "common/geodesy.h"
#include "common/se2.h"

namespace erz::pipeline {
namespace {

using storage::ControlSample;
using storage::GpsSample;
using storage::ImuSample;

constexpr double kT0 = 1.7e9;
constexpr double kPi = std::numbers::pi;
constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();
const geo::LatLon kOrigin{37.7749, -122.4194, 0};
constexpr double kMaxV = 0.9, kMaxW = 1.6;  // command scale of the synthetic rover
constexpr double kMagH = 690;               // horizontal field, counts (0.23 G)

struct Command {
  double linear = 0, angular = 0;
};

// A rover that does exactly what it is told, driven for `seconds` at 10 Hz, with GPS and
// compass at 1 Hz (truth, no noise) and, optionally, magnetometer rows instead of the compass.
struct Synth {
  std::function<Command(double)> command = [](double) { return Command{0.5, 0}; };
  double seconds = 60;
  bool compass = true;
  bool mag = false;
  Eigen::Vector2d hard_iron{0, 0};  // (y, z) counts
  double mag_noise = 0;
  double compass_bias_deg = 0;

  std::vector<Pose2> truth;  // at each control sample
  RawEpisode Make() {
    RawEpisode raw;
    const geo::LocalFrame frame(kOrigin);
    std::mt19937 rng(7);
    std::normal_distribution<double> noise(0, 1);
    Pose2 pose{0, 0, 0.3};
    truth.clear();
    const int n = static_cast<int>(std::lround(seconds * 10));
    for (int i = 0; i <= n; ++i) {
      const double t = i * 0.1;
      const Command c = command(t);
      const double v = c.linear * kMaxV, w = c.angular * kMaxW;
      ControlSample s;
      s.t_unix_s = kT0 + t;
      s.linear = c.linear;
      s.angular = c.angular;
      const double k = 60.0 / (2 * kPi * 0.05);
      const double left = (v - 0.5 * w * 0.30) * k, right = (v + 0.5 * w * 0.30) * k;
      s.rpm = {left, right, left, right};
      raw.control.push_back(s);
      truth.push_back(pose);
      if (i % 10 == 0) {
        const geo::LatLon ll = frame.ToLatLon({pose.x_m, pose.y_m, 0});
        raw.gps.push_back({kT0 + t, ll.lat_deg, ll.lon_deg, 80});
        const double deg = geo::EnuRadToCompassDeg(pose.theta_rad) + compass_bias_deg;
        if (compass) raw.imu.push_back({kT0 + t, "compass", deg, kNaN, kNaN});
        if (mag) {
          const double psi = deg * kPi / 180;
          raw.imu.push_back({kT0 + t, "mag", -1260,
                             kMagH * std::sin(psi) + hard_iron.x() + mag_noise * noise(rng),
                             -kMagH * std::cos(psi) + hard_iron.y() + mag_noise * noise(rng)});
        }
      }
      pose = IntegrateUnicycle(pose, v, w, 0.1);
    }
    return raw;
  }
};

// The truth at time t (nearest control sample).
Pose2 TruthAt(const Synth& s, double t) {
  const auto i = static_cast<std::size_t>(
      std::clamp(std::lround((t - kT0) * 10), 0L, static_cast<long>(s.truth.size()) - 1));
  return s.truth[i];
}

std::vector<GpsFix> AllFixes(const FilteredEpisode& ep) {
  std::vector<GpsFix> out;
  for (const auto& seg : ep.segments) out.insert(out.end(), seg.gps.begin(), seg.gps.end());
  return out;
}

// The segment tables only (the report differs when faults were repaired).
std::vector<std::uint8_t> SegmentBytes(const FilteredEpisode& ep) {
  Tables t = EncodeFiltered(ep);
  t.erase("report");
  return EncodeTables(t);
}

TEST(FilterTest, CleanStraightDriveIsOneSegment) {
  Synth s;
  const FilteredEpisode ep = FilterEpisode(s.Make());
  ASSERT_EQ(ep.segments.size(), 1u);
  const FilteredSegment& seg = ep.segments[0];
  EXPECT_EQ(seg.t_unix_s.size(), 601u);
  EXPECT_EQ(seg.gps.size(), 61u);
  EXPECT_EQ(seg.heading.size(), 61u);
  EXPECT_NEAR(seg.wheel_v_mps[100], 0.45, 1e-9);
  EXPECT_NEAR(seg.wheel_w_rps[100], 0.0, 1e-9);
  EXPECT_EQ(ep.report.heading_source, "compass");
  EXPECT_NEAR(ep.report.input_s, 60, 1e-6);
  EXPECT_NEAR(ep.report.kept_s, 60, 1e-6);
  EXPECT_NEAR(ep.origin.lat_deg, kOrigin.lat_deg, 1e-9);
  // Fixes in the local frame match the truth.
  for (const auto& f : seg.gps) {
    const Pose2 p = TruthAt(s, f.t_unix_s);
    EXPECT_NEAR(f.east_m, p.x_m, 1e-3);
    EXPECT_NEAR(f.north_m, p.y_m, 1e-3);
  }
  EXPECT_EQ(ep.report.counts.at("segments_kept"), 1);
  EXPECT_EQ(ep.report.counts.at("gps_jump"), 0);
}

TEST(FilterTest, GridIsUniformTenHzAndHoldsCommands) {
  Synth s;
  s.command = [](double t) { return Command{t < 20 ? 0.3 : 0.6, 0}; };
  RawEpisode raw = s.Make();
  std::mt19937 rng(3);
  std::uniform_real_distribution<double> jitter(-0.03, 0.03);
  for (auto& c : raw.control) c.t_unix_s += jitter(rng);
  const FilteredEpisode ep = FilterEpisode(raw);
  ASSERT_EQ(ep.segments.size(), 1u);
  const auto& seg = ep.segments[0];
  for (std::size_t k = 1; k < seg.t_unix_s.size(); ++k) {
    ASSERT_NEAR(seg.t_unix_s[k] - seg.t_unix_s[k - 1], 0.1, 1e-6) << k;
  }
  // Each grid command is the latest raw command at or before the grid time.
  for (std::size_t k = 0; k < seg.t_unix_s.size(); ++k) {
    const double t = seg.t_unix_s[k];
    const ControlSample* latest = nullptr;
    for (const auto& c : raw.control) {
      if (c.t_unix_s <= t && (!latest || c.t_unix_s > latest->t_unix_s)) latest = &c;
    }
    ASSERT_NE(latest, nullptr);
    ASSERT_EQ(seg.linear[k], latest->linear) << k;
  }
}

TEST(FilterTest, MillisecondTimestampsRepaired) {
  Synth s;
  const RawEpisode clean = s.Make();
  RawEpisode ms = clean;
  for (auto& g : ms.gps) g.t_unix_s *= 1000;
  for (std::size_t i = 0; i < ms.control.size(); i += 2) ms.control[i].t_unix_s *= 1000;
  for (auto& m : ms.imu) m.t_unix_s *= 1000;
  const FilteredEpisode a = FilterEpisode(clean), b = FilterEpisode(ms);
  EXPECT_EQ(b.report.counts.at("time_ms_repaired_gps"), 61);
  EXPECT_EQ(b.report.counts.at("time_ms_repaired_control"), 301);
  EXPECT_EQ(b.report.counts.at("time_ms_repaired_imu"), 61);
  ASSERT_EQ(b.segments.size(), 1u);
  // Same times up to the rounding of a multiply and divide by 1000.
  ASSERT_EQ(a.segments[0].t_unix_s.size(), b.segments[0].t_unix_s.size());
  EXPECT_NEAR(a.segments[0].t_unix_s.front(), b.segments[0].t_unix_s.front(), 1e-6);
  EXPECT_EQ(a.segments[0].gps.size(), b.segments[0].gps.size());
}

TEST(FilterTest, ReorderedAndDuplicateRowsRepaired) {
  Synth s;
  const RawEpisode clean = s.Make();
  RawEpisode dirty = clean;
  std::swap(dirty.control[100], dirty.control[101]);
  std::swap(dirty.control[300], dirty.control[305]);
  dirty.control.insert(dirty.control.begin() + 200, dirty.control[199]);
  dirty.control.insert(dirty.control.begin() + 400, dirty.control[400]);
  std::swap(dirty.gps[10], dirty.gps[11]);
  dirty.gps.push_back(dirty.gps[5]);
  const FilteredEpisode a = FilterEpisode(clean), b = FilterEpisode(dirty);
  EXPECT_EQ(b.report.counts.at("control_duplicate"), 2);
  // Rows earlier than one before them: 100 (after 101); 301..304 and 300 (after 305).
  EXPECT_EQ(b.report.counts.at("control_reordered"), 6);
  EXPECT_EQ(b.report.counts.at("gps_duplicate"), 1);
  EXPECT_GE(b.report.counts.at("gps_reordered"), 1);
  EXPECT_EQ(SegmentBytes(a), SegmentBytes(b));
}

TEST(FilterTest, NonFiniteControlRowsDropped) {
  Synth s;
  RawEpisode raw = s.Make();
  raw.control[50].linear = kNaN;
  raw.control[51].t_unix_s = std::numeric_limits<double>::infinity();
  raw.control[52].rpm[1] = kNaN;  // kept: the wheel speeds there are unknown
  const FilteredEpisode ep = FilterEpisode(raw);
  EXPECT_EQ(ep.report.counts.at("control_nonfinite"), 2);
  ASSERT_EQ(ep.segments.size(), 1u);
  EXPECT_TRUE(std::isnan(ep.segments[0].wheel_v_mps[52]));
  EXPECT_TRUE(std::isfinite(ep.segments[0].wheel_v_mps[53]));
}

TEST(FilterTest, SentinelNanAndOutOfRangeFixesDropped) {
  Synth s;
  RawEpisode raw = s.Make();
  raw.gps[3].lat_deg = raw.gps[3].lon_deg = 1000;
  raw.gps[4].lat_deg = raw.gps[4].lon_deg = 1000;
  raw.gps[5].lat_deg = kNaN;
  raw.gps[6].lon_deg = kNaN;
  raw.gps[7].lat_deg = 95;
  raw.gps[8].lon_deg = -190;
  raw.gps[9].lat_deg = raw.gps[9].lon_deg = 0;  // no fix as some receivers say it
  const FilteredEpisode ep = FilterEpisode(raw);
  EXPECT_EQ(ep.report.counts.at("gps_no_fix"), 3);
  EXPECT_EQ(ep.report.counts.at("gps_nan"), 2);
  EXPECT_EQ(ep.report.counts.at("gps_out_of_range"), 2);
  const auto fixes = AllFixes(ep);
  EXPECT_EQ(fixes.size(), 61u - 7u);
  for (const auto& f : fixes) {
    const Pose2 p = TruthAt(s, f.t_unix_s);
    EXPECT_LT(std::hypot(f.east_m - p.x_m, f.north_m - p.y_m), 1e-3);
  }
}

TEST(FilterTest, ShortGpsJumpRejectedPersistentShiftReanchored) {
  Synth s;
  s.seconds = 90;
  const RawEpisode clean = s.Make();
  const geo::LocalFrame frame(kOrigin);
  const auto shift = [&](GpsSample* g, double de, double dn) {
    geo::Enu e = frame.ToEnu({g->lat_deg, g->lon_deg, 0});
    const geo::LatLon ll = frame.ToLatLon({e.east_m + de, e.north_m + dn, 0});
    g->lat_deg = ll.lat_deg;
    g->lon_deg = ll.lon_deg;
  };
  // A 30 m jump lasting 3 s (fixes at 20, 21, 22 s).
  RawEpisode jumpy = clean;
  for (int i = 20; i <= 22; ++i) shift(&jumpy.gps[i], 30 / std::sqrt(2.0), -30 / std::sqrt(2.0));
  FilteredEpisode ep = FilterEpisode(jumpy);
  EXPECT_EQ(ep.report.counts.at("gps_jump"), 3);
  EXPECT_EQ(ep.report.counts.at("gps_reanchored"), 0);
  ASSERT_EQ(ep.segments.size(), 1u);
  EXPECT_EQ(ep.segments[0].gps.size(), 91u - 3u);
  for (const auto& f : ep.segments[0].gps) {
    const Pose2 p = TruthAt(s, f.t_unix_s);
    EXPECT_LT(std::hypot(f.east_m - p.x_m, f.north_m - p.y_m), 1e-3);
  }

  // The same 30 m shift from 40 s on, for good: after gps_reanchor_s it is the new truth.
  RawEpisode shifted = clean;
  for (int i = 40; i <= 90; ++i) shift(&shifted.gps[i], 30, 0);
  ep = FilterEpisode(shifted);
  EXPECT_EQ(ep.report.counts.at("gps_reanchored"), 1);
  EXPECT_EQ(ep.report.counts.at("gps_jump"), 0);  // the held-back fixes were accepted in the end
  EXPECT_EQ(ep.report.counts.at("splits_gps_reanchor"), 1);
  ASSERT_EQ(ep.segments.size(), 2u);
  // The split is at the shift, and each segment's fixes are self-consistent.
  EXPECT_LT(ep.segments[0].t_unix_s.back(), kT0 + 40);
  EXPECT_NEAR(ep.segments[1].t_unix_s.front(), kT0 + 40, 1e-6);
  EXPECT_EQ(ep.segments[1].gps.size(), 51u);
  for (const auto& f : ep.segments[1].gps) {
    const Pose2 p = TruthAt(s, f.t_unix_s);
    EXPECT_NEAR(f.east_m - p.x_m, 30, 1e-3);
  }
  for (const auto& f : ep.segments[0].gps) EXPECT_LT(f.t_unix_s, kT0 + 40);
}

TEST(FilterTest, LongPauseCutShortPauseKept) {
  Synth s;
  // Drive 20 s, pause 10 s, drive 20 s, pause 2 s, drive 20 s.
  s.command = [](double t) {
    const bool paused = (t >= 20 && t < 30) || (t >= 50 && t < 52);
    return paused ? Command{0.01, -0.02} : Command{0.5, 0.1};
  };
  s.seconds = 72;
  const FilteredEpisode ep = FilterEpisode(s.Make());
  EXPECT_EQ(ep.report.counts.at("pauses_cut"), 1);
  ASSERT_EQ(ep.segments.size(), 2u);
  // The long pause is gone but for a second at each end; the short one is still there.
  EXPECT_NEAR(ep.segments[0].t_unix_s.back(), kT0 + 20.9, 0.11);
  EXPECT_NEAR(ep.segments[1].t_unix_s.front(), kT0 + 29.1, 0.11);
  EXPECT_NEAR(ep.segments[1].t_unix_s.back(), kT0 + 72, 1e-6);
  EXPECT_NEAR(ep.report.paused_cut_s, 8.0, 0.11);
  const auto& seg = ep.segments[1];
  const auto k = static_cast<std::size_t>(std::lround((kT0 + 51 - seg.t_unix_s.front()) * 10));
  EXPECT_NEAR(seg.linear[k], 0.01, 1e-12);
}

TEST(FilterTest, ControlGapSplits) {
  Synth s;
  RawEpisode raw = s.Make();
  // Remove 2 s of control (20.1 .. 22.0 s).
  raw.control.erase(raw.control.begin() + 201, raw.control.begin() + 221);
  const FilteredEpisode ep = FilterEpisode(raw);
  EXPECT_EQ(ep.report.counts.at("splits_control_gap"), 1);
  ASSERT_EQ(ep.segments.size(), 2u);
  EXPECT_NEAR(ep.segments[0].t_unix_s.back(), kT0 + 20, 1e-6);
  EXPECT_NEAR(ep.segments[1].t_unix_s.front(), kT0 + 22.1, 1e-6);
}

TEST(FilterTest, GpsGapSplits) {
  Synth s;
  s.seconds = 120;
  RawEpisode raw = s.Make();
  // No fix from 31 s to 79 s: 50 s between fixes; the middle 20 s has none within 15 s.
  raw.gps.erase(raw.gps.begin() + 31, raw.gps.begin() + 80);
  const FilteredEpisode ep = FilterEpisode(raw);
  EXPECT_EQ(ep.report.counts.at("splits_gps_gap"), 1);
  ASSERT_EQ(ep.segments.size(), 2u);
  EXPECT_NEAR(ep.segments[0].t_unix_s.back(), kT0 + 45, 1e-6);
  EXPECT_NEAR(ep.segments[1].t_unix_s.front(), kT0 + 65, 1e-6);
}

TEST(FilterTest, ShortAndStillSegmentsDropped) {
  Synth s;
  s.seconds = 45;
  // 0-20 s drive; gap; 23-26 s drive (short); gap; 30-45 s creep at 0.054 m/s: 0.8 m (still).
  s.command = [](double t) { return t < 30 ? Command{0.5, 0} : Command{0.06, 0}; };
  RawEpisode raw = s.Make();
  std::vector<ControlSample> ctl;
  for (const auto& c : raw.control) {
    const double t = c.t_unix_s - kT0;
    if (t <= 20 + 1e-6 || (t >= 23 - 1e-6 && t <= 26 + 1e-6) || t >= 30 - 1e-6) ctl.push_back(c);
  }
  raw.control = ctl;
  const FilteredEpisode ep = FilterEpisode(raw);
  EXPECT_EQ(ep.report.counts.at("splits_control_gap"), 2);
  EXPECT_EQ(ep.report.counts.at("segments_dropped_short"), 1);
  EXPECT_EQ(ep.report.counts.at("segments_dropped_still"), 1);
  ASSERT_EQ(ep.segments.size(), 1u);
  EXPECT_NEAR(ep.segments[0].t_unix_s.back(), kT0 + 20, 1e-6);
}

TEST(FilterTest, CompassHeadingPreferred) {
  Synth s;
  s.command = [](double) { return Command{0.4, 0.3}; };
  s.compass_bias_deg = 10;
  s.mag = true;
  s.hard_iron = {150, -120};
  const FilteredEpisode ep = FilterEpisode(s.Make());
  EXPECT_EQ(ep.report.heading_source, "compass");
  ASSERT_EQ(ep.segments.size(), 1u);
  for (const auto& h : ep.segments[0].heading) {
    // Compass 10 degrees clockwise of the truth: ENU heading 10 degrees less.
    const double err = WrapAngle(h.heading_rad - TruthAt(s, h.t_unix_s).theta_rad);
    EXPECT_NEAR(err, -10 * kPi / 180, 1e-9);
  }
}

TEST(FilterTest, MagnetometerHeadingWithHardIronCalibration) {
  Synth s;
  s.command = [](double) { return Command{0.4, 0.3}; };  // 0.48 rad/s: a circle every 13 s
  s.compass = false;
  s.mag = true;
  s.hard_iron = {150, -120};
  s.mag_noise = 8;
  const FilteredEpisode ep = FilterEpisode(s.Make());
  EXPECT_EQ(ep.report.heading_source, "mag");
  EXPECT_EQ(ep.report.counts.at("mag_fit_circle"), 1);
  ASSERT_EQ(ep.segments.size(), 1u);
  ASSERT_EQ(ep.segments[0].heading.size(), 61u);
  double worst = 0;
  for (const auto& h : ep.segments[0].heading) {
    worst = std::max(worst, std::abs(WrapAngle(h.heading_rad - TruthAt(s, h.t_unix_s).theta_rad)));
  }
  EXPECT_LT(worst * 180 / kPi, 3.0);

  // Uncalibrated, the same readings are far off: the offset is over a quarter of the field.
  const RawEpisode raw = s.Make();
  double worst_raw = 0;
  for (const auto& m : raw.imu) {
    const double h = geo::CompassDegToEnuRad(std::atan2(m.y, -m.z) * 180 / kPi);
    worst_raw = std::max(worst_raw, std::abs(WrapAngle(h - TruthAt(s, m.t_unix_s).theta_rad)));
  }
  EXPECT_GT(worst_raw * 180 / kPi, 10.0);
}

TEST(FilterTest, MagnetometerFallsBackToMinMaxOnAShortArc) {
  Synth s;
  s.command = [](double) { return Command{0.5, 0.0}; };  // straight: the fit cannot work
  s.compass = false;
  s.mag = true;
  s.hard_iron = {150, -120};
  s.mag_noise = 3;
  const FilteredEpisode ep = FilterEpisode(s.Make());
  EXPECT_EQ(ep.report.heading_source, "mag");
  EXPECT_EQ(ep.report.counts.at("mag_fit_minmax"), 1);
  ASSERT_EQ(ep.segments.size(), 1u);
  for (const auto& h : ep.segments[0].heading) EXPECT_TRUE(std::isfinite(h.heading_rad));
}

TEST(FilterTest, NoHeadingAndNothingUsable) {
  Synth s;
  s.compass = false;
  RawEpisode raw = s.Make();
  raw.imu.push_back({kT0, "accel", 0, 0, 1});
  raw.imu.push_back({kT0 + 1, "compass", kNaN, kNaN, kNaN});
  FilteredEpisode ep = FilterEpisode(raw);
  EXPECT_EQ(ep.report.heading_source, "none");
  EXPECT_EQ(ep.report.counts.at("heading_nonfinite"), 1);
  EXPECT_EQ(ep.segments.size(), 1u);

  // No GPS at all: nothing to anchor a segment to.
  raw.gps.clear();
  ep = FilterEpisode(raw);
  EXPECT_TRUE(ep.segments.empty());
  // Nothing at all, or nothing finite.
  EXPECT_TRUE(FilterEpisode({}).segments.empty());
  RawEpisode junk;
  junk.control.push_back({kNaN, kNaN, kNaN, {kNaN, kNaN, kNaN, kNaN}});
  junk.gps.push_back({kNaN, kNaN, kNaN, kNaN});
  junk.imu.push_back({kNaN, "mag", kNaN, kNaN, kNaN});
  ep = FilterEpisode(junk);
  EXPECT_TRUE(ep.segments.empty());
  EXPECT_EQ(ep.report.counts.at("control_nonfinite"), 1);
  EXPECT_EQ(ep.report.counts.at("gps_nan"), 1);
}

TEST(FilterTest, BadParamsThrow) {
  FilterParams p;
  p.rate_hz = 0;
  EXPECT_THROW(FilterEpisode({}, p), std::invalid_argument);
  p = {};
  p.control_gap_s = kNaN;
  EXPECT_THROW(FilterEpisode({}, p), std::invalid_argument);
  p = {};
  p.wheel_radius_m = -1;
  EXPECT_THROW(FilterEpisode({}, p), std::invalid_argument);
}

TEST(FilterTest, IdempotentAndLosslessEncoding) {
  Synth s;
  s.command = [](double t) { return Command{t < 30 ? 0.5 : 0.0, t < 30 ? 0.2 : 0.0}; };
  s.seconds = 50;
  RawEpisode raw = s.Make();
  raw.control[10].rpm[0] = kNaN;  // NaN must survive the round trip
  const FilteredEpisode a = FilterEpisode(raw), b = FilterEpisode(raw);
  const auto bytes = EncodeTables(EncodeFiltered(a));
  EXPECT_EQ(bytes, EncodeTables(EncodeFiltered(b)));
  const FilteredEpisode back = DecodeFiltered(DecodeTables(bytes));
  EXPECT_EQ(EncodeTables(EncodeFiltered(back)), bytes);
  ASSERT_EQ(back.segments.size(), a.segments.size());
  EXPECT_EQ(back.segments[0].t_unix_s, a.segments[0].t_unix_s);
  EXPECT_TRUE(std::isnan(back.segments[0].wheel_v_mps[10]));
  EXPECT_EQ(back.report.counts, a.report.counts);
  EXPECT_EQ(back.report.heading_source, "compass");
  EXPECT_EQ(back.report.kept_s, a.report.kept_s);
  EXPECT_EQ(back.origin.lon_deg, a.origin.lon_deg);
  ASSERT_EQ(back.segments[0].gps.size(), a.segments[0].gps.size());
  EXPECT_EQ(back.segments[0].gps[3].north_m, a.segments[0].gps[3].north_m);
}

TEST(FilterTest, DecodeRejectsMalformedTables) {
  Synth s;
  const Tables good = EncodeFiltered(FilterEpisode(s.Make()));
  const auto msg = [](const Tables& t) {
    try {
      DecodeFiltered(t);
    } catch (const std::invalid_argument& e) {
      return std::string(e.what());
    }
    return std::string();
  };
  Tables t = good;
  t.erase("gps");
  EXPECT_NE(msg(t).find("no table 'gps'"), std::string::npos);
  t = good;
  t["samples"] = Table();
  EXPECT_NE(msg(t).find("no column 'segment'"), std::string::npos) << msg(t);
  t = good;
  t["segments"].Add("n_gps")[0] += 1;
  EXPECT_NE(msg(t).find("gps"), std::string::npos) << msg(t);
  t = good;
  t["segments"].Add("segment")[0] = 0.5;
  EXPECT_NE(msg(t).find("whole number"), std::string::npos) << msg(t);
  t = good;
  t["report"].Add("heading_source")[0] = 9;
  EXPECT_NE(msg(t).find("heading_source"), std::string::npos) << msg(t);
  t = good;
  t["origin"].Add("lat").push_back(1);
  EXPECT_NE(msg(t).find("origin"), std::string::npos) << msg(t);
}

TEST(FilterTest, ParamsAndReportToJson) {
  const nlohmann::json p = FilterParams{}.ToJson();
  EXPECT_EQ(p.at("version"), FilterParams::kVersion);
  EXPECT_EQ(p.at("rate_hz"), 10.0);
  EXPECT_EQ(p.at("gps_reanchor_s"), 10.0);
  Synth s;
  const nlohmann::json r = FilterEpisode(s.Make()).report.ToJson();
  EXPECT_EQ(r.at("heading_source"), "compass");
  EXPECT_EQ(r.at("counts").at("segments_kept"), 1);
  EXPECT_NEAR(r.at("kept_s").get<double>(), 60, 1e-6);
}

// The simulator's GPS faults at random: 1.5 m noise, and 10-50 m jumps lasting 2-8 s about every
// 40 s. Most jumped fixes are rejected and almost no good fix is.
TEST(FilterTest, RandomJumpsRarelyLeak) {
  Synth s;
  s.seconds = 600;
  s.command = [](double t) {
    return Command{0.6 + 0.3 * std::sin(0.05 * t), 0.3 * std::sin(0.11 * t)};
  };
  const RawEpisode clean = s.Make();
  const geo::LocalFrame frame(kOrigin);
  int n_jumped = 0, n_good = 0, leaked = 0, good_rejected = 0;
  for (int seed = 1; seed <= 6; ++seed) {
    RawEpisode raw = clean;
    std::mt19937 rng(seed);
    std::normal_distribution<double> noise(0, 1.5);
    std::uniform_real_distribution<double> u(0, 1);
    std::vector<bool> jumped(raw.gps.size(), false);
    double until = -1, je = 0, jn = 0;
    for (std::size_t i = 0; i < raw.gps.size(); ++i) {
      const double t = static_cast<double>(i);
      if (t >= until && u(rng) < 1.0 / 40) {
        const double r = 10 + 40 * u(rng), a = 2 * kPi * u(rng);
        je = r * std::cos(a);
        jn = r * std::sin(a);
        until = t + 2 + 6 * u(rng);
      }
      geo::Enu e = frame.ToEnu({raw.gps[i].lat_deg, raw.gps[i].lon_deg, 0});
      e.east_m += noise(rng);
      e.north_m += noise(rng);
      if (t < until) {
        e.east_m += je;
        e.north_m += jn;
        jumped[i] = true;
      }
      const geo::LatLon ll = frame.ToLatLon(e);
      raw.gps[i].lat_deg = ll.lat_deg;
      raw.gps[i].lon_deg = ll.lon_deg;
    }
    const FilteredEpisode ep = FilterEpisode(raw);
    std::vector<bool> accepted(raw.gps.size(), false);
    for (const auto& f : AllFixes(ep)) {
      accepted[static_cast<std::size_t>(std::lround(f.t_unix_s - kT0))] = true;
    }
    for (std::size_t i = 0; i < accepted.size(); ++i) {
      (jumped[i] ? n_jumped : n_good) += 1;
      if (jumped[i] && accepted[i]) ++leaked;
      if (!jumped[i] && !accepted[i]) ++good_rejected;
    }
  }
  EXPECT_GT(n_jumped, 200);
  EXPECT_LT(leaked, n_jumped / 10) << leaked << " of " << n_jumped;
  EXPECT_LT(good_rejected, n_good / 50) << good_rejected << " of " << n_good;
}

TEST(FilterTest, GarbageNeverThrowsAndStillEncodes) {
  std::mt19937 rng(5);
  const double specials[] = {
      kNaN,  std::numeric_limits<double>::infinity(), -1e308, 1e308, 0, -1, 1000, 1.7e12, 1.7e9,
      5e-324};
  std::uniform_int_distribution<int> pick(0, 19);
  std::uniform_real_distribution<double> any(-2e9, 2e9);
  const auto value = [&] {
    const int k = pick(rng);
    return k < 10 ? specials[k] : any(rng);
  };
  for (int round = 0; round < 20; ++round) {
    Synth s;
    RawEpisode raw = s.Make();
    for (int i = 0; i < 300; ++i) {
      raw.control.push_back({value(), value(), value(), {value(), value(), value(), value()}});
      raw.gps.push_back({value(), value(), value(), value()});
      raw.imu.push_back({value(), i % 2 ? "mag" : "compass", value(), value(), value()});
    }
    std::shuffle(raw.control.begin(), raw.control.end(), rng);
    FilteredEpisode ep;
    ASSERT_NO_THROW(ep = FilterEpisode(raw));
    const auto bytes = EncodeTables(EncodeFiltered(ep));
    EXPECT_EQ(EncodeTables(EncodeFiltered(DecodeFiltered(DecodeTables(bytes)))), bytes);
  }
}

}  // namespace
}  // namespace erz::pipeline
