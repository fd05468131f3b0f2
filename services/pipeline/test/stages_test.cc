// The stages as jobs: scheduling, RunStage/CommitStage on a real store, stale-input refusal.
#include "pipeline/stages.h"

#include <gtest/gtest.h>
#include <unistd.h>

#include <cmath>
#include <filesystem>
#include <random>

#include "common/geodesy.h"

namespace erz::pipeline {
namespace {

namespace fs = std::filesystem;

class StagesTest : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = fs::temp_directory_path() /
           ("erz_stages_test_" + std::to_string(::getpid()) + "_" + std::to_string(std::random_device{}()));
    store_ = storage::OpenStore(dir_);
    store_->UpsertRobot({.id = "erz-1"});
    store_->CreateEpisode({.id = "ep", .robot_id = "erz-1", .source = "sim", .status = "complete",
                           .started_unix_s = kT0});
    // 60 s straight east at 0.45 m/s (half command), GPS and compass at 1 Hz.
    const geo::LocalFrame frame({37.77, -122.42, 0});
    std::vector<storage::ControlSample> control;
    std::vector<storage::GpsSample> gps;
    std::vector<storage::ImuSample> imu;
    const double rpm = 0.45 / (2 * M_PI * 0.05) * 60;
    for (int i = 0; i < 600; ++i) {
      control.push_back({.t_unix_s = kT0 + 0.1 * i, .linear = 0.5, .angular = 0,
                         .rpm = {rpm, rpm, rpm, rpm}});
    }
    for (int i = 0; i < 60; ++i) {
      const geo::LatLon p = frame.ToLatLon({0.45 * i, 0, 0});
      gps.push_back({.t_unix_s = kT0 + i, .lat_deg = p.lat_deg, .lon_deg = p.lon_deg, .signal = 5});
      imu.push_back({.t_unix_s = kT0 + i + 0.5, .kind = "compass", .x = 90, .y = NAN, .z = NAN});
    }
    store_->AppendControl("ep", control);
    store_->AppendGps("ep", gps);
    store_->AppendImu("ep", imu);
  }
  void TearDown() override {
    store_.reset();
    std::error_code ec;
    fs::remove_all(dir_, ec);
  }
  // Runs and commits one stage as the worker does (without a lease).
  void RunAndCommit(const std::string& stage) {
    const StageResult r = RunStage(*store_, stage, "ep");
    store_->WithTransaction([&] { CommitStage(*store_, r, 0); });
  }

  static constexpr double kT0 = 1.7e9;
  fs::path dir_;
  std::unique_ptr<storage::Store> store_;
};

TEST_F(StagesTest, ScheduleOnceThenRerunWhenTheDataChanged) {
  const auto first = ScheduleEpisode(*store_, "ep");
  EXPECT_TRUE(first.created);
  EXPECT_FALSE(ScheduleEpisode(*store_, "ep").created);
  EXPECT_EQ(store_->ListJobs().size(), 1u);
  EXPECT_EQ(store_->GetJob(first.id)->dedupe_key, StageDedupeKey("filter", "ep"));
  // Done, then the data changes (re-import): the job is queued again; without the flag it is not.
  auto job = store_->ClaimJob({.worker = "t"});
  ASSERT_TRUE(job);
  store_->CompleteJob({job->id, job->lease_token}, {});
  ScheduleEpisode(*store_, "ep");
  EXPECT_EQ(store_->GetJob(first.id)->state, "done");
  ScheduleEpisode(*store_, "ep", 0, /*data_changed=*/true);
  EXPECT_EQ(store_->GetJob(first.id)->state, "queued");
  EXPECT_EQ(store_->ListJobs().size(), 1u);
}

TEST_F(StagesTest, StagesChainAndRerunsAreIdempotent) {
  RunAndCommit("filter");
  // The next stage's job was enqueued with the output.
  ASSERT_EQ(store_->ListJobs({.kind = "smooth"}).size(), 1u);
  RunAndCommit("smooth");
  RunAndCommit("labels");
  const auto labels = LoadLabels(*store_, "ep");
  ASSERT_TRUE(labels);
  EXPECT_GT(labels->size(), 100u);  // 60 s of frames-less episode at 3 Hz, minus the end
  const auto before = store_->GetStageOutput("ep", "labels");
  RunAndCommit("labels");
  EXPECT_EQ(store_->GetStageOutput("ep", "labels")->data, before->data);
  // The EKF labels of a straight drive at 0.45 m/s end near 8/3 s * 0.45 m/s ahead.
  const Label& mid = (*labels)[labels->size() / 2];
  EXPECT_NEAR(mid.ekf.poses.back().x_m, 0.45 * 8 / 3.0, 0.15);
  EXPECT_NEAR(mid.ekf.poses.back().y_m, 0, 0.1);
  // The paper's plain EKF runs beside ours: its track in the smooth output, its labels too.
  const auto paper = LoadPaperTrack(*store_, "ep");
  ASSERT_TRUE(paper);
  EXPECT_EQ(paper->size(), LoadTrack(*store_, "ep")->size());
  EXPECT_NEAR(mid.ekf_paper.poses.back().x_m, 0.45 * 8 / 3.0, 0.15);
  EXPECT_NEAR(mid.ekf_paper.poses.back().y_m, 0, 0.1);
  const auto smooth = store_->GetStageOutput("ep", "smooth");
  EXPECT_EQ(smooth->version, 2);
  EXPECT_EQ(smooth->params["paper"]["estimate_biases"], false);
  EXPECT_EQ(store_->GetStageOutput("ep", "labels")->version, 2);
}

// Once smoothed, an episode's distance is its track's length (about 0.45 m/s * 59 s here),
// and it says so; before, it is whatever ingest measured.
TEST_F(StagesTest, SmoothingSetsTheEpisodeDistanceFromTheTrack) {
  store_->UpdateEpisode("ep", {.distance_m = 999.0, .meta = nlohmann::json{{"distance_source", "gps"},
                                                                          {"keep", 1}}});
  RunAndCommit("filter");
  EXPECT_EQ(store_->GetEpisode("ep")->distance_m, 999.0);
  RunAndCommit("smooth");
  const storage::Episode e = *store_->GetEpisode("ep");
  EXPECT_NEAR(e.distance_m, 0.45 * 59, 1.5);
  EXPECT_EQ(e.meta["distance_source"], "smoothed");
  EXPECT_EQ(e.meta["keep"], 1);  // the rest of the meta is kept
  EXPECT_NEAR(store_->GetStageOutput("ep", "smooth")->summary["distance_m"].get<double>(),
              e.distance_m, 1e-9);
}

TEST_F(StagesTest, ResultOnARewrittenInputIsRefused) {
  RunAndCommit("filter");
  const StageResult smooth = RunStage(*store_, "smooth", "ep");
  // Meanwhile the filter reruns and replaces its output.
  RunAndCommit("filter");
  EXPECT_THROW(store_->WithTransaction([&] { CommitStage(*store_, smooth, 0); }),
               std::runtime_error);
  EXPECT_FALSE(store_->GetStageOutput("ep", "smooth"));
  // Run again on the new input: accepted.
  RunAndCommit("smooth");
  EXPECT_TRUE(store_->GetStageOutput("ep", "smooth"));
}

TEST_F(StagesTest, MissingInputOrEpisodeIsNotFound) {
  EXPECT_THROW(RunStage(*store_, "smooth", "ep"), storage::NotFoundError);
  EXPECT_THROW(RunStage(*store_, "filter", "nope"), storage::NotFoundError);
  EXPECT_THROW(RunStage(*store_, "bogus", "ep"), std::invalid_argument);
}

}  // namespace
}  // namespace erz::pipeline
