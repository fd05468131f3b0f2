// Unit tests of common/dds.h: QoS presets, in-process writer -> reader round trips of every
// fleet type, 1 MiB chunks, history/durability/deadline behaviour, field helpers, bad input.
// Every test runs its own participant on loopback with a discovery tag unique to the process,
// so parallel test processes (and other programs on the machine) cannot interfere.
#include "common/dds.h"

#include <gtest/gtest.h>
#include <unistd.h>

#include <chrono>
#include <cmath>
#include <cstring>
#include <fstream>
#include <map>
#include <random>
#include <set>
#include <spdlog/sinks/ostream_sink.h>
#include <spdlog/spdlog.h>
#include <sstream>
#include <thread>

#include "common/sha256.h"

namespace erz::dds {
namespace {

using namespace std::chrono_literals;

constexpr const char* kLoopbackXml = R"(<CycloneDDS><Domain Id="any">
  <General><Interfaces><NetworkInterface name="lo"/></Interfaces>
    <AllowMulticast>false</AllowMulticast></General>
  <Discovery><ParticipantIndex>auto</ParticipantIndex>
    <MaxAutoParticipantIndex>100</MaxAutoParticipantIndex>
    <Peers><Peer Address="127.0.0.1"/></Peers></Discovery>
</Domain></CycloneDDS>)";

std::string UniqueTag() {
  std::random_device rd;
  return "unit-" + std::to_string(::getpid()) + "-" + std::to_string(rd() % 1000000);
}

class DdsTest : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = std::filesystem::temp_directory_path() / ("erz_dds_test_" + UniqueTag());
    std::filesystem::create_directories(dir_);
    config_ = dir_ / "loopback.xml";
    std::ofstream(config_) << kLoopbackXml;
    participant_ = std::make_unique<Participant>(
        ParticipantOptions{.domain_id = 0, .config = CycloneUri(config_, UniqueTag())});
  }
  void TearDown() override {
    participant_.reset();
    std::filesystem::remove_all(dir_);
  }

  // Waits for data and takes everything, up to `want` samples or 2 s.
  template <typename T>
  std::vector<Sample<T>> TakeSome(Reader<T>& reader, std::size_t want) {
    std::vector<Sample<T>> out;
    const auto until = std::chrono::steady_clock::now() + 2s;
    while (out.size() < want && std::chrono::steady_clock::now() < until) {
      if (!WaitFor(reader, 100ms)) continue;
      for (Sample<T>& s : reader.Take()) out.push_back(std::move(s));
    }
    return out;
  }

  std::filesystem::path dir_;
  std::filesystem::path config_;
  std::unique_ptr<Participant> participant_;
};

// Robot r1's writer (the robot Fill's samples are about) of a robot-scoped topic; the one writer
// of model_release.
template <typename T>
std::unique_ptr<Writer<T>> R1Writer(const Participant& participant) {
  if constexpr (TopicTraits<T>::kRobotScoped) {
    return std::make_unique<Writer<T>>(participant, ForRobot{"r1"});
  } else {
    return std::make_unique<Writer<T>>(participant);
  }
}

// --- one sample of each type, numbered n, and a check that a received one matches ---

const std::string kSha(64, 'e');

void Fill(erz_fleet_RobotState& s, uint32_t n) {
  Assign(s.robot_id, "r1");
  s.t_unix_s = 1.7e9 + n;
  s.lat_deg = 37.5;
  s.lon_deg = -122.25;
  s.fix = erz_fleet_FIX_RTK_FIXED;
  s.heading_rad = -1.25;
  s.battery_pct = 55.5;
  s.speed_mps = 1.25;
  s.mode = erz_fleet_MODE_MISSION;
  Assign(s.mission_id, "m-" + std::to_string(n));
  Assign(s.model_version, "logonav-7");
  Assign(s.issues, {"gps degraded", "battery low"});
}
void Expect(const erz_fleet_RobotState& s, uint32_t n) {
  EXPECT_EQ(View(s.robot_id), "r1");
  EXPECT_EQ(s.t_unix_s, 1.7e9 + n);
  EXPECT_EQ(s.lat_deg, 37.5);
  EXPECT_EQ(s.lon_deg, -122.25);
  EXPECT_EQ(s.fix, erz_fleet_FIX_RTK_FIXED);
  EXPECT_EQ(s.heading_rad, -1.25);
  EXPECT_EQ(s.battery_pct, 55.5);
  EXPECT_EQ(s.speed_mps, 1.25);
  EXPECT_EQ(ToString(s.mode), "mission");
  EXPECT_EQ(View(s.mission_id), "m-" + std::to_string(n));
  EXPECT_EQ(View(s.model_version), "logonav-7");
  EXPECT_EQ(ToStrings(s.issues), (std::vector<std::string>{"gps degraded", "battery low"}));
}
uint32_t Index(const erz_fleet_RobotState& s) { return static_cast<uint32_t>(s.t_unix_s - 1.7e9); }

void Fill(erz_fleet_CameraFrame& s, uint32_t n) {
  Assign(s.robot_id, "r1");
  s.camera = erz_fleet_CAMERA_REAR;
  s.t_unix_s = 12.5;
  s.seq = n;
  s.width = 1024;
  s.height = 576;
  Assign(s.jpeg, std::string_view("\xff\xd8jpeg\0bytes\xff\xd9", 15));
}
void Expect(const erz_fleet_CameraFrame& s, uint32_t n) {
  EXPECT_EQ(View(s.robot_id), "r1");
  EXPECT_EQ(ToString(s.camera), "rear");
  EXPECT_EQ(s.t_unix_s, 12.5);
  EXPECT_EQ(s.seq, n);
  EXPECT_EQ(s.width, 1024);
  EXPECT_EQ(s.height, 576);
  const std::vector<uint8_t> jpeg = ToBytes(s.jpeg);
  EXPECT_EQ(std::string(jpeg.begin(), jpeg.end()), std::string("\xff\xd8jpeg\0bytes\xff\xd9", 15));
}
uint32_t Index(const erz_fleet_CameraFrame& s) { return s.seq; }

void Fill(erz_fleet_TeleopCommand& s, uint32_t n) {
  Assign(s.robot_id, "r1");
  Assign(s.session_id, "gamer-42");
  s.seq = n;
  s.sent_unix_s = 99.25;
  s.linear = 0.75;
  s.angular = -0.5;
  s.lamp = true;
}
void Expect(const erz_fleet_TeleopCommand& s, uint32_t n) {
  EXPECT_EQ(View(s.robot_id), "r1");
  EXPECT_EQ(View(s.session_id), "gamer-42");
  EXPECT_EQ(s.seq, n);
  EXPECT_EQ(s.sent_unix_s, 99.25);
  EXPECT_EQ(s.linear, 0.75);
  EXPECT_EQ(s.angular, -0.5);
  EXPECT_TRUE(s.lamp);
}
uint32_t Index(const erz_fleet_TeleopCommand& s) { return s.seq; }

void Fill(erz_fleet_EpisodeChunk& s, uint32_t n) {
  Assign(s.robot_id, "r1");
  Assign(s.episode_id, "ep-1");
  s.seq = n;
  s.total_chunks = 0;  // streaming: not known yet
  s.last = false;
  Assign(s.payload, "chunk " + std::to_string(n));
  Assign(s.sha256, Sha256Hex(View(s.payload)));
}
void Expect(const erz_fleet_EpisodeChunk& s, uint32_t n) {
  EXPECT_EQ(View(s.robot_id), "r1");
  EXPECT_EQ(View(s.episode_id), "ep-1");
  EXPECT_EQ(s.seq, n);
  EXPECT_EQ(s.total_chunks, 0u);
  EXPECT_FALSE(s.last);
  const std::vector<uint8_t> payload = ToBytes(s.payload);
  EXPECT_EQ(std::string(payload.begin(), payload.end()), "chunk " + std::to_string(n));
  EXPECT_EQ(View(s.sha256), Sha256Hex(View(s.payload)));
}
uint32_t Index(const erz_fleet_EpisodeChunk& s) { return s.seq; }

void Fill(erz_fleet_ChunkAck& s, uint32_t n) {
  Assign(s.robot_id, "r1");
  Assign(s.episode_id, "ep-1");
  s.seq = n;
  s.status = erz_fleet_CHUNK_REJECTED;
  Assign(s.reason, "sha256 mismatch");
}
void Expect(const erz_fleet_ChunkAck& s, uint32_t n) {
  EXPECT_EQ(View(s.robot_id), "r1");
  EXPECT_EQ(View(s.episode_id), "ep-1");
  EXPECT_EQ(s.seq, n);
  EXPECT_EQ(ToString(s.status), "rejected");
  EXPECT_EQ(View(s.reason), "sha256 mismatch");
}
uint32_t Index(const erz_fleet_ChunkAck& s) { return s.seq; }

void Fill(erz_fleet_MissionCommand& s, uint32_t n) {
  Assign(s.robot_id, "r1");
  Assign(s.mission_id, std::to_string(n));
  s.op = erz_fleet_MISSION_START;
  const erz_fleet_Waypoint wps[] = {{37.1, -122.1, false, 0.0, 2.0},
                                    {37.2, -122.2, true, 3.0, 4.5}};
  Assign(s.waypoints, std::span<const erz_fleet_Waypoint>(wps));
}
void Expect(const erz_fleet_MissionCommand& s, uint32_t n) {
  EXPECT_EQ(View(s.robot_id), "r1");
  EXPECT_EQ(View(s.mission_id), std::to_string(n));
  EXPECT_EQ(ToString(s.op), "start");
  std::span<const erz_fleet_Waypoint> w = View(s.waypoints);
  ASSERT_EQ(w.size(), 2u);
  EXPECT_EQ(w[0].lat_deg, 37.1);
  EXPECT_FALSE(w[0].has_heading);
  EXPECT_EQ(w[0].radius_m, 2.0);
  EXPECT_EQ(w[1].lon_deg, -122.2);
  EXPECT_TRUE(w[1].has_heading);
  EXPECT_EQ(w[1].heading_rad, 3.0);
  EXPECT_EQ(w[1].radius_m, 4.5);
}
uint32_t Index(const erz_fleet_MissionCommand& s) {
  return static_cast<uint32_t>(std::stoul(std::string(View(s.mission_id))));
}

void Fill(erz_fleet_MissionStatus& s, uint32_t n) {
  Assign(s.robot_id, "r1");
  Assign(s.mission_id, "m-1");
  s.state = erz_fleet_MISSION_UNDERWAY;
  s.waypoint_index = n;
  s.distance_left_m = 42.5;
  s.progress = 0.25;
  Assign(s.message, "driving to waypoint");
}
void Expect(const erz_fleet_MissionStatus& s, uint32_t n) {
  EXPECT_EQ(View(s.robot_id), "r1");
  EXPECT_EQ(View(s.mission_id), "m-1");
  EXPECT_EQ(ToString(s.state), "underway");
  EXPECT_EQ(s.waypoint_index, n);
  EXPECT_EQ(s.distance_left_m, 42.5);
  EXPECT_EQ(s.progress, 0.25);
  EXPECT_EQ(View(s.message), "driving to waypoint");
}
uint32_t Index(const erz_fleet_MissionStatus& s) { return s.waypoint_index; }

void Fill(erz_fleet_ModelRelease& s, uint32_t n) {
  Assign(s.robot_id, "*");
  Assign(s.model_name, "logonav");
  Assign(s.channel, "canary");
  Assign(s.version, "2.0.0");
  Assign(s.sha256, kSha);
  s.size_bytes = (uint64_t{5} << 32) + n;  // above 4 GiB: needs the 64-bit field
  Assign(s.url, "http://127.0.0.1:8000/m");
  Assign(s.signature, "sig==");
  s.rollout_percent = 12.5;
}
void Expect(const erz_fleet_ModelRelease& s, uint32_t n) {
  EXPECT_EQ(View(s.robot_id), "*");
  EXPECT_EQ(View(s.model_name), "logonav");
  EXPECT_EQ(View(s.channel), "canary");
  EXPECT_EQ(View(s.version), "2.0.0");
  EXPECT_EQ(View(s.sha256), kSha);
  EXPECT_EQ(s.size_bytes, (uint64_t{5} << 32) + n);
  EXPECT_EQ(View(s.url), "http://127.0.0.1:8000/m");
  EXPECT_EQ(View(s.signature), "sig==");
  EXPECT_EQ(s.rollout_percent, 12.5);
}
uint32_t Index(const erz_fleet_ModelRelease& s) { return static_cast<uint32_t>(s.size_bytes); }

void Fill(erz_fleet_GameCommand& s, uint32_t n) {
  Assign(s.robot_id, "r1");
  Assign(s.game_id, std::to_string(n));
  s.op = erz_fleet_GAME_END;
  Assign(s.player, "gamer-42");
  s.sent_unix_s = 1.7e9 + 0.5;
}
void Expect(const erz_fleet_GameCommand& s, uint32_t n) {
  EXPECT_EQ(View(s.robot_id), "r1");
  EXPECT_EQ(View(s.game_id), std::to_string(n));
  EXPECT_EQ(ToString(s.op), "end");
  EXPECT_EQ(View(s.player), "gamer-42");
  EXPECT_EQ(s.sent_unix_s, 1.7e9 + 0.5);
}
uint32_t Index(const erz_fleet_GameCommand& s) {
  return static_cast<uint32_t>(std::stoul(std::string(View(s.game_id))));
}

void Fill(erz_fleet_GameStatus& s, uint32_t n) {
  Assign(s.robot_id, "r1");
  Assign(s.game_id, "game-1");
  Assign(s.player, "gamer-42");
  s.state = erz_fleet_GAME_PLAYING;
  const erz_fleet_GameCheckpoint cps[] = {{1, 37.1, -122.1, true, 1.7e9 + 3},
                                          {2, 37.2, -122.2, false, 0.0}};
  Assign(s.checkpoints, std::span<const erz_fleet_GameCheckpoint>(cps));
  s.reached = 1;
  s.started_unix_s = 1.7e9;
  s.t_unix_s = 1.7e9 + n;
  Assign(s.message, "next: checkpoint 2 of 2");
}
void Expect(const erz_fleet_GameStatus& s, uint32_t n) {
  EXPECT_EQ(View(s.robot_id), "r1");
  EXPECT_EQ(View(s.game_id), "game-1");
  EXPECT_EQ(View(s.player), "gamer-42");
  EXPECT_EQ(ToString(s.state), "playing");
  std::span<const erz_fleet_GameCheckpoint> c = View(s.checkpoints);
  ASSERT_EQ(c.size(), 2u);
  EXPECT_EQ(c[0].seq, 1u);
  EXPECT_EQ(c[0].lat_deg, 37.1);
  EXPECT_TRUE(c[0].reached);
  EXPECT_EQ(c[0].reached_unix_s, 1.7e9 + 3);
  EXPECT_EQ(c[1].seq, 2u);
  EXPECT_EQ(c[1].lon_deg, -122.2);
  EXPECT_FALSE(c[1].reached);
  EXPECT_EQ(s.reached, 1u);
  EXPECT_EQ(s.started_unix_s, 1.7e9);
  EXPECT_EQ(s.t_unix_s, 1.7e9 + n);
  EXPECT_EQ(View(s.message), "next: checkpoint 2 of 2");
}
uint32_t Index(const erz_fleet_GameStatus& s) { return static_cast<uint32_t>(s.t_unix_s - 1.7e9); }

// --- typed tests over all ten types ---

template <typename T>
class DdsTypedTest : public DdsTest {};
using FleetTypes =
    ::testing::Types<erz_fleet_RobotState, erz_fleet_CameraFrame, erz_fleet_TeleopCommand,
                     erz_fleet_EpisodeChunk, erz_fleet_ChunkAck, erz_fleet_MissionCommand,
                     erz_fleet_MissionStatus, erz_fleet_ModelRelease, erz_fleet_GameCommand,
                     erz_fleet_GameStatus>;
TYPED_TEST_SUITE(DdsTypedTest, FleetTypes);

TYPED_TEST(DdsTypedTest, RoundTripsInProcess) {
  using T = TypeParam;
  Reader<T> reader(*this->participant_);
  const std::unique_ptr<Writer<T>> owned_writer = R1Writer<T>(*this->participant_);
  Writer<T>& writer = *owned_writer;
  ASSERT_TRUE(writer.WaitForReaders(1, 2s));
  EXPECT_EQ(writer.MatchedReaders(), 1u);
  EXPECT_EQ(reader.MatchedWriters(), 1u);
  EXPECT_EQ(writer.topic_name(), TopicName(TopicTraits<T>::kPreset));
  Owned<T> sample;
  Fill(*sample, 7);
  writer.Write(*sample);
  std::vector<Sample<T>> got = this->TakeSome(reader, 1);
  ASSERT_EQ(got.size(), 1u);
  Expect(*got[0], 7);
  EXPECT_TRUE(got[0].info.valid_data);
  EXPECT_GT(got[0].info.source_timestamp, 0);
  EXPECT_TRUE(reader.Take().empty()) << "take must remove the sample";
}

TYPED_TEST(DdsTypedTest, HistoryKeepsWhatThePresetSays) {
  using T = TypeParam;
  const QosSpec& spec = Spec(TopicTraits<T>::kPreset);
  Reader<T> reader(*this->participant_);
  const std::unique_ptr<Writer<T>> owned_writer = R1Writer<T>(*this->participant_);
  Writer<T>& writer = *owned_writer;
  ASSERT_TRUE(writer.WaitForReaders(1, 2s));
  constexpr uint32_t kN = 3;
  for (uint32_t i = 1; i <= kN; ++i) {
    Owned<T> sample;
    Fill(*sample, i);
    writer.Write(*sample);
  }
  std::this_thread::sleep_for(100ms);  // all are in the reader's cache before the first take
  std::vector<Sample<T>> got = reader.Take();
  const std::size_t kept = spec.keep_all ? kN : std::min<std::size_t>(kN, spec.depth);
  ASSERT_EQ(got.size(), kept);
  for (std::size_t i = 0; i < kept; ++i) EXPECT_EQ(Index(*got[i]), kN - kept + 1 + i);
}

TYPED_TEST(DdsTypedTest, EntitiesCarryTheirPresetQos) {
  using T = TypeParam;
  const QosSpec& spec = Spec(TopicTraits<T>::kPreset);
  const std::unique_ptr<Writer<T>> owned_writer = R1Writer<T>(*this->participant_);
  Writer<T>& writer = *owned_writer;
  Reader<T> reader(*this->participant_);
  for (dds_entity_t e : {writer.handle(), reader.handle()}) {
    QosPtr qos(dds_create_qos());
    ASSERT_EQ(dds_get_qos(e, qos.get()), DDS_RETCODE_OK);
    dds_reliability_kind_t rel;
    dds_duration_t blocking;
    ASSERT_TRUE(dds_qget_reliability(qos.get(), &rel, &blocking));
    EXPECT_EQ(rel, spec.reliable ? DDS_RELIABILITY_RELIABLE : DDS_RELIABILITY_BEST_EFFORT);
    dds_history_kind_t hist;
    int32_t depth;
    ASSERT_TRUE(dds_qget_history(qos.get(), &hist, &depth));
    EXPECT_EQ(hist, spec.keep_all ? DDS_HISTORY_KEEP_ALL : DDS_HISTORY_KEEP_LAST);
    if (!spec.keep_all) {
      EXPECT_EQ(depth, spec.depth);
    }
    dds_durability_kind_t dur;
    ASSERT_TRUE(dds_qget_durability(qos.get(), &dur));
    EXPECT_EQ(dur, spec.transient_local ? DDS_DURABILITY_TRANSIENT_LOCAL : DDS_DURABILITY_VOLATILE);
    dds_duration_t deadline;
    ASSERT_TRUE(dds_qget_deadline(qos.get(), &deadline));
    EXPECT_EQ(deadline, spec.deadline ? DDS_MSECS(spec.deadline->count()) : DDS_INFINITY);
    int32_t max_samples, max_instances, max_per_instance;
    ASSERT_TRUE(
        dds_qget_resource_limits(qos.get(), &max_samples, &max_instances, &max_per_instance));
    EXPECT_EQ(max_samples, spec.max_samples);
    EXPECT_EQ(max_per_instance, spec.max_samples_per_instance);
  }
}

// --- the preset table says what the architecture asks for ---

TEST(QosPresetTest, MatchesTheArchitecture) {
  const QosSpec& state = Spec(QosPreset::kRobotState);
  EXPECT_TRUE(state.transient_local);
  EXPECT_FALSE(state.keep_all);
  EXPECT_EQ(state.depth, 1);
  // Reliable on purpose: Cyclone replays transient-local data across processes only reliably.
  EXPECT_TRUE(state.reliable);

  const QosSpec& camera = Spec(QosPreset::kCameraFrame);
  EXPECT_FALSE(camera.reliable);
  EXPECT_EQ(camera.depth, 1);
  EXPECT_FALSE(camera.transient_local);

  const QosSpec& teleop = Spec(QosPreset::kTeleopCommand);
  EXPECT_FALSE(teleop.reliable);
  EXPECT_EQ(teleop.depth, 1);
  ASSERT_TRUE(teleop.deadline.has_value());
  EXPECT_EQ(*teleop.deadline, kTeleopDeadline);

  for (QosPreset p : {QosPreset::kEpisodeChunk, QosPreset::kChunkAck}) {
    const QosSpec& s = Spec(p);
    EXPECT_TRUE(s.reliable) << Name(p);
    EXPECT_TRUE(s.keep_all) << Name(p);
    EXPECT_FALSE(s.transient_local) << Name(p);
    EXPECT_GT(s.max_samples, 0) << Name(p) << ": keep-all must be bounded";
    EXPECT_LE(s.max_samples_per_instance, s.max_samples) << Name(p);
  }
  // Enough room for several full chunks in flight, but bounded memory (< 64 MiB per endpoint).
  const QosSpec& chunk = Spec(QosPreset::kEpisodeChunk);
  EXPECT_GE(chunk.max_samples, 4);
  EXPECT_LE(static_cast<std::size_t>(chunk.max_samples) * kMaxChunkPayloadBytes,
            std::size_t{64} << 20);
  EXPECT_GE(chunk.max_blocking_time, std::chrono::seconds(1));

  for (QosPreset p : {QosPreset::kMissionCommand, QosPreset::kMissionStatus,
                      QosPreset::kModelRelease, QosPreset::kGameCommand, QosPreset::kGameStatus}) {
    const QosSpec& s = Spec(p);
    EXPECT_TRUE(s.reliable) << Name(p);
    EXPECT_TRUE(s.transient_local) << Name(p);
    EXPECT_FALSE(s.keep_all) << Name(p);
    EXPECT_GE(s.depth, 1) << Name(p);
  }
  for (QosPreset p : kAllQosPresets) {
    if (p != QosPreset::kTeleopCommand) {
      EXPECT_FALSE(Spec(p).deadline.has_value()) << Name(p);
    }
  }
}

TEST(QosPresetTest, NamesRoundTrip) {
  std::set<std::string> names;
  for (QosPreset p : kAllQosPresets) {
    EXPECT_EQ(ParseQosPreset(Name(p)), p);
    EXPECT_EQ(TopicName(p), "erz/fleet/" + std::string(Name(p)));
    names.insert(std::string(Name(p)));
  }
  EXPECT_EQ(names.size(), 10u);
  EXPECT_EQ(ParseQosPreset("kEpisodeChunk"), QosPreset::kEpisodeChunk);
  EXPECT_EQ(Name(QosPreset::kMissionStatus), "mission_status");
  EXPECT_EQ(TopicName(QosPreset::kGameCommand), "erz/fleet/game_command");
  EXPECT_EQ(TopicName(QosPreset::kGameStatus), "erz/fleet/game_status");
}

TEST(QosPresetTest, MakeQosSetsDurabilityServiceDepthForLateJoiners) {
  QosPtr qos = MakeQos(QosPreset::kMissionCommand);
  dds_duration_t cleanup;
  dds_history_kind_t kind;
  int32_t depth, ms, mi, mspi;
  ASSERT_TRUE(dds_qget_durability_service(qos.get(), &cleanup, &kind, &depth, &ms, &mi, &mspi));
  EXPECT_EQ(kind, DDS_HISTORY_KEEP_LAST);
  EXPECT_EQ(depth, Spec(QosPreset::kMissionCommand).depth);
}

// --- behaviour of the presets, in process ---

TEST_F(DdsTest, ChunkOf1MiBRoundTripsWithShaIntact) {
  Reader<erz_fleet_EpisodeChunk> reader(*participant_);
  Writer<erz_fleet_EpisodeChunk> writer(*participant_, ForRobot{"r1"});
  ASSERT_TRUE(writer.WaitForReaders(1, 2s));
  std::vector<uint8_t> payload(kMaxChunkPayloadBytes);
  std::mt19937 rng(7);
  for (uint8_t& b : payload) b = static_cast<uint8_t>(rng());
  const std::string sha = Sha256Hex(payload);
  for (uint32_t seq = 0; seq < 3; ++seq) {
    Owned<erz_fleet_EpisodeChunk> chunk;
    Assign(chunk->robot_id, "r1");
    Assign(chunk->episode_id, "ep-big");
    chunk->seq = seq;
    chunk->total_chunks = 3;
    chunk->last = seq == 2;
    Assign(chunk->sha256, sha);
    Assign(chunk->payload, std::span<const uint8_t>(payload));
    writer.Write(*chunk);
  }
  EXPECT_TRUE(writer.WaitForAcks(5s));
  std::vector<Sample<erz_fleet_EpisodeChunk>> got = TakeSome(reader, 3);
  ASSERT_EQ(got.size(), 3u);
  for (uint32_t seq = 0; seq < 3; ++seq) {
    EXPECT_EQ(got[seq]->seq, seq);
    EXPECT_EQ(got[seq]->last, seq == 2);
    ASSERT_EQ(got[seq]->payload._length, kMaxChunkPayloadBytes);
    EXPECT_EQ(View(got[seq]->sha256), sha);
    EXPECT_EQ(Sha256Hex(View(got[seq]->payload)), sha);
  }
}

TEST_F(DdsTest, KeepAllDeliversEverySampleInOrder) {
  Reader<erz_fleet_ChunkAck> reader(*participant_);
  Writer<erz_fleet_ChunkAck> writer(*participant_, ForRobot{"r1"});
  ASSERT_TRUE(writer.WaitForReaders(1, 2s));
  constexpr uint32_t kN = 200;
  for (uint32_t i = 0; i < kN; ++i) {
    Owned<erz_fleet_ChunkAck> ack;
    Fill(*ack, i);
    writer.Write(*ack);
  }
  std::vector<Sample<erz_fleet_ChunkAck>> got = TakeSome(reader, kN);
  ASSERT_EQ(got.size(), kN);
  for (uint32_t i = 0; i < kN; ++i) EXPECT_EQ(got[i]->seq, i);
}

TEST_F(DdsTest, KeepLastOneKeepsOnlyTheNewestPerRobot) {
  Reader<erz_fleet_CameraFrame> reader(*participant_);
  Writer<erz_fleet_CameraFrame> writer(*participant_);  // fleet-wide: a DDS writer per robot
  // In one participant a new writer matches the reader as it is made, on the first write.
  for (uint32_t i = 1; i <= 5; ++i) {
    Owned<erz_fleet_CameraFrame> frame;
    Fill(*frame, i);
    writer.Write(*frame);
  }
  Owned<erz_fleet_CameraFrame> other;
  Fill(*other, 100);
  Assign(other->robot_id, "r2");  // another instance keeps its own newest frame
  writer.Write(*other);
  EXPECT_EQ(writer.MatchedReaders(), 2u) << "r1's and r2's writers each matched the reader";
  std::this_thread::sleep_for(100ms);
  std::vector<Sample<erz_fleet_CameraFrame>> got = reader.Take();
  ASSERT_EQ(got.size(), 2u);
  std::map<std::string, uint32_t> seq_by_robot;
  for (const auto& s : got) seq_by_robot[std::string(View(s->robot_id))] = s->seq;
  EXPECT_EQ(seq_by_robot["r1"], 5u);
  EXPECT_EQ(seq_by_robot["r2"], 100u);
}

TEST_F(DdsTest, TakeHonoursMaxSamples) {
  Reader<erz_fleet_ChunkAck> reader(*participant_);
  Writer<erz_fleet_ChunkAck> writer(*participant_, ForRobot{"r1"});
  ASSERT_TRUE(writer.WaitForReaders(1, 2s));
  for (uint32_t i = 0; i < 5; ++i) {
    Owned<erz_fleet_ChunkAck> ack;
    Fill(*ack, i);
    writer.Write(*ack);
  }
  std::this_thread::sleep_for(100ms);
  EXPECT_EQ(reader.Take(2).size(), 2u);
  std::vector<Sample<erz_fleet_ChunkAck>> rest = reader.Take(10);
  ASSERT_EQ(rest.size(), 3u);
  EXPECT_EQ(rest[0]->seq, 2u);
}

TEST_F(DdsTest, TransientLocalServesLateReaders) {
  Writer<erz_fleet_MissionStatus> status_writer(*participant_);
  Writer<erz_fleet_RobotState> state_writer(*participant_);
  for (uint32_t i = 1; i <= 3; ++i) {
    Owned<erz_fleet_MissionStatus> st;
    Fill(*st, i);
    status_writer.Write(*st);
    Owned<erz_fleet_RobotState> rs;
    Fill(*rs, i);
    state_writer.Write(*rs);
  }
  Reader<erz_fleet_MissionStatus> status_reader(*participant_);
  Reader<erz_fleet_RobotState> state_reader(*participant_);
  std::vector<Sample<erz_fleet_MissionStatus>> statuses = TakeSome(status_reader, 3);
  ASSERT_EQ(statuses.size(), 3u) << "depth 8 keeps all three";
  for (uint32_t i = 0; i < 3; ++i) EXPECT_EQ(Index(*statuses[i]), i + 1);
  std::vector<Sample<erz_fleet_RobotState>> states = TakeSome(state_reader, 1);
  std::this_thread::sleep_for(50ms);
  for (auto& s : state_reader.Take()) states.push_back(std::move(s));
  ASSERT_EQ(states.size(), 1u) << "depth 1 keeps the newest only";
  Expect(*states[0], 3);
}

TEST_F(DdsTest, VolatileTopicsDoNotReplayToLateReaders) {
  Writer<erz_fleet_ChunkAck> writer(*participant_);
  Owned<erz_fleet_ChunkAck> ack;
  Fill(*ack, 1);
  writer.Write(*ack);
  Reader<erz_fleet_ChunkAck> reader(*participant_);
  EXPECT_FALSE(WaitFor(reader, 200ms));
}

TEST_F(DdsTest, TeleopReaderSeesMissedDeadline) {
  Reader<erz_fleet_TeleopCommand> reader(*participant_);
  Writer<erz_fleet_TeleopCommand> writer(*participant_, ForRobot{"r1"});
  ASSERT_TRUE(writer.WaitForReaders(1, 2s));
  Owned<erz_fleet_TeleopCommand> cmd;
  Fill(*cmd, 1);
  writer.Write(*cmd);
  ASSERT_EQ(TakeSome(reader, 1).size(), 1u);
  EXPECT_EQ(reader.DeadlineMissedTotal(), 0u);
  std::this_thread::sleep_for(kTeleopDeadline * 3);
  EXPECT_GE(reader.DeadlineMissedTotal(), 1u) << "silence longer than the deadline must show";
}

TEST_F(DdsTest, WaitForTimesOutWithoutData) {
  Reader<erz_fleet_RobotState> reader(*participant_);
  const auto start = std::chrono::steady_clock::now();
  EXPECT_FALSE(WaitFor(reader, 100ms));
  EXPECT_GE(std::chrono::steady_clock::now() - start, 90ms);
  EXPECT_TRUE(reader.Take().empty());
}

TEST_F(DdsTest, SecondParticipantJoinsTheDomainWithoutConfig) {
  Participant second;  // no config: joins the domain the fixture created
  Reader<erz_fleet_MissionCommand> reader(second);
  Writer<erz_fleet_MissionCommand> writer(*participant_, ForRobot{"r1"});
  ASSERT_TRUE(writer.WaitForReaders(1, 2s));
  Owned<erz_fleet_MissionCommand> cmd;
  Fill(*cmd, 3);
  writer.Write(*cmd);
  std::vector<Sample<erz_fleet_MissionCommand>> got = TakeSome(reader, 1);
  ASSERT_EQ(got.size(), 1u);
  Expect(*got[0], 3);
}

// --- robot partitions ---

TEST(RobotPartitionTest, NamesOneRobotAndRefusesPatterns) {
  EXPECT_EQ(RobotPartition("rover-3"), "robot/rover-3");
  EXPECT_EQ(RobotOfPartition("robot/rover-3"), "rover-3");
  for (const char* bad : {"", "a*", "a?", "[a]", "a/b", "a\\b", "a\nb"}) {
    EXPECT_THROW(RobotPartition(bad), std::invalid_argument) << bad;
    EXPECT_EQ(RobotOfPartition(std::string("robot/") + bad), std::nullopt) << bad;
  }
  EXPECT_EQ(RobotOfPartition("rover-3"), std::nullopt);
  EXPECT_EQ(RobotOfPartition(""), std::nullopt);
  try {
    RobotPartition("r*");
    ADD_FAILURE();
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("'*'"), std::string::npos) << e.what();
  }
}

TEST_F(DdsTest, OneRobotsEntitiesStayInItsPartition) {
  Reader<erz_fleet_TeleopCommand> r1(*participant_, ForRobot{"r1"});
  Reader<erz_fleet_TeleopCommand> r2(*participant_, ForRobot{"r2"});
  Writer<erz_fleet_TeleopCommand> to_r1(*participant_, ForRobot{"r1"});
  EXPECT_EQ(to_r1.MatchedReaders(), 1u) << "r1's reader only";
  Owned<erz_fleet_TeleopCommand> cmd;
  Fill(*cmd, 1);
  to_r1.Write(*cmd);
  Assign(cmd->robot_id, "r2");
  EXPECT_THROW(to_r1.Write(*cmd), std::invalid_argument) << "r1's writer speaks for r1 only";
  ASSERT_EQ(TakeSome(r1, 1).size(), 1u);
  EXPECT_FALSE(WaitFor(r2, 100ms));

  // A fleet-wide writer knows its robots only by writing to them.
  Writer<erz_fleet_TeleopCommand> fleet(*participant_);
  EXPECT_THROW(fleet.WaitForReaders(1, 1s), std::logic_error);
  EXPECT_THROW(fleet.handle(), std::logic_error);
  fleet.Write(*cmd);  // about r2
  ASSERT_EQ(TakeSome(r2, 1).size(), 1u);
  EXPECT_FALSE(WaitFor(r1, 100ms)) << "r2's command reached r1";
  EXPECT_TRUE(fleet.WaitForReaders(1, 1s));
  Assign(cmd->robot_id, "r*");
  EXPECT_THROW(fleet.Write(*cmd), std::invalid_argument);
  EXPECT_THROW((Writer<erz_fleet_ModelRelease>(*participant_, ForRobot{"r1"})),
               std::invalid_argument);
}

TEST_F(DdsTest, FleetWideReaderDropsWhatAWriterSaysAboutAnotherRobot) {
  Reader<erz_fleet_RobotState> reader(*participant_);
  // What a robot that speaks for another would do: write samples about r2 in r1's partition
  // (the project's Writer refuses to; DDS Security lets robot r1 write only in r1's partition).
  Topic<erz_fleet_RobotState> topic(*participant_);
  const dds_entity_t r1 = internal::CreateWriter(participant_->handle(), topic.handle(),
                                                 topic.name(), QosPreset::kRobotState,
                                                 RobotPartition("r1"));
  const dds_entity_t outside = internal::CreateWriter(
      participant_->handle(), topic.handle(), topic.name(), QosPreset::kRobotState, "");
  Owned<erz_fleet_RobotState> s;
  Fill(*s, 1);
  Assign(s->robot_id, "r2");
  ASSERT_EQ(dds_write(r1, s.get()), DDS_RETCODE_OK);
  Fill(*s, 2);  // about r1
  ASSERT_EQ(dds_write(r1, s.get()), DDS_RETCODE_OK);
  ASSERT_EQ(dds_write(outside, s.get()), DDS_RETCODE_OK);  // the default partition: not matched
  EXPECT_EQ(reader.MatchedWriters(), 1u);
  std::vector<Sample<erz_fleet_RobotState>> got = TakeSome(reader, 2);
  ASSERT_EQ(got.size(), 1u);
  Expect(*got[0], 2);
  EXPECT_EQ(reader.Refused(), 1u);
  EXPECT_EQ(participant_->traffic().Read()[topic.name()].refused, 1u);
  internal::DeleteEntity(r1);
  internal::DeleteEntity(outside);
}

// --- bad input ---

template <typename T>
void ExpectInvalid(Writer<T>& writer, const T& sample, const std::string& needle) {
  try {
    writer.Write(sample);
    ADD_FAILURE() << "Write accepted a sample that should fail with \"" << needle << "\"";
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find(needle), std::string::npos) << e.what();
  }
}

// Puts a value outside the enum into an enum field the way C code could (no C++ enum load).
template <typename E>
void SetRaw(E& field, int32_t value) {
  static_assert(sizeof(E) == sizeof(value));
  std::memcpy(&field, &value, sizeof value);
}

TEST_F(DdsTest, WriteRejectsBadSamples) {
  {
    Writer<erz_fleet_RobotState> w(*participant_);
    Owned<erz_fleet_RobotState> s;
    Fill(*s, 1);
    Assign(s->robot_id, "");
    ExpectInvalid(w, *s, "RobotState.robot_id");
    Fill(*s, 1);
    SetRaw(s->mode, 17);
    ExpectInvalid(w, *s, "RobotState.mode");
    Fill(*s, 1);
    s->lat_deg = 91;
    ExpectInvalid(w, *s, "RobotState.lat_deg");
    Fill(*s, 1);
    s->t_unix_s = std::nan("");
    ExpectInvalid(w, *s, "RobotState.t_unix_s");
  }
  {
    Writer<erz_fleet_EpisodeChunk> w(*participant_);
    Owned<erz_fleet_EpisodeChunk> c;
    Fill(*c, 1);
    std::vector<uint8_t> too_big(kMaxChunkPayloadBytes + 1);
    Assign(c->payload, std::span<const uint8_t>(too_big));
    ExpectInvalid(w, *c, "EpisodeChunk.payload: 1048577 bytes exceed");
    Fill(*c, 1);
    Assign(c->sha256, std::string(64, 'E'));  // upper case is not the canonical form
    ExpectInvalid(w, *c, "EpisodeChunk.sha256");
    Fill(*c, 1);
    Assign(c->sha256, "abc");
    ExpectInvalid(w, *c, "EpisodeChunk.sha256");
    Fill(*c, 5);
    c->total_chunks = 5;
    ExpectInvalid(w, *c, "EpisodeChunk.seq");
    Fill(*c, 4);
    c->total_chunks = 5;
    c->last = false;
    ExpectInvalid(w, *c, "EpisodeChunk.last");
    Fill(*c, 1);
    // A sequence that claims data it does not have would make the serializer read nullptr.
    uint8_t* saved = c->payload._buffer;
    c->payload._buffer = nullptr;
    ExpectInvalid(w, *c, "EpisodeChunk.payload: _length");
    c->payload._buffer = saved;
  }
  {
    Writer<erz_fleet_MissionCommand> w(*participant_);
    Owned<erz_fleet_MissionCommand> m;
    Fill(*m, 1);
    Assign(m->waypoints, std::span<const erz_fleet_Waypoint>());
    ExpectInvalid(w, *m, "MISSION_START needs at least one waypoint");
    Fill(*m, 1);
    m->waypoints._buffer[1].radius_m = 0;
    ExpectInvalid(w, *m, "waypoints[1].radius_m");
  }
  {
    Writer<erz_fleet_MissionStatus> w(*participant_);
    Owned<erz_fleet_MissionStatus> s;
    Fill(*s, 1);
    s->progress = 1.5;
    ExpectInvalid(w, *s, "MissionStatus.progress");
  }
  {
    Writer<erz_fleet_ModelRelease> w(*participant_);
    Owned<erz_fleet_ModelRelease> r;
    Fill(*r, 1);
    r->rollout_percent = 101;
    ExpectInvalid(w, *r, "ModelRelease.rollout_percent");
    Fill(*r, 1);
    Assign(r->channel, "");
    ExpectInvalid(w, *r, "ModelRelease.channel");
  }
  {
    Writer<erz_fleet_TeleopCommand> w(*participant_);
    Owned<erz_fleet_TeleopCommand> t;
    Fill(*t, 1);
    t->linear = 2.0;
    ExpectInvalid(w, *t, "TeleopCommand.linear");
  }
  {
    Writer<erz_fleet_ChunkAck> w(*participant_);
    Owned<erz_fleet_ChunkAck> a;
    Fill(*a, 1);
    SetRaw(a->status, -1);
    ExpectInvalid(w, *a, "ChunkAck.status");
  }
  {
    Writer<erz_fleet_GameCommand> w(*participant_);
    Owned<erz_fleet_GameCommand> c;
    Fill(*c, 1);
    Assign(c->game_id, "");
    ExpectInvalid(w, *c, "GameCommand.game_id");
    Fill(*c, 1);
    SetRaw(c->op, 3);  // past GAME_CLAIM
    ExpectInvalid(w, *c, "GameCommand.op");
    Fill(*c, 1);
    c->sent_unix_s = std::nan("");
    ExpectInvalid(w, *c, "GameCommand.sent_unix_s");
  }
  {
    Writer<erz_fleet_GameStatus> w(*participant_);
    Owned<erz_fleet_GameStatus> s;
    Fill(*s, 1);
    std::vector<erz_fleet_GameCheckpoint> many(kMaxGameCheckpoints + 1,
                                               erz_fleet_GameCheckpoint{1, 37.0, -122.0, false, 0});
    Assign(s->checkpoints, std::span<const erz_fleet_GameCheckpoint>(many));
    s->reached = 0;
    ExpectInvalid(w, *s, "GameStatus.checkpoints: 65 exceed the limit of 64");
    many.resize(kMaxGameCheckpoints);
    Assign(s->checkpoints, std::span<const erz_fleet_GameCheckpoint>(many));
    w.Write(*s);  // exactly the limit is fine
    Fill(*s, 1);
    s->reached = 2;
    ExpectInvalid(w, *s, "GameStatus.reached: 2 but 1 checkpoints say reached");
    Fill(*s, 1);
    s->checkpoints._buffer[1].lat_deg = 95;
    ExpectInvalid(w, *s, "GameStatus.checkpoints[1].lat_deg");
    Fill(*s, 1);
    SetRaw(s->state, 5);
    ExpectInvalid(w, *s, "GameStatus.state");
  }
}

TEST_F(DdsTest, SecondParticipantWithConfigOnTheSameDomainThrows) {
  try {
    Participant again(ParticipantOptions{.domain_id = 0, .config = CycloneUri(config_, "x")});
    FAIL() << "a second domain 0 must not be created silently";
  } catch (const DdsError& e) {
    EXPECT_EQ(e.code(), DDS_RETCODE_PRECONDITION_NOT_MET);
    EXPECT_NE(std::string(e.what()).find("dds_create_domain(0)"), std::string::npos) << e.what();
  }
}

TEST(DdsConfigTest, BadConfigThrowsNamingTheCall) {
  // Cyclone's own complaint reaches spdlog's default logger (RouteCycloneLogsToSpdlog), not raw
  // stderr.
  std::ostringstream logged;
  const auto previous = spdlog::default_logger();
  spdlog::set_default_logger(std::make_shared<spdlog::logger>(
      "dds-test", std::make_shared<spdlog::sinks::ostream_sink_mt>(logged)));
  struct Restore {
    std::shared_ptr<spdlog::logger> logger;
    ~Restore() { spdlog::set_default_logger(logger); }
  } restore{previous};
  try {
    Participant p(ParticipantOptions{
        .domain_id = 3, .config = "<CycloneDDS><Domain><NoSuchElement/></Domain></CycloneDDS>"});
    FAIL() << "bad config accepted";
  } catch (const DdsError& e) {
    EXPECT_NE(std::string(e.what()).find("dds_create_domain(3)"), std::string::npos) << e.what();
    EXPECT_LT(e.code(), 0);
  }
  EXPECT_NE(logged.str().find("cyclone: "), std::string::npos) << logged.str();
  EXPECT_NE(logged.str().find("NoSuchElement"), std::string::npos) << logged.str();
}

TEST(DdsConfigTest, CheckThrowsWithRetcodeText) {
  EXPECT_EQ(Check(5, "dds_take"), 5);
  try {
    Check(DDS_RETCODE_BAD_PARAMETER, "dds_take(x)");
    FAIL();
  } catch (const DdsError& e) {
    EXPECT_EQ(std::string(e.what()),
              std::string("dds_take(x): ") + dds_strretcode(DDS_RETCODE_BAD_PARAMETER));
  }
}

TEST(DdsConfigTest, ParseQosPresetRejectsUnknownNames) {
  try {
    ParseQosPreset("robotstate");
    FAIL();
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("robotstate"), std::string::npos);
    EXPECT_NE(std::string(e.what()).find("robot_state"), std::string::npos) << "lists valid names";
  }
}

TEST(DdsConfigTest, CycloneUriAppendsTheTag) {
  const auto file = std::filesystem::temp_directory_path() / ("erz_uri_" + UniqueTag() + ".xml");
  std::ofstream(file) << kLoopbackXml;
  EXPECT_EQ(
      CycloneUri(file, "abc-1.2_x"),
      "file://" + file.string() +
          ",<CycloneDDS><Domain><Discovery><Tag>abc-1.2_x</Tag></Discovery></Domain></CycloneDDS>");
  EXPECT_EQ(CycloneUri(file, ""), "file://" + file.string());
  EXPECT_THROW(CycloneUri(file, "a<b"), std::invalid_argument);
  EXPECT_THROW(CycloneUri(file, "a,b"), std::invalid_argument);
  EXPECT_THROW(CycloneUri(file.string() + ".missing", "t"), std::invalid_argument);
  // Without an explicit tag the environment's is used.
  ::setenv("ERZ_DDS_TAG", "from-env", 1);
  EXPECT_NE(CycloneUri(file).find("<Tag>from-env</Tag>"), std::string::npos);
  ::unsetenv("ERZ_DDS_TAG");
  EXPECT_EQ(CycloneUri(file), "file://" + file.string());
  std::filesystem::remove(file);
}

// --- field helpers ---

TEST(DdsFieldTest, AssignReplacesContentsWithoutLeaking) {
  // Under the sanitizer build a leak here fails the test run.
  Owned<erz_fleet_RobotState> s;
  for (int i = 0; i < 3; ++i) {
    Assign(s->robot_id, "robot-" + std::to_string(i));
    Assign(s->issues, {"a", "b", std::string(1000, 'c')});
  }
  Assign(s->issues, {});
  EXPECT_EQ(View(s->robot_id), "robot-2");
  EXPECT_TRUE(ToStrings(s->issues).empty());
  Assign(s->issues, {"only"});
  EXPECT_EQ(ToStrings(s->issues), std::vector<std::string>{"only"});

  Owned<erz_fleet_CameraFrame> f;
  EXPECT_TRUE(View(f->jpeg).empty());
  Assign(f->jpeg, std::string_view("abc"));
  Assign(f->jpeg, std::string_view("de"));
  EXPECT_EQ(ToBytes(f->jpeg), (std::vector<uint8_t>{'d', 'e'}));
  EXPECT_TRUE(f->jpeg._release);

  Owned<erz_fleet_RobotState> moved_from;
  Assign(moved_from->robot_id, "x");
  Owned<erz_fleet_RobotState> moved = std::move(moved_from);
  EXPECT_EQ(moved_from.get(), nullptr);
  EXPECT_EQ(View(moved->robot_id), "x");
  EXPECT_EQ(View(nullptr), "");
}

TEST(DdsFieldTest, EnumNamesAreOperatorReadable) {
  EXPECT_EQ(ToString(erz_fleet_MODE_IDLE), "idle");
  EXPECT_EQ(ToString(erz_fleet_MODE_OFFLINE), "offline");
  EXPECT_EQ(ToString(erz_fleet_MISSION_CANCELED), "canceled");
  EXPECT_EQ(ToString(erz_fleet_CHUNK_DUPLICATE), "duplicate");
  EXPECT_EQ(ToString(erz_fleet_MISSION_PAUSE), "pause");
  EXPECT_EQ(ToString(erz_fleet_FIX_RTK_FLOAT), "rtk_float");
  EXPECT_EQ(ToString(erz_fleet_CAMERA_FRONT), "front");
  EXPECT_EQ(ToString(erz_fleet_MISSION_ESTOP_CLEAR), "estop_clear");
  EXPECT_EQ(ToString(erz_fleet_GAME_START), "start");
  EXPECT_EQ(ToString(erz_fleet_GAME_WON), "won");
  EXPECT_EQ(ToString(erz_fleet_GAME_FAILED), "failed");
}

}  // namespace
}  // namespace erz::dds
