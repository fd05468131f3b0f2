// Tests of the mission ledger (edge/mission_ledger.h) on a temp dir.
#include "edge/mission_ledger.h"

#include <gtest/gtest.h>
#include <unistd.h>

#include <filesystem>
#include <fstream>
#include <random>
#include <string>

namespace erz::edge {
namespace {

namespace fs = std::filesystem;

class MissionLedgerTest : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = fs::temp_directory_path() / ("erz_ledger_test_" + std::to_string(::getpid()) + "_" +
                                        std::to_string(std::random_device{}()));
    fs::create_directories(dir_);
  }
  void TearDown() override {
    std::error_code ec;
    fs::remove_all(dir_, ec);
  }
  fs::path dir_;
};

TEST_F(MissionLedgerTest, RoundTripsAcrossARestart) {
  MissionLedger l;
  l.Add({"m-1", 1, 100.5});
  l.Add({"m-1", 2, 101.0});
  l.estop = true;
  l.running = "m-2";
  l.Save(dir_ / "missions.json");
  std::string error;
  const MissionLedger back = MissionLedger::Load(dir_ / "missions.json", &error);
  EXPECT_EQ(error, "");
  EXPECT_TRUE(back.Handled({"m-1", 1, 100.5}));
  EXPECT_TRUE(back.Handled({"m-1", 2, 101.0}));
  EXPECT_FALSE(back.Handled({"m-1", 1, 100.6}));  // another send of the same op is new
  EXPECT_TRUE(back.estop);
  EXPECT_EQ(back.running, "m-2");
}

TEST_F(MissionLedgerTest, KeepsOnlyTheNewestCommands) {
  MissionLedger l;
  for (std::size_t i = 0; i < kHandledCommandsKept + 10; ++i) {
    l.Add({"m-" + std::to_string(i), 1, 0});
  }
  EXPECT_EQ(l.handled.size(), kHandledCommandsKept);
  EXPECT_FALSE(l.Handled({"m-9", 1, 0}));
  EXPECT_TRUE(l.Handled({"m-10", 1, 0}));
}

TEST_F(MissionLedgerTest, MissingFileIsAnEmptyLedger) {
  std::string error = "stale";
  const MissionLedger l = MissionLedger::Load(dir_ / "none.json", &error);
  EXPECT_EQ(error, "");
  EXPECT_FALSE(l.estop);
  EXPECT_TRUE(l.handled.empty());
}

// A corrupt ledger may have held a latched e-stop: it fails safe, latched, and says why.
TEST_F(MissionLedgerTest, UnreadableFileFailsSafeWithTheEStopLatched) {
  std::ofstream(dir_ / "missions.json") << R"({"handled": [["m-1", 1]], "estop": fal)";
  std::string error;
  const MissionLedger l = MissionLedger::Load(dir_ / "missions.json", &error);
  EXPECT_TRUE(l.estop);
  EXPECT_TRUE(l.handled.empty());
  EXPECT_NE(error.find("missions.json is unreadable"), std::string::npos) << error;
}

}  // namespace
}  // namespace erz::edge
