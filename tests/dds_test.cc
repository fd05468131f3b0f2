// Integration test of the DDS layer across processes: build/bin/dds-probe publishes in one
// process and subscribes in another, over deploy/dds/loopback.xml with a discovery tag unique to
// each test, for every topic's QoS preset:
//   - reliable topics whose history holds the whole burst deliver all N samples, in order;
//   - transient-local topics deliver the newest sample to a subscriber that starts after the
//     publisher has written (and still runs);
//   - keep-last-1 topics (best effort or newest-wins) deliver at least one sample;
//   - a subscriber with another tag hears nothing.
#include "common/dds.h"

#include <gtest/gtest.h>
#include <unistd.h>

#include <atomic>
#include <chrono>
#include <filesystem>
#include <nlohmann/json.hpp>
#include <random>
#include <string>
#include <vector>

#include "child_process.h"
#include "it_env.h"

namespace erz::it::dds_test {
namespace {

using namespace std::chrono_literals;
using erz::dds::QosPreset;
using erz::testing::ChildOptions;
using erz::testing::ChildProcess;
using erz::testing::kLoopback;
using erz::testing::UniqueTag;
using nlohmann::json;

const std::string kProbe = std::string(ERZ_BIN_DIR) + "/dds-probe";

// dds-probe on the domain `cyclone_uri` names; the test reads its stdout, its stderr shows in
// the test log.
ChildOptions ProbeOptions(const std::string& cyclone_uri) {
  ChildOptions options;
  options.env["CYCLONEDDS_URI"] = cyclone_uri;
  options.capture_stdout = true;
  return options;
}

// Waits for the probe to exit (reading its stdout); returns its exit code, or -1 if it had to be
// killed after `timeout`.
int Finish(ChildProcess& probe, ChildProcess::Timeout timeout) {
  const int rc = probe.WaitExit(timeout);
  probe.Kill9();
  return rc;
}

// The JSON lines of a probe's stdout.
std::vector<json> JsonLines(const std::string& out) {
  std::vector<json> lines;
  std::size_t start = 0;
  while (start < out.size()) {
    std::size_t end = out.find('\n', start);
    if (end == std::string::npos) end = out.size();
    if (end > start) lines.push_back(json::parse(out.substr(start, end - start)));
    start = end + 1;
  }
  return lines;
}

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
  // The publisher stays a while after its last sample: a fleet-wide reader checks each sample's
  // writer's partition when it takes the sample, and drops one whose writer it can no longer
  // look up (common/dds.h).
  std::vector<std::string> pub_extra = {"--timeout-s", "10", "--linger-s", "3"};
  if (!all) pub_extra.insert(pub_extra.end(), {"--interval-ms", "20"});
  if (preset == QosPreset::kEpisodeChunk) {
    pub_extra.insert(pub_extra.end(),
                     {"--payload-bytes", std::to_string(erz::dds::kMaxChunkPayloadBytes)});
  }

  ChildProcess sub(ProbeArgs("sub", preset, sub_count, "r-live", {"--timeout-s", "10"}),
                   ProbeOptions(uri_));
  ChildProcess pub(ProbeArgs("pub", preset, pub_count, "r-live", pub_extra), ProbeOptions(uri_));
  const int sub_rc = Finish(sub, 15s);
  const int pub_rc = Finish(pub, 15s);
  ASSERT_EQ(sub_rc, 0) << "sub output:\n" << sub.Output();
  EXPECT_EQ(pub_rc, 0) << "pub output:\n" << pub.Output();
  EXPECT_NE(pub.Output().find("\"event\":\"published\""), std::string::npos);

  const std::vector<json> lines = JsonLines(sub.Output());
  ASSERT_EQ(static_cast<int>(lines.size()), sub_count) << sub.Output();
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
  ChildProcess pub(
      ProbeArgs("pub", preset, kBurst, "r-late", {"--wait-readers", "0", "--linger-s", "20"}),
      ProbeOptions(uri_));
  ASSERT_TRUE(pub.WaitForText("\"event\":\"published\"", 10s)) << pub.Output();

  if (!spec.transient_local) {
    // Volatile: nothing written before the subscriber existed may reach it.
    ChildProcess sub(ProbeArgs("sub", preset, 1, "r-late", {"--timeout-s", "1"}),
                     ProbeOptions(uri_));
    EXPECT_NE(Finish(sub, 10s), 0) << "volatile topic replayed history:\n" << sub.Output();
    EXPECT_EQ(sub.Output(), "");
    pub.Terminate(10s);
    return;
  }
  const int kept = HistoryKeeps(preset, kBurst);
  ChildProcess sub(ProbeArgs("sub", preset, kept, "r-late", {"--timeout-s", "10"}),
                   ProbeOptions(uri_));
  ASSERT_EQ(Finish(sub, 15s), 0) << "late subscriber output:\n" << sub.Output();
  pub.Terminate(10s);
  const std::vector<json> lines = JsonLines(sub.Output());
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
  ChildProcess pub(ProbeArgs("pub", QosPreset::kRobotState, 60, "r-tag",
                             {"--wait-readers", "0", "--interval-ms", "25"}),
                   ProbeOptions(erz::dds::CycloneUri(kLoopback, tag_a)));
  ChildProcess other(ProbeArgs("sub", QosPreset::kRobotState, 1, "r-tag", {"--timeout-s", "1.5"}),
                     ProbeOptions(erz::dds::CycloneUri(kLoopback, tag_b)));
  ChildProcess same(ProbeArgs("sub", QosPreset::kRobotState, 1, "r-tag", {"--timeout-s", "10"}),
                    ProbeOptions(erz::dds::CycloneUri(kLoopback, tag_a)));
  EXPECT_EQ(Finish(same, 15s), 0) << "same tag must hear the publisher:\n" << same.Output();
  EXPECT_EQ(Finish(other, 15s), 3) << "another tag heard the publisher:\n" << other.Output();
  EXPECT_EQ(other.Output(), "");
}

TEST(DdsProbeTest, RejectsUnknownTopic) {
  ASSERT_TRUE(std::filesystem::exists(kProbe)) << kProbe;
  ChildProcess probe({kProbe, "sub", "--topic", "no_such_topic", "--count", "1"},
                     ProbeOptions(erz::dds::CycloneUri(kLoopback, UniqueTag())));
  EXPECT_EQ(Finish(probe, 10s), 2);
}

}  // namespace
}  // namespace erz::it::dds_test
