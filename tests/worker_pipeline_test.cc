// Integration test of the pipeline as an operator runs it, with the real binaries: erz-sim
// generates two short rides with ground truth, `fleetctl import frodobots` stores them (and
// schedules their pipeline), `worker --exit-when-idle` runs filter -> smooth -> labels, and
// fleetctl shows the jobs, the stage status, the smoothed track and the quality against the
// truth: the EKF must beat raw GPS in position and the EKF labels must beat the raw-command
// labels. Then the worker's robustness: a rerun changes nothing, a kill -9 mid-job is recovered
// by the next worker when the lease runs out, and SIGTERM gives the held job back.
#include <gtest/gtest.h>
#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <chrono>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <map>
#include <nlohmann/json.hpp>
#include <random>
#include <sstream>
#include <string>
#include <thread>
#include <vector>

#include "child_process.h"
#include "it_env.h"
#include "pipeline/stages.h"
#include "storage/store.h"

namespace erz::it::worker_pipeline_test {
namespace {

namespace fs = std::filesystem;
using namespace std::chrono_literals;
using Json = nlohmann::json;
using Clock = std::chrono::steady_clock;
using erz::testing::ChildOptions;
using erz::testing::ChildProcess;
using erz::testing::kBin;

fs::path TempDir(const std::string& what) {
  const fs::path dir =
      fs::temp_directory_path() / ("worker_it_" + what + "_" + std::to_string(::getpid()) + "_" +
                                   std::to_string(std::random_device{}()));
  fs::create_directories(dir);
  return dir;
}

using Result = erz::testing::ShellResult;
std::string Quote(const fs::path& p) { return erz::testing::ShellQuote(p); }
Result Shell(const std::string& cmd) { return erz::testing::RunShell(cmd); }
std::string ReadFile(const fs::path& p) { return erz::testing::ReadFileText(p); }

// A worker's stdout and stderr, appended to `log`.
ChildOptions LogTo(const fs::path& log) {
  ChildOptions options;
  options.log_file = log;
  return options;
}

template <typename Pred>
bool WaitUntil(Pred pred, double timeout_s) {
  const auto end = Clock::now() + std::chrono::duration<double>(timeout_s);
  while (Clock::now() < end) {
    if (pred()) return true;
    std::this_thread::sleep_for(50ms);
  }
  return pred();
}

class WorkerPipelineTest : public ::testing::Test {
 protected:
  // Two 60 s rides, generated once for the suite.
  static void SetUpTestSuite() {
    gen_ = new fs::path(TempDir("gen"));
    const Result r = Shell(Quote(kBin + "/erz-sim") +
                           " generate --rides 2 --seconds 60 --seed 21 --front-size 160x120 "
                           "--rear-size 160x120 --render-threads 1 --quiet --out " +
                           Quote(*gen_));
    ASSERT_EQ(r.rc, 0) << r.out;
  }
  static void TearDownTestSuite() {
    std::error_code ec;
    fs::remove_all(*gen_, ec);
    delete gen_;
  }
  void SetUp() override {
    ASSERT_TRUE(fs::is_directory(*gen_ / "ground_truth")) << "rides were not generated";
    dir_ = TempDir("data");
  }
  void TearDown() override {
    std::error_code ec;
    fs::remove_all(dir_, ec);
  }

  fs::path Data() const { return dir_ / "data"; }
  Result Fleetctl(const std::string& args) {
    return Shell(Quote(kBin + "/fleetctl") + " --data " + Quote(Data()) + " " + args);
  }
  Json FleetctlJson(const std::string& args) {
    const Result r = Fleetctl(args);
    EXPECT_EQ(r.rc, 0) << args << ": " << r.out;
    try {
      return Json::parse(r.out);
    } catch (const std::exception& e) {
      ADD_FAILURE() << args << ": not JSON: " << r.out;
      return Json();
    }
  }
  std::vector<std::string> WorkerArgs(const std::vector<std::string>& extra) {
    std::vector<std::string> args = {kBin + "/worker", "--data", Data().string()};
    args.insert(args.end(), extra.begin(), extra.end());
    return args;
  }
  // Runs a worker to completion (--exit-when-idle); returns its exit status.
  int RunWorker(const std::vector<std::string>& extra, double timeout_s = 60) {
    std::vector<std::string> e = {"--exit-when-idle", "--poll-s", "0.1"};
    e.insert(e.end(), extra.begin(), extra.end());
    ChildProcess w(WorkerArgs(e), LogTo(dir_ / "worker.log"));
    const int rc = w.WaitExit(std::chrono::duration<double>(timeout_s));
    if (rc != 0) ADD_FAILURE() << "worker: rc " << rc << "\n" << w.Log();
    return rc;
  }
  std::map<std::string, std::vector<std::uint8_t>> OutputBytes(
      const std::vector<std::string>& episodes) {
    auto store = erz::storage::OpenStore(Data());
    std::map<std::string, std::vector<std::uint8_t>> bytes;
    for (const auto& e : episodes) {
      for (const char* stage : {"filter", "smooth", "labels"}) {
        const auto out = store->GetStageOutput(e, stage);
        if (out) bytes[e + "/" + stage] = out->data;
      }
    }
    return bytes;
  }
  std::map<std::string, double> OutputTimes(const std::vector<std::string>& episodes) {
    auto store = erz::storage::OpenStore(Data());
    std::map<std::string, double> times;
    for (const auto& e : episodes) {
      for (const auto& out : store->ListStageOutputs(e)) {
        times[e + "/" + out.stage] = out.created_unix_s;
      }
    }
    return times;
  }
  std::string JobState(std::int64_t id, int* attempts = nullptr) {
    const Result r = Fleetctl("jobs show " + std::to_string(id) + " --json");
    if (r.rc != 0) return "";
    const Json j = Json::parse(r.out);
    if (attempts) *attempts = j["attempts"].get<int>();
    return j["state"].get<std::string>();
  }
  std::int64_t EnqueueSleep(double seconds) {
    const Json j = FleetctlJson(
        "jobs enqueue sleep --payload '{\"seconds\": " + std::to_string(seconds) + "}' --json");
    EXPECT_TRUE(j["created"].get<bool>());
    return j["id"].get<std::int64_t>();
  }

  static fs::path* gen_;
  fs::path dir_;
};

fs::path* WorkerPipelineTest::gen_ = nullptr;

TEST_F(WorkerPipelineTest, ImportRunPipelineShowTrackAndQuality) {
  const Json imp = FleetctlJson("import frodobots " + Quote(*gen_) + " --json --ground-truth " +
                                Quote(*gen_ / "ground_truth"));
  ASSERT_EQ(imp["imported"].size(), 2u);
  const std::vector<std::string> episodes = imp["imported"].get<std::vector<std::string>>();
  EXPECT_EQ(imp["scheduled"].size(), 2u);  // the import scheduled their pipelines
  Json jobs = FleetctlJson("jobs list --json --kind filter --state queued");
  ASSERT_EQ(jobs.size(), 2u);

  ASSERT_EQ(RunWorker({"--concurrency", "2"}), 0);

  // Every job done: filter, smooth and labels per episode.
  jobs = FleetctlJson("jobs list --json");
  ASSERT_EQ(jobs.size(), 6u) << jobs.dump();
  std::map<std::string, int> kinds;
  for (const auto& j : jobs) {
    EXPECT_EQ(j["state"], "done") << j.dump();
    EXPECT_EQ(j["attempts"], 1) << j.dump();
    EXPECT_TRUE(j["episode"].is_string());
    ++kinds[j["kind"].get<std::string>()];
  }
  EXPECT_EQ(kinds, (std::map<std::string, int>{{"filter", 2}, {"labels", 2}, {"smooth", 2}}));
  EXPECT_EQ(Fleetctl("jobs wait --timeout 5").rc, 0);

  // Stage status in `episodes show`.
  for (const auto& e : episodes) {
    const Json show = FleetctlJson("episodes show " + e + " --json");
    ASSERT_EQ(show["stages"].size(), 3u) << show["stages"].dump();
    for (const auto& st : show["stages"]) {
      EXPECT_EQ(st["state"], "completed") << st.dump();
      EXPECT_EQ(st["version"], erz::pipeline::StageVersion(st["stage"].get<std::string>())) << st.dump();
      EXPECT_TRUE(st["summary"].is_object());
    }
  }

  // The smoothed track as CSV: the header starts with time and position, one row per sample.
  const Result csv = Fleetctl("track " + episodes[0] + " --stage smooth --format csv");
  ASSERT_EQ(csv.rc, 0);
  std::istringstream lines(csv.out);
  std::string header, row;
  std::getline(lines, header);
  EXPECT_EQ(header.rfind("t,lat,lon,heading_cw_deg,", 0), 0u) << header;
  for (const char* col : {"x_m", "y_m", "v_mps", "var_x"}) {
    EXPECT_NE(header.find(col), std::string::npos) << col;
  }
  int rows = 0;
  double first_t = 0, first_lat = 0;
  while (std::getline(lines, row)) {
    if (rows == 0) std::sscanf(row.c_str(), "%lf,%lf", &first_t, &first_lat);
    ++rows;
  }
  EXPECT_GT(rows, 200);  // 10 Hz over the kept part of 60 s
  EXPECT_GT(first_t, 1.5e9);
  EXPECT_GT(std::abs(first_lat), 1e-3);
  const Json track_json = FleetctlJson("track " + episodes[0] + " --format json");
  EXPECT_EQ(track_json["rows"].get<int>(), rows);
  const Result filt = Fleetctl("track " + episodes[0] + " --stage filter");
  ASSERT_EQ(filt.rc, 0);
  EXPECT_EQ(filt.out.rfind("t,", 0), 0u);

  // Quality against the truth: the claim of the pipeline.
  const Json q = FleetctlJson("quality --json");
  ASSERT_EQ(q["episodes"].size(), 2u);
  const double gps_rmse = q["position"]["gps_rmse_m"].get<double>();
  const double ekf_rmse = q["position"]["ekf_rmse_m"].get<double>();
  const double raw_end = q["labels"]["raw"]["endpoint_error_m"].get<double>();
  const double ekf_end = q["labels"]["ekf"]["endpoint_error_m"].get<double>();
  std::printf(
      "quality: position RMSE GPS %.3f m, EKF %.3f m (n %d); heading RMSE compass %.2f, "
      "EKF %.2f deg; label endpoint error raw %.3f m, EKF %.3f m (n %d)\n",
      gps_rmse, ekf_rmse, q["position"]["n"].get<int>(),
      q["heading"]["compass_rmse_deg"].get<double>(), q["heading"]["ekf_rmse_deg"].get<double>(),
      raw_end, ekf_end, q["labels"]["ekf"]["n"].get<int>());
  EXPECT_GT(q["position"]["n"].get<int>(), 50);
  EXPECT_LT(ekf_rmse, gps_rmse);
  EXPECT_GT(q["labels"]["ekf"]["n"].get<int>(), 100);
  EXPECT_LT(ekf_end, raw_end);
  for (const auto& e : q["episodes"]) {
    const fs::path png = e["plot"].get<std::string>();
    EXPECT_TRUE(fs::exists(png)) << png;
    EXPECT_EQ(png.parent_path(), Data() / "plots" / "quality");
    EXPECT_EQ(ReadFile(png).substr(1, 3), "PNG");
  }
  // One episode reads the same way.
  const Json q1 = FleetctlJson("quality " + episodes[1] + " --json --no-plot");
  EXPECT_TRUE(q1["labels"]["raw"]["endpoint_error_m"].is_number());
  EXPECT_EQ(q1["episodes"].size(), 1u);

  // Idempotent: a second worker finds nothing to do and changes nothing.
  const auto before = OutputBytes(episodes);
  ASSERT_EQ(before.size(), 6u);
  ASSERT_EQ(RunWorker({}), 0);
  EXPECT_EQ(OutputBytes(episodes), before);
  EXPECT_EQ(FleetctlJson("jobs list --json").size(), 6u);
  // A rerun of the first stage reruns the rest, and the stages are deterministic: same bytes.
  std::int64_t filter_job = 0;
  for (const auto& j : jobs) {
    if (j["kind"] == "filter" && j["episode"] == episodes[0]) filter_job = j["id"];
  }
  const auto times = OutputTimes(episodes);
  ASSERT_EQ(Fleetctl("jobs retry " + std::to_string(filter_job)).rc, 0);
  ASSERT_EQ(RunWorker({}), 0);
  EXPECT_EQ(OutputBytes(episodes), before);
  const auto after = OutputTimes(episodes);
  for (const char* stage : {"filter", "smooth", "labels"}) {
    EXPECT_GT(after.at(episodes[0] + "/" + stage), times.at(episodes[0] + "/" + stage)) << stage;
    EXPECT_EQ(after.at(episodes[1] + "/" + stage), times.at(episodes[1] + "/" + stage)) << stage;
  }
  for (const auto& j : FleetctlJson("jobs list --json")) EXPECT_EQ(j["state"], "done");
  EXPECT_EQ(Fleetctl("episodes show no_such_episode").rc, 1);
  EXPECT_EQ(Fleetctl("track no_such_episode").rc, 1);
  EXPECT_EQ(Fleetctl("jobs show 999").rc, 1);
}

// kill -9 of a worker holding a job: the next worker takes the job over once its lease has run
// out and completes it, as the job's second attempt.
TEST_F(WorkerPipelineTest, Kill9MidJobIsRecoveredByTheNextWorker) {
  // Long enough that it is still running when the kill comes: seeing "running" takes a fleetctl
  // run, which on a loaded machine took longer than the 1.5 s job this test had before.
  const std::int64_t id = EnqueueSleep(5.0);
  {
    ChildProcess first(WorkerArgs({"--lease-s", "2", "--poll-s", "0.1", "--no-schedule"}),
                       LogTo(dir_ / "first.log"));
    ASSERT_TRUE(WaitUntil([&] { return JobState(id) == "running"; }, 10)) << first.Log();
    first.Kill9();
  }
  int attempts = 0;
  EXPECT_EQ(JobState(id, &attempts), "running");  // nobody to say otherwise
  EXPECT_EQ(attempts, 1);
  const auto t0 = Clock::now();
  ASSERT_EQ(RunWorker({"--lease-s", "2", "--no-schedule"}, 20), 0);
  EXPECT_EQ(JobState(id, &attempts), "done");
  EXPECT_EQ(attempts, 2);
  EXPECT_LT(std::chrono::duration<double>(Clock::now() - t0).count(), 15);
}

// SIGTERM while a long job runs: the worker exits promptly after its grace, giving the job back.
TEST_F(WorkerPipelineTest, SigtermReleasesTheHeldJob) {
  const std::int64_t id = EnqueueSleep(60);
  ChildProcess w(WorkerArgs({"--grace-s", "0.5", "--poll-s", "0.1", "--no-schedule"}),
                 LogTo(dir_ / "worker.log"));
  ASSERT_TRUE(WaitUntil([&] { return JobState(id) == "running"; }, 10)) << w.Log();
  w.Signal(SIGTERM);
  // Far sooner than the 60 s job: the grace passed and the job was given back.
  EXPECT_EQ(w.WaitExit(8s), 0) << w.Log();
  int attempts = -1;
  EXPECT_EQ(JobState(id, &attempts), "queued");
  EXPECT_EQ(attempts, 0);
}

}  // namespace
}  // namespace erz::it::worker_pipeline_test
