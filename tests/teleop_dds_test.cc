// Integration test of teleop over DDS with real processes: erz-sim --teleop dds (one rover, one
// scripted gamer, random port base), an edge agent for rover-0 and ingest with a temp --data
// dir, all on loopback DDS with their own discovery Tag. The gamer's commands must reach the
// rover only through the agent: the rover moves, and the controls recorded (the agent's spool
// or the ingest store) carry the gamer's send times (TeleopCommand.sent_unix_s, within the run)
// with apply times later than them.
#include <gtest/gtest.h>
#include <unistd.h>

#include <chrono>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <iomanip>
#include <iostream>
#include <limits>
#include <map>
#include <optional>
#include <random>
#include <sstream>
#include <string>
#include <thread>
#include <vector>

#include "child_process.h"
#include "common/http.h"
#include "edge/spool.h"
#include "it_env.h"
#include "storage/store.h"
#include "test_ports.h"

namespace erz::it::teleop_dds_test {
namespace {

using namespace std::chrono_literals;
namespace fs = std::filesystem;
using Json = nlohmann::json;
using Clock = std::chrono::steady_clock;
using erz::testing::ChildOptions;
using erz::testing::ChildProcess;
using erz::testing::kLoopback;
using erz::testing::UnixNow;

constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();

struct ControlRow {
  double sent_unix_s, applied_unix_s;
};

// kControl records in the agent's spool: sealed chunks and the open part (cut at a torn tail).
std::vector<ControlRow> SpoolControls(const fs::path& spool) {
  std::vector<ControlRow> rows;
  std::error_code ec;
  for (const char* sub : {"outbox", "open"}) {
    for (const auto& entry : fs::directory_iterator(spool / sub, ec)) {
      std::ifstream in(entry.path(), std::ios::binary);
      std::stringstream bytes;
      bytes << in.rdbuf();
      std::vector<erz::edge::Record> records;
      try {
        records = erz::edge::ParseChunk(bytes.str());
      } catch (const std::exception&) {
        continue;  // being written (a torn last record): look again later
      }
      for (const auto& r : records) {
        if (r.type != erz::edge::RecordType::kControl) continue;
        const Json j = Json::parse(r.payload);
        if (j.value("source", "") != "teleop" && j.value("source", "") != "") continue;
        rows.push_back({j.value("sent_unix_s", kNaN), j.value("applied_unix_s", kNaN)});
      }
    }
  }
  return rows;
}

// ControlSample rows of rover-0's teleop episodes in the ingest store.
std::vector<ControlRow> StoreControls(const fs::path& data) {
  std::vector<ControlRow> rows;
  if (!fs::exists(data / "fleet.db")) return rows;
  try {
    auto store = erz::storage::OpenStore(data);
    erz::storage::EpisodeFilter filter;
    filter.robot_id = "rover-0";
    filter.source = "teleop";
    for (const auto& e : store->ListEpisodes(filter)) {
      for (const auto& c : store->ReadControl(e.id))
        rows.push_back({c.sent_unix_s, c.applied_unix_s});
    }
  } catch (const std::exception&) {
    // ingest may be creating the database right now: look again later
  }
  return rows;
}

TEST(TeleopDdsTest, GamerDrivesThroughEdgeAgentAndTheRelayedCommandsAreRecorded) {
  std::mt19937 rng(std::random_device{}());
  const std::string tag =
      "teleop-it-" + std::to_string(::getpid()) + "-" + std::to_string(rng() % 100000);
  const fs::path dir = fs::temp_directory_path() / tag;
  fs::create_directories(dir);
  struct Cleanup {
    fs::path dir;
    ~Cleanup() {
      std::error_code ec;
      fs::remove_all(dir, ec);
    }
  } cleanup{dir};
  // Each process's stdout and stderr on one pipe, on this test's DDS tag.
  ChildOptions options;
  options.env = {{"ERZ_DDS_TAG", tag}};
  options.unset_env = {"CYCLONEDDS_URI"};
  options.capture_stdout = options.capture_stderr = true;
  const std::string bin = ERZ_BIN_DIR;
  const double t0_unix_s = UnixNow();

  // Declared in this order so that they are killed in reverse (agent first) on any failure.
  ChildProcess ingest({bin + "/ingest", "--data", (dir / "data").string(), "--dds-config",
                       kLoopback.string(), "--log-level", "warn"},
                      options);
  ChildProcess sim(
      {bin + "/erz-sim", "--rovers", "1", "--gamers", "1", "--teleop", "dds", "--dds-config",
       kLoopback.string(), "--realtime-factor", "2", "--http-port-base", "0",
       "--seed", "3", "--front-size", "320x180", "--log-level", "warn"},
      options);
  ASSERT_TRUE(sim.WaitForText("erz-sim ready", 15s)) << sim.Output();
  EXPECT_NE(sim.Output().find("rover-0 expects an edge agent"), std::string::npos) << sim.Output();
  const erz::testing::SimPorts ports = erz::testing::ParseSimPorts(sim.Output());
  ChildProcess agent(
      {bin + "/edge-agent", "--robot-id", "rover-0", "--sdk-url",
       ports.RoverUrl(0), "--spool", (dir / "spool").string(),
       "--dds-config", kLoopback.string(), "--log-level", "warn"},
      options);
  ASSERT_TRUE(agent.WaitForText("edge-agent ready", 10s)) << agent.Output();

  erz::http::Client sim_api(ports.SimUrl());
  const Json start = sim_api.Get("/sim/truth?rover=0").JsonBody();
  double moved_m = 0;
  std::map<std::pair<double, double>, ControlRow> seen;
  const auto deadline = Clock::now() + 15s;
  while (Clock::now() < deadline) {
    const Json now = sim_api.Get("/sim/truth?rover=0").JsonBody();
    moved_m = std::hypot(now.at("x_m").get<double>() - start.at("x_m").get<double>(),
                         now.at("y_m").get<double>() - start.at("y_m").get<double>());
    // The spool deletes chunks once ingest acks them, so collect what it and the store showed.
    for (const ControlRow& r : SpoolControls(dir / "spool"))
      seen[{r.sent_unix_s, r.applied_unix_s}] = r;
    for (const ControlRow& r : StoreControls(dir / "data"))
      seen[{r.sent_unix_s, r.applied_unix_s}] = r;
    if (moved_m > 2.0 && seen.size() >= 20) break;
    std::this_thread::sleep_for(250ms);
  }
  const double t1_unix_s = UnixNow();
  std::vector<ControlRow> rows;
  for (const auto& [key, r] : seen) rows.push_back(r);
  std::cout << "control records seen (spool and ingest store): " << rows.size() << "\n";
  EXPECT_GT(moved_m, 2.0) << "the rover hardly moved; agent output:\n" << agent.Output();
  ASSERT_GE(rows.size(), 20u) << "agent output:\n"
                              << agent.Output() << "\ningest:\n"
                              << ingest.Output();
  for (const ControlRow& r : rows) {
    // The gamer's send time, inside this run; applied after it, within the relay's 10 Hz period
    // plus an HTTP round trip.
    ASSERT_TRUE(std::isfinite(r.sent_unix_s) && std::isfinite(r.applied_unix_s));
    EXPECT_GE(r.sent_unix_s, t0_unix_s)
        << std::setprecision(17) << r.sent_unix_s << " " << r.applied_unix_s << " " << t1_unix_s;
    EXPECT_LE(r.sent_unix_s, t1_unix_s);
    EXPECT_GT(r.applied_unix_s, r.sent_unix_s)
        << std::setprecision(17) << r.sent_unix_s << " " << r.applied_unix_s << " " << t1_unix_s;
    EXPECT_LT(r.applied_unix_s - r.sent_unix_s, 1.0);
  }

  EXPECT_EQ(agent.Terminate(5s), 0) << agent.Output();
  EXPECT_EQ(sim.Terminate(5s), 0) << sim.Output();
  EXPECT_EQ(ingest.Terminate(5s), 0) << ingest.Output();
}

}  // namespace
}  // namespace erz::it::teleop_dds_test
