// Integration test of `fleetctl eval` (the closed-loop evaluation) as an operator runs it:
//  - the GPS fallback on one short goal in a held-out world prints the report's JSON shape
//    (policies.gps.goal_success / coverage, trials, worlds, seed), writes its result file, and
//    a rerun reuses it;
//  - a LogoNav policy without a model is refused naming the policy;
//  - a world that an evaluated model learned from is refused (held-out check), by the world
//    seed stored with its training episode's simulator info.
#include <gtest/gtest.h>
#include <unistd.h>

#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <random>
#include <string>

#include "child_process.h"
#include "it_env.h"
#include "storage/eval_truth.h"
#include "storage/store.h"

namespace erz::it::eval_test {
namespace {

using erz::testing::kBin;
namespace fs = std::filesystem;
using Json = nlohmann::json;

class EvalCommandTest : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = fs::temp_directory_path() /
           ("eval_it_" + std::to_string(::getpid()) + "_" + std::to_string(std::random_device{}()));
    fs::create_directories(dir_);
  }
  void TearDown() override {
    std::error_code ec;
    if (!HasFailure()) fs::remove_all(dir_, ec);
  }
  fs::path Data() const { return dir_ / "data"; }
  fs::path Log() const { return dir_ / "stderr.log"; }
  erz::testing::ShellResult Fleetctl(const std::string& args) {
    std::ofstream(Log(), std::ios::trunc).close();
    return erz::testing::RunShell(erz::testing::ShellQuote(kBin + "/fleetctl") + " --data " +
                                      erz::testing::ShellQuote(Data()) + " " + args,
                                  Log());
  }
  std::string Stderr() const { return erz::testing::ReadFileText(Log()); }

  fs::path dir_;
};

// Short goals (10-15 m along the paths) so that the GPS fallback finishes in a few seconds.
const std::string kShort =
    "--worlds 1 --seed 4242 --goals-per-world 1 --routes-per-world 0 --goal-min-m 10 "
    "--goal-max-m 15 --jobs 1";

TEST_F(EvalCommandTest, GpsFallbackReportAndRerun) {
  const auto r = Fleetctl("eval --policies gps " + kShort + " --json");
  ASSERT_EQ(r.rc, 0) << Stderr();
  Json j;
  ASSERT_NO_THROW(j = Json::parse(r.out)) << r.out;
  ASSERT_TRUE(j["policies"].contains("gps")) << j.dump();
  const Json& gps = j["policies"]["gps"];
  ASSERT_TRUE(gps["goal_success"].is_number());
  ASSERT_TRUE(gps["coverage"].is_number());
  EXPECT_GE(gps["goal_success"].get<double>(), 0.0);
  EXPECT_LE(gps["goal_success"].get<double>(), 1.0);
  EXPECT_GT(gps["coverage"].get<double>(), 0.0);  // it drove toward the goal
  EXPECT_LE(gps["coverage"].get<double>(), 1.0);
  EXPECT_EQ(gps["trials"], 1);
  for (const char* k : {"reached", "collisions", "stuck", "timeouts", "geofence", "interventions",
                        "mean_time_to_goal_s", "safety_holds", "model"}) {
    EXPECT_TRUE(gps.contains(k)) << k;
  }
  ASSERT_EQ(j["trials"].size(), 1u);
  const Json& t = j["trials"][0];
  EXPECT_EQ(t["id"], "w4242-goal-0");
  EXPECT_GE(t["path_length_m"].get<double>(), 10.0);
  EXPECT_LE(t["path_length_m"].get<double>(), 15.0);
  const Json& res = t["results"]["gps"];
  EXPECT_TRUE(res["outcome"].is_string());
  EXPECT_DOUBLE_EQ(res["coverage"].get<double>(), gps["coverage"].get<double>());
  EXPECT_EQ(j["seed"], 4242);
  ASSERT_EQ(j["worlds"].size(), 1u);
  EXPECT_EQ(j["worlds"][0]["seed"], 4242);
  const std::string run = j["run"].get<std::string>();
  EXPECT_TRUE(fs::exists(Data() / "eval" / run / "trials" / "w4242-goal-0.gps.json"));
  EXPECT_TRUE(fs::exists(Data() / "eval" / run / "report.json"));
  EXPECT_TRUE(fs::exists(Data() / "eval" / run / "plots" / "w4242-goal-0.png"));
  EXPECT_EQ(j["resumed"], 0);

  // The rerun loads the result instead of driving again; the table names the policy.
  const auto again = Fleetctl("eval --policies gps " + kShort);
  ASSERT_EQ(again.rc, 0) << Stderr();
  EXPECT_NE(again.out.find("gps"), std::string::npos) << again.out;
  EXPECT_NE(again.out.find("GS"), std::string::npos) << again.out;
  EXPECT_NE(Stderr().find("1 results reused"), std::string::npos) << Stderr();
}

TEST_F(EvalCommandTest, RefusesMissingModelsAndTrainingWorlds) {
  // No model trained on raw labels.
  auto r = Fleetctl("eval --policies raw,gps " + kShort);
  EXPECT_EQ(r.rc, 1);
  EXPECT_NE(Stderr().find("policy raw"), std::string::npos) << Stderr();
  r = Fleetctl("eval --policies gps,flying " + kShort);
  EXPECT_EQ(r.rc, 2);
  EXPECT_NE(Stderr().find("flying"), std::string::npos) << Stderr();

  // A LogoNav model (manifest only: the check comes before its weights are read) that trained
  // on an episode recorded in world 4242.
  const std::string id = "logonav-small-0123456789ab";
  fs::create_directories(Data() / "models" / id);
  const Json manifest = {
      {"format", 1},
      {"id", id},
      {"kind", "logonav"},
      {"size", "small"},
      {"architecture", Json::object()},
      {"normalization", Json::object()},
      {"training", Json::object()},
      {"lineage",
       {{"episodes", {{"train", {"ride_1"}}, {"validation", Json::array()}}}, {"labels", "raw"}}},
      {"metrics", Json::object()},
      {"weights_file", "weights.pt"},
      {"weights_sha256", std::string(64, 'a')},
      {"created_unix_s", 1.7e9}};
  std::ofstream(Data() / "models" / id / "manifest.json") << manifest.dump();
  {
    erz::storage::EvalTruthStore truth(Data());
    truth.PutEpisodeInfo("ride_1", {{"world_seed", 4242}});
  }
  r = Fleetctl("eval --policies raw " + kShort);
  EXPECT_EQ(r.rc, 1);
  EXPECT_NE(Stderr().find("4242 is not held out"), std::string::npos) << Stderr();
  EXPECT_NE(Stderr().find("ride_1"), std::string::npos) << Stderr();
  EXPECT_FALSE(fs::exists(Data() / "eval"));  // nothing ran
}

}  // namespace
}  // namespace erz::it::eval_test
