// Checkpoints, training (MBRA and LogoNav, resumable), relabeling, on small networks and three
// tiny synthetic stored episodes that went through the real pipeline stages.
#include <gtest/gtest.h>
#include <unistd.h>

#include <cmath>
#include <filesystem>
#include <fstream>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <random>

#include "common/geodesy.h"
#include "common/se2.h"
#include "nav/checkpoint.h"
#include "nav/learning.h"
#include "nav/model_store.h"
#include "nav/networks.h"
#include "nav/sim_depth.h"
#include "nav/state_dict.h"
#include "pipeline/labels.h"
#include "pipeline/stages.h"
#include "pipeline/table.h"

namespace erz::nav::training_test {
namespace {

namespace fs = std::filesystem;
using nlohmann::json;

fs::path UniqueTemp(const std::string& what) {
  return fs::temp_directory_path() / ("erz_" + what + "_" + std::to_string(::getpid()) + "_" +
                                      std::to_string(std::random_device{}()));
}

constexpr double kT0 = 1.7e9;
constexpr double kRideS = 20;
constexpr double kFrameHz = 10.0 / 3;  // a frame every 0.3 s: about 50 labeled frames a ride

// A picture of where the robot is: stripes that move with the distance driven and the heading
// (so that a goal frame differs from the current one by how far and how it turned).
std::vector<std::uint8_t> Picture(double dist_m, double heading_rad, int episode) {
  cv::Mat img(96, 128, CV_8UC3);
  for (int y = 0; y < img.rows; ++y) {
    for (int x = 0; x < img.cols; ++x) {
      const double a = std::sin(0.15 * x + 4.0 * heading_rad);
      const double b = std::sin(0.2 * y + 2.5 * dist_m);
      img.at<cv::Vec3b>(y, x) = {static_cast<std::uint8_t>(128 + 100 * a),
                                 static_cast<std::uint8_t>(128 + 100 * b),
                                 static_cast<std::uint8_t>(60 + 60 * episode)};
    }
  }
  std::vector<std::uint8_t> jpeg;
  cv::imencode(".jpg", img, jpeg, {cv::IMWRITE_JPEG_QUALITY, 90});
  return jpeg;
}

// A ride of kRideS at 0.3 m/s with a constant turn command: control at 10 Hz (with wheel rpm),
// GPS and compass at 1 Hz, JPEG front frames at 5 Hz; then filter, smooth and labels.
void MakeRide(storage::Store& store, const std::string& id, double angular, int episode) {
  store.CreateEpisode({.id = id,
                       .robot_id = "erz-1",
                       .source = "sim",
                       .status = "complete",
                       .started_unix_s = kT0});
  const geo::LocalFrame frame({37.77, -122.42, 0});
  const double linear = 0.33;
  const double v = 0.9 * linear, w = 1.6 * angular;  // LabelParams' max speeds
  const double rpm_per_mps = 60 / (2 * M_PI * 0.05);
  const double left = (v - w * 0.15) * rpm_per_mps, right = (v + w * 0.15) * rpm_per_mps;
  std::vector<storage::ControlSample> control;
  std::vector<storage::GpsSample> gps;
  std::vector<storage::ImuSample> imu;
  std::vector<storage::Frame> frames;
  Pose2 pose{0, 0, 0.3 * episode};
  const int n = static_cast<int>(kRideS * 10);
  for (int i = 0; i <= n; ++i) {
    const double t = kT0 + 0.1 * i;
    if (i < n) {
      control.push_back(
          {.t_unix_s = t, .linear = linear, .angular = angular, .rpm = {left, right, left, right}});
    }
    if (i % 10 == 0) {
      const geo::LatLon p = frame.ToLatLon({pose.x_m, pose.y_m, 0});
      gps.push_back({.t_unix_s = t, .lat_deg = p.lat_deg, .lon_deg = p.lon_deg, .signal = 5});
      imu.push_back({.t_unix_s = t + 0.05,
                     .kind = "compass",
                     .x = std::fmod(450 - pose.theta_rad * 180 / M_PI, 360),
                     .y = NAN,
                     .z = NAN});
    }
    if (i % static_cast<int>(std::lround(10 / kFrameHz)) == 0 && i > 0 && i < n) {
      const std::string sha = store.blobs().Put(Picture(v * 0.1 * i, pose.theta_rad, episode));
      frames.push_back({.camera = "front",
                        .seq = i,
                        .t_unix_s = t + 0.01,
                        .blob_sha256 = sha,
                        .media = "jpeg",
                        .width = 128,
                        .height = 96});
    }
    pose = IntegrateUnicycle(pose, v, w, 0.1);
  }
  store.AppendControl(id, control);
  store.AppendGps(id, gps);
  store.AppendImu(id, imu);
  store.AppendFrames(id, frames);
  for (const std::string& stage : pipeline::StageNames()) {
    const pipeline::StageResult r = pipeline::RunStage(store, stage, id);
    store.WithTransaction([&] { pipeline::CommitStage(store, r, 0); });
  }
}

// A fresh network of `kind` published as a model (no training), with BN statistics moved off
// their defaults by a forward pass in train mode. Returns the manifest and the network.
template <typename Net>
std::pair<ModelManifest, Net> PublishUntrained(ModelStore& models, const std::string& kind) {
  torch::manual_seed(3);
  Net net(NetConfig::For(NetSize::kSmall));
  net->train();
  const torch::Tensor obs = torch::randn({2, 18, 96, 96});
  if constexpr (std::is_same_v<Net, MbraNet>) {
    const torch::Tensor goal = torch::randn({2, 3, 96, 96});
    net->forward(obs, goal, torch::full({2, 1, 1}, 0.3), torch::zeros({2, 1, 1}),
                 torch::zeros({2, 12, 1}));
  } else {
    net->forward(obs, torch::randn({2, 4}));
  }
  ModelManifest m;
  m.kind = kind;
  m.size = "small";
  m.architecture = {{"net", net->config().ToJson()}};
  const fs::path staged = models.StagingDir();
  m = WriteCheckpoint(*net, m, staged);
  models.Publish(staged, m.id);
  return {m, net};
}

json ReadJson(const fs::path& p) {
  std::ifstream in(p);
  return json::parse(in);
}

class TrainingTest : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    template_dir_ = new fs::path(UniqueTemp("training_test_template"));
    auto store = storage::OpenStore(*template_dir_);
    store->UpsertRobot({.id = "erz-1"});
    // Slow left turns (0.32-0.38 rad/s): every MBRA goal is within reach, and an untrained
    // network (w near 0) is clearly wrong, so that a few steps of training show.
    MakeRide(*store, "ride-a", 0.20, 0);
    MakeRide(*store, "ride-b", 0.22, 1);
    MakeRide(*store, "ride-c", 0.24, 2);
  }
  static void TearDownTestSuite() {
    std::error_code ec;
    fs::remove_all(*template_dir_, ec);
    delete template_dir_;
  }
  void SetUp() override {
    dir_ = UniqueTemp("training_test");
    fs::copy(*template_dir_, dir_, fs::copy_options::recursive);
    store_ = storage::OpenStore(dir_);
    // One thread: this libtorch's reference BLAS and OpenMP barriers are several times slower
    // with two threads on a loaded two-core machine.
    torch::set_num_threads(1);
  }
  void TearDown() override {
    store_.reset();
    std::error_code ec;
    fs::remove_all(dir_, ec);
  }

  static TrainRequest Small(const std::string& kind, std::int64_t steps, int batch) {
    TrainRequest r;
    r.kind = kind;
    r.size = "small";
    r.max_steps = steps;
    r.batch_size = batch;
    r.checkpoint_every = static_cast<int>(steps);
    r.device = "cpu";
    r.validation_fraction = 0.3;  // 1 of 3 episodes
    return r;
  }

  static fs::path* template_dir_;
  fs::path dir_;
  std::unique_ptr<storage::Store> store_;
};
fs::path* TrainingTest::template_dir_ = nullptr;

TEST_F(TrainingTest, CheckpointRoundTripIsBitExactAndChecked) {
  ModelStore models(dir_);
  const auto [mbra, expected] = PublishUntrained<MbraNet>(models, "mbra");
  EXPECT_EQ(mbra.id.substr(0, 11), "mbra-small-");
  EXPECT_EQ(mbra.id.substr(11), mbra.weights_sha256.substr(0, 12));
  EXPECT_TRUE(models.Verify(models.Read(mbra.id)));

  MbraNet loaded = LoadMbra(models, mbra.id, torch::kCPU);
  EXPECT_FALSE(loaded->is_training());
  const auto want = StateDict(*expected);
  const auto got = StateDict(*loaded);
  ASSERT_EQ(want.size(), got.size());
  bool any_bn_stat_moved = false;
  for (std::size_t i = 0; i < want.size(); ++i) {
    ASSERT_EQ(want[i].first, got[i].first);
    EXPECT_TRUE(torch::equal(want[i].second, got[i].second)) << want[i].first;
    if (want[i].first.ends_with("running_mean") && want[i].second.abs().sum().item<double>() > 0)
      any_bn_stat_moved = true;
  }
  EXPECT_TRUE(any_bn_stat_moved);  // the buffers were really compared, not just defaults

  // Kind checks, unknown ids, and a tampered weights file.
  EXPECT_THROW(LoadLogoNav(models, mbra.id, torch::kCPU), std::invalid_argument);
  EXPECT_THROW(LoadMbra(models, "mbra-small-000000000000", torch::kCPU), std::out_of_range);
  {
    std::fstream f(models.ModelDir(mbra.id) / "weights.pt",
                   std::ios::in | std::ios::out | std::ios::binary);
    f.seekp(100);
    f.put('\x5a');
  }
  try {
    LoadMbra(models, mbra.id, torch::kCPU);
    ADD_FAILURE() << "a tampered weights file was loaded";
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("sha256"), std::string::npos) << e.what();
  }
  const ModelManifest logonav = PublishUntrained<LogoNavNet>(models, "logonav").first;
  LogoNavNet l = LoadLogoNav(models, logonav.id, torch::kCPU);
  EXPECT_GT(CountParameters(*l), 0);
  EXPECT_THROW(ResolveDevice("tpu"), std::invalid_argument);
  EXPECT_EQ(ResolveDevice("cpu"), torch::Device(torch::kCPU));
}

TEST_F(TrainingTest, MbraTrainingLowersTheValidationLoss) {
  // 16 steps of 4 lower it by 30-45% (seeds 1-6); with the learning rate near 0 (BN statistics
  // still adapting) it stays within 0.1%.
  TrainRequest r = Small("mbra", 16, 4);
  r.lr = 3e-3;
  std::vector<TrainProgress> seen;
  const TrainResult result =
      Train(*store_, dir_, r, [&](const TrainProgress& p) { seen.push_back(p); });
  EXPECT_EQ(result.steps, 16);
  EXPECT_FALSE(result.resumed);
  EXPECT_FALSE(result.already_done);
  ASSERT_TRUE(fs::exists(result.model_dir / "weights.pt"));

  const json curves = ReadJson(result.model_dir / "curves.json");
  const json& val = curves["validation"]["loss"];
  ASSERT_GE(val.size(), 2u);
  EXPECT_EQ(curves["validation"]["step"].front(), 0);
  EXPECT_EQ(curves["validation"]["step"].back(), 16);
  const double before = val.front().get<double>(), after = val.back().get<double>();
  EXPECT_LT(after, 0.8 * before) << "validation loss " << before << " -> " << after;
  const cv::Mat png = cv::imread((result.model_dir / "curves.png").string());
  EXPECT_EQ(png.cols, 800);
  EXPECT_EQ(png.rows, 500);

  ModelStore models(dir_);
  const ModelManifest m = models.Read(result.model_id);
  EXPECT_EQ(m.kind, "mbra");
  EXPECT_EQ(m.lineage["episodes"]["train"].size(), 2u);
  EXPECT_EQ(m.lineage["episodes"]["validation"].size(), 1u);
  EXPECT_EQ(m.lineage["label_versions"]["labels"], pipeline::StageVersion("labels"));
  EXPECT_EQ(m.lineage["depth"], "none");
  EXPECT_DOUBLE_EQ(m.metrics["validation_loss"].get<double>(), after);
  EXPECT_DOUBLE_EQ(m.metrics["validation_loss_initial"].get<double>(), before);
  for (const char* term : {"goal_final", "goal_all", "smooth", "collision", "dist"}) {
    EXPECT_TRUE(m.metrics["loss_terms"].contains(term)) << term;
  }
  EXPECT_EQ(m.training["steps"], 16);
  EXPECT_EQ(m.training["request"], r.ToJson());
  EXPECT_EQ(m.normalization["goal_unit_m"], 0.25);
  // The small MBRA's range is the embodiment's (the labels' nominal 0.9 m/s, 1.6 rad/s with
  // margins), not the release's 0.5 / 1.0.
  NetConfig want = NetConfig::For(NetSize::kSmall);
  want.max_linear_mps = 0.9 * kEmbodimentSpeedMargin;
  want.max_angular_rps = 1.6 * kEmbodimentTurnMargin;
  EXPECT_EQ(m.architecture["net"], want.ToJson());
  EXPECT_DOUBLE_EQ(m.normalization["max_linear_mps"].get<double>(), want.max_linear_mps);
  EXPECT_DOUBLE_EQ(m.normalization["max_angular_rps"].get<double>(), want.max_angular_rps);
  // Progress went through loading, training and publishing, up to the last step.
  ASSERT_FALSE(seen.empty());
  EXPECT_EQ(seen.front().phase, "loading");
  EXPECT_EQ(seen.back().phase, "publishing");
  EXPECT_EQ(seen.back().step, 16);
}

TEST_F(TrainingTest, CancelledRunResumesAndAFinishedRunIsReturnedAgain) {
  TrainRequest r = Small("mbra", 6, 2);
  r.checkpoint_every = 3;
  r.validation_fraction = 0;  // quicker; resuming does not depend on it
  int calls = 0;
  EXPECT_THROW(Train(*store_, dir_, r, {}, [&] { return ++calls > 3; }), TrainingCancelled);
  EXPECT_EQ(calls, 4);  // asked before each step: stopped before the 4th
  EXPECT_TRUE(ModelStore(dir_).List().empty());

  // The rerun continues from step 3: 3 more steps.
  calls = 0;
  const TrainResult resumed = Train(*store_, dir_, r, {}, [&] { return ++calls < 0; });
  EXPECT_TRUE(resumed.resumed);
  EXPECT_EQ(resumed.steps, 6);
  EXPECT_EQ(calls, 3);
  EXPECT_EQ(ModelStore(dir_).Read(resumed.model_id).training["resumed"], true);

  const TrainResult again = Train(*store_, dir_, r);
  EXPECT_TRUE(again.already_done);
  EXPECT_EQ(again.model_id, resumed.model_id);
  EXPECT_EQ(again.steps, 6);

  // Resuming changed nothing: the same run without the interruption ends with the same weights
  // (the id is their hash).
  fs::remove_all(dir_ / "models" / ".work");
  const TrainResult straight = Train(*store_, dir_, r);
  EXPECT_FALSE(straight.resumed);
  EXPECT_FALSE(straight.already_done);
  EXPECT_EQ(straight.model_id, resumed.model_id);
}

TEST_F(TrainingTest, TimeLimitPublishesWhatItHasAndARerunContinues) {
  TrainRequest r = Small("logonav", 4, 2);
  r.labels = "ekf";
  r.validation_fraction = 0;
  r.max_minutes = 1e-9;  // over after the first step
  const TrainResult first = Train(*store_, dir_, r);
  EXPECT_EQ(first.steps, 1);
  EXPECT_FALSE(first.already_done);
  ModelStore models(dir_);
  EXPECT_EQ(models.Read(first.model_id).training["stopped"], "max_minutes");
  // Not finished: the rerun goes on from step 1 (and publishes a newer model).
  const TrainResult second = Train(*store_, dir_, r);
  EXPECT_TRUE(second.resumed);
  EXPECT_EQ(second.steps, 2);
  EXPECT_NE(second.model_id, first.model_id);
  r.max_minutes = 0;  // the same run (the limit is not part of its key), to the end
  const TrainResult done = Train(*store_, dir_, r);
  EXPECT_TRUE(done.resumed);
  EXPECT_EQ(done.steps, 4);
  EXPECT_EQ(models.Read(done.model_id).training["stopped"], "max_steps");
  EXPECT_TRUE(Train(*store_, dir_, r).already_done);
}

// Issue 12: a run stopped by its time budget has annealed (the cosine is planned for the
// budget), instead of stopping near the peak learning rate of a schedule sized for max_steps.
TEST_F(TrainingTest, TimeLimitedRunPlansItsScheduleAndAnneals) {
  TrainRequest r = Small("logonav", 1000000, 2);
  r.labels = "ekf";
  r.validation_fraction = 0;
  r.checkpoint_every = 1000000;
  r.max_minutes = 0.1;
  const TrainResult result = Train(*store_, dir_, r);
  const ModelManifest m = ModelStore(dir_).Read(result.model_id);
  EXPECT_EQ(m.training["stopped"], "max_minutes");
  EXPECT_GT(result.steps, kPlanProbeSteps);
  EXPECT_LT(result.steps, 1000000);
  ASSERT_TRUE(m.training.contains("final_lr"));
  EXPECT_LT(m.training["final_lr"].get<double>(), 0.05 * m.training["lr"].get<double>());
  EXPECT_LE(result.seconds, 0.1 * 60 + 5);
}

// Issue 12: the published weights are the moving average (ema), not the last iterate; with
// ema 0 they are the last iterate.
TEST_F(TrainingTest, PublishedWeightsAreTheMovingAverage) {
  const auto last_iterate_equals_published = [&](double ema) {
    TrainRequest r = Small("logonav", 12, 2);
    r.labels = "ekf";
    r.validation_fraction = 0;
    r.ema = ema;
    const TrainResult result = Train(*store_, dir_, r);
    fs::path last;
    for (const auto& work : fs::directory_iterator(dir_ / "models" / ".work")) {
      if (fs::exists(work.path() / "weights-12.pt") &&
          ReadJson(work.path() / "state.json")["model_id"] == result.model_id) {
        last = work.path() / "weights-12.pt";
      }
    }
    EXPECT_FALSE(last.empty());
    LogoNavNet iterate(NetConfig::FromJson(
        ModelStore(dir_).Read(result.model_id).architecture["net"]));
    LoadStateDict(*iterate, last);
    const LogoNavNet published = LoadLogoNav(ModelStore(dir_), result.model_id, torch::kCPU);
    const auto a = StateDict(*iterate), b = StateDict(*published);
    bool equal = a.size() == b.size();
    for (std::size_t i = 0; equal && i < a.size(); ++i) equal = torch::equal(a[i].second, b[i].second);
    return equal;
  };
  EXPECT_FALSE(last_iterate_equals_published(0.999));
  EXPECT_TRUE(last_iterate_equals_published(0));
}

// Issue 12: relabeling uses the model's own range, so a small MBRA's labels may be faster than
// the release's 0.5 m/s cap (an untrained net's sigmoid sits near 0.5 of the range).
TEST_F(TrainingTest, RelabelSpeedsFollowTheModelsRange) {
  TrainRequest r = Small("mbra", 2, 2);
  r.validation_fraction = 0;
  r.lr = 1e-9;
  const TrainResult mbra = Train(*store_, dir_, r);
  const RelabelResult out = Relabel(*store_, dir_, mbra.model_id, "ride-a", "cpu");
  ASSERT_GT(out.labels, 10);
  double fastest = 0;
  for (const pipeline::LabelingRow& row :
       pipeline::DecodeLabeling(pipeline::DecodeTables(out.output.data))) {
    for (double v : row.action.v_mps) fastest = std::max(fastest, v);
  }
  EXPECT_GT(fastest, kMaxLinearMps);
  EXPECT_LE(fastest, 0.9 * kEmbodimentSpeedMargin);
}

TEST_F(TrainingTest, RelabelGivesOneRowPerLabeledFrameAndFeedsLogoNav) {
  ModelStore models(dir_);
  const ModelManifest mbra = PublishUntrained<MbraNet>(models, "mbra").first;
  const std::vector<pipeline::Label> labels = *pipeline::LoadLabels(*store_, "ride-a");
  ASSERT_GT(labels.size(), 30u);

  const RelabelResult r = Relabel(*store_, dir_, mbra.id, "ride-a", "cpu", 16);
  EXPECT_EQ(r.labels + r.skipped, static_cast<std::int64_t>(labels.size()));
  EXPECT_GT(r.labels, 0);
  EXPECT_EQ(r.output.stage, MbraStage(mbra.id));
  EXPECT_EQ(r.output.version, 1);
  EXPECT_EQ(r.output.summary["labels"], r.labels);
  EXPECT_EQ(r.output.summary["skipped"], r.skipped);
  EXPECT_EQ(r.output.params["model"], mbra.id);
  const storage::StageOutput in = *store_->GetStageOutput("ride-a", "labels");
  EXPECT_EQ(r.output.params["input"]["labels"]["job_id"], in.job_id);
  EXPECT_EQ(r.output.params["input"]["labels"]["created_unix_s"], in.created_unix_s);

  const std::vector<pipeline::LabelingRow> rows =
      pipeline::DecodeLabeling(pipeline::DecodeTables(r.output.data));
  ASSERT_EQ(static_cast<std::int64_t>(rows.size()), r.labels);
  std::size_t j = 0;
  for (const pipeline::LabelingRow& row : rows) {
    while (j < labels.size() && labels[j].frame_seq != row.frame_seq) ++j;
    ASSERT_LT(j, labels.size()) << "row for frame " << row.frame_seq
                                << " is not a label's, in order";
    EXPECT_EQ(row.t_unix_s, labels[j].t_unix_s);
    EXPECT_EQ(row.segment, labels[j].segment);
    // Velocities in MBRA's range; poses are their exact unicycle integration.
    Pose2 pose;
    for (int k = 0; k < pipeline::kLabelSteps; ++k) {
      EXPECT_GE(row.action.v_mps[k], 0);
      EXPECT_LE(row.action.v_mps[k], 0.5);
      EXPECT_LE(std::abs(row.action.w_rps[k]), 1.0);
      pose = pose * UnicycleStep(row.action.v_mps[k], row.action.w_rps[k], 1.0 / 3.0);
      EXPECT_NEAR(row.action.poses[k].x_m, pose.x_m, 1e-6);
      EXPECT_NEAR(row.action.poses[k].y_m, pose.y_m, 1e-6);
    }
  }
  // The result commits as a stage output (its recorded input is the current labels output).
  store_->WithTransaction([&] { pipeline::CommitStage(*store_, {.output = r.output}, 0); });
  ASSERT_TRUE(store_->GetStageOutput("ride-a", MbraStage(mbra.id), 1));

  // LogoNav on these MBRA labels: only the relabeled episode is used.
  TrainRequest req = Small("logonav", 3, 4);
  req.labels = "mbra";
  const TrainResult t = Train(*store_, dir_, req);
  const ModelManifest m = models.Read(t.model_id);
  EXPECT_EQ(m.lineage["label_versions"]["mbra_model"], mbra.id);
  EXPECT_EQ(m.lineage["labels"], "mbra");
  EXPECT_EQ(m.lineage["episodes"]["train"], json::array({"ride-a"}));

  EXPECT_THROW(Relabel(*store_, dir_, "mbra-small-000000000000", "ride-a", "cpu"),
               std::out_of_range);
  EXPECT_THROW(Relabel(*store_, dir_, mbra.id, "nope", "cpu"), storage::NotFoundError);
  EXPECT_THROW(Relabel(*store_, dir_, m.id, "ride-a", "cpu"), std::invalid_argument);  // LogoNav
}

// Relabeling encodes each frame once for all the labels whose context holds it: the same actions
// as every label's own forward pass (the reference), and those differ from label to label (so a
// token taken from the wrong frame would show).
TEST_F(TrainingTest, RelabelReusingFrameEncodingsEqualsTheForwardOfEachLabel) {
  ModelStore models(dir_);
  const ModelManifest mbra = PublishUntrained<MbraNet>(models, "mbra").first;
  MbraNet net = LoadMbra(models, mbra.id, torch::kCPU);
  {
    // Untrained, the output MLP shrinks its input about 2x per layer and the actions hardly
    // depend on the images; doubled weights keep the differences, so a wrong frame would show.
    torch::NoGradGuard no_grad;
    for (auto& p : net->named_parameters()) {
      if ((p.key().find("output_layers") != std::string::npos ||
           p.key().find("action_predictor") != std::string::npos) &&
          p.key().find("weight") != std::string::npos) {
        p.value().mul_(2.0);
      }
    }
  }
  const EpisodeData data = LoadEpisodeData(*store_, "ride-a", {});
  const MbraActions reused = RunMbraOnEpisode(*net, data, torch::kCPU, 16, true);
  const MbraActions reference = RunMbraOnEpisode(*net, data, torch::kCPU, 7, false);
  ASSERT_EQ(reused.labels, reference.labels);
  ASSERT_GT(reused.labels.size(), 20u);
  EXPECT_LE((reused.v - reference.v).abs().max().item<double>(), 1e-5);
  EXPECT_LE((reused.w - reference.w).abs().max().item<double>(), 1e-5);
  EXPECT_GT((reference.v - reference.v[0]).abs().max().item<double>(), 1e-4);
  // The reference is the network on MakeRelabelInput's tensors.
  const int label = reference.labels[reference.labels.size() / 2];
  const std::optional<RelabelInput> in = MakeRelabelInput(data, label);
  ASSERT_TRUE(in);
  c10::InferenceMode inference;
  const MbraOutput one = net->forward(in->obs.unsqueeze(0), in->goal_img.unsqueeze(0),
                                      torch::full({1, 1, 1}, kRelabelRadiusM),
                                      torch::full({1, 1, 1}, kRelabelDelaySteps),
                                      torch::cat({torch::full({1, 6, 1}, kRelabelPastV),
                                                  torch::full({1, 6, 1}, kRelabelPastW)},
                                                 1));
  const auto row = static_cast<std::int64_t>(reference.labels.size() / 2);
  EXPECT_LE((one.v[0] - reference.v[row]).abs().max().item<double>(), 1e-5);
  EXPECT_LE((one.w[0] - reference.w[row]).abs().max().item<double>(), 1e-5);
  EXPECT_THROW(RunMbraOnEpisode(*net, data, torch::kCPU, 0), std::invalid_argument);
}

TEST_F(TrainingTest, LogoNavOnEkfLabelsPublishesWithItsLineage) {
  TrainRequest r = Small("logonav", 6, 4);
  r.labels = "ekf";
  const TrainResult result = Train(*store_, dir_, r);
  EXPECT_EQ(result.steps, 6);
  const ModelManifest m = ModelStore(dir_).Read(result.model_id);
  EXPECT_EQ(m.kind, "logonav");
  EXPECT_EQ(m.id.substr(0, 14), "logonav-small-");
  EXPECT_EQ(m.lineage["labels"], "ekf");
  std::vector<std::string> all = m.lineage["episodes"]["train"];
  for (const auto& e : m.lineage["episodes"]["validation"]) all.push_back(e);
  std::sort(all.begin(), all.end());
  EXPECT_EQ(all, (std::vector<std::string>{"ride-a", "ride-b", "ride-c"}));
  EXPECT_TRUE(std::isfinite(m.metrics["train_loss"].get<double>()));
  EXPECT_TRUE(std::isfinite(m.metrics["validation_loss"].get<double>()));
  EXPECT_EQ(m.architecture["outputs"]["waypoints"], json::array({-1, 8, 4}));
  // Only the episodes asked for.
  r.episodes = {"ride-b"};
  r.validation_fraction = 0;
  const ModelManifest one = ModelStore(dir_).Read(Train(*store_, dir_, r).model_id);
  EXPECT_EQ(one.lineage["episodes"]["train"], json::array({"ride-b"}));
  EXPECT_TRUE(one.metrics["validation_loss"].is_null());
}

TEST_F(TrainingTest, SimDepthWithoutTruthTrainsWithoutPoints) {
  TrainRequest r = Small("mbra", 2, 2);
  r.validation_fraction = 0;
  r.depth = "sim";  // this data dir has no simulator truth: no points, the term stays 0
  const TrainResult result =
      Train(*store_, dir_, r, {}, {}, [](const fs::path& d) { return SimulatorDepth(d); });
  const ModelManifest m = ModelStore(dir_).Read(result.model_id);
  EXPECT_EQ(m.lineage["depth"], "sim");
  EXPECT_EQ(m.metrics["loss_terms"]["collision"], 0.0);
}

// nav does not link the simulator: depth "sim" needs the caller's factory, and says so.
TEST_F(TrainingTest, SimDepthWithoutAFactoryIsRefused) {
  TrainRequest r = Small("mbra", 2, 2);
  r.depth = "sim";
  try {
    Train(*store_, dir_, r);
    FAIL() << "expected std::invalid_argument";
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("depth \"sim\""), std::string::npos) << e.what();
  }
}

TEST_F(TrainingTest, BadRequestsAreRefused) {
  TrainRequest r = Small("mbra", 2, 2);
  r.kind = "gnm";
  EXPECT_THROW(Train(*store_, dir_, r), std::invalid_argument);
  r = Small("mbra", 2, 2);
  r.episodes = {"no-such-ride"};
  EXPECT_THROW(Train(*store_, dir_, r), std::invalid_argument);
  r = Small("logonav", 2, 2);
  r.labels = "mbra";  // nothing relabeled yet
  EXPECT_THROW(Train(*store_, dir_, r), std::invalid_argument);
  r.mbra_model = "mbra-small-000000000000";
  EXPECT_THROW(Train(*store_, dir_, r), std::invalid_argument);
  const auto empty = UniqueTemp("training_test_empty");
  {
    auto store = storage::OpenStore(empty);
    EXPECT_THROW(Train(*store, empty, Small("mbra", 2, 2)), std::invalid_argument);
  }
  fs::remove_all(empty);
}

TEST(InferenceTest, FramesPerSecondIsPositive) {
  EXPECT_GT(InferenceFramesPerSecond("logonav", "small", "cpu", 2, 1), 0);
  EXPECT_THROW(InferenceFramesPerSecond("gnm", "small", "cpu", 2, 1), std::invalid_argument);
  EXPECT_THROW(InferenceFramesPerSecond("mbra", "small", "cpu", 0, 1), std::invalid_argument);
}

}  // namespace
}  // namespace erz::nav::training_test
