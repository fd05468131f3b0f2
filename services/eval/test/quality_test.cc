// Tests of quality.h: hand-made truth, GPS, track and labels whose errors are known exactly.
#include "eval/quality.h"

#include <gtest/gtest.h>
#include <unistd.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <map>
#include <numbers>
#include <random>
#include <vector>

#include "common/geodesy.h"
#include "common/se2.h"

#include <opencv2/imgcodecs.hpp>

namespace erz::eval {
namespace {

using namespace erz::pipeline;

namespace fs = std::filesystem;
using storage::GpsSample;
using storage::TruthSample;

// Unix times near 1.7e9 s carry about 0.2 us of rounding: figures match to 1e-6, not better.
constexpr double kT0 = 1.7e9;
constexpr double kPi = std::numbers::pi;
const geo::LatLon kOrigin{1.2930, 103.7757, 0};

// A rover driving east at 1 m/s from the origin for 60 s, truth at 10 Hz. The simulator's own
// frame is shifted (x + 100, y - 50) from the episode's local frame, as it is in real rides.
std::vector<TruthSample> StraightTruth() {
  const geo::LocalFrame frame(kOrigin);
  std::vector<TruthSample> truth;
  for (int i = 0; i <= 600; ++i) {
    const double t = i * 0.1;
    const geo::LatLon ll = frame.ToLatLon({t * 1.0, 0.0, 0.0});
    truth.push_back({.t_unix_s = kT0 + t,
                     .x_m = 100 + t,
                     .y_m = -50,
                     .theta_rad = 0,
                     .lat_deg = ll.lat_deg,
                     .lon_deg = ll.lon_deg,
                     .v_mps = 1});
  }
  return truth;
}

FilteredEpisode OneSegment(double from_s, double to_s) {
  FilteredEpisode f;
  f.origin = kOrigin;
  FilteredSegment seg;
  for (double t = from_s; t <= to_s + 1e-9; t += 0.1) seg.t_unix_s.push_back(kT0 + t);
  const std::size_t n = seg.t_unix_s.size();
  seg.linear.assign(n, 0.5);
  seg.angular.assign(n, 0);
  seg.wheel_v_mps.assign(n, 1);
  seg.wheel_w_rps.assign(n, 0);
  f.segments.push_back(seg);
  return f;
}

GpsSample Fix(double t_s, double east_m, double north_m) {
  const geo::LatLon ll = geo::LocalFrame(kOrigin).ToLatLon({east_m, north_m, 0});
  return {.t_unix_s = kT0 + t_s, .lat_deg = ll.lat_deg, .lon_deg = ll.lon_deg, .signal = 3};
}

// Track points every 0.1 s, `north_m` north of the truth and `heading_rad` off it.
std::vector<TrackPoint> OffsetTrack(double from_s, double to_s, double north_m,
                                    double heading_rad) {
  std::vector<TrackPoint> track;
  for (double t = from_s; t <= to_s + 1e-9; t += 0.1) {
    track.push_back({.t_unix_s = kT0 + t,
                     .segment = 0,
                     .pose = {t, north_m, heading_rad},
                     .v_mps = 1,
                     .w_rps = 0});
  }
  return track;
}

TEST(QualityTest, KnownPositionAndHeadingErrors) {
  const auto truth = StraightTruth();
  FilteredEpisode filtered = OneSegment(0, 60);
  // Compass readings at 1 Hz, 10 degrees to the left of the truth.
  for (int i = 0; i <= 60; ++i) {
    filtered.segments[0].heading.push_back({kT0 + i, 10.0 * kPi / 180});
  }
  // Fixes 3 m north of the truth at t = 0.5, 1.5, ... 59.5; plus ones that must be left out: a
  // no-fix sentinel, a NaN fix, a fix before the segment. A fix stamped in milliseconds is
  // repaired (and counted) like the filter does.
  std::vector<GpsSample> gps;
  for (int i = 0; i < 60; ++i) gps.push_back(Fix(i + 0.5, i + 0.5, 3.0));
  gps.push_back({.t_unix_s = kT0 + 10.2, .lat_deg = 1000, .lon_deg = 1000});
  gps.push_back({.t_unix_s = kT0 + 10.4, .lat_deg = NAN, .lon_deg = NAN});
  GpsSample ms = Fix(30.0, 30.0, -3.0);  // 3 m south: still 3 m off
  ms.t_unix_s *= 1000;
  gps.push_back(ms);
  filtered.segments[0].t_unix_s.erase(filtered.segments[0].t_unix_s.begin());  // starts at 0.1
  gps.push_back(Fix(0.05, 0.05, 0.0));  // before the segment: not scored

  const auto track = OffsetTrack(0.1, 60, 1.0, 2.0 * kPi / 180);
  const QualityReport r = AssessQuality("ep", filtered, gps, track, {}, truth);
  EXPECT_EQ(r.episode_id, "ep");
  EXPECT_EQ(r.n_gps, 61);
  EXPECT_NEAR(r.gps_rmse_m, 3.0, 1e-4);
  EXPECT_NEAR(r.ekf_rmse_m, 1.0, 1e-4);
  // Readings at 1..60 s (the one at 0 has no track pose).
  EXPECT_EQ(r.n_heading, 60);
  EXPECT_NEAR(r.compass_rmse_deg, 10.0, 1e-6);
  EXPECT_NEAR(r.ekf_heading_rmse_deg, 2.0, 1e-6);
  // No labels: scored over nothing.
  EXPECT_EQ(r.labels.at("raw").n, 0);
  EXPECT_TRUE(std::isnan(r.labels.at("ekf").endpoint_error_m));

  const nlohmann::json j = r.ToJson();
  EXPECT_EQ(j["episode"], "ep");
  EXPECT_EQ(j["position"]["n"], 61);
  EXPECT_NEAR(j["position"]["ratio"].get<double>(), 1.0 / 3.0, 1e-4);
  EXPECT_NEAR(j["heading"]["compass_rmse_deg"].get<double>(), 10.0, 1e-6);
  EXPECT_TRUE(j["labels"]["raw"]["endpoint_error_m"].is_null());
}

TEST(QualityTest, ErrorsAreRmseNotMean) {
  const auto truth = StraightTruth();
  const FilteredEpisode filtered = OneSegment(0, 60);
  // Fixes alternately 1 m and 3 m north: RMSE sqrt(5), not the mean 2.
  std::vector<GpsSample> gps;
  for (int i = 0; i < 10; ++i) gps.push_back(Fix(i + 0.5, i + 0.5, i % 2 == 0 ? 1.0 : 3.0));
  const QualityReport r = AssessQuality("ep", filtered, gps, OffsetTrack(0, 60, 0, 0), {}, truth);
  EXPECT_EQ(r.n_gps, 10);
  EXPECT_NEAR(r.gps_rmse_m, std::sqrt(5.0), 1e-4);
  EXPECT_NEAR(r.ekf_rmse_m, 0.0, 1e-4);
}

Label MakeLabel(double t_s) {
  Label l;
  l.t_unix_s = kT0 + t_s;
  return l;
}

TEST(QualityTest, LabelErrorsOnAStraightLine) {
  const auto truth = StraightTruth();  // truth: q_k = (k/3, 0, 0)
  std::vector<Label> labels;
  for (int i = 1; i <= 40; ++i) {
    Label l = MakeLabel(i);
    for (int k = 0; k < kLabelSteps; ++k) {
      const double qx = (k + 1) / 3.0;
      l.raw.poses[k] = {qx, 0.5, 0};        // 0.5 m to the left throughout
      l.ekf.poses[k] = {qx * 1.1, 0, 0.1};  // 10 % too far, 0.1 rad off
    }
    labels.push_back(l);
  }
  labels.push_back(MakeLabel(59));  // its window runs past the truth: not scored
  const FilteredEpisode filtered = OneSegment(0, 60);
  const QualityReport r =
      AssessQuality("ep", filtered, {}, OffsetTrack(0, 60, 0, 0), labels, truth);
  const LabelError& raw = r.labels.at("raw");
  EXPECT_EQ(raw.n, 40);
  EXPECT_NEAR(raw.endpoint_error_m, 0.5, 1e-6);
  EXPECT_NEAR(raw.ade_m, 0.5, 1e-6);
  EXPECT_NEAR(raw.heading_error_deg, 0.0, 1e-6);
  const LabelError& ekf = r.labels.at("ekf");
  EXPECT_EQ(ekf.n, 40);
  EXPECT_NEAR(ekf.endpoint_error_m, 0.1 * 8.0 / 3.0, 1e-6);
  EXPECT_NEAR(ekf.ade_m, 0.1 * 4.5 / 3.0, 1e-6);  // mean over k of 0.1 k / 3
  EXPECT_NEAR(ekf.heading_error_deg, 0.1 * 180 / kPi, 1e-6);
  EXPECT_EQ(r.n_gps, 0);
  EXPECT_TRUE(std::isnan(r.gps_rmse_m));
}

// A circle through the +-pi wrap: the truth's relative poses are the exact unicycle steps, so a
// perfect labeling scores (almost) zero and a mirrored one scores its known offset.
TEST(QualityTest, LabelsOnACircleUseTheRobotFrame) {
  const double v = 1.0, w = 0.25;
  std::vector<TruthSample> truth;
  Pose2 pose{3, 4, 2.5};
  for (int i = 0; i <= 400; ++i) {
    truth.push_back({.t_unix_s = kT0 + i * 0.1,
                     .x_m = pose.x_m,
                     .y_m = pose.y_m,
                     .theta_rad = pose.theta_rad,
                     .lat_deg = 1,
                     .lon_deg = 100});
    pose = IntegrateUnicycle(pose, v, w, 0.1);
  }
  std::vector<Label> labels;
  std::vector<std::array<Pose2, kLabelSteps>> exact, mirrored;
  for (int i = 0; i < 30; ++i) {
    labels.push_back(MakeLabel(i + 0.05));  // between truth samples: interpolated
    std::array<Pose2, kLabelSteps> e, m;
    for (int k = 0; k < kLabelSteps; ++k) {
      e[k] = UnicycleStep(v, w, (k + 1) / 3.0);
      m[k] = {e[k].x_m, -e[k].y_m, -e[k].theta_rad};  // turning right instead of left
    }
    exact.push_back(e);
    mirrored.push_back(m);
  }
  const LabelError good = ScoreLabels(labels, exact, truth);
  EXPECT_EQ(good.n, 30);
  EXPECT_LT(good.endpoint_error_m, 2e-3);  // chord error of 10 Hz linear interpolation
  EXPECT_LT(good.heading_error_deg, 0.01);
  const LabelError bad = ScoreLabels(labels, mirrored, truth);
  const Pose2 q8 = UnicycleStep(v, w, 8 / 3.0);
  EXPECT_NEAR(bad.endpoint_error_m, 2 * std::abs(q8.y_m), 2e-3);
  EXPECT_NEAR(bad.heading_error_deg, 2 * q8.theta_rad * 180 / kPi, 0.01);
}

TEST(QualityTest, TruthGapsAreNotInterpolatedAcross) {
  auto truth = StraightTruth();
  // Remove 20-25 s: labels whose window touches the hole are not scored.
  std::erase_if(truth, [](const TruthSample& s) {
    return s.t_unix_s > kT0 + 20.05 && s.t_unix_s < kT0 + 24.95;
  });
  std::vector<Label> labels = {MakeLabel(10), MakeLabel(19), MakeLabel(30)};
  std::vector<std::array<Pose2, kLabelSteps>> poses(labels.size());
  for (auto& p : poses) {
    for (int k = 0; k < kLabelSteps; ++k) p[k] = {(k + 1) / 3.0, 0, 0};
  }
  const LabelError e = ScoreLabels(labels, poses, truth);
  EXPECT_EQ(e.n, 2);
  EXPECT_NEAR(e.endpoint_error_m, 0, 1e-6);
}

TEST(QualityTest, BadArguments) {
  EXPECT_THROW(AssessQuality("ep", OneSegment(0, 1), {}, {}, {}, {}), std::invalid_argument);
  std::vector<Label> labels = {MakeLabel(1)};
  EXPECT_THROW(ScoreLabels(labels, {}, StraightTruth()), std::invalid_argument);
  EXPECT_THROW(ScoreLabels({}, {}, StraightTruth(), 0.0), std::invalid_argument);
  // Garbage truth and an episode without segments: nothing to score, no crash.
  std::vector<TruthSample> junk = {{.t_unix_s = NAN}, {.t_unix_s = kT0, .lat_deg = 1000}};
  const QualityReport r = AssessQuality("ep", FilteredEpisode{}, {Fix(1, 0, 0)}, {}, {}, junk);
  EXPECT_EQ(r.n_gps, 0);
  EXPECT_EQ(r.n_heading, 0);
}

TEST(QualityTest, CombineWeightsBySamples) {
  QualityReport a, b;
  a.n_gps = 1;
  a.gps_rmse_m = 3;
  a.ekf_rmse_m = 1;
  b.n_gps = 3;
  b.gps_rmse_m = 1;
  b.ekf_rmse_m = 1;
  a.n_heading = 2;
  a.compass_rmse_deg = 4;
  a.ekf_heading_rmse_deg = 2;
  a.labels["raw"] = {.n = 1, .endpoint_error_m = 2, .ade_m = 1, .heading_error_deg = 10};
  b.labels["raw"] = {.n = 3, .endpoint_error_m = 1, .ade_m = 0.5, .heading_error_deg = 2};
  QualityReport empty;  // an episode with nothing scored changes nothing
  empty.gps_rmse_m = NAN;
  empty.labels["raw"] = {.n = 0, .endpoint_error_m = NAN};
  const QualityReport all = CombineQuality({a, b, empty});
  EXPECT_EQ(all.episode_id, "all");
  EXPECT_EQ(all.n_gps, 4);
  EXPECT_NEAR(all.gps_rmse_m, std::sqrt((9.0 + 3.0) / 4.0), 1e-12);
  EXPECT_NEAR(all.ekf_rmse_m, 1.0, 1e-12);
  EXPECT_EQ(all.n_heading, 2);
  EXPECT_NEAR(all.compass_rmse_deg, 4.0, 1e-12);
  const LabelError& raw = all.labels.at("raw");
  EXPECT_EQ(raw.n, 4);
  EXPECT_NEAR(raw.endpoint_error_m, (2.0 + 3.0) / 4.0, 1e-12);
  EXPECT_NEAR(raw.ade_m, (1.0 + 1.5) / 4.0, 1e-12);
  EXPECT_NEAR(raw.heading_error_deg, (10.0 + 6.0) / 4.0, 1e-12);
  EXPECT_TRUE(all.labels.count("ekf") == 0);
}

// Truth with four phases of 20 s each, 10 Hz, and the recorded wheel speed of each: straight
// east at 1 m/s (wheels 1 m/s; in collision for 10.0-10.5 s), turning left at 0.5 rad/s
// (1 m/s), blocked (no true motion, wheels 0.5 m/s), stationary (no motion, wheels 0).
struct PhasedScene {
  std::vector<TruthSample> truth;
  FilteredEpisode filtered;
};
PhasedScene Phased() {
  PhasedScene s;
  const geo::LocalFrame frame(kOrigin);
  s.filtered.origin = kOrigin;
  FilteredSegment seg;
  Pose2 pose{0, 0, 0};
  for (int i = 0; i <= 800; ++i) {
    const double t = i * 0.1;
    const int phase = std::min(i / 200, 3);
    const double v = phase <= 1 ? 1.0 : 0.0, w = phase == 1 ? 0.5 : 0.0;
    const double wheel = phase <= 1 ? 1.0 : phase == 2 ? 0.5 : 0.0;
    const geo::LatLon ll = frame.ToLatLon({pose.x_m, pose.y_m, 0.0});
    s.truth.push_back({.t_unix_s = kT0 + t,
                       .x_m = pose.x_m,
                       .y_m = pose.y_m,
                       .theta_rad = pose.theta_rad,
                       .lat_deg = ll.lat_deg,
                       .lon_deg = ll.lon_deg,
                       .v_mps = v,
                       .w_rps = w,
                       .in_collision = t >= 10.0 - 1e-9 && t <= 10.5 + 1e-9});
    seg.t_unix_s.push_back(kT0 + t);
    seg.linear.push_back(wheel);
    seg.angular.push_back(0);
    seg.wheel_v_mps.push_back(wheel);
    seg.wheel_w_rps.push_back(w);
    pose = IntegrateUnicycle(pose, v, w, 0.1);
  }
  s.filtered.segments.push_back(seg);
  return s;
}

// Labels every second with their windows inside one phase (t = 1..17, 21..37, ...), raw poses
// all at the origin (so raw's endpoint error is the true distance travelled) and ekf poses
// 0.2 m to the left of the truth's.
std::vector<Label> PhasedLabels(const std::vector<TruthSample>& truth) {
  std::vector<Label> labels;
  for (int phase = 0; phase < 4; ++phase) {
    for (int i = 1; i <= 17; ++i) {
      Label l = MakeLabel(20 * phase + i);
      // The truth between its 10 Hz samples as quality.cc interpolates it.
      const auto at = [&](double t) {
        const double f = (t - kT0) * 10;
        const auto lo = static_cast<std::size_t>(std::floor(f + 1e-9));
        const std::size_t hi = std::min(lo + 1, truth.size() - 1);
        const double a = std::clamp(f - static_cast<double>(lo), 0.0, 1.0);
        const TruthSample &p = truth[lo], &q = truth[hi];
        return Pose2{p.x_m + a * (q.x_m - p.x_m), p.y_m + a * (q.y_m - p.y_m),
                     WrapAngle(p.theta_rad + a * WrapAngle(q.theta_rad - p.theta_rad))};
      };
      const Pose2 inv = at(l.t_unix_s).Inverse();
      for (int k = 0; k < kLabelSteps; ++k) {
        l.raw.poses[k] = {0, 0, 0};
        l.ekf.poses[k] = (inv * at(l.t_unix_s + (k + 1) / 3.0)) * Pose2{0, 0.2, 0};
        l.ekf_paper.poses[k] = l.ekf.poses[k];
      }
      labels.push_back(l);
    }
  }
  return labels;
}

TEST(QualityTest, ConditionsOfSyntheticPhases) {
  const PhasedScene s = Phased();
  const std::vector<Label> labels = PhasedLabels(s.truth);
  ASSERT_EQ(labels.size(), 68u);
  const auto conditions = ClassifyConditions(labels, s.filtered, s.truth);
  ASSERT_EQ(conditions.size(), labels.size());
  std::map<std::string, int> n;
  for (std::size_t i = 0; i < labels.size(); ++i) {
    ASSERT_TRUE(conditions[i]) << i;
    const int t = static_cast<int>(std::lround(labels[i].t_unix_s - kT0));
    // The collision at 10.0-10.5 s lies in the windows of t = 8, 9, 10.
    const Condition expected = t >= 8 && t <= 10 ? Condition::kBlocked
                               : t < 20          ? Condition::kStraight
                               : t < 40          ? Condition::kTurning
                               : t < 60          ? Condition::kBlocked
                                                 : Condition::kStationary;
    EXPECT_EQ(*conditions[i], expected) << "t = " << t;
    ++n[ConditionName(*conditions[i])];
  }
  EXPECT_EQ(n["straight"], 14);
  EXPECT_EQ(n["turning"], 17);
  EXPECT_EQ(n["blocked"], 20);
  EXPECT_EQ(n["stationary"], 17);

  // A label whose window runs past the truth has no condition; the thresholds are parameters.
  EXPECT_FALSE(ClassifyConditions({MakeLabel(79)}, s.filtered, s.truth)[0]);
  ConditionParams lax;
  lax.wheel_moving_mps = 0.6;  // the blocked phase's 0.5 m/s now counts as wheels still
  EXPECT_EQ(*ClassifyConditions({MakeLabel(45)}, s.filtered, s.truth, lax)[0],
            Condition::kStationary);

  // Scored per condition, with the n of each, and through AssessQuality into the JSON.
  const QualityReport r = AssessQuality("ep", s.filtered, {}, {}, labels, s.truth);
  EXPECT_EQ(r.condition_frames.at("straight"), 14);
  EXPECT_EQ(r.condition_frames.at("blocked"), 20);
  const LabelError& raw_straight = r.by_condition.at("straight").at("raw");
  EXPECT_EQ(raw_straight.n, 14);
  EXPECT_NEAR(raw_straight.endpoint_error_m, 8.0 / 3.0, 1e-6);  // 1 m/s for 8/3 s
  const LabelError& raw_still = r.by_condition.at("stationary").at("raw");
  EXPECT_EQ(raw_still.n, 17);
  EXPECT_NEAR(raw_still.endpoint_error_m, 0.0, 1e-6);
  for (const char* c : {"straight", "turning", "blocked", "stationary"}) {
    EXPECT_NEAR(r.by_condition.at(c).at("ekf").endpoint_error_m, 0.2, 1e-6) << c;
    EXPECT_EQ(r.by_condition.at(c).at("ekf_paper").n, r.condition_frames.at(c)) << c;
  }
  const nlohmann::json j = r.ToJson();
  EXPECT_EQ(j["by_condition"]["turning"]["frames"], 17);
  EXPECT_EQ(j["by_condition"]["turning"]["labels"]["ekf"]["n"], 17);
  EXPECT_NEAR(j["by_condition"]["blocked"]["labels"]["ekf"]["endpoint_error_m"].get<double>(), 0.2,
              1e-6);
  EXPECT_EQ(j["labels"]["raw"]["n"], 68);  // the existing fields stay

  // Combined: frames and errors add up by condition.
  const QualityReport all = CombineQuality({r, r});
  EXPECT_EQ(all.condition_frames.at("turning"), 34);
  EXPECT_EQ(all.by_condition.at("straight").at("raw").n, 28);
  EXPECT_NEAR(all.by_condition.at("straight").at("raw").endpoint_error_m, 8.0 / 3.0, 1e-6);

  const auto direct = ScoreByCondition(
      labels, [&] {
        std::vector<std::array<Pose2, kLabelSteps>> p;
        for (const Label& l : labels) p.push_back(l.raw.poses);
        return p;
      }(), conditions, s.truth);
  EXPECT_EQ(direct.at("turning").n, 17);
  EXPECT_THROW(ScoreByCondition(labels, {}, conditions, s.truth), std::invalid_argument);
}

class PlotTest : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = fs::temp_directory_path() / ("quality_test_" + std::to_string(::getpid()) + "_" +
                                        std::to_string(std::random_device{}()));
  }
  void TearDown() override {
    std::error_code ec;
    fs::remove_all(dir_, ec);
  }
  fs::path dir_;
};

TEST_F(PlotTest, WritesADecodablePng) {
  const auto truth = StraightTruth();
  std::vector<GpsSample> gps;
  for (int i = 0; i < 60; ++i) gps.push_back(Fix(i + 0.5, i + 0.5, 3.0));
  gps.push_back(Fix(30, 5000, 5000));  // a wild jump: off the plot, not a crash
  const fs::path png = dir_ / "sub" / "ep.png";
  PlotTrajectories(png, OneSegment(0, 60), gps, OffsetTrack(0, 60, 1.0, 0), truth);
  ASSERT_TRUE(fs::exists(png));
  std::ifstream in(png, std::ios::binary);
  char magic[8] = {};
  in.read(magic, 8);
  EXPECT_EQ(std::string(magic + 1, 3), "PNG");
  // The header chunk: IHDR with the image size, big-endian.
  unsigned char ihdr[16] = {};
  in.read(reinterpret_cast<char*>(ihdr), 16);
  EXPECT_EQ(std::string(reinterpret_cast<char*>(ihdr) + 4, 4), "IHDR");
  const auto be32 = [](const unsigned char* p) {
    return (std::uint32_t{p[0]} << 24) | (std::uint32_t{p[1]} << 16) | (std::uint32_t{p[2]} << 8) |
           std::uint32_t{p[3]};
  };
  EXPECT_EQ(be32(ihdr + 8), 800u);
  EXPECT_EQ(be32(ihdr + 12), 800u);
  // The file ends with its IEND chunk, and decodes.
  std::ifstream whole(png, std::ios::binary);
  const std::string bytes((std::istreambuf_iterator<char>(whole)),
                          std::istreambuf_iterator<char>());
  ASSERT_GT(bytes.size(), 1000u);
  EXPECT_EQ(bytes.substr(bytes.size() - 8, 4), "IEND");
  const cv::Mat img = cv::imread(png.string(), cv::IMREAD_COLOR);
  ASSERT_FALSE(img.empty());
  EXPECT_GE(img.cols, 600);
  EXPECT_GE(img.rows, 600);
  // The three colours are there: black truth, red GPS, blue EKF (BGR).
  int black = 0, red = 0, blue = 0, white = 0;
  for (int y = 0; y < img.rows; ++y) {
    for (int x = 0; x < img.cols; ++x) {
      const cv::Vec3b p = img.at<cv::Vec3b>(y, x);
      if (p[0] < 40 && p[1] < 40 && p[2] < 40) ++black;
      if (p[2] > 200 && p[0] < 60 && p[1] < 60) ++red;
      if (p[0] > 180 && p[2] < 60) ++blue;
      if (p[0] > 250 && p[1] > 250 && p[2] > 250) ++white;
    }
  }
  EXPECT_GT(black, 500);
  EXPECT_GT(red, 100);
  EXPECT_GT(blue, 500);
  EXPECT_GT(white, img.rows * img.cols / 2);
}

TEST_F(PlotTest, LabelEndpointsPngIsWrittenWithAColourPerLabeling) {
  const PhasedScene s = Phased();
  const std::vector<Label> labels = PhasedLabels(s.truth);
  NamedLabeling raw{.name = "raw", .t_unix_s = {}, .poses = {}};
  NamedLabeling ekf{.name = "ekf", .t_unix_s = {}, .poses = {}};
  for (const Label& l : labels) {
    raw.t_unix_s.push_back(l.t_unix_s);
    raw.poses.push_back(l.raw.poses);
    ekf.t_unix_s.push_back(l.t_unix_s);
    ekf.poses.push_back(l.ekf.poses);
  }
  const fs::path png = dir_ / "plots" / "ep_labels.png";
  PlotLabelEndpoints(png, s.filtered, s.truth, {raw, ekf});
  ASSERT_TRUE(fs::exists(png));
  EXPECT_GT(fs::file_size(png), 1000u);
  const cv::Mat img = cv::imread(png.string(), cv::IMREAD_COLOR);
  ASSERT_FALSE(img.empty());
  EXPECT_EQ(img.cols, 800);
  // Orange (raw) and blue (ekf) dots (BGR), and the black truth.
  int orange = 0, blue = 0, black = 0;
  for (int y = 0; y < img.rows; ++y) {
    for (int x = 0; x < img.cols; ++x) {
      const cv::Vec3b p = img.at<cv::Vec3b>(y, x);
      if (p[2] > 200 && p[1] > 100 && p[1] < 180 && p[0] < 60) ++orange;
      if (p[0] > 180 && p[2] < 60) ++blue;
      if (p[0] < 40 && p[1] < 40 && p[2] < 40) ++black;
    }
  }
  EXPECT_GT(orange, 50);
  EXPECT_GT(blue, 50);
  EXPECT_GT(black, 500);
  raw.poses.pop_back();
  EXPECT_THROW(PlotLabelEndpoints(dir_ / "bad.png", s.filtered, s.truth, {raw}),
               std::invalid_argument);
}

TEST_F(PlotTest, EmptyInputStillPlotsAndUnwritablePathThrows) {
  PlotTrajectories(dir_ / "empty.png", FilteredEpisode{}, {}, {}, {});
  EXPECT_TRUE(fs::exists(dir_ / "empty.png"));
  fs::create_directories(dir_);
  std::ofstream(dir_ / "file") << "x";
  EXPECT_THROW(PlotTrajectories(dir_ / "file" / "x.png", FilteredEpisode{}, {}, {}, {}),
               std::runtime_error);
}

}  // namespace
}  // namespace erz::eval
