// Integration test of the learning loop as an operator runs it, with the real binaries:
// erz-sim generates three short rides with ground truth, fleetctl imports them, a worker runs
// their pipeline, then
//   fleetctl train mbra --size small   lowers MBRA's validation loss over 120 steps,
//   fleetctl relabel --model ID --all  gives every labeled frame an MBRA label,
//   fleetctl quality --json            scores them (labels.mbra.endpoint_error_m),
//   a worker runs a train-logonav job on those labels, with the MBRA model in its lineage,
// and a second `train mbra` with the same request returns the same model without training.
#include <gtest/gtest.h>
#include <sys/wait.h>
#include <unistd.h>

#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <random>
#include <sstream>
#include <string>
#include <vector>

#include "child_process.h"
#include "it_env.h"
#include "storage/store.h"

namespace erz::it::learning_pipeline_test {
namespace {

namespace fs = std::filesystem;
using Json = nlohmann::json;
using erz::testing::ChildOptions;
using erz::testing::ChildProcess;
using erz::testing::kBin;

using Result = erz::testing::ShellResult;
std::string Quote(const fs::path& p) { return erz::testing::ShellQuote(p); }
// stdout captured, stderr appended to `log`.
Result Shell(const std::string& cmd, const fs::path& log) { return erz::testing::RunShell(cmd, log); }
std::string ReadFile(const fs::path& p) { return erz::testing::ReadFileText(p); }

class LearningPipelineTest : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = fs::temp_directory_path() / ("learning_it_" + std::to_string(::getpid()) + "_" +
                                        std::to_string(std::random_device{}()));
    fs::create_directories(dir_);
  }
  void TearDown() override {
    std::error_code ec;
    if (!HasFailure()) fs::remove_all(dir_, ec);
  }
  fs::path Data() const { return dir_ / "data"; }
  fs::path Log() const { return dir_ / "stderr.log"; }
  Result Fleetctl(const std::string& args) {
    return Shell(Quote(kBin + "/fleetctl") + " --data " + Quote(Data()) + " " + args, Log());
  }
  Json FleetctlJson(const std::string& args) {
    const Result r = Fleetctl(args);
    EXPECT_EQ(r.rc, 0) << args << ": " << r.out << "\n" << ReadFile(Log());
    try {
      return Json::parse(r.out);
    } catch (const std::exception&) {
      ADD_FAILURE() << args << ": not JSON: " << r.out;
      return Json();
    }
  }
  int RunWorker(double timeout_s) {
    ChildOptions options;
    options.log_file = dir_ / "worker.log";
    ChildProcess w({kBin + "/worker", "--data", Data().string(), "--exit-when-idle", "--poll-s",
                    "0.1", "--concurrency", "2"},
                   options);
    const int rc = w.WaitExit(std::chrono::duration<double>(timeout_s));
    if (rc != 0) ADD_FAILURE() << "worker: rc " << rc << "\n" << w.Log();
    return rc;
  }

  fs::path dir_;
};

TEST_F(LearningPipelineTest, TrainMbraRelabelScoreAndTrainLogoNav) {
  const Result gen = Shell(Quote(kBin + "/erz-sim") +
                               " generate --rides 3 --seconds 60 --seed 5 --front-size 160x120 "
                               "--rear-size 160x120 --render-threads 1 --quiet --out " +
                               Quote(dir_ / "rides"),
                           Log());
  ASSERT_EQ(gen.rc, 0) << ReadFile(Log());
  const Json imp = FleetctlJson("import frodobots " + Quote(dir_ / "rides") +
                                " --json --ground-truth " + Quote(dir_ / "rides/ground_truth"));
  ASSERT_EQ(imp["imported"].size(), 3u);
  ASSERT_EQ(RunWorker(120), 0);

  // Without libtorch there is nothing to test here (the ASan build leaves it out).
  const Result probe = Fleetctl("models list --json");
  ASSERT_EQ(probe.rc, 0) << probe.out;
  EXPECT_EQ(Json::parse(probe.out), Json::array());

  // MBRA: a few hundred small steps; the validation loss must fall.
  const std::string train_args = "train mbra --size small --max-steps 120 --batch 16 --lr 0.005 --seed 3 --json";
  const Json mbra = FleetctlJson(train_args);
  ASSERT_TRUE(mbra.contains("model")) << mbra.dump();
  const std::string model = mbra["model"].get<std::string>();
  EXPECT_EQ(model.rfind("mbra-small-", 0), 0u) << model;
  EXPECT_EQ(mbra["steps"].get<int>(), 120);
  const Json& m = mbra["metrics"];
  ASSERT_TRUE(m.contains("validation_loss_initial") && m.contains("validation_loss")) << m.dump();
  // Much of J_mbl is out of reach (goals up to 20 steps ahead, 8 commands to get there), so
  // the fall is modest; with the learning rate near zero it stays within 0.1 %.
  EXPECT_LT(m["validation_loss"].get<double>(), 0.95 * m["validation_loss_initial"].get<double>())
      << m.dump();
  const fs::path model_dir = Data() / "models" / model;
  EXPECT_TRUE(fs::is_regular_file(model_dir / "weights.pt"));
  EXPECT_TRUE(fs::is_regular_file(model_dir / "curves.png"));
  const Json manifest = FleetctlJson("models show " + model);
  EXPECT_TRUE(manifest["weights_verified"].get<bool>()) << manifest.dump();
  EXPECT_EQ(manifest["lineage"]["depth"], "none") << manifest["lineage"].dump();
  EXPECT_EQ(manifest["lineage"]["episodes"]["train"].size() +
                manifest["lineage"]["episodes"]["validation"].size(),
            3u)
      << manifest["lineage"].dump();

  // The same request again: the published model, no training.
  const Json again = FleetctlJson(train_args);
  EXPECT_EQ(again["model"], mbra["model"]);
  EXPECT_TRUE(again["already_done"].get<bool>()) << again.dump();

  // Relabel everything: one MBRA label per labeled frame (all have a goal frame in a 60 s ride
  // except possibly a few at segment ends).
  const Json rel = FleetctlJson("relabel --model " + model + " --all --json");
  ASSERT_EQ(rel["episodes"].size(), 3u) << rel.dump();
  auto store = erz::storage::OpenStore(Data());
  std::int64_t relabeled = 0;
  for (const Json& e : rel["episodes"]) {
    ASSERT_TRUE(e.contains("labels")) << e.dump();
    const auto labels = store->GetStageOutput(e["episode"].get<std::string>(), "labels");
    ASSERT_TRUE(labels.has_value());
    const std::int64_t n = labels->summary["labels"].get<std::int64_t>();
    EXPECT_EQ(e["labels"].get<std::int64_t>() + e["skipped"].get<std::int64_t>(), n) << e.dump();
    EXPECT_GT(e["labels"].get<std::int64_t>(), n * 9 / 10) << e.dump();
    relabeled += e["labels"].get<std::int64_t>();
    EXPECT_TRUE(store->GetStageOutput(e["episode"].get<std::string>(), "mbra/" + model));
  }

  // Quality scores the MBRA labels beside raw and EKF.
  const Json q = FleetctlJson("quality --json --no-plot");
  ASSERT_TRUE(q["labels"].contains("mbra")) << q.dump();
  EXPECT_EQ(q["labels"]["mbra"]["n"].get<std::int64_t>(), relabeled);
  const double mbra_err = q["labels"]["mbra"]["endpoint_error_m"].get<double>();
  EXPECT_TRUE(std::isfinite(mbra_err) && mbra_err > 0 && mbra_err < 3.0) << q["labels"].dump();
  EXPECT_EQ(q["mbra_models"], Json::array({model}));

  // LogoNav on the MBRA labels, as a worker job.
  const Json job = FleetctlJson(
      "train logonav --size small --labels mbra --max-steps 20 --batch 8 --enqueue --json");
  ASSERT_TRUE(job["created"].get<bool>());
  ASSERT_EQ(RunWorker(180), 0);
  const Json shown = FleetctlJson("jobs show " + std::to_string(job["job"].get<int>()) + " --json");
  ASSERT_EQ(shown["state"], "done") << shown.dump();
  const std::string logonav = shown["result"]["model"].get<std::string>();
  EXPECT_EQ(logonav.rfind("logonav-small-", 0), 0u) << logonav;
  const Json lm = FleetctlJson("models show " + logonav);
  EXPECT_EQ(lm["lineage"]["labels"], "mbra") << lm["lineage"].dump();
  EXPECT_EQ(lm["lineage"]["label_versions"]["mbra_model"], model) << lm["lineage"].dump();
  const Json list = FleetctlJson("models list --json");
  EXPECT_EQ(list.size(), 2u);
}

TEST_F(LearningPipelineTest, BadRequestsAreRefusedClearly) {
  fs::create_directories(Data());
  Result r = Fleetctl("train mbra --size huge");
  EXPECT_NE(r.rc, 0);
  r = Fleetctl("train mbra --size small --json");  // no episodes at all
  EXPECT_EQ(r.rc, 1);
  EXPECT_NE(ReadFile(Log()).find("episode"), std::string::npos) << ReadFile(Log());
  r = Fleetctl("relabel --model mbra-small-000000000000 --all");
  EXPECT_EQ(r.rc, 1);
  EXPECT_NE(ReadFile(Log()).find("mbra-small-000000000000"), std::string::npos);
  r = Fleetctl("relabel --model ../../etc --all");
  EXPECT_EQ(r.rc, 1);
  r = Fleetctl("models show nope");
  EXPECT_EQ(r.rc, 1);
}

}  // namespace
}  // namespace erz::it::learning_pipeline_test
