// Integration test of the DDS layer across processes: build/bin/dds-probe publishes in one
// process and subscribes in another, over deploy/dds/loopback.xml with a discovery tag unique to
// each test, for every topic's QoS preset:
//   - reliable topics whose history holds the whole burst deliver all N samples, in order;
//   - transient-local topics deliver the newest sample to a subscriber that starts after the
//     publisher has written (and still runs);
//   - keep-last-1 topics (best effort or newest-wins) deliver at least one sample;
//   - a subscriber with another tag hears nothing.
#include "common/dds.h"

#include <fcntl.h>
#include <gtest/gtest.h>
#include <poll.h>
#include <signal.h>
#include <spawn.h>
#include <sys/wait.h>
#include <unistd.h>

#include <atomic>
#include <chrono>
#include <cstring>
#include <filesystem>
#include <nlohmann/json.hpp>
#include <random>
#include <string>
#include <thread>
#include <vector>

extern char** environ;

namespace {

using namespace std::chrono_literals;
using erz::dds::QosPreset;
using nlohmann::json;

const std::string kProbe = std::string(ERZ_BIN_DIR) + "/dds-probe";
const std::filesystem::path kLoopback =
    std::filesystem::path(ERZ_SOURCE_DIR) / "deploy" / "dds" / "loopback.xml";

// A tag no other test (in this or another process) uses: parallel ctest runs of the same test
// must not hear each other.
std::string UniqueTag() {
  static std::atomic<int> counter{0};
  std::random_device rd;
  return "it-" + std::to_string(::getpid()) + "-" + std::to_string(counter++) + "-" +
         std::to_string(rd() % 100000);
}

// A child process whose stdout we read through a pipe; stderr is inherited (shows in test logs).
class Child {
 public:
  Child(const std::vector<std::string>& args, const std::string& cyclone_uri) {
    int fds[2];
    if (::pipe2(fds, O_CLOEXEC) != 0) throw std::runtime_error("pipe2 failed");
    posix_spawn_file_actions_t actions;
    posix_spawn_file_actions_init(&actions);
    posix_spawn_file_actions_adddup2(&actions, fds[1], STDOUT_FILENO);
    std::vector<std::string> env_storage;
    for (char** e = environ; *e != nullptr; ++e) {
      if (std::strncmp(*e, "CYCLONEDDS_URI=", 15) != 0) env_storage.emplace_back(*e);
    }
    env_storage.push_back("CYCLONEDDS_URI=" + cyclone_uri);
    std::vector<char*> argv, envp;
    for (const std::string& a : args) argv.push_back(const_cast<char*>(a.c_str()));
    argv.push_back(nullptr);
    for (std::string& e : env_storage) envp.push_back(e.data());
    envp.push_back(nullptr);
    const int rc = posix_spawn(&pid_, args[0].c_str(), &actions, nullptr, argv.data(), envp.data());
    posix_spawn_file_actions_destroy(&actions);
    ::close(fds[1]);
    if (rc != 0) {
      ::close(fds[0]);
      throw std::runtime_error("posix_spawn(" + args[0] + "): " + std::strerror(rc));
    }
    out_fd_ = fds[0];
  }
  ~Child() {
    if (pid_ > 0) {
      ::kill(pid_, SIGKILL);
      ::waitpid(pid_, nullptr, 0);
    }
    if (out_fd_ >= 0) ::close(out_fd_);
  }
  Child(const Child&) = delete;
  Child& operator=(const Child&) = delete;

  // Reads stdout until `needle` appears (true) or EOF / timeout (false).
  bool ReadUntil(const std::string& needle, std::chrono::milliseconds timeout) {
    const auto until = std::chrono::steady_clock::now() + timeout;
    while (out_.find(needle) == std::string::npos) {
      if (!ReadSome(until)) return false;
    }
    return true;
  }

  // Reads stdout to EOF and reaps the process; returns its exit code, or -1 if it had to be
  // killed after `timeout`.
  int Finish(std::chrono::milliseconds timeout) {
    const auto until = std::chrono::steady_clock::now() + timeout;
    while (ReadSome(until)) {
    }
    int status = 0;
    while (true) {
      const pid_t r = ::waitpid(pid_, &status, WNOHANG);
      if (r == pid_) break;
      if (std::chrono::steady_clock::now() >= until) {
        ::kill(pid_, SIGKILL);
        ::waitpid(pid_, &status, 0);
        pid_ = -1;
        return -1;
      }
      std::this_thread::sleep_for(10ms);
    }
    pid_ = -1;
    return WIFEXITED(status) ? WEXITSTATUS(status) : -1;
  }

  void Terminate() {
    if (pid_ > 0) {
      ::kill(pid_, SIGTERM);
      ::waitpid(pid_, nullptr, 0);
      pid_ = -1;
    }
  }

  const std::string& output() const { return out_; }

  // The JSON lines of stdout.
  std::vector<json> Lines() const {
    std::vector<json> lines;
    std::size_t start = 0;
    while (start < out_.size()) {
      std::size_t end = out_.find('\n', start);
      if (end == std::string::npos) end = out_.size();
      if (end > start) lines.push_back(json::parse(out_.substr(start, end - start)));
      start = end + 1;
    }
    return lines;
  }

 private:
  // One read of stdout; false on EOF or when `until` has passed.
  bool ReadSome(std::chrono::steady_clock::time_point until) {
    const auto left = std::chrono::duration_cast<std::chrono::milliseconds>(
        until - std::chrono::steady_clock::now());
    if (left.count() <= 0) return false;
    pollfd p{out_fd_, POLLIN, 0};
    if (::poll(&p, 1, static_cast<int>(left.count())) <= 0) return false;
    char buf[4096];
    const ssize_t n = ::read(out_fd_, buf, sizeof buf);
    if (n <= 0) return false;
    out_.append(buf, static_cast<std::size_t>(n));
    return true;
  }

  pid_t pid_ = -1;
  int out_fd_ = -1;
  std::string out_;
};

std::vector<std::string> ProbeArgs(const std::string& mode, QosPreset preset, int count,
                                   const std::string& robot_id,
                                   std::vector<std::string> extra = {}) {
  std::vector<std::string> args = {kProbe,       mode,
                                   "--topic",    std::string(erz::dds::Name(preset)),
                                   "--count",    std::to_string(count),
                                   "--robot-id", robot_id};
  args.insert(args.end(), extra.begin(), extra.end());
  return args;
}

// How many samples of a burst the topic's history keeps for one robot.
int HistoryKeeps(QosPreset preset, int burst) {
  const erz::dds::QosSpec& spec = erz::dds::Spec(preset);
  return spec.keep_all ? burst : std::min(burst, static_cast<int>(spec.depth));
}

class DdsPresetTest : public ::testing::TestWithParam<QosPreset> {
 protected:
  void SetUp() override {
    ASSERT_TRUE(std::filesystem::exists(kProbe)) << kProbe << " missing: build target dds-probe";
    uri_ = erz::dds::CycloneUri(kLoopback, UniqueTag());
  }
  std::string uri_;
};

TEST_P(DdsPresetTest, LiveSubscriberReceives) {
  const QosPreset preset = GetParam();
  const erz::dds::QosSpec& spec = erz::dds::Spec(preset);
  constexpr int kBurst = 5;
  // Topics that keep the whole burst must deliver all of it; keep-last-1 topics only promise
  // the newest, so the publisher repeats for a while and one sample is enough.
  const bool all = spec.reliable && HistoryKeeps(preset, kBurst) == kBurst;
  const int pub_count = all ? kBurst : 20;
  const int sub_count = all ? kBurst : 1;
  std::vector<std::string> pub_extra = {"--timeout-s", "10"};
  if (!all) pub_extra.insert(pub_extra.end(), {"--interval-ms", "20"});
  if (preset == QosPreset::kEpisodeChunk) {
    pub_extra.insert(pub_extra.end(),
                     {"--payload-bytes", std::to_string(erz::dds::kMaxChunkPayloadBytes)});
  }

  Child sub(ProbeArgs("sub", preset, sub_count, "r-live", {"--timeout-s", "10"}), uri_);
  Child pub(ProbeArgs("pub", preset, pub_count, "r-live", pub_extra), uri_);
  const int sub_rc = sub.Finish(15s);
  const int pub_rc = pub.Finish(15s);
  ASSERT_EQ(sub_rc, 0) << "sub output:\n" << sub.output();
  EXPECT_EQ(pub_rc, 0) << "pub output:\n" << pub.output();
  EXPECT_NE(pub.output().find("\"event\":\"published\""), std::string::npos);

  const std::vector<json> lines = sub.Lines();
  ASSERT_EQ(static_cast<int>(lines.size()), sub_count) << sub.output();
  for (const json& line : lines) EXPECT_EQ(line.at("robot_id"), "r-live");
  if (all) {
    for (int i = 0; i < kBurst; ++i) EXPECT_EQ(lines[i].at("index"), i + 1) << "in order";
  } else {
    const int index = lines[0].at("index");
    EXPECT_GE(index, 1);
    EXPECT_LE(index, pub_count);
  }
  if (preset == QosPreset::kEpisodeChunk) {
    for (const json& line : lines) {
      EXPECT_EQ(line.at("payload_bytes"), erz::dds::kMaxChunkPayloadBytes);
      EXPECT_TRUE(line.at("sha256_ok").get<bool>()) << line.dump();
    }
  }
}

TEST_P(DdsPresetTest, LateSubscriberGetsHistoryOnlyWhenTransientLocal) {
  const QosPreset preset = GetParam();
  const erz::dds::QosSpec& spec = erz::dds::Spec(preset);
  constexpr int kBurst = 3;
  Child pub(ProbeArgs("pub", preset, kBurst, "r-late", {"--wait-readers", "0", "--linger-s", "20"}),
            uri_);
  ASSERT_TRUE(pub.ReadUntil("\"event\":\"published\"", 10s)) << pub.output();

  if (!spec.transient_local) {
    // Volatile: nothing written before the subscriber existed may reach it.
    Child sub(ProbeArgs("sub", preset, 1, "r-late", {"--timeout-s", "1"}), uri_);
    EXPECT_NE(sub.Finish(10s), 0) << "volatile topic replayed history:\n" << sub.output();
    EXPECT_EQ(sub.output(), "");
    pub.Terminate();
    return;
  }
  const int kept = HistoryKeeps(preset, kBurst);
  Child sub(ProbeArgs("sub", preset, kept, "r-late", {"--timeout-s", "10"}), uri_);
  ASSERT_EQ(sub.Finish(15s), 0) << "late subscriber output:\n" << sub.output();
  pub.Terminate();
  const std::vector<json> lines = sub.Lines();
  ASSERT_EQ(static_cast<int>(lines.size()), kept);
  for (int i = 0; i < kept; ++i) EXPECT_EQ(lines[i].at("index"), kBurst - kept + 1 + i);
  EXPECT_EQ(lines.back().at("index"), kBurst) << "the newest sample must be among them";
}

INSTANTIATE_TEST_SUITE_P(AllPresets, DdsPresetTest, ::testing::ValuesIn(erz::dds::kAllQosPresets),
                         [](const ::testing::TestParamInfo<QosPreset>& param_info) {
                           return std::string(erz::dds::Name(param_info.param));
                         });

TEST(DdsTagTest, DifferentTagsDoNotHearEachOther) {
  ASSERT_TRUE(std::filesystem::exists(kProbe)) << kProbe;
  const std::string tag_a = UniqueTag();
  const std::string tag_b = UniqueTag();
  Child pub(ProbeArgs("pub", QosPreset::kRobotState, 60, "r-tag",
                      {"--wait-readers", "0", "--interval-ms", "25"}),
            erz::dds::CycloneUri(kLoopback, tag_a));
  Child other(ProbeArgs("sub", QosPreset::kRobotState, 1, "r-tag", {"--timeout-s", "1.5"}),
              erz::dds::CycloneUri(kLoopback, tag_b));
  Child same(ProbeArgs("sub", QosPreset::kRobotState, 1, "r-tag", {"--timeout-s", "10"}),
             erz::dds::CycloneUri(kLoopback, tag_a));
  EXPECT_EQ(same.Finish(15s), 0) << "same tag must hear the publisher:\n" << same.output();
  EXPECT_EQ(other.Finish(15s), 3) << "another tag heard the publisher:\n" << other.output();
  EXPECT_EQ(other.output(), "");
}

TEST(DdsProbeTest, RejectsUnknownTopic) {
  ASSERT_TRUE(std::filesystem::exists(kProbe)) << kProbe;
  Child probe({kProbe, "sub", "--topic", "no_such_topic", "--count", "1"},
              erz::dds::CycloneUri(kLoopback, UniqueTag()));
  EXPECT_EQ(probe.Finish(10s), 2);
}

}  // namespace
