// Integration test of teleop over DDS with real processes: erz-sim --teleop dds (one rover, one
// scripted gamer, random port base), an edge agent for rover-0 and ingest with a temp --data
// dir, all on loopback DDS with their own discovery Tag. The gamer's commands must reach the
// rover only through the agent: the rover moves, and the controls recorded (the agent's spool
// or the ingest store) carry the gamer's send times (TeleopCommand.sent_unix_s, within the run)
// with apply times later than them.
#include <fcntl.h>
#include <gtest/gtest.h>
#include <poll.h>
#include <signal.h>
#include <spawn.h>
#include <sys/wait.h>
#include <unistd.h>

#include <chrono>
#include <cmath>
#include <cstring>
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

#include "common/http.h"
#include "edge/spool.h"
#include "storage/store.h"
#include "test_ports.h"

extern char** environ;

namespace {

using namespace std::chrono_literals;
namespace fs = std::filesystem;
using Json = nlohmann::json;
using Clock = std::chrono::steady_clock;

const fs::path kLoopback = fs::path(ERZ_SOURCE_DIR) / "deploy" / "dds" / "loopback.xml";

double UnixNow() {
  return std::chrono::duration<double>(std::chrono::system_clock::now().time_since_epoch()).count();
}

// A child process with stdout and stderr on a pipe and extra environment variables; killed
// (SIGKILL) on destruction unless it was terminated already.
class Proc {
 public:
  Proc(std::vector<std::string> args, const std::map<std::string, std::string>& env) {
    int fds[2];
    if (::pipe2(fds, O_CLOEXEC) != 0) throw std::runtime_error("pipe2 failed");
    posix_spawn_file_actions_t actions;
    posix_spawn_file_actions_init(&actions);
    posix_spawn_file_actions_adddup2(&actions, fds[1], STDOUT_FILENO);
    posix_spawn_file_actions_adddup2(&actions, fds[1], STDERR_FILENO);
    std::vector<std::string> env_storage;
    for (char** e = environ; *e != nullptr; ++e) {
      const std::string kv = *e;
      const std::string key = kv.substr(0, kv.find('='));
      if (env.count(key) == 0 && key != "CYCLONEDDS_URI") env_storage.push_back(kv);
    }
    for (const auto& [k, v] : env) env_storage.push_back(k + "=" + v);
    std::vector<char*> argv, envp;
    for (std::string& a : args) argv.push_back(a.data());
    argv.push_back(nullptr);
    for (std::string& e : env_storage) envp.push_back(e.data());
    envp.push_back(nullptr);
    const int rc = posix_spawn(&pid_, argv[0], &actions, nullptr, argv.data(), envp.data());
    posix_spawn_file_actions_destroy(&actions);
    ::close(fds[1]);
    if (rc != 0) {
      ::close(fds[0]);
      throw std::runtime_error("posix_spawn(" + args[0] + "): " + std::strerror(rc));
    }
    out_ = fds[0];
    ::fcntl(out_, F_SETFL, O_NONBLOCK);
  }
  ~Proc() {
    if (pid_ > 0) {
      ::kill(pid_, SIGKILL);
      ::waitpid(pid_, nullptr, 0);
    }
    if (out_ >= 0) ::close(out_);
  }
  Proc(const Proc&) = delete;
  Proc& operator=(const Proc&) = delete;

  // Reads what the child printed so far (without blocking) and returns all of it.
  const std::string& Output() {
    char buf[4096];
    ssize_t n = 0;
    while ((n = ::read(out_, buf, sizeof buf)) > 0)
      output_.append(buf, static_cast<std::size_t>(n));
    return output_;
  }
  bool WaitForText(const std::string& text, double timeout_s) {
    const auto deadline = Clock::now() + std::chrono::duration<double>(timeout_s);
    while (Clock::now() < deadline) {
      if (Output().find(text) != std::string::npos) return true;
      pollfd p{out_, POLLIN, 0};
      ::poll(&p, 1, 50);
    }
    return Output().find(text) != std::string::npos;
  }
  // SIGTERM, then SIGKILL after timeout_s; returns the exit status (-1 when killed).
  int Terminate(double timeout_s) {
    if (pid_ <= 0) return -1;
    ::kill(pid_, SIGTERM);
    const auto deadline = Clock::now() + std::chrono::duration<double>(timeout_s);
    int status = 0;
    while (Clock::now() < deadline) {
      if (::waitpid(pid_, &status, WNOHANG) == pid_) {
        pid_ = -1;
        return WIFEXITED(status) ? WEXITSTATUS(status) : -1;
      }
      Output();
      std::this_thread::sleep_for(20ms);
    }
    ::kill(pid_, SIGKILL);
    ::waitpid(pid_, nullptr, 0);
    pid_ = -1;
    return -1;
  }

 private:
  pid_t pid_ = -1;
  int out_ = -1;
  std::string output_;
};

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
        records = erz::edge::Spool::ParseChunk(bytes.str());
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
  const int base = erz::testing::PickPortBase(2);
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
  const std::map<std::string, std::string> env{{"ERZ_DDS_TAG", tag}};
  const std::string bin = ERZ_BIN_DIR;
  const double t0_unix_s = UnixNow();

  // Declared in this order so that they are killed in reverse (agent first) on any failure.
  Proc ingest({bin + "/ingest", "--data", (dir / "data").string(), "--dds-config",
               kLoopback.string(), "--log-level", "warn"},
              env);
  Proc sim({bin + "/erz-sim", "--rovers", "1", "--gamers", "1", "--teleop", "dds", "--dds-config",
            kLoopback.string(), "--realtime-factor", "2", "--http-port-base", std::to_string(base),
            "--seed", "3", "--front-size", "320x180", "--log-level", "warn"},
           env);
  ASSERT_TRUE(sim.WaitForText("erz-sim ready", 15)) << sim.Output();
  EXPECT_NE(sim.Output().find("rover-0 expects an edge agent"), std::string::npos) << sim.Output();
  Proc agent({bin + "/edge-agent", "--robot-id", "rover-0", "--sdk-url",
              "http://127.0.0.1:" + std::to_string(base), "--spool", (dir / "spool").string(),
              "--dds-config", kLoopback.string(), "--log-level", "warn"},
             env);
  ASSERT_TRUE(agent.WaitForText("edge-agent ready", 10)) << agent.Output();

  erz::http::Client sim_api("http://127.0.0.1:" + std::to_string(base - 1));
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

  EXPECT_EQ(agent.Terminate(5), 0) << agent.Output();
  EXPECT_EQ(sim.Terminate(5), 0) << sim.Output();
  EXPECT_EQ(ingest.Terminate(5), 0) << ingest.Output();
}

}  // namespace
