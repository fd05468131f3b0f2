// dds-probe: publishes or subscribes to one fleet topic, for tests and for poking a live system.
//
//   dds-probe pub --topic robot_state --count 5 --robot-id r1 [--interval-ms 20]
//                 [--wait-readers 1] [--settle-ms 200] [--linger-s 0] [--payload-bytes 1024]
//   dds-probe sub --topic robot_state --count 5 --robot-id r1 [--timeout-s 10]
//   dds-probe pub --topic teleop_command --count 30 --robot-id r1 --session-id s2
//   dds-probe pub --topic robot_state --robot-id r2 --partition-robot r1   (r1 speaking as r2)
//   dds-probe sub --topic teleop_command --robot-id r1 --partition-robot r1  (as robot r1 does)
//
// Robot-scoped topics (common/dds.h): pub writes in the partition of --partition-robot (default
// --robot-id); when that is another robot than --robot-id it writes with a bare Cyclone writer,
// as a robot speaking for another would (the project's Writer refuses to). sub reads every
// robot's partition, dropping what a writer says about another robot than its partition's, or
// with --partition-robot only that robot's partition.
//
// Both use CYCLONEDDS_URI as Cyclone does, or --config FILE plus the discovery tag in
// ERZ_DDS_TAG. pub writes samples numbered 1..count (the number goes into a natural field of
// each type: seq, t_unix_s, waypoint_index, size_bytes, mission_id or game_id "probe-<n>"), waits
// for acks on reliable topics, prints {"event":"published","count":N} and exits 0. sub prints
// each sample of --robot-id as one JSON line with "index" (that number), and exits 0 once it has
// printed --count samples, 3 on timeout. Exit 2 is a usage or DDS error.

#include <CLI/CLI.hpp>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <iostream>
#include <memory>
#include <nlohmann/json.hpp>
#include <string>
#include <thread>

#include "common/clock.h"
#include "common/dds.h"
#include "common/sha256.h"

namespace {

using erz::NowUnixS;
using erz::Sha256Hex;

using erz::dds::Assign;
using erz::dds::Owned;
using erz::dds::QosPreset;
using erz::dds::ToString;
using erz::dds::View;
using nlohmann::json;

struct Options {
  std::string mode;
  std::string topic;
  std::string robot_id = "probe-robot";
  std::string partition_robot;  // robot-scoped topics: the partition's robot ("" = robot_id)
  std::string session_id = "probe-session";  // teleop_command: a new id makes a new episode
  std::string config;
  int count = 1;
  double timeout_s = 10.0;
  int interval_ms = 0;
  int wait_readers = 1;
  int settle_ms = 200;
  double linger_s = 0.0;
  std::size_t payload_bytes = 1024;
};

// Deterministic payload bytes for sample n, so sub can tell a corrupted chunk from a good one.
std::vector<uint8_t> Payload(std::size_t bytes, uint32_t n) {
  std::vector<uint8_t> out(bytes);
  for (std::size_t i = 0; i < bytes; ++i) out[i] = static_cast<uint8_t>((i * 131u + n * 7u) & 0xff);
  return out;
}

const std::string kProbeSha(64, 'a');

// --- building samples numbered n ---

void Fill(erz_fleet_RobotState& s, const Options& o, uint32_t n) {
  Assign(s.robot_id, o.robot_id);
  s.t_unix_s = n;
  s.lat_deg = 37.7749;
  s.lon_deg = -122.4194;
  s.fix = erz_fleet_FIX_GPS;
  s.heading_rad = 0.5;
  s.battery_pct = 87.5;
  s.speed_mps = 0.8;
  s.mode = erz_fleet_MODE_TELEOP;
  Assign(s.mission_id, "");
  Assign(s.model_version, "logonav-small-1");
  Assign(s.issues, {"probe issue " + std::to_string(n)});
}

void Fill(erz_fleet_CameraFrame& s, const Options& o, uint32_t n) {
  Assign(s.robot_id, o.robot_id);
  s.camera = erz_fleet_CAMERA_FRONT;
  s.t_unix_s = NowUnixS();
  s.seq = n;
  s.width = 1024;
  s.height = 576;
  std::vector<uint8_t> jpeg = Payload(o.payload_bytes, n);
  Assign(s.jpeg, std::span<const uint8_t>(jpeg));
}

void Fill(erz_fleet_TeleopCommand& s, const Options& o, uint32_t n) {
  Assign(s.robot_id, o.robot_id);
  Assign(s.session_id, o.session_id);
  s.seq = n;
  s.sent_unix_s = NowUnixS();
  s.linear = 0.5;
  s.angular = -0.25;
  s.lamp = (n % 2) == 0;
}

void Fill(erz_fleet_EpisodeChunk& s, const Options& o, uint32_t n) {
  Assign(s.robot_id, o.robot_id);
  Assign(s.episode_id, "probe-episode");
  s.seq = n;
  s.total_chunks = static_cast<uint32_t>(o.count) + 1;  // seq 0 is never sent by the probe
  s.last = n == static_cast<uint32_t>(o.count);
  std::vector<uint8_t> payload = Payload(o.payload_bytes, n);
  Assign(s.sha256, Sha256Hex(payload));
  Assign(s.payload, std::span<const uint8_t>(payload));
}

void Fill(erz_fleet_ChunkAck& s, const Options& o, uint32_t n) {
  Assign(s.robot_id, o.robot_id);
  Assign(s.episode_id, "probe-episode");
  s.seq = n;
  s.status = erz_fleet_CHUNK_ACCEPTED;
  Assign(s.reason, "");
}

void Fill(erz_fleet_MissionCommand& s, const Options& o, uint32_t n) {
  Assign(s.robot_id, o.robot_id);
  Assign(s.mission_id, "probe-" + std::to_string(n));
  s.op = erz_fleet_MISSION_START;
  const erz_fleet_Waypoint wps[] = {{37.7750, -122.4190, false, 0.0, 2.0},
                                    {37.7760, -122.4180, true, 1.57, 3.0}};
  Assign(s.waypoints, std::span<const erz_fleet_Waypoint>(wps));
}

void Fill(erz_fleet_MissionStatus& s, const Options& o, uint32_t n) {
  Assign(s.robot_id, o.robot_id);
  Assign(s.mission_id, "probe-mission");
  s.state = erz_fleet_MISSION_UNDERWAY;
  s.waypoint_index = n;
  s.distance_left_m = 100.0 / n;
  s.progress = 1.0 - 1.0 / n;
  Assign(s.message, "driving");
}

void Fill(erz_fleet_ModelRelease& s, const Options& o, uint32_t n) {
  Assign(s.robot_id, o.robot_id);
  Assign(s.model_name, "logonav");
  Assign(s.channel, "stable");
  Assign(s.version, "1.0." + std::to_string(n));
  Assign(s.sha256, kProbeSha);
  s.size_bytes = n;
  Assign(s.url, "http://127.0.0.1:8000/models/logonav/1.0." + std::to_string(n));
  Assign(s.signature, "c2lnbmF0dXJl");
  s.rollout_percent = 10.0;
}

void Fill(erz_fleet_GameCommand& s, const Options& o, uint32_t n) {
  Assign(s.robot_id, o.robot_id);
  Assign(s.game_id, "probe-" + std::to_string(n));
  s.op = erz_fleet_GAME_START;
  Assign(s.player, "probe-player");
  s.sent_unix_s = NowUnixS();
}

void Fill(erz_fleet_GameStatus& s, const Options& o, uint32_t n) {
  Assign(s.robot_id, o.robot_id);
  Assign(s.game_id, "probe-" + std::to_string(n));
  Assign(s.player, "probe-player");
  s.state = erz_fleet_GAME_PLAYING;
  const erz_fleet_GameCheckpoint cps[] = {{1, 37.7750, -122.4190, true, 1.0},
                                          {2, 37.7760, -122.4180, false, 0.0}};
  Assign(s.checkpoints, std::span<const erz_fleet_GameCheckpoint>(cps));
  s.reached = 1;
  s.started_unix_s = NowUnixS();
  s.t_unix_s = s.started_unix_s;
  Assign(s.message, "playing");
}

// --- printing samples (index = the number pub put in) ---

// The n of an id "probe-<n>", -1 for another id.
long long ProbeIndex(std::string_view id) {
  if (!id.starts_with("probe-")) return -1;
  return std::atoll(std::string(id.substr(6)).c_str());
}

json ToJson(const erz_fleet_RobotState& s) {
  return {{"index", static_cast<long long>(std::llround(s.t_unix_s))},
          {"robot_id", View(s.robot_id)},
          {"t_unix_s", s.t_unix_s},
          {"lat_deg", s.lat_deg},
          {"lon_deg", s.lon_deg},
          {"fix", ToString(s.fix)},
          {"heading_rad", s.heading_rad},
          {"battery_pct", s.battery_pct},
          {"speed_mps", s.speed_mps},
          {"mode", ToString(s.mode)},
          {"mission_id", View(s.mission_id)},
          {"model_version", View(s.model_version)},
          {"issues", erz::dds::ToStrings(s.issues)}};
}

json ToJson(const erz_fleet_CameraFrame& s) {
  return {{"index", s.seq},
          {"robot_id", View(s.robot_id)},
          {"camera", ToString(s.camera)},
          {"t_unix_s", s.t_unix_s},
          {"seq", s.seq},
          {"width", s.width},
          {"height", s.height},
          {"jpeg_bytes", s.jpeg._length}};
}

json ToJson(const erz_fleet_TeleopCommand& s) {
  return {{"index", s.seq},
          {"robot_id", View(s.robot_id)},
          {"session_id", View(s.session_id)},
          {"seq", s.seq},
          {"sent_unix_s", s.sent_unix_s},
          {"linear", s.linear},
          {"angular", s.angular},
          {"lamp", s.lamp}};
}

json ToJson(const erz_fleet_EpisodeChunk& s) {
  const std::string sha = Sha256Hex(View(s.payload));
  return {{"index", s.seq},
          {"robot_id", View(s.robot_id)},
          {"episode_id", View(s.episode_id)},
          {"seq", s.seq},
          {"total_chunks", s.total_chunks},
          {"last", s.last},
          {"sha256", View(s.sha256)},
          {"payload_bytes", s.payload._length},
          {"sha256_ok", sha == View(s.sha256)}};
}

json ToJson(const erz_fleet_ChunkAck& s) {
  return {{"index", s.seq}, {"robot_id", View(s.robot_id)}, {"episode_id", View(s.episode_id)},
          {"seq", s.seq},   {"status", ToString(s.status)}, {"reason", View(s.reason)}};
}

json ToJson(const erz_fleet_MissionCommand& s) {
  json wps = json::array();
  for (const erz_fleet_Waypoint& w : View(s.waypoints)) {
    wps.push_back({{"lat_deg", w.lat_deg},
                   {"lon_deg", w.lon_deg},
                   {"has_heading", w.has_heading},
                   {"heading_rad", w.heading_rad},
                   {"radius_m", w.radius_m}});
  }
  std::string_view id = View(s.mission_id);
  return {{"index", ProbeIndex(id)},
          {"robot_id", View(s.robot_id)},
          {"mission_id", id},
          {"op", ToString(s.op)},
          {"waypoints", wps}};
}

json ToJson(const erz_fleet_MissionStatus& s) {
  return {{"index", s.waypoint_index},
          {"robot_id", View(s.robot_id)},
          {"mission_id", View(s.mission_id)},
          {"state", ToString(s.state)},
          {"waypoint_index", s.waypoint_index},
          {"distance_left_m", s.distance_left_m},
          {"progress", s.progress},
          {"message", View(s.message)}};
}

json ToJson(const erz_fleet_ModelRelease& s) {
  return {{"index", s.size_bytes},
          {"robot_id", View(s.robot_id)},
          {"model_name", View(s.model_name)},
          {"channel", View(s.channel)},
          {"version", View(s.version)},
          {"sha256", View(s.sha256)},
          {"size_bytes", s.size_bytes},
          {"url", View(s.url)},
          {"signature", View(s.signature)},
          {"rollout_percent", s.rollout_percent}};
}

json ToJson(const erz_fleet_GameCommand& s) {
  return {{"index", ProbeIndex(View(s.game_id))},
          {"robot_id", View(s.robot_id)},
          {"game_id", View(s.game_id)},
          {"op", ToString(s.op)},
          {"player", View(s.player)},
          {"sent_unix_s", s.sent_unix_s}};
}

json ToJson(const erz_fleet_GameStatus& s) {
  json cps = json::array();
  for (const erz_fleet_GameCheckpoint& c : View(s.checkpoints)) {
    cps.push_back({{"seq", c.seq},
                   {"lat_deg", c.lat_deg},
                   {"lon_deg", c.lon_deg},
                   {"reached", c.reached},
                   {"reached_unix_s", c.reached_unix_s}});
  }
  return {{"index", ProbeIndex(View(s.game_id))},
          {"robot_id", View(s.robot_id)},
          {"game_id", View(s.game_id)},
          {"player", View(s.player)},
          {"state", ToString(s.state)},
          {"checkpoints", cps},
          {"reached", s.reached},
          {"started_unix_s", s.started_unix_s},
          {"t_unix_s", s.t_unix_s},
          {"message", View(s.message)}};
}

// --- pub and sub ---

// pub's writer: the project's Writer in its robot's partition, or a bare Cyclone writer in
// another robot's partition than the samples name (see the top of this file).
template <typename T>
class ProbeWriter {
 public:
  ProbeWriter(const erz::dds::Participant& participant, QosPreset preset, const Options& o)
      : topic_(participant) {
    const std::string& robot = o.partition_robot.empty() ? o.robot_id : o.partition_robot;
    if (!erz::dds::TopicTraits<T>::kRobotScoped) {
      writer_ = std::make_unique<erz::dds::Writer<T>>(participant, preset);
    } else if (robot == o.robot_id) {
      writer_ = std::make_unique<erz::dds::Writer<T>>(participant, erz::dds::ForRobot{robot}, preset);
    } else {
      bare_ = erz::dds::internal::CreateWriter(participant.handle(), topic_.handle(),
                                               topic_.name(), preset,
                                               erz::dds::RobotPartition(robot));
    }
  }
  ~ProbeWriter() { erz::dds::internal::DeleteEntity(bare_); }
  dds_entity_t handle() const { return writer_ ? writer_->handle() : bare_; }
  void Write(const T& sample) {
    if (writer_) return writer_->Write(sample);
    erz::dds::TopicTraits<T>::Validate(sample);
    erz::dds::Check(dds_write(bare_, &sample), "dds_write(" + topic_.name() + ")");
  }

 private:
  erz::dds::Topic<T> topic_;
  std::unique_ptr<erz::dds::Writer<T>> writer_;
  dds_entity_t bare_ = 0;
};

template <typename T>
int Pub(const erz::dds::Participant& participant, QosPreset preset, const Options& o) {
  ProbeWriter<T> writer(participant, preset, o);
  const auto timeout = std::chrono::duration_cast<std::chrono::nanoseconds>(
      std::chrono::duration<double>(o.timeout_s));
  if (o.wait_readers > 0) {
    if (!erz::dds::internal::WaitForMatched(writer.handle(), true,
                                            static_cast<uint32_t>(o.wait_readers), timeout)) {
      std::cerr << "dds-probe pub: no " << o.wait_readers << " reader(s) matched within "
                << o.timeout_s << " s\n";
      return 3;
    }
    // The writer has discovered the reader; give the reader time to discover the writer too,
    // so best-effort and volatile samples are not dropped by a reader that does not know us yet.
    std::this_thread::sleep_for(std::chrono::milliseconds(o.settle_ms));
  }
  for (int n = 1; n <= o.count; ++n) {
    Owned<T> sample;
    Fill(*sample, o, static_cast<uint32_t>(n));
    writer.Write(*sample);
    if (o.interval_ms > 0 && n < o.count) {
      std::this_thread::sleep_for(std::chrono::milliseconds(o.interval_ms));
    }
  }
  if (erz::dds::Spec(preset).reliable &&
      dds_wait_for_acks(writer.handle(), erz::dds::internal::ToDuration(timeout)) != DDS_RETCODE_OK) {
    std::cerr << "dds-probe pub: not all samples acknowledged within " << o.timeout_s << " s\n";
    return 3;
  }
  std::cout << json{{"event", "published"}, {"count", o.count}}.dump() << std::endl;
  // Stay alive for late joiners: transient-local data lives in this writer.
  std::this_thread::sleep_for(std::chrono::duration<double>(o.linger_s));
  return 0;
}

template <typename T>
int Sub(const erz::dds::Participant& participant, QosPreset preset, const Options& o) {
  std::unique_ptr<erz::dds::Reader<T>> owned;
  if (erz::dds::TopicTraits<T>::kRobotScoped && !o.partition_robot.empty()) {
    owned = std::make_unique<erz::dds::Reader<T>>(participant,
                                                  erz::dds::ForRobot{o.partition_robot}, preset);
  } else {
    owned = std::make_unique<erz::dds::Reader<T>>(participant, preset);
  }
  erz::dds::Reader<T>& reader = *owned;
  const auto deadline =
      std::chrono::steady_clock::now() + std::chrono::duration_cast<std::chrono::nanoseconds>(
                                             std::chrono::duration<double>(o.timeout_s));
  int got = 0;
  while (got < o.count) {
    const auto left = deadline - std::chrono::steady_clock::now();
    if (left <= std::chrono::nanoseconds::zero()) break;
    if (!erz::dds::WaitFor(reader, left)) continue;
    for (const erz::dds::Sample<T>& s : reader.Take()) {
      if (View(s->robot_id) != o.robot_id) continue;
      std::cout << ToJson(*s).dump() << std::endl;
      if (++got >= o.count) break;
    }
  }
  if (got < o.count) {
    std::cerr << "dds-probe sub: got " << got << " of " << o.count << " samples within "
              << o.timeout_s << " s (" << reader.Refused()
              << " refused as not their writer's robot's)\n";
    return 3;
  }
  return 0;
}

template <typename T>
int Run(const erz::dds::Participant& participant, QosPreset preset, const Options& o) {
  return o.mode == "pub" ? Pub<T>(participant, preset, o) : Sub<T>(participant, preset, o);
}

int Dispatch(const Options& o) {
  const QosPreset preset = erz::dds::ParseQosPreset(o.topic);
  erz::dds::ParticipantOptions popts;
  if (!o.config.empty()) popts.config = erz::dds::CycloneUri(o.config);
  erz::dds::Participant participant(popts);
  switch (preset) {
    case QosPreset::kRobotState:
      return Run<erz_fleet_RobotState>(participant, preset, o);
    case QosPreset::kCameraFrame:
      return Run<erz_fleet_CameraFrame>(participant, preset, o);
    case QosPreset::kTeleopCommand:
      return Run<erz_fleet_TeleopCommand>(participant, preset, o);
    case QosPreset::kEpisodeChunk:
      return Run<erz_fleet_EpisodeChunk>(participant, preset, o);
    case QosPreset::kChunkAck:
      return Run<erz_fleet_ChunkAck>(participant, preset, o);
    case QosPreset::kMissionCommand:
      return Run<erz_fleet_MissionCommand>(participant, preset, o);
    case QosPreset::kMissionStatus:
      return Run<erz_fleet_MissionStatus>(participant, preset, o);
    case QosPreset::kModelRelease:
      return Run<erz_fleet_ModelRelease>(participant, preset, o);
    case QosPreset::kGameCommand:
      return Run<erz_fleet_GameCommand>(participant, preset, o);
    case QosPreset::kGameStatus:
      return Run<erz_fleet_GameStatus>(participant, preset, o);
  }
  return 2;
}

}  // namespace

int main(int argc, char** argv) {
  Options o;
  CLI::App app{"Publish or subscribe to one ERZ fleet DDS topic"};
  app.add_option("mode", o.mode, "pub or sub")->required()->check(CLI::IsMember({"pub", "sub"}));
  app.add_option("--topic", o.topic, "topic / QoS preset name, e.g. robot_state")->required();
  app.add_option("--count", o.count, "samples to publish / to receive before exiting 0")
      ->check(CLI::PositiveNumber);
  app.add_option("--robot-id", o.robot_id, "robot_id to publish / to accept");
  app.add_option("--partition-robot", o.partition_robot,
                 "robot-scoped topics: the robot whose partition to write in (default "
                 "--robot-id) / to read only");
  app.add_option("--session-id", o.session_id, "pub teleop_command: the teleop session's id");
  app.add_option("--timeout-s", o.timeout_s, "sub: give up after this; pub: matching and acks");
  app.add_option("--config", o.config,
                 "Cyclone XML file (plus ERZ_DDS_TAG) instead of CYCLONEDDS_URI");
  app.add_option("--interval-ms", o.interval_ms, "pub: pause between samples");
  app.add_option("--wait-readers", o.wait_readers,
                 "pub: readers to wait for before writing (0: none)");
  app.add_option("--settle-ms", o.settle_ms, "pub: pause after readers matched");
  app.add_option("--linger-s", o.linger_s, "pub: stay alive this long after publishing");
  app.add_option("--payload-bytes", o.payload_bytes, "pub: chunk payload / JPEG size")
      ->check(CLI::Range(std::size_t{0}, erz::dds::kMaxChunkPayloadBytes));
  CLI11_PARSE(app, argc, argv);
  try {
    return Dispatch(o);
  } catch (const std::exception& e) {
    std::cerr << "dds-probe: " << e.what() << "\n";
    return 2;
  }
}
