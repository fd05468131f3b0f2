// Data sets from stored episodes: frame decoding and cache, context and goal choice, MBRA and
// LogoNav batches, determinism, splits, errors.
//
// Two kinds of episode: a stored one (synthetic drive with JPEG or HLS frames of distinct
// colours, pipeline stages run in-process), and hand-built EpisodeData whose every field is
// known exactly.
#include "nav/dataset.h"

#include <gtest/gtest.h>
#include <unistd.h>

#include <cmath>
#include <filesystem>
#include <fstream>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/videoio.hpp>
#include <random>
#include <set>

#include "common/geodesy.h"
#include "edge/chunk.h"
#include "nav/networks.h"
#include "pipeline/stages.h"

namespace erz::nav {
namespace {

namespace fs = std::filesystem;

constexpr double kT0 = 1.7e9;
constexpr float kMean[3] = {0.485f, 0.456f, 0.406f}, kStd[3] = {0.229f, 0.224f, 0.225f};

fs::path TempDir(const std::string& tag) {
  return fs::temp_directory_path() / ("erz_dataset_test_" + tag + "_" + std::to_string(::getpid()) +
                                      "_" + std::to_string(std::random_device{}()));
}

// The colour of stored frame i (BGR for OpenCV), spaced widely enough to survive JPEG/H.264.
cv::Scalar FrameColour(int i) { return cv::Scalar(200, 16 * (i / 16) + 8, 16 * (i % 16) + 8); }

// The frame number a decoded (uint8 RGB, CHW) frame shows, from its centre pixel; -1 when its
// blue is not the 200 every frame has (wrong channel order).
int FrameNumber(const torch::Tensor& frame) {
  const int r = frame[0][48][48].item<int>(), g = frame[1][48][48].item<int>();
  const int b = frame[2][48][48].item<int>();
  if (std::abs(b - 200) > 8) return -1;
  return static_cast<int>(std::lround((g - 8) / 16.0)) * 16 +
         static_cast<int>(std::lround((r - 8) / 16.0));
}

// Inverse of the normalization: the uint8 value of channel c of a normalized pixel.
int Denormalize(float x, int c) {
  return static_cast<int>(std::lround((x * kStd[c] + kMean[c]) * 255.0f));
}

// ---- A stored episode ----

struct StoredOptions {
  bool hls = false;
  std::int64_t bad_seq = -1;  // this frame's blob is not an image
  bool run_labels = true;
  int bad_segment = -1;  // HLS: this segment's blob is not video
  int frame_step = 1;    // JPEG frames: every frame_step-th of the 10 Hz ones (blob writes fsync)
  bool chunks = false;   // JPEG frames inside episode chunk blobs (media "chunk"), as ingest
                         // stores them, 40 frames per chunk among other records
  std::int64_t short_chunk_index = -1;  // chunks: this frame's index lies past its chunk's frames
};

// 20 s at 10 Hz: 10 s straight (0.9 m/s commanded), then 10 s turning (0.45 m/s, 0.4 rad/s
// commanded); the motion (GPS, compass at 1 Hz, wheel rpm) is 95 % of the commanded speed and
// 70 % of the turn rate; front frames at 10 Hz, 50 ms after each command.
class Stored {
 public:
  ~Stored() {
    store_.reset();
    std::error_code ec;
    if (!dir_.empty()) fs::remove_all(dir_, ec);
  }

  // Returns false (and the reason) when HLS frames cannot be written here.
  bool Make(const StoredOptions& o, std::string* why = nullptr) {
    dir_ = TempDir("stored");
    store_ = storage::OpenStore(dir_);
    store_->UpsertRobot({.id = "erz-1"});
    store_->CreateEpisode({.id = "ep",
                           .robot_id = "erz-1",
                           .source = "sim",
                           .status = "complete",
                           .started_unix_s = kT0});
    const geo::LocalFrame frame({37.77, -122.42, 0});
    std::vector<storage::ControlSample> control;
    std::vector<storage::GpsSample> gps;
    std::vector<storage::ImuSample> imu;
    Pose2 pose;
    constexpr double kR = 0.05, kTrack = 0.30;
    for (int i = 0; i < 200; ++i) {
      const double t = kT0 + 0.1 * i;
      const double linear = i < 100 ? 1.0 : 0.5, angular = i < 100 ? 0.0 : 0.25;
      // The rover is slower and turns less than commanded (raw labels overshoot).
      const double v = 0.95 * linear * 0.9, w = 0.7 * angular * 1.6;
      const double mean_rpm = v * 60 / (2 * M_PI * kR), diff = w * kTrack * 60 / (2 * M_PI * kR);
      const double l = mean_rpm - diff / 2, r = mean_rpm + diff / 2;
      if (i % 10 == 0) {
        const geo::LatLon p = frame.ToLatLon({pose.x_m, pose.y_m, 0});
        gps.push_back({.t_unix_s = t, .lat_deg = p.lat_deg, .lon_deg = p.lon_deg, .signal = 5});
        double cw = 90.0 - pose.theta_rad * 180 / M_PI;
        cw = std::fmod(cw + 720.0, 360.0);
        imu.push_back({.t_unix_s = t, .kind = "compass", .x = cw, .y = NAN, .z = NAN});
      }
      control.push_back({.t_unix_s = t, .linear = linear, .angular = angular, .rpm = {l, r, l, r}});
      pose = erz::IntegrateUnicycle(pose, v, w, 0.1);
    }
    store_->AppendControl("ep", control);
    store_->AppendGps("ep", gps);
    store_->AppendImu("ep", imu);

    std::vector<storage::Frame> frames;
    const auto image = [](int i) { return cv::Mat(24, 32, CV_8UC3, FrameColour(i)); };
    if (o.hls) {
      // 4 segments of 50 frames, H.264 in MPEG-TS as the simulator and FrodoBots write them.
      for (int s = 0; s < 4; ++s) {
        const fs::path ts = dir_ / ("seg" + std::to_string(s) + ".ts");
        {
          cv::VideoWriter w(ts.string(), cv::CAP_FFMPEG,
                            cv::VideoWriter::fourcc('a', 'v', 'c', '1'), 10, cv::Size(32, 24));
          if (!w.isOpened()) {
            if (why) *why = "cv::VideoWriter cannot write H.264 MPEG-TS here";
            return false;
          }
          for (int j = 0; j < 50; ++j) w.write(image(50 * s + j));
        }
        const std::string sha = s == o.bad_segment ? store_->blobs().Put(std::string(5000, 'x'))
                                                   : store_->blobs().PutFile(ts);
        for (int j = 0; j < 50; ++j) {
          const int i = 50 * s + j;
          frames.push_back({.camera = "front",
                            .seq = i,
                            .t_unix_s = kT0 + 0.1 * i + 0.05,
                            .blob_sha256 = sha,
                            .media = "hls-segment",
                            .index_in_blob = j,
                            .width = 32,
                            .height = 24});
        }
      }
    } else if (o.chunks) {
      for (int first = 0; first < 200; first += 40) {
        std::string chunk = edge::EncodeRecord(edge::RecordType::kChunkHeader, kT0,
                                               R"({"episode_id":"ep","seq":0})");
        for (int i = first; i < first + 40; ++i) {
          std::vector<std::uint8_t> jpeg;
          cv::imencode(".jpg", image(i), jpeg, {cv::IMWRITE_JPEG_QUALITY, 95});
          chunk += edge::EncodeRecord(edge::RecordType::kTelemetry, kT0 + 0.1 * i, "{}");
          chunk += edge::EncodeRecord(
              edge::RecordType::kFrame, kT0 + 0.1 * i + 0.05,
              std::string_view(reinterpret_cast<const char*>(jpeg.data()), jpeg.size()));
        }
        const std::string sha = store_->blobs().Put(chunk);
        for (int i = first; i < first + 40; ++i) {
          frames.push_back({.camera = "front",
                            .seq = i,
                            .t_unix_s = kT0 + 0.1 * i + 0.05,
                            .blob_sha256 = sha,
                            .media = "chunk",
                            .index_in_blob = i == o.short_chunk_index ? 40 : i - first,
                            .width = 32,
                            .height = 24});
        }
      }
    } else {
      for (int i = 0; i < 200; i += o.frame_step) {
        std::vector<std::uint8_t> jpeg;
        cv::imencode(".jpg", image(i), jpeg, {cv::IMWRITE_JPEG_QUALITY, 95});
        if (i == o.bad_seq) jpeg.assign(100, 0x42);
        const std::string sha = store_->blobs().Put(jpeg);
        frames.push_back({.camera = "front",
                          .seq = i,
                          .t_unix_s = kT0 + 0.1 * i + 0.05,
                          .blob_sha256 = sha,
                          .media = "jpeg",
                          .width = 32,
                          .height = 24});
      }
    }
    // A rear frame is never used.
    frames.push_back({.camera = "rear",
                      .seq = 0,
                      .t_unix_s = kT0 + 1,
                      .blob_sha256 = frames[0].blob_sha256,
                      .media = frames[0].media});
    store_->AppendFrames("ep", frames);
    for (const std::string stage : {"filter", "smooth", "labels"}) {
      if (stage == "labels" && !o.run_labels) break;
      const pipeline::StageResult r = pipeline::RunStage(*store_, stage, "ep");
      store_->WithTransaction([&] { pipeline::CommitStage(*store_, r, 0); });
    }
    return true;
  }

  fs::path dir_;
  std::unique_ptr<storage::Store> store_;
};

// Tests that only read share one stored episode with every frame.
class StoredEpisode : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    shared_ = new Stored;
    ASSERT_TRUE(shared_->Make({}));
  }
  static void TearDownTestSuite() {
    delete shared_;
    shared_ = nullptr;
  }
  void SetUp() override { store_ = shared_->store_.get(); }
  static Stored* shared_;
  storage::Store* store_ = nullptr;
};
Stored* StoredEpisode::shared_ = nullptr;

// Tests that change the store, or need another one, make their own.
class OwnStoredEpisode : public ::testing::Test, protected Stored {};

// Frame i of the stored episode, by time.
int StoredSeq(double t) { return static_cast<int>(std::lround((t - kT0 - 0.05) / 0.1)); }

// No turn oversampling and no mirror: samples as they are (geometry checks).
const SamplingOptions kPlainSampling{.turn_oversample = 0, .mirror = 0};

TEST_F(OwnStoredEpisode, FramesDecodedInOrderAndCached) {
  ASSERT_TRUE(Make({.frame_step = 3}));
  const fs::path cache = dir_ / "cache" / "frames96";
  std::int64_t decoded = 0, total = 0;
  EpisodeLoadOptions opt{.cache_dir = cache, .progress = [&](std::int64_t d, std::int64_t n) {
                    decoded = d;
                    total = n;
                  }};
  const EpisodeData e = LoadEpisodeData(*store_, "ep", opt);
  // Every third frame of 200; all inside the filtered segment.
  const auto filtered = pipeline::LoadFiltered(*store_, "ep");
  std::int64_t inside = 0;
  for (int i = 0; i < 200; i += 3) {
    inside += kT0 + 0.1 * i + 0.05 <= filtered->segments[0].t_unix_s.back() + 1e-6;
  }
  EXPECT_EQ(inside, 67);
  ASSERT_EQ(e.frames.size(0), inside);
  EXPECT_EQ(decoded, inside);
  EXPECT_EQ(total, inside);
  EXPECT_FALSE(e.frames_from_cache);
  ASSERT_EQ(e.frame_t.size(), static_cast<std::size_t>(inside));
  for (std::int64_t j = 0; j < inside; ++j) {
    ASSERT_EQ(FrameNumber(e.frames[j]), StoredSeq(e.frame_t[j])) << "frame " << j;
    EXPECT_EQ(e.frame_segment[j], 0);
  }
  // The cache file is there; a second load decodes nothing and gives the same pixels.
  ASSERT_TRUE(fs::exists(cache));
  std::vector<fs::path> files;
  for (const auto& f : fs::directory_iterator(cache)) files.push_back(f.path());
  ASSERT_EQ(files.size(), 1u);
  EXPECT_EQ(files[0].filename().string().rfind("ep-", 0), 0u);
  decoded = 0;
  const EpisodeData again = LoadEpisodeData(*store_, "ep", opt);
  EXPECT_EQ(decoded, 0);
  EXPECT_TRUE(again.frames_from_cache);
  EXPECT_TRUE(torch::equal(again.frames, e.frames));
  // A truncated cache file is ignored and rewritten.
  fs::resize_file(files[0], fs::file_size(files[0]) / 2);
  const EpisodeData rebuilt = LoadEpisodeData(*store_, "ep", opt);
  EXPECT_EQ(decoded, inside);
  EXPECT_FALSE(rebuilt.frames_from_cache);
  EXPECT_TRUE(torch::equal(rebuilt.frames, e.frames));
  // With the blobs gone, only the cache can give the frames.
  for (const auto& f : store_->ReadFrames("ep")) store_->blobs().Remove(f.blob_sha256);
  decoded = 0;
  const EpisodeData cached = LoadEpisodeData(*store_, "ep", opt);
  EXPECT_EQ(decoded, 0);
  EXPECT_TRUE(torch::equal(cached.frames, e.frames));
  EXPECT_THROW(LoadEpisodeData(*store_, "ep"), std::runtime_error);  // no cache: must decode
}

TEST_F(StoredEpisode, PosesCommandsAndLabelsComeFromTheStages) {
  const EpisodeData e = LoadEpisodeData(*store_, "ep");
  const auto track = pipeline::LoadTrack(*store_, "ep");
  const auto labels = pipeline::LoadLabels(*store_, "ep");
  const auto filtered = pipeline::LoadFiltered(*store_, "ep");
  // Kept: the front frames inside the filtered segment (the last one, at 19.95 s, is after it,
  // too late for a label's context); no rear frame.
  ASSERT_EQ(filtered->segments.size(), 1u);
  const double end = filtered->segments[0].t_unix_s.back();
  std::int64_t inside = 0;
  for (int i = 0; i < 200; ++i) inside += kT0 + 0.1 * i + 0.05 <= end + 1e-6;
  EXPECT_LT(inside, 200);
  ASSERT_EQ(e.frames.size(0), inside);
  for (std::int64_t j = 0; j < inside; ++j) {
    ASSERT_EQ(FrameNumber(e.frames[j]), StoredSeq(e.frame_t[j])) << "frame " << j;
  }
  for (std::size_t j = 0; j < e.frame_t.size(); ++j) {
    const auto p = pipeline::InterpolatePose(*track, e.frame_t[j]);
    ASSERT_EQ(p.has_value(), e.frame_pose[j].has_value());
    if (p) {
      EXPECT_DOUBLE_EQ(p->x_m, e.frame_pose[j]->x_m);
      EXPECT_DOUBLE_EQ(p->theta_rad, e.frame_pose[j]->theta_rad);
    }
  }
  ASSERT_EQ(e.commands.size(), 1u);
  const auto& seg = filtered->segments[0];
  ASSERT_EQ(e.commands[0].t, seg.t_unix_s);
  for (std::size_t i = 0; i < seg.t_unix_s.size(); ++i) {
    EXPECT_DOUBLE_EQ(e.commands[0].v[i], seg.linear[i] * 0.9);
    EXPECT_DOUBLE_EQ(e.commands[0].w[i], seg.angular[i] * 1.6);
  }
  ASSERT_GT(labels->size(), 100u);
  ASSERT_EQ(e.labels.size(), labels->size());
  for (std::size_t i = 0; i < e.labels.size(); ++i) {
    EXPECT_EQ(e.labels[i].frame_seq, (*labels)[i].frame_seq);
    ASSERT_GE(e.label_frame[i], 0);
    EXPECT_EQ(StoredSeq(e.frame_t[e.label_frame[i]]), e.labels[i].frame_seq);
    EXPECT_DOUBLE_EQ(e.labels[i].ekf.poses[7].x_m, (*labels)[i].ekf.poses[7].x_m);
  }
}

TEST_F(StoredEpisode, MbraGoalIsTheRelativeEkfPoseOfTheGoalFrame) {
  const EpisodeData e = LoadEpisodeData(*store_, "ep");
  const auto track = pipeline::LoadTrack(*store_, "ep");
  const auto filtered = pipeline::LoadFiltered(*store_, "ep");
  const MbraDataset ds({&e}, 7, nullptr, kPlainSampling);
  ASSERT_GT(ds.size(), 100);
  std::vector<std::int64_t> all(static_cast<std::size_t>(ds.size()));
  for (std::int64_t i = 0; i < ds.size(); ++i) all[i] = i;
  int masked = 0, unmasked = 0;
  for (int epoch = 0; epoch < 2; ++epoch) {
    const MbraBatch b = ds.Batch(all, epoch);
    const auto dist_target = b.dist_target.accessor<float, 1>();
    const auto goal = b.goal.accessor<float, 2>();
    const auto goal_img = b.goal_img.accessor<float, 4>();
    const auto mask = b.mask.accessor<float, 1>();
    const auto past_v = b.past_v.accessor<float, 2>();
    const auto past_w = b.past_w.accessor<float, 2>();
    const auto vel_past = b.vel_past.accessor<float, 3>();
    for (std::int64_t i = 0; i < ds.size(); ++i) {
      const SampleRef s = ds.Sample(i, epoch);
      const pipeline::Label& l = e.labels[s.label];
      ASSERT_GE(s.goal_steps, 1);
      ASSERT_LE(s.goal_steps, kMbraMaxGoalSteps);
      EXPECT_EQ(dist_target[i], s.goal_steps);
      // The goal image is the frame 10 Hz frames put nearest t + k/3.
      const double tg = l.t_unix_s + s.goal_steps / 3.0;
      const int goal_seq =
          StoredSeq(l.t_unix_s) + static_cast<int>(std::lround(s.goal_steps / 0.3));
      const double t_goal_frame = kT0 + 0.1 * goal_seq + 0.05;
      ASSERT_LE(std::abs(t_goal_frame - tg), 1 / 6.0 + 1e-6);
      int r = Denormalize(goal_img[i][0][48][48], 0);
      int g = Denormalize(goal_img[i][1][48][48], 1);
      EXPECT_EQ(std::lround((g - 8) / 16.0) * 16 + std::lround((r - 8) / 16.0), goal_seq);
      // inv(T_t) * T_goal, from the track, by hand.
      const Pose2 a = *pipeline::InterpolatePose(*track, l.t_unix_s);
      const Pose2 c = *pipeline::InterpolatePose(*track, t_goal_frame);
      const double dx = c.x_m - a.x_m, dy = c.y_m - a.y_m;
      const double gx = std::cos(a.theta_rad) * dx + std::sin(a.theta_rad) * dy;
      const double gy = -std::sin(a.theta_rad) * dx + std::cos(a.theta_rad) * dy;
      EXPECT_NEAR(goal[i][0], gx, 1e-4);
      EXPECT_NEAR(goal[i][1], gy, 1e-4);
      EXPECT_NEAR(goal[i][2], WrapAngle(c.theta_rad - a.theta_rad), 1e-4);
      const bool far = std::abs(gx) > 5 || std::abs(gy) > 5;
      EXPECT_EQ(mask[i], far ? 0.f : 1.f);
      (far ? masked : unmasked)++;
      // Past commands: never the ride's own (the grid command held at t - (6 - j)/3).
      const auto& grid = filtered->segments[0];
      for (int j = 0; j < 6; ++j) {
        const double tau = l.t_unix_s - (6 - j) / 3.0;
        double v = 0, w = 0;
        for (std::size_t q = 0; q < grid.t_unix_s.size() && grid.t_unix_s[q] <= tau + 1e-6; ++q) {
          v = grid.linear[q] * 0.9;
          w = grid.angular[q] * 1.6;
        }
        if (s.relabel_context) {
          EXPECT_FLOAT_EQ(past_v[i][j], kRelabelPastV);
          EXPECT_FLOAT_EQ(past_w[i][j], kRelabelPastW);
        } else if (v != kRelabelPastV) {
          EXPECT_FALSE(std::abs(past_v[i][j] - v) < 1e-6 && std::abs(past_w[i][j] - w) < 1e-6);
        }
        EXPECT_EQ(vel_past[i][j][0], past_v[i][j]);
        EXPECT_EQ(vel_past[i][6 + j][0], past_w[i][j]);
      }
    }
  }
  // 0.86 m/s: goals at most 8 steps (2.67 s) ahead are never beyond 5 m.
  EXPECT_EQ(masked, 0);
  EXPECT_GT(unmasked, 0);
}

TEST_F(StoredEpisode, LogoNavLabelsFromRawAndEkfDifferAndMatchTheLabels) {
  const EpisodeData e = LoadEpisodeData(*store_, "ep");
  const LogoNavDataset raw({&e}, LabelSource::kRaw, 3, {}, kPlainSampling),
      ekf({&e}, LabelSource::kEkf, 3, {}, kPlainSampling);
  ASSERT_EQ(raw.size(), ekf.size());
  ASSERT_GT(raw.size(), 100);
  const std::vector<std::int64_t> idx = {0, 10, 40, 90, raw.size() - 1};
  const LogoNavBatch br = raw.Batch(idx, 2), be = ekf.Batch(idx, 2);
  EXPECT_TRUE(torch::equal(br.obs, be.obs));
  EXPECT_TRUE(torch::equal(br.goal_pose, be.goal_pose));
  EXPECT_GT((br.label - be.label).abs().max().item<float>(), 0.05);
  EXPECT_EQ(br.mask.sum().item<float>(), 5);
  for (std::size_t i = 0; i < idx.size(); ++i) {
    const SampleRef s = raw.Sample(idx[i], 2);
    ASSERT_LE(s.goal_steps, kLogoNavMaxGoalSteps);
    const pipeline::Label& l = e.labels[s.label];
    for (int k = 0; k < 8; ++k) {
      EXPECT_NEAR(br.label[i][k][0].item<float>(), l.raw.poses[k].x_m / 0.125, 1e-4);
      EXPECT_NEAR(br.label[i][k][1].item<float>(), l.raw.poses[k].y_m / 0.125, 1e-4);
      EXPECT_NEAR(br.label[i][k][2].item<float>(), std::cos(l.raw.poses[k].theta_rad), 1e-6);
      EXPECT_NEAR(be.label[i][k][0].item<float>(), l.ekf.poses[k].x_m / 0.125, 1e-4);
      EXPECT_NEAR(be.label[i][k][3].item<float>(), std::sin(l.ekf.poses[k].theta_rad), 1e-6);
    }
    // Goal pose in units of 0.25 m, heading as (cos, sin).
    const int g = GoalFrame(e, s.label, s.goal_steps);
    ASSERT_GE(g, 0);
    const Pose2 p = e.frame_pose[e.label_frame[s.label]]->Inverse() * *e.frame_pose[g];
    EXPECT_NEAR(br.goal_pose[i][0].item<float>(), p.x_m / 0.25, 1e-4);
    EXPECT_NEAR(br.goal_pose[i][1].item<float>(), p.y_m / 0.25, 1e-4);
    EXPECT_NEAR(br.goal_pose[i][2].item<float>(), std::cos(p.theta_rad), 1e-6);
  }
}

TEST_F(OwnStoredEpisode, UndecodableFrameNamesItsSeq) {
  ASSERT_TRUE(Make({.bad_seq = 57, .frame_step = 3}));
  try {
    LoadEpisodeData(*store_, "ep");
    FAIL() << "no error for a frame that is not a JPEG";
  } catch (const std::runtime_error& e) {
    EXPECT_NE(std::string(e.what()).find("seq 57"), std::string::npos) << e.what();
  }
}

TEST_F(OwnStoredEpisode, UndecodableSegmentNamesAFrameSeq) {
  std::string why;
  ASSERT_TRUE(Make({.hls = true, .bad_segment = 2}, &why)) << why;
  try {
    LoadEpisodeData(*store_, "ep");
    FAIL() << "no error for a segment that is not video";
  } catch (const std::runtime_error& e) {
    EXPECT_NE(std::string(e.what()).find("seq 100 "), std::string::npos) << e.what();
  }
}

TEST_F(OwnStoredEpisode, MissingStageOrEpisodeIsNotFound) {
  ASSERT_TRUE(Make({.run_labels = false, .frame_step = 10}));
  try {
    LoadEpisodeData(*store_, "ep");
    FAIL() << "no error without labels";
  } catch (const storage::NotFoundError& e) {
    EXPECT_NE(std::string(e.what()).find("'labels'"), std::string::npos) << e.what();
  }
  EXPECT_THROW(LoadEpisodeData(*store_, "nope"), storage::NotFoundError);
}

TEST_F(OwnStoredEpisode, HlsSegmentsDecodeEachFrameOnce) {
  std::string why;
  ASSERT_TRUE(Make({.hls = true}, &why)) << why;
  std::int64_t calls = 0, decoded = 0;
  const EpisodeData e =
      LoadEpisodeData(*store_, "ep", {.progress = [&](std::int64_t d, std::int64_t) {
        ++calls;
        decoded = d;
      }});
  ASSERT_GT(e.frames.size(0), 150);
  EXPECT_EQ(decoded, e.frames.size(0));
  EXPECT_EQ(calls, e.frames.size(0));
  for (std::int64_t j = 0; j < e.frames.size(0); ++j) {
    ASSERT_EQ(FrameNumber(e.frames[j]), StoredSeq(e.frame_t[j])) << "frame " << j;
  }
}

TEST_F(OwnStoredEpisode, FramesInsideChunkBlobsDecodeAsTheirOwnJpegs) {
  ASSERT_TRUE(Make({.chunks = true}));
  std::int64_t decoded = 0;
  const EpisodeData e = LoadEpisodeData(
      *store_, "ep", {.progress = [&](std::int64_t d, std::int64_t) { decoded = d; }});
  ASSERT_GT(e.frames.size(0), 150);
  EXPECT_EQ(decoded, e.frames.size(0));
  for (std::int64_t j = 0; j < e.frames.size(0); ++j) {
    ASSERT_EQ(FrameNumber(e.frames[j]), StoredSeq(e.frame_t[j])) << "frame " << j;
  }
  // The same pixels as the frames stored as JPEG blobs of their own.
  Stored own;
  ASSERT_TRUE(own.Make({}));
  EXPECT_TRUE(torch::equal(LoadEpisodeData(*own.store_, "ep").frames, e.frames));
}

TEST_F(OwnStoredEpisode, AFrameIndexPastItsChunksFramesIsAnErrorNamingIt) {
  ASSERT_TRUE(Make({.chunks = true, .short_chunk_index = 57}));
  try {
    LoadEpisodeData(*store_, "ep");
    FAIL() << "no error for a frame index past its chunk's frames";
  } catch (const std::runtime_error& e) {
    EXPECT_NE(std::string(e.what()).find("seq 57 "), std::string::npos) << e.what();
    EXPECT_NE(std::string(e.what()).find("the chunk has only 40 frames"), std::string::npos)
        << e.what();
  }
}

// ---- Hand-built episodes ----

// Frames at 10 Hz over 30 s (kT0 + 0.1 i), pixel values (R, G, B) = (i % 256, i / 256, 77).
// Segment 0: grid [0, 12] s, pose (1.01 t, 0, 0), straight; segment 1: grid [14, 29.9] s,
// pose (10 + 0.5 t, 0.2 t, 0.05 t); frames 12.1..13.9 outside both; frames 5.2..5.6 missing.
// A label at every frame of a segment that is 8/3 s or more before its end.
struct Synthetic {
  EpisodeData e;
  std::vector<int> number;  // frame index -> i
  Synthetic() {
    e.episode_id = "syn";
    const auto seg_of = [](int i) { return i <= 120 ? 0 : i >= 140 ? 1 : -1; };
    for (int i = 0; i < 300; ++i) {
      if (i >= 52 && i <= 56) continue;
      const double t = kT0 + 0.1 * i, s = 0.1 * i;
      number.push_back(i);
      e.frame_t.push_back(t);
      e.frame_segment.push_back(seg_of(i));
      if (seg_of(i) == 0) {
        e.frame_pose.push_back(Pose2{1.01 * s, 0, 0});
      } else if (seg_of(i) == 1) {
        e.frame_pose.push_back(Pose2{10 + 0.5 * s, 0.2 * s, WrapAngle(0.05 * s)});
      } else {
        e.frame_pose.push_back(std::nullopt);
      }
    }
    const auto n = static_cast<std::int64_t>(number.size());
    e.frames = torch::empty({n, 3, 96, 96}, torch::kUInt8);
    for (std::int64_t j = 0; j < n; ++j) {
      e.frames[j][0].fill_(number[j] % 256);
      e.frames[j][1].fill_(number[j] / 256);
      e.frames[j][2].fill_(77);
    }
    e.commands.resize(2);
    for (int s = 0; s < 2; ++s) {
      const int first = s == 0 ? 0 : 140, last = s == 0 ? 120 : 299;
      for (int i = first; i <= last; ++i) {
        e.commands[s].t.push_back(kT0 + 0.1 * i);
        e.commands[s].v.push_back(0.001 * i);
        e.commands[s].w.push_back(-0.002 * i);
      }
    }
    for (std::size_t j = 0; j < number.size(); ++j) {
      const int s = e.frame_segment[j];
      if (s < 0 || e.frame_t[j] + 8 / 3.0 > e.commands[s].t.back()) continue;
      pipeline::Label l;
      l.t_unix_s = e.frame_t[j];
      l.frame_seq = number[j];
      l.segment = s;
      for (int k = 0; k < 8; ++k) {
        l.raw.poses[k] = {0.1 * (k + 1), 0, 0};
        l.ekf.poses[k] = {0.1 * (k + 1), 0.01 * (k + 1), 0.02 * (k + 1)};
      }
      e.labels.push_back(l);
      e.label_frame.push_back(static_cast<int>(j));
    }
  }
  int Index(int i) const {  // frame index of frame number i
    return static_cast<int>(std::find(number.begin(), number.end(), i) - number.begin());
  }
};

TEST(Dataset, ContextFramesAtTheRightTimes) {
  const Synthetic syn;
  const EpisodeData& e = syn.e;
  const auto numbers = [&](int i) {
    std::vector<int> out;
    const auto c = ContextFrames(e, syn.Index(i));
    if (c) {
      for (int f : *c) out.push_back(syn.number[f]);
    }
    return out;
  };
  // Every 0.3 s back, oldest first.
  EXPECT_EQ(numbers(100), (std::vector<int>{85, 88, 91, 94, 97, 100}));
  // 5.4 s has no frame within 0.1 s (5.2 - 5.6 missing): the latest before it, 5.1 s.
  EXPECT_EQ(numbers(60), (std::vector<int>{45, 48, 51, 51, 57, 60}));
  // Just after a segment starts: frames outside any segment fill the earlier slots.
  EXPECT_EQ(numbers(141), (std::vector<int>{126, 129, 132, 135, 138, 141}));
  // At the episode's start there is no frame 0.3 s back.
  EXPECT_FALSE(ContextFrames(e, syn.Index(2)));
  EXPECT_TRUE(ContextFrames(e, syn.Index(15)));
  // ContextObs: the same frames, normalized, R G B in channel order.
  const auto obs = ContextObs(e, syn.Index(100));
  ASSERT_TRUE(obs);
  ASSERT_EQ(obs->sizes(), (std::vector<std::int64_t>{18, 96, 96}));
  const std::vector<int> want = {85, 88, 91, 94, 97, 100};
  for (int j = 0; j < 6; ++j) {
    EXPECT_EQ(Denormalize((*obs)[3 * j][10][20].item<float>(), 0), want[j]);
    EXPECT_EQ(Denormalize((*obs)[3 * j + 1][95][0].item<float>(), 1), 0);
    EXPECT_EQ(Denormalize((*obs)[3 * j + 2][50][50].item<float>(), 2), 77);
  }
  // Exactly what networks.h's NormalizeImages makes of the [0, 1] frames.
  const auto context = ContextFrames(e, syn.Index(100));
  std::vector<torch::Tensor> raw;
  for (int f : *context) raw.push_back(e.frames[f]);
  const torch::Tensor want01 = torch::cat(raw, 0).unsqueeze(0).to(torch::kFloat32) / 255.0f;
  EXPECT_TRUE(torch::allclose(obs->unsqueeze(0), NormalizeImages(want01), 1e-6, 1e-6));
  EXPECT_THROW(ContextFrames(e, -1), std::invalid_argument);
  EXPECT_THROW(ContextObs(e, 10000), std::invalid_argument);
}

// The channels-last writer: the same values as PutNormalizedFrame, each pixel's channels side by
// side at the stride given (3: a frame; 6: the second half of a [newest, goal] pair).
TEST(Dataset, ChannelsLastFramesHoldTheSameValues) {
  EpisodeData e;
  e.episode_id = "cl";
  e.frames = torch::randint(0, 256, {2, 3, 96, 96}, torch::kUInt8);
  e.frame_t = {1.0, 1.1};
  e.frame_segment = {0, 0};
  e.frame_pose = {Pose2{}, Pose2{}};
  torch::Tensor planar = torch::empty({1, 3, 96, 96});
  PutNormalizedFrame(e, 1, planar.data_ptr<float>());
  torch::Tensor one =
      torch::empty({1, 3, 96, 96}, torch::TensorOptions().memory_format(torch::MemoryFormat::ChannelsLast));
  PutNormalizedFrameChannelsLast(e, 1, one.data_ptr<float>(), 3);
  EXPECT_TRUE(torch::equal(one, planar));
  torch::Tensor pair = torch::full({1, 6, 96, 96}, 1e30f).contiguous(torch::MemoryFormat::ChannelsLast);
  PutNormalizedFrameChannelsLast(e, 0, pair.data_ptr<float>(), 6);
  PutNormalizedFrameChannelsLast(e, 1, pair.data_ptr<float>() + 3, 6);
  torch::Tensor first = torch::empty({1, 3, 96, 96});
  PutNormalizedFrame(e, 0, first.data_ptr<float>());
  EXPECT_TRUE(torch::equal(pair, torch::cat({first, planar}, 1)));
  // Half resolution in one pass: avg_pool2d of the normalized frame, bit for bit.
  torch::Tensor half =
      torch::empty({1, 3, 48, 48}, torch::TensorOptions().memory_format(torch::MemoryFormat::ChannelsLast));
  PutHalfResNormalizedFrameChannelsLast(e, 1, half.data_ptr<float>());
  EXPECT_TRUE(torch::equal(half, torch::avg_pool2d(planar, 2)));
  EXPECT_THROW(PutHalfResNormalizedFrameChannelsLast(e, -1, half.data_ptr<float>()),
               std::invalid_argument);
  EXPECT_THROW(PutNormalizedFrameChannelsLast(e, 2, one.data_ptr<float>(), 3),
               std::invalid_argument);
  EXPECT_THROW(PutNormalizedFrameChannelsLast(e, 0, one.data_ptr<float>(), 2),
               std::invalid_argument);
}

TEST(Dataset, MbraGoalsMaskPastCommandsAndSegmentEnds) {
  const Synthetic syn;
  const EpisodeData& e = syn.e;
  const MbraDataset ds({&e}, 11, nullptr, kPlainSampling);
  ASSERT_GT(ds.size(), 200);
  std::vector<std::int64_t> all(static_cast<std::size_t>(ds.size()));
  for (std::int64_t i = 0; i < ds.size(); ++i) all[i] = i;
  std::set<int> delays;
  int masked = 0, unmasked = 0;
  for (int epoch = 0; epoch < 2; ++epoch) {
    const MbraBatch b = ds.Batch(all, epoch);
    const auto delay = b.delay.accessor<float, 3>();
    const auto goal = b.goal.accessor<float, 2>();
    const auto goal_img = b.goal_img.accessor<float, 4>();
    const auto mask = b.mask.accessor<float, 1>();
    const auto obs = b.obs.accessor<float, 4>();
    const auto past_v = b.past_v.accessor<float, 2>();
    const auto past_w = b.past_w.accessor<float, 2>();
    const auto robot_size = b.robot_size.accessor<float, 3>();
    for (std::int64_t i = 0; i < ds.size(); ++i) {
      const SampleRef s = ds.Sample(i, epoch);
      const pipeline::Label& l = e.labels[s.label];
      const int k = s.goal_steps;
      const int n0 = static_cast<int>(l.frame_seq);
      // Goal frame: nearest t + k/3, in the same segment, not past its grid end.
      const int g = GoalFrame(e, s.label, k);
      ASSERT_GE(g, 0);
      EXPECT_LE(std::abs(e.frame_t[g] - (l.t_unix_s + k / 3.0)), 1 / 6.0 + 1e-6);
      EXPECT_EQ(e.frame_segment[g], l.segment);
      EXPECT_LE(l.t_unix_s + k / 3.0, e.commands[l.segment].t.back() + 1e-6);
      EXPECT_EQ(Denormalize(goal_img[i][0][0][0], 0), syn.number[g] % 256);
      EXPECT_EQ(Denormalize(obs[i][15][0][0], 0), n0 % 256);  // newest last
      const double dt = 0.1 * (syn.number[g] - n0);
      if (l.segment == 0) {
        // Straight at 1.01 m/s: masked exactly when the goal is more than 5 m ahead (never,
        // within 8 steps).
        EXPECT_NEAR(goal[i][0], 1.01 * dt, 1e-4);
        EXPECT_NEAR(goal[i][1], 0, 1e-6);
        EXPECT_EQ(mask[i], 1.01 * dt > 5 ? 0.f : 1.f);
        (1.01 * dt > 5 ? masked : unmasked)++;
      } else {
        const double s0 = 0.1 * n0, s1 = s0 + dt, th = 0.05 * s0;
        const double dx = 0.5 * dt, dy = 0.2 * dt;
        EXPECT_NEAR(goal[i][0], std::cos(th) * dx + std::sin(th) * dy, 1e-4);
        EXPECT_NEAR(goal[i][1], -std::sin(th) * dx + std::cos(th) * dy, 1e-4);
        EXPECT_NEAR(goal[i][2], 0.05 * (s1 - s0), 1e-5);
        EXPECT_EQ(mask[i], 1.f);
      }
      // Past commands: relabeling's (with delay 0), or random in the range (delay 1..4), never
      // the ride's (v = 0.001 * i on the 10 Hz grid).
      for (int j = 0; j < 6; ++j) {
        const int at = static_cast<int>(std::floor(n0 - (6 - j) * 10 / 3.0 + 1e-6));
        if (s.relabel_context) {
          EXPECT_FLOAT_EQ(past_v[i][j], kRelabelPastV);
          EXPECT_FLOAT_EQ(past_w[i][j], kRelabelPastW);
          EXPECT_EQ(delay[i][0][0], kRelabelDelaySteps);
        } else {
          EXPECT_GE(past_v[i][j], 0.f);
          EXPECT_LE(past_v[i][j], kPlainSampling.max_linear_mps);
          EXPECT_LE(std::abs(past_w[i][j]), kPlainSampling.max_angular_rps);
          EXPECT_GT(std::abs(past_v[i][j] - 0.001 * at), 1e-6) << "the ride's command";
          EXPECT_GE(delay[i][0][0], 1.f);
        }
      }
      const float r = robot_size[i][0][0];
      EXPECT_GE(r, 0.f);
      EXPECT_LE(r, 1.f);
      const float d = delay[i][0][0];
      EXPECT_EQ(d, std::round(d));
      delays.insert(static_cast<int>(d));
    }
  }
  EXPECT_EQ(delays, (std::set<int>{0, 1, 2, 3, 4}));
  EXPECT_EQ(masked, 0);
  EXPECT_GT(unmasked, 0);
  // A label 2.7 s before its segment's end only has goals up to 8 steps.
  for (std::int64_t i = 0; i < ds.size(); ++i) {
    const SampleRef s = ds.Sample(i, 0);
    if (e.labels[s.label].frame_seq == 93) {
      for (int epoch = 0; epoch < 30; ++epoch) EXPECT_LE(ds.Sample(i, epoch).goal_steps, 8);
    }
  }
  // Goals come from 1..8 steps only: reachable by 8 actions (the release keeps them within
  // about 2.9 s); every k occurs.
  std::set<int> ks;
  for (std::int64_t i = 0; i < ds.size(); ++i) ks.insert(ds.Sample(i, 0).goal_steps);
  EXPECT_EQ(*ks.begin(), 1);
  EXPECT_EQ(*ks.rbegin(), 8);
  EXPECT_EQ(GoalFrame(e, 0, 21 * 3), -1);  // beyond the segment
  EXPECT_FALSE(ds.Batch({0}, 0).points.defined());
  EXPECT_THROW(ds.Batch({}, 0), std::invalid_argument);
  EXPECT_THROW(ds.Batch({ds.size()}, 0), std::invalid_argument);
}

TEST(Dataset, SameSeedSameBatchOtherSeedOtherDraws) {
  const Synthetic syn;
  const MbraDataset a({&syn.e}, 5), b({&syn.e}, 5), c({&syn.e}, 6);
  const std::vector<std::int64_t> idx = {3, 1, 4, 1, 5, 9, 2, 6, 50, 80, 120, 200};
  const MbraBatch x = a.Batch(idx, 1), y = b.Batch(idx, 1), z = c.Batch(idx, 1);
  const std::vector<std::pair<torch::Tensor, torch::Tensor>> same = {
      {x.obs, y.obs},
      {x.goal_img, y.goal_img},
      {x.robot_size, y.robot_size},
      {x.delay, y.delay},
      {x.goal, y.goal},
      {x.past_v, y.past_v},
      {x.mask, y.mask},
      {x.dist_target, y.dist_target}};
  for (const auto& [p, q] : same) EXPECT_TRUE(torch::equal(p, q));
  EXPECT_FALSE(torch::equal(x.robot_size, z.robot_size));
  EXPECT_FALSE(torch::equal(x.delay, z.delay));
  EXPECT_FALSE(torch::equal(x.robot_size, a.Batch(idx, 2).robot_size));  // another epoch
  // Epoch orders: permutations, reproducible, different per epoch.
  const auto o1 = a.EpochOrder(1);
  EXPECT_EQ(o1, b.EpochOrder(1));
  EXPECT_NE(o1, a.EpochOrder(2));
  auto sorted = o1;
  std::sort(sorted.begin(), sorted.end());
  for (std::int64_t i = 0; i < a.size(); ++i) ASSERT_EQ(sorted[i], i);
  // LogoNav draws its goals the same way.
  const LogoNavDataset l1({&syn.e}, LabelSource::kEkf, 5), l2({&syn.e}, LabelSource::kEkf, 5);
  EXPECT_TRUE(torch::equal(l1.Batch(idx, 0).goal_pose, l2.Batch(idx, 0).goal_pose));
}

class FakeDepth : public DepthSource {
 public:
  // Frame number i (t = kT0 + 0.1 i) has i % 3 points at (i, j, 0.1), weight j + 1.
  std::optional<std::vector<ObstaclePoint>> PointsAt(const std::string& episode,
                                                     double t) override {
    EXPECT_EQ(episode, "syn");
    const int i = static_cast<int>(std::lround((t - kT0) / 0.1));
    if (i % 5 == 0) return std::nullopt;
    std::vector<ObstaclePoint> p;
    for (int j = 0; j < i % 3; ++j) p.push_back({float(i), float(j), 0.1f, float(j + 1)});
    return p;
  }
  std::string name() const override { return "fake"; }
};

TEST(Dataset, DepthPointsArePaddedWithZeroWeight) {
  const Synthetic syn;
  FakeDepth depth;
  const MbraDataset ds({&syn.e}, 5, &depth);
  const std::vector<std::int64_t> idx = {10, 11, 12, 13, 14, 15};
  const MbraBatch b = ds.Batch(idx, 0);
  ASSERT_TRUE(b.points.defined());
  ASSERT_EQ(b.points.sizes(), (std::vector<std::int64_t>{6, 2, 3}));
  ASSERT_EQ(b.point_weight.sizes(), (std::vector<std::int64_t>{6, 2}));
  for (std::size_t r = 0; r < idx.size(); ++r) {
    const int i = static_cast<int>(syn.e.labels[ds.Sample(idx[r], 0).label].frame_seq);
    const int n = i % 5 == 0 ? 0 : i % 3;
    for (int j = 0; j < 2; ++j) {
      EXPECT_EQ(b.point_weight[r][j].item<float>(), j < n ? j + 1 : 0) << i;
      EXPECT_EQ(b.points[r][j][0].item<float>(), j < n ? i : 0);
    }
  }
}

TEST(Dataset, LogoNavOnMbraLabelsSkipsFramesNotRelabeled) {
  const Synthetic syn;
  std::vector<std::optional<pipeline::ActionLabel>> mbra(syn.e.labels.size());
  for (std::size_t i = 0; i < mbra.size(); i += 2) {
    pipeline::ActionLabel a;
    for (int k = 0; k < 8; ++k) a.poses[k] = {0.05 * (k + 1) + 0.001 * i, -0.02 * (k + 1), 0.1};
    mbra[i] = a;
  }
  const LogoNavDataset ekf({&syn.e}, LabelSource::kEkf, 1, {}, kPlainSampling);
  const LogoNavDataset ds({&syn.e}, LabelSource::kMbra, 1, {mbra}, kPlainSampling);
  EXPECT_GT(ds.size(), ekf.size() / 2 - 3);
  EXPECT_LT(ds.size(), ekf.size() / 2 + 3);
  const std::vector<std::int64_t> idx = {0, 1, 2, 7};
  const LogoNavBatch b = ds.Batch(idx, 0);
  for (int r = 0; r < 4; ++r) {
    const int l = ds.Sample(idx[r], 0).label;
    ASSERT_TRUE(mbra[l]);
    EXPECT_NEAR(b.label[r][3][0].item<float>(), mbra[l]->poses[3].x_m / 0.125, 1e-5);
    EXPECT_NEAR(b.label[r][3][1].item<float>(), -0.08 / 0.125, 1e-5);
    EXPECT_NEAR(b.label[r][3][2].item<float>(), std::cos(0.1), 1e-6);
  }
  EXPECT_THROW(LogoNavDataset({&syn.e}, LabelSource::kMbra, 1, {}), std::invalid_argument);
  EXPECT_THROW(LogoNavDataset({&syn.e}, LabelSource::kMbra, 1, {{std::nullopt}}),
               std::invalid_argument);
  EXPECT_EQ(ParseLabelSource("ekf"), LabelSource::kEkf);
  EXPECT_EQ(LabelSourceName(ParseLabelSource("mbra")), "mbra");
  EXPECT_EQ(LabelSourceName(ParseLabelSource("ekf_paper")), "ekf_paper");
  EXPECT_THROW(ParseLabelSource("gps"), std::invalid_argument);
}

TEST(Dataset, RelabelInputUsesTheFrameAtTheLabelsHorizon) {
  const Synthetic syn;
  for (int li : {0, 40, 200}) {
    const auto in = MakeRelabelInput(syn.e, li);
    const int n0 = static_cast<int>(syn.e.labels[li].frame_seq);
    if (n0 < 15) {
      EXPECT_FALSE(in) << "label at " << n0 << " has no full context";
      continue;
    }
    ASSERT_TRUE(in);
    EXPECT_EQ(in->goal_img.sizes(), (std::vector<std::int64_t>{3, 96, 96}));
    EXPECT_EQ(Denormalize(in->goal_img[0][5][5].item<float>(), 0), (n0 + 27) % 256);
    EXPECT_EQ(Denormalize(in->obs[15][5][5].item<float>(), 0), n0 % 256);
  }
  EXPECT_THROW(MakeRelabelInput(syn.e, -1), std::invalid_argument);
}

TEST(Dataset, BadEpisodeDataIsRejected) {
  Synthetic syn;
  syn.e.frames = torch::zeros({3, 3, 96, 96}, torch::kUInt8);
  try {
    MbraDataset ds({&syn.e}, 1);
    FAIL();
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("syn"), std::string::npos) << e.what();
  }
  EXPECT_THROW(MbraDataset({nullptr}, 1), std::invalid_argument);
}

TEST(Dataset, SplitByEpisodeIsDeterministicAndDisjoint) {
  std::vector<std::string> ids;
  for (int i = 0; i < 20; ++i) ids.push_back("ep" + std::to_string(i));
  const Split s = SplitEpisodes(ids, 0.25, 9);
  EXPECT_EQ(s.validation.size(), 5u);
  EXPECT_EQ(s.train.size(), 15u);
  std::set<std::string> seen(s.train.begin(), s.train.end());
  for (const auto& v : s.validation) EXPECT_TRUE(seen.insert(v).second) << v << " in both";
  EXPECT_EQ(seen, std::set<std::string>(ids.begin(), ids.end()));
  // Independent of order and duplicates; the seed decides.
  std::vector<std::string> shuffled(ids.rbegin(), ids.rend());
  shuffled.push_back("ep3");
  const Split t = SplitEpisodes(shuffled, 0.25, 9);
  EXPECT_EQ(t.validation, s.validation);
  EXPECT_EQ(t.train, s.train);
  bool differs = false;
  for (std::uint64_t seed = 10; seed < 15; ++seed) {
    differs |= SplitEpisodes(ids, 0.25, seed).validation != s.validation;
  }
  EXPECT_TRUE(differs);
  EXPECT_EQ(SplitEpisodes({"a", "b"}, 0.01, 1).validation.size(), 1u);
  EXPECT_EQ(SplitEpisodes({"a"}, 0.5, 1).validation.size(), 0u);
  EXPECT_EQ(SplitEpisodes(ids, 0, 1).validation.size(), 0u);
  EXPECT_EQ(SplitEpisodes({"a", "b", "c"}, 0.9, 1).train.size(), 1u);
  EXPECT_THROW(SplitEpisodes(ids, 1.0, 1), std::invalid_argument);
  EXPECT_THROW(SplitEpisodes({"a", ""}, 0.2, 1), std::invalid_argument);
}


// Issue 12: a share of the samples is redrawn among the turning ones (EKF label turning more
// than 0.4 rad over its 8 steps), as the release does; with 0 nothing is.
TEST(Dataset, TurnOversamplingRedrawsAmongTurningSamples) {
  Synthetic syn;
  int turning_labels = 0;
  for (pipeline::Label& l : syn.e.labels) {
    if (l.frame_seq >= 60 && l.frame_seq < 80) {
      l.ekf.poses[7].theta_rad = 0.6;
      ++turning_labels;
    }
  }
  ASSERT_GT(turning_labels, 10);
  const auto turning_share = [&](double p) {
    const MbraDataset mbra({&syn.e}, 3, nullptr, {.turn_oversample = p, .mirror = 0});
    const LogoNavDataset logo({&syn.e}, LabelSource::kEkf, 3, {},
                              {.turn_oversample = p, .mirror = 0});
    int n = 0, turning = 0;
    for (int epoch = 0; epoch < 3; ++epoch) {
      for (std::int64_t i = 0; i < mbra.size(); ++i, ++n) {
        turning += std::abs(syn.e.labels[mbra.Sample(i, epoch).label].ekf.poses[7].theta_rad) > 0.4;
      }
      for (std::int64_t i = 0; i < logo.size(); ++i, ++n) {
        turning += std::abs(syn.e.labels[logo.Sample(i, epoch).label].ekf.poses[7].theta_rad) > 0.4;
      }
    }
    return static_cast<double>(turning) / n;
  };
  const double none = turning_share(0), most = turning_share(0.8);
  EXPECT_LT(none, 0.15);
  EXPECT_GT(most, 0.8);
  // The batch shows the redrawn sample (its goal image is that sample's goal frame).
  const MbraDataset ds({&syn.e}, 3, nullptr, {.turn_oversample = 1, .mirror = 0});
  const MbraBatch b = ds.Batch({0, 1, 2}, 0);
  for (std::int64_t i = 0; i < 3; ++i) {
    const SampleRef s = ds.Sample(i, 0);
    EXPECT_GE(syn.e.labels[s.label].frame_seq, 60);
    EXPECT_LT(syn.e.labels[s.label].frame_seq, 80);
    const int g = GoalFrame(syn.e, s.label, s.goal_steps);
    EXPECT_EQ(Denormalize(b.goal_img[i][0][0][0].item<float>(), 0), syn.number[g] % 256);
  }
}

// Issue 12: mirrored samples flip every image left-right and negate y, yaw and w; the rest is
// the same sample.
TEST(Dataset, MirrorFlipsImagesAndNegatesLateralQuantities) {
  Synthetic syn;
  // Column x of channel 2 holds x, so a flip is visible.
  for (int x = 0; x < 96; ++x) syn.e.frames.select(1, 2).select(2, x).fill_(x);
  const MbraDataset plain({&syn.e}, 9, nullptr, {.turn_oversample = 0, .mirror = 0,
                                                 .relabel_context = 0});
  const MbraDataset mirrored({&syn.e}, 9, nullptr, {.turn_oversample = 0, .mirror = 1,
                                                    .relabel_context = 0});
  std::vector<std::int64_t> idx;
  for (std::int64_t i = 150; i < 170; ++i) idx.push_back(i);  // segment 1: it turns and drifts
  const MbraBatch a = plain.Batch(idx, 0), m = mirrored.Batch(idx, 0);
  for (std::size_t i = 0; i < idx.size(); ++i) {
    EXPECT_FALSE(plain.Sample(idx[i], 0).mirrored);
    EXPECT_TRUE(mirrored.Sample(idx[i], 0).mirrored);
    ASSERT_EQ(plain.Sample(idx[i], 0).label, mirrored.Sample(idx[i], 0).label);
    EXPECT_FLOAT_EQ(m.goal[i][0].item<float>(), a.goal[i][0].item<float>());
    EXPECT_FLOAT_EQ(m.goal[i][1].item<float>(), -a.goal[i][1].item<float>());
    EXPECT_FLOAT_EQ(m.goal[i][2].item<float>(), -a.goal[i][2].item<float>());
    EXPECT_NE(a.goal[i][1].item<float>(), 0.f);
    EXPECT_TRUE(torch::equal(m.past_v[i], a.past_v[i]));
    EXPECT_TRUE(torch::equal(m.past_w[i], -a.past_w[i]));
    EXPECT_TRUE(torch::equal(m.obs[i], a.obs[i].flip({2})));
    EXPECT_TRUE(torch::equal(m.goal_img[i], a.goal_img[i].flip({2})));
    EXPECT_EQ(Denormalize(m.obs[i][17][10][0].item<float>(), 2), 95);
  }
  const LogoNavDataset lp({&syn.e}, LabelSource::kEkf, 9, {}, {.turn_oversample = 0, .mirror = 0});
  const LogoNavDataset lm({&syn.e}, LabelSource::kEkf, 9, {}, {.turn_oversample = 0, .mirror = 1});
  const LogoNavBatch x = lp.Batch(idx, 0), y = lm.Batch(idx, 0);
  EXPECT_TRUE(torch::equal(y.label.select(2, 0), x.label.select(2, 0)));
  EXPECT_TRUE(torch::equal(y.label.select(2, 1), -x.label.select(2, 1)));
  EXPECT_TRUE(torch::equal(y.label.select(2, 3), -x.label.select(2, 3)));
  EXPECT_TRUE(torch::equal(y.goal_pose.select(1, 1), -x.goal_pose.select(1, 1)));
  EXPECT_TRUE(torch::equal(y.goal_pose.select(1, 3), -x.goal_pose.select(1, 3)));
  EXPECT_TRUE(torch::equal(y.obs, x.obs.flip({3})));
}

// Issue 12: training shows the network relabeling's exact context for the configured share of
// samples, and random commands otherwise, so it cannot lean on the ride's commands.
TEST(Dataset, RelabelContextShareAndRandomCommandsOtherwise) {
  const Synthetic syn;
  const MbraDataset ds({&syn.e}, 4, nullptr, {.relabel_context = 0.5, .max_linear_mps = 1.2,
                                              .max_angular_rps = 2.0});
  std::vector<std::int64_t> all;
  for (std::int64_t i = 0; i < ds.size(); ++i) all.push_back(i);
  const MbraBatch b = ds.Batch(all, 0);
  int relabel = 0;
  double max_v = 0, max_w = 0;
  for (std::int64_t i = 0; i < ds.size(); ++i) {
    if (ds.Sample(i, 0).relabel_context) {
      ++relabel;
      EXPECT_EQ(b.delay[i][0][0].item<float>(), 0.f);
      EXPECT_TRUE(torch::allclose(b.past_v[i], torch::full({6}, kRelabelPastV)));
    } else {
      max_v = std::max(max_v, b.past_v[i].max().item<double>());
      max_w = std::max(max_w, b.past_w[i].abs().max().item<double>());
    }
  }
  const double share = static_cast<double>(relabel) / static_cast<double>(ds.size());
  EXPECT_GT(share, 0.4);
  EXPECT_LT(share, 0.6);
  EXPECT_GT(max_v, 1.0);  // the random commands span the configured range
  EXPECT_LE(max_v, 1.2);
  EXPECT_GT(max_w, 1.7);
  EXPECT_LE(max_w, 2.0);
  EXPECT_THROW(MbraDataset({&syn.e}, 4, nullptr, {.mirror = 1.5}), std::invalid_argument);
}

}  // namespace
}  // namespace erz::nav
