// Tests of labels.h: hand-made segments and tracks whose labels are known in closed form.
#include "pipeline/labels.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <functional>
#include <limits>
#include <numbers>
#include <stdexcept>
#include <string>
#include <vector>

#include "common/se2.h"

namespace erz::pipeline::labels_test {
namespace {

using storage::Frame;

constexpr double kT0 = 1.7e9;
constexpr double kPi = std::numbers::pi;
constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();
constexpr double kDt = 1.0 / 3.0;
constexpr double kMaxV = 0.9, kMaxW = 1.6;  // LabelParams defaults

struct Command {
  double linear = 0, angular = 0;
};

// One 10 Hz segment from t0 for `seconds` with the given commands, wheel speeds equal to the
// commanded speeds (or NaN), and the track of a rover doing exactly that from `start`.
struct Scene {
  std::function<Command(double)> command = [](double) { return Command{0.5, 0}; };
  double t0 = kT0;
  double seconds = 30;
  bool wheels = true;
  Pose2 start{3, -2, 0.7};
  int segment = 0;

  FilteredSegment seg;
  std::vector<TrackPoint> track;
  void Make() {
    seg = {};
    track.clear();
    Pose2 pose = start;
    const int n = static_cast<int>(std::lround(seconds * 10));
    for (int i = 0; i <= n; ++i) {
      const double t = t0 + i * 0.1;
      const Command c = command(i * 0.1);
      const double v = c.linear * kMaxV, w = c.angular * kMaxW;
      seg.t_unix_s.push_back(t);
      seg.linear.push_back(c.linear);
      seg.angular.push_back(c.angular);
      seg.wheel_v_mps.push_back(wheels ? v : kNaN);
      seg.wheel_w_rps.push_back(wheels ? w : kNaN);
      track.push_back({t, segment, pose, v, w});
      pose = IntegrateUnicycle(pose, v, w, 0.1);
    }
  }
};

FilteredEpisode OneSegment(const Scene& s) {
  FilteredEpisode ep;
  ep.segments.push_back(s.seg);
  return ep;
}

std::vector<Frame> FramesAt(const std::vector<double>& times) {
  std::vector<Frame> frames;
  for (std::size_t i = 0; i < times.size(); ++i) {
    Frame f;
    f.camera = "front";
    f.seq = static_cast<std::int64_t>(i) + 100;
    f.t_unix_s = times[i];
    frames.push_back(f);
  }
  return frames;
}

void ExpectPoseNear(const Pose2& a, const Pose2& b, double tol, const std::string& what) {
  EXPECT_NEAR(a.x_m, b.x_m, tol) << what;
  EXPECT_NEAR(a.y_m, b.y_m, tol) << what;
  EXPECT_NEAR(WrapAngle(a.theta_rad - b.theta_rad), 0, tol) << what;
}

TEST(LabelsTest, StraightLineRawPoses) {
  Scene s;
  s.Make();
  const auto labels = MakeLabels(OneSegment(s), s.track, FramesAt({kT0 + 5.03, kT0 + 12.5}));
  ASSERT_EQ(labels.size(), 2u);
  EXPECT_EQ(labels[0].frame_seq, 100);
  EXPECT_EQ(labels[1].frame_seq, 101);
  EXPECT_EQ(labels[0].segment, 0);
  EXPECT_EQ(labels[0].t_unix_s, kT0 + 5.03);
  for (const Label& l : labels) {
    for (int k = 1; k <= kLabelSteps; ++k) {
      ExpectPoseNear(l.raw.poses[k - 1], {k * 0.45 * kDt, 0, 0}, 1e-9,
                     "raw k=" + std::to_string(k));
      EXPECT_NEAR(l.raw.v_mps[k - 1], 0.45, 1e-9);
      EXPECT_NEAR(l.raw.w_rps[k - 1], 0, 1e-12);
      // The track is the same straight line (interpolation is exact on it).
      ExpectPoseNear(l.ekf.poses[k - 1], {k * 0.45 * kDt, 0, 0}, 1e-6, "ekf");
      EXPECT_NEAR(l.ekf.v_mps[k - 1], 0.45, 1e-5);
    }
  }
}

TEST(LabelsTest, ConstantArcMatchesClosedForm) {
  Scene s;
  s.command = [](double) { return Command{0.5, 0.3}; };
  s.Make();
  const double v = 0.45, w = 0.48;
  const auto labels = MakeLabels(OneSegment(s), s.track, FramesAt({kT0 + 7.777}));
  ASSERT_EQ(labels.size(), 1u);
  for (int k = 1; k <= kLabelSteps; ++k) {
    const double tk = k * kDt;
    const Pose2 want{v / w * std::sin(w * tk), v / w * (1 - std::cos(w * tk)), w * tk};
    ExpectPoseNear(labels[0].raw.poses[k - 1], want, 1e-9, "raw k=" + std::to_string(k));
    EXPECT_NEAR(labels[0].raw.v_mps[k - 1], v, 1e-9);
    EXPECT_NEAR(labels[0].raw.w_rps[k - 1], w, 1e-9);
    // Interpolating the track between 10 Hz samples cuts the arc's chords: sagitta v w h^2 / 8.
    ExpectPoseNear(labels[0].ekf.poses[k - 1], want, 1e-3, "ekf k=" + std::to_string(k));
  }
}

TEST(LabelsTest, RawIntegratesChangingCommandsPiecewise) {
  Scene s;
  // A new command every 0.1 s: the label's steps of 1/3 s straddle them.
  s.command = [](double t) { return Command{0.3 + 0.4 * std::sin(t), 0.5 * std::cos(1.3 * t)}; };
  s.Make();
  const double t = kT0 + 4.0;  // on a grid sample, so the truth is the grid's own steps
  const auto labels = MakeLabels(OneSegment(s), s.track, FramesAt({t}));
  ASSERT_EQ(labels.size(), 1u);
  const Label& l = labels[0];
  // Brute force: exact unicycle steps of at most 1 ms, each under the command held then.
  Pose2 pose;
  double t_done = 0;
  for (int k = 1; k <= kLabelSteps; ++k) {
    double step_v = 0, step_w = 0;
    const double t_end = k * kDt;
    while (t_done < t_end - 1e-12) {
      // The grid sample in force, and where the next one starts (relative to t).
      std::size_t i = 0;
      while (i + 1 < s.seg.t_unix_s.size() && s.seg.t_unix_s[i + 1] - t <= t_done + 1e-12) ++i;
      const double h = std::min({1e-3, t_end - t_done, s.seg.t_unix_s[i + 1] - t - t_done});
      const double v = s.seg.linear[i] * kMaxV, w = s.seg.angular[i] * kMaxW;
      pose = pose * UnicycleStep(v, w, h);
      step_v += v * h;
      step_w += w * h;
      t_done += h;
    }
    ExpectPoseNear(l.raw.poses[k - 1], pose, 1e-9, "raw k=" + std::to_string(k));
    EXPECT_NEAR(l.raw.v_mps[k - 1], step_v / kDt, 1e-9);
    EXPECT_NEAR(l.raw.w_rps[k - 1], step_w / kDt, 1e-9);
  }
}

TEST(LabelsTest, EkfLabelsAreRelativeTrackPoses) {
  Scene s;
  s.command = [](double t) { return Command{0.3 + 0.4 * std::sin(t), 0.7 * std::cos(0.9 * t)}; };
  s.Make();
  // With 0.3 s steps and frames on grid samples every pose is a track point: exact but for the
  // rounding of Unix times near 1.7e9 (0.24 us, so 1e-6 m).
  LabelParams p;
  p.dt_s = 0.3;
  const auto labels = MakeLabels(OneSegment(s), s.track, FramesAt({kT0 + 2.0, kT0 + 10.3}), p);
  ASSERT_EQ(labels.size(), 2u);
  for (const Label& l : labels) {
    const auto i = static_cast<std::size_t>(std::lround((l.t_unix_s - kT0) * 10));
    const Pose2 inv = s.track[i].pose.Inverse();
    for (int k = 1; k <= kLabelSteps; ++k) {
      ExpectPoseNear(l.ekf.poses[k - 1], inv * s.track[i + 3 * k].pose, 1e-6,
                     "k=" + std::to_string(k));
    }
  }
  // Between samples, poses come from InterpolatePose.
  const double t = kT0 + 5.05;
  const auto between = MakeLabels(OneSegment(s), s.track, FramesAt({t}));
  ASSERT_EQ(between.size(), 1u);
  const Pose2 inv = InterpolatePose(s.track, t)->Inverse();
  for (int k = 1; k <= kLabelSteps; ++k) {
    ExpectPoseNear(between[0].ekf.poses[k - 1], inv * *InterpolatePose(s.track, t + k * kDt), 1e-9,
                   "k=" + std::to_string(k));
  }
}

TEST(LabelsTest, EkfVelocitiesIntegrateBackToThePoses) {
  for (const bool reverse : {false, true}) {
    Scene s;
    s.command = [reverse](double t) {
      return Command{(reverse ? -1 : 1) * (0.5 + 0.3 * std::sin(t)), 0.7 * std::cos(0.9 * t)};
    };
    s.Make();
    LabelParams p;
    p.dt_s = 0.3;  // on the grid: every step is one piecewise-constant unicycle motion...
    const auto labels = MakeLabels(OneSegment(s), s.track, FramesAt({kT0 + 3.0}), p);
    ASSERT_EQ(labels.size(), 1u);
    const Label& l = labels[0];
    Pose2 pose;
    for (int k = 0; k < kLabelSteps; ++k) {
      pose = pose * UnicycleStep(l.ekf.v_mps[k], l.ekf.w_rps[k], p.dt_s);
      // ...of three 0.1 s arcs, which one arc reproduces to within millimetres; the heading
      // exactly.
      ExpectPoseNear(pose, l.ekf.poses[k], 5e-3, "k=" + std::to_string(k));
      EXPECT_NEAR(WrapAngle(pose.theta_rad - l.ekf.poses[k].theta_rad), 0, 1e-9);
      EXPECT_EQ(l.ekf.v_mps[k] < 0, reverse) << k;
    }
  }
  // On a constant arc the inversion is exact.
  Scene arc;
  arc.command = [](double) { return Command{-0.6, 0.4}; };
  arc.Make();
  LabelParams p;
  p.dt_s = 0.3;
  const auto labels = MakeLabels(OneSegment(arc), arc.track, FramesAt({kT0 + 3.0}), p);
  ASSERT_EQ(labels.size(), 1u);
  Pose2 pose;
  for (int k = 0; k < kLabelSteps; ++k) {
    EXPECT_NEAR(labels[0].ekf.v_mps[k], -0.54, 1e-6);
    EXPECT_NEAR(labels[0].ekf.w_rps[k], 0.64, 1e-6);
    pose = pose * UnicycleStep(labels[0].ekf.v_mps[k], labels[0].ekf.w_rps[k], p.dt_s);
    ExpectPoseNear(pose, labels[0].ekf.poses[k], 1e-9, "k=" + std::to_string(k));
  }
}

TEST(LabelsTest, FramesNearTheEndOrOutsideNotLabeled) {
  Scene s;
  s.seconds = 10;
  s.Make();
  std::vector<double> times;
  for (int i = -10; i < 120; ++i) times.push_back(kT0 + i * 0.1 + 0.01);
  const auto labels = MakeLabels(OneSegment(s), s.track, FramesAt(times));
  ASSERT_FALSE(labels.empty());
  EXPECT_NEAR(labels.front().t_unix_s, kT0 + 0.01, 1e-6);  // none before the segment
  // The end margin is EVALUATION.md's 2.7 s (a little more than the 8 / 3 s window).
  for (const Label& l : labels) EXPECT_LE(l.t_unix_s + 2.7, kT0 + 10 + 1e-6);
  EXPECT_GT(labels.back().t_unix_s + 2.7, kT0 + 10 - 0.1);  // all the others are
  // Rear frames are not front frames.
  auto rear = FramesAt({kT0 + 1});
  rear[0].camera = "rear";
  auto mixed = FramesAt({kT0 + 2});
  mixed.push_back(rear[0]);
  const auto front_only = MakeLabels(OneSegment(s), s.track, mixed);
  ASSERT_EQ(front_only.size(), 1u);
  EXPECT_EQ(front_only[0].t_unix_s, kT0 + 2);
}

TEST(LabelsTest, StationaryWindowsNotLabeled) {
  for (const bool wheels : {true, false}) {
    Scene s;
    // Moving 0-10 s, standing 10-20 s, moving 20-30 s.
    s.command = [](double t) { return t >= 10 && t < 20 ? Command{0, 0} : Command{0.5, 0.2}; };
    s.wheels = wheels;
    s.Make();
    std::vector<double> times;
    for (int i = 0; i < 270; ++i) times.push_back(kT0 + i * 0.1 + 0.05);
    const auto labels = MakeLabels(OneSegment(s), s.track, FramesAt(times));
    int in_stop = 0;
    for (const Label& l : labels) {
      const double t = l.t_unix_s - kT0;
      // Labeled: the window reaches into motion on one side or the other.
      EXPECT_TRUE(t < 10 || t + 8 * kDt > 20 - 0.1) << t << (wheels ? " wheels" : " track");
      if (t > 10 && t < 20) ++in_stop;
    }
    // Every frame whose window touches motion is labeled: those from 17.4 s on.
    EXPECT_GE(in_stop, 25) << wheels;
    EXPECT_LE(in_stop, 28) << wheels;
    EXPECT_GT(labels.size(), 150u);
  }
}

TEST(LabelsTest, TurningInPlaceIsNotStationary) {
  Scene s;
  s.command = [](double) { return Command{0, 0.5}; };
  s.Make();
  EXPECT_EQ(MakeLabels(OneSegment(s), s.track, FramesAt({kT0 + 3})).size(), 1u);
  s.wheels = false;
  s.Make();
  EXPECT_EQ(MakeLabels(OneSegment(s), s.track, FramesAt({kT0 + 3})).size(), 1u);
}

TEST(LabelsTest, NoFrontFramesUsesThreeHzGrid) {
  Scene s;
  s.seconds = 10;
  s.Make();
  auto rear = FramesAt({kT0 + 1});
  rear[0].camera = "rear";
  const auto labels = MakeLabels(OneSegment(s), s.track, rear);
  // 0, 1/3, ..., while t + 2.7 <= 10: j = 0..21.
  ASSERT_EQ(labels.size(), 22u);
  for (std::size_t j = 0; j < labels.size(); ++j) {
    EXPECT_NEAR(labels[j].t_unix_s, kT0 + static_cast<double>(j) * kDt, 1e-6);
    EXPECT_EQ(labels[j].frame_seq, -1);
  }
}

TEST(LabelsTest, SegmentsAndTrackHolesRespected) {
  Scene a, b;
  a.seconds = 10;
  a.Make();
  b.t0 = kT0 + 20;
  b.seconds = 10;
  b.segment = 1;
  b.Make();
  FilteredEpisode ep;
  ep.segments = {a.seg, b.seg};
  std::vector<TrackPoint> track = a.track;
  track.insert(track.end(), b.track.begin(), b.track.end());
  // A frame in each segment, one between them, one whose window would cross into the gap.
  const auto frames = FramesAt({kT0 + 1, kT0 + 8, kT0 + 15, kT0 + 21});
  auto labels = MakeLabels(ep, track, frames);
  ASSERT_EQ(labels.size(), 2u);
  EXPECT_EQ(labels[0].segment, 0);
  EXPECT_EQ(labels[1].segment, 1);
  EXPECT_EQ(labels[1].frame_seq, 103);
  // Without the second segment's track (the smoother left it empty) it gets no label.
  labels = MakeLabels(ep, a.track, frames);
  ASSERT_EQ(labels.size(), 1u);
  // A hole of 3 samples in the track.
  track.erase(track.begin() + 20, track.begin() + 23);
  labels = MakeLabels(ep, track, FramesAt({kT0 + 1, kT0 + 3.5}));
  ASSERT_EQ(labels.size(), 1u);
  EXPECT_EQ(labels[0].t_unix_s, kT0 + 3.5);
}

TEST(LabelsTest, InterpolatePose) {
  std::vector<TrackPoint> track = {
      {10.0, 0, {0, 0, 3.0}, 0, 0},
      {10.1, 0, {1, 2, -3.0}, 0, 0},  // across +-pi: the short way round
      {10.3, 0, {3, 2, -3.0}, 0, 0},  // a gap of 2 steps: still interpolated
      {10.6, 0, {6, 2, -3.0}, 0, 0},  // a gap of 3 steps: not
      {10.7, 1, {0, 0, 0.0}, 0, 0},   // the next segment
  };
  EXPECT_FALSE(InterpolatePose(track, 9.99));
  EXPECT_FALSE(InterpolatePose(track, 10.71));
  EXPECT_FALSE(InterpolatePose({}, 10.0));
  EXPECT_FALSE(InterpolatePose(track, kNaN));
  const auto mid = InterpolatePose(track, 10.05);
  ASSERT_TRUE(mid);
  EXPECT_NEAR(mid->x_m, 0.5, 1e-9);
  EXPECT_NEAR(mid->y_m, 1.0, 1e-9);
  EXPECT_NEAR(std::abs(mid->theta_rad), kPi, 1e-9);  // halfway from 3 to -3 the short way
  const auto two = InterpolatePose(track, 10.2);
  ASSERT_TRUE(two);
  EXPECT_NEAR(two->x_m, 2.0, 1e-9);
  EXPECT_FALSE(InterpolatePose(track, 10.45));
  EXPECT_TRUE(InterpolatePose(track, 10.45, 0.3));
  EXPECT_FALSE(InterpolatePose(track, 10.65));  // between segments
  const auto exact = InterpolatePose(track, 10.7);
  ASSERT_TRUE(exact);
  EXPECT_EQ(exact->x_m, 0.0);
  EXPECT_EQ(InterpolatePose(track, 10.6)->x_m, 6.0);
}

TEST(LabelsTest, EncodeDecodeRoundTrip) {
  Scene s;
  s.command = [](double t) { return Command{0.3 + 0.4 * std::sin(t), 0.7 * std::cos(0.9 * t)}; };
  s.Make();
  // The paper track: the same rover 0.2 m further left, so ekf_paper differs from ekf.
  std::vector<TrackPoint> paper = s.track;
  for (TrackPoint& p : paper) p.pose = p.pose * Pose2{0, 0.2, 0.01};
  auto labels = MakeLabels(OneSegment(s), s.track, FramesAt({kT0 + 1.01, kT0 + 2.5, kT0 + 9}), {},
                           &paper);
  ASSERT_EQ(labels.size(), 3u);
  labels[2].frame_seq = (std::int64_t{1} << 52) + 1;
  labels[2].segment = 7;
  const Tables tables = EncodeLabels(labels);
  const Table& t = tables.at("labels");
  EXPECT_EQ(t.columns().size(), 3u + 3u * 8u * 5u);
  EXPECT_TRUE(t.Has("raw_x1") && t.Has("ekf_theta8") && t.Has("raw_w5") && t.Has("ekf_v3"));
  EXPECT_TRUE(t.Has("ekf_paper_x1") && t.Has("ekf_paper_w8"));
  EXPECT_EQ(t.Col("ekf_y4")[1], labels[1].ekf.poses[3].y_m);
  const auto back = DecodeLabels(DecodeTables(EncodeTables(tables)));
  ASSERT_EQ(back.size(), labels.size());
  for (std::size_t i = 0; i < labels.size(); ++i) {
    EXPECT_EQ(back[i].t_unix_s, labels[i].t_unix_s);
    EXPECT_EQ(back[i].frame_seq, labels[i].frame_seq);
    EXPECT_EQ(back[i].segment, labels[i].segment);
    for (int k = 0; k < kLabelSteps; ++k) {
      for (const auto& [a, b] :
           {std::pair{&back[i].raw, &labels[i].raw}, std::pair{&back[i].ekf, &labels[i].ekf},
            std::pair{&back[i].ekf_paper, &labels[i].ekf_paper}}) {
        EXPECT_EQ(a->poses[k].x_m, b->poses[k].x_m);
        EXPECT_EQ(a->poses[k].y_m, b->poses[k].y_m);
        EXPECT_EQ(a->poses[k].theta_rad, b->poses[k].theta_rad);
        EXPECT_EQ(a->v_mps[k], b->v_mps[k]);
        EXPECT_EQ(a->w_rps[k], b->w_rps[k]);
      }
    }
  }
  EXPECT_TRUE(DecodeLabels(EncodeLabels({})).empty());
}

// ekf_paper: relative poses of the paper track, over the frames the ekf track labels; NaN where
// that track is missing; a version-1 table (no ekf_paper columns) decodes with NaN.
TEST(LabelsTest, PaperLabelingFromItsOwnTrack) {
  Scene s;
  s.command = [](double t) { return Command{0.5, 0.3 * std::sin(t)}; };
  s.Make();
  std::vector<TrackPoint> paper = s.track;
  for (TrackPoint& p : paper) p.pose.theta_rad = WrapAngle(p.pose.theta_rad + 0.3);  // rotated
  const auto frames = FramesAt({kT0 + 2.0, kT0 + 10.3});
  const auto labels = MakeLabels(OneSegment(s), s.track, frames, {}, &paper);
  ASSERT_EQ(labels.size(), 2u);
  for (const Label& l : labels) {
    const Pose2 inv = InterpolatePose(paper, l.t_unix_s)->Inverse();
    for (int k = 1; k <= kLabelSteps; ++k) {
      ExpectPoseNear(l.ekf_paper.poses[k - 1],
                     inv * *InterpolatePose(paper, l.t_unix_s + k * kDt), 1e-9,
                     "k=" + std::to_string(k));
    }
    // A heading 0.3 rad off turns the relative translations: the labelings differ.
    EXPECT_GT(std::hypot(l.ekf_paper.poses[7].x_m - l.ekf.poses[7].x_m,
                         l.ekf_paper.poses[7].y_m - l.ekf.poses[7].y_m),
              0.1);
  }
  // Without a paper track, or where it has a hole: NaN, and the frame is still labeled.
  for (const Label& l : MakeLabels(OneSegment(s), s.track, frames)) {
    EXPECT_TRUE(std::isnan(l.ekf_paper.poses[7].x_m));
    EXPECT_TRUE(std::isfinite(l.ekf.poses[7].x_m));
  }
  std::vector<TrackPoint> holed;
  for (const TrackPoint& p : paper) {
    if (p.t_unix_s < kT0 + 3 || p.t_unix_s > kT0 + 6) holed.push_back(p);
  }
  const auto partial = MakeLabels(OneSegment(s), s.track, frames, {}, &holed);
  ASSERT_EQ(partial.size(), 2u);
  EXPECT_TRUE(std::isnan(partial[0].ekf_paper.v_mps[0]));
  EXPECT_TRUE(std::isfinite(partial[1].ekf_paper.v_mps[0]));
  // Version 1: only raw_ and ekf_ columns.
  Tables v1 = EncodeLabels(labels);
  Table old;
  for (const auto& c : v1.at("labels").columns()) {
    if (c.rfind("ekf_paper_", 0) != 0) old.Add(c) = v1.at("labels").Col(c);
  }
  v1["labels"] = old;
  const auto back = DecodeLabels(v1);
  ASSERT_EQ(back.size(), 2u);
  EXPECT_EQ(back[1].ekf.poses[7].x_m, labels[1].ekf.poses[7].x_m);
  EXPECT_TRUE(std::isnan(back[1].ekf_paper.poses[7].x_m));
}

TEST(LabelsTest, DecodeRejectsMalformedTables) {
  Scene s;
  s.Make();
  const Tables good = EncodeLabels(MakeLabels(OneSegment(s), s.track, FramesAt({kT0 + 1})));
  const auto msg = [](const Tables& t) {
    try {
      DecodeLabels(t);
    } catch (const std::invalid_argument& e) {
      return std::string(e.what());
    }
    return std::string();
  };
  EXPECT_NE(msg({}).find("no table 'labels'"), std::string::npos);
  Tables t = good;
  Table partial;
  for (const auto& c : good.at("labels").columns()) {
    if (c != "ekf_w8") partial.Add(c) = good.at("labels").Col(c);
  }
  t["labels"] = partial;
  EXPECT_NE(msg(t).find("'ekf_w8'"), std::string::npos) << msg(t);
  t = good;
  t["labels"].Add("frame_seq")[0] = 1.5;
  EXPECT_NE(msg(t).find("frame_seq"), std::string::npos) << msg(t);
  t = good;
  t["labels"].Add("segment")[0] = -1;
  EXPECT_NE(msg(t).find("segment"), std::string::npos) << msg(t);
  t = good;
  t["labels"].Add("t")[0] = kNaN;
  EXPECT_NE(msg(t).find("t is not finite"), std::string::npos) << msg(t);
  t = good;
  t["labels"].Add("raw_x3").push_back(0);
  EXPECT_NE(msg(t).find("raw_x3"), std::string::npos) << msg(t);
}

TEST(LabelsTest, ParamsValidatedAndSerialized) {
  const nlohmann::json j = LabelParams{}.ToJson();
  EXPECT_EQ(j.at("version"), LabelParams::kVersion);
  EXPECT_NEAR(j.at("dt_s").get<double>(), kDt, 1e-15);
  EXPECT_EQ(j.at("camera"), "front");
  LabelParams p;
  p.dt_s = 0;
  EXPECT_THROW(MakeLabels({}, {}, {}, p), std::invalid_argument);
  p = {};
  p.camera = "";
  EXPECT_THROW(MakeLabels({}, {}, {}, p), std::invalid_argument);
  FilteredEpisode bad;
  bad.segments.resize(1);
  bad.segments[0].t_unix_s = {1, 2};
  EXPECT_THROW(MakeLabels(bad, {}, {}), std::invalid_argument);
  EXPECT_TRUE(MakeLabels({}, {}, {}).empty());
}

}  // namespace
}  // namespace erz::pipeline::labels_test

namespace erz::pipeline::labels_test {
namespace {

TEST(LabelingTable, RoundTripsAndNamesAMissingColumn) {
  std::vector<LabelingRow> rows(3);
  for (int i = 0; i < 3; ++i) {
    rows[i].t_unix_s = 1000.0 + i / 3.0;
    rows[i].frame_seq = 7 + i;
    rows[i].segment = i % 2;
    for (int k = 0; k < kLabelSteps; ++k) {
      rows[i].action.poses[k] = {0.1 * (k + 1) + i, 0.01 * k, 0.02 * k - i};
      rows[i].action.v_mps[k] = 0.3 + 0.01 * k;
      rows[i].action.w_rps[k] = -0.1 * i;
    }
  }
  const auto back = DecodeLabeling(DecodeTables(EncodeTables(EncodeLabeling(rows))));
  ASSERT_EQ(back.size(), rows.size());
  for (int i = 0; i < 3; ++i) {
    EXPECT_EQ(back[i].t_unix_s, rows[i].t_unix_s);
    EXPECT_EQ(back[i].frame_seq, rows[i].frame_seq);
    EXPECT_EQ(back[i].segment, rows[i].segment);
    for (int k = 0; k < kLabelSteps; ++k) {
      EXPECT_EQ(back[i].action.poses[k].x_m, rows[i].action.poses[k].x_m);
      EXPECT_EQ(back[i].action.poses[k].theta_rad, rows[i].action.poses[k].theta_rad);
      EXPECT_EQ(back[i].action.w_rps[k], rows[i].action.w_rps[k]);
    }
  }
  Tables broken = EncodeLabeling(rows);
  Table& t = broken["labeling"];
  Table copy;
  for (const auto& name : t.columns()) {
    if (name != "theta8") copy.Add(name) = t.Col(name);
  }
  broken["labeling"] = copy;
  try {
    DecodeLabeling(broken);
    FAIL() << "decoded a table without theta8";
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("theta8"), std::string::npos) << e.what();
  }
  EXPECT_THROW(DecodeLabeling(EncodeLabels({})), std::invalid_argument);  // no 'labeling' table
}

}  // namespace
}  // namespace erz::pipeline::labels_test
