// The non-template half of common/dds.h: the QoS preset table, entity plumbing, input checks of
// the fleet's samples, field helpers and the CYCLONEDDS_URI builder.
#include "common/dds.h"

#include <algorithm>
#include <cmath>
#include <cstdlib>
#include <limits>
#include <spdlog/spdlog.h>
#include <string>

#include "common/log.h"

namespace erz::dds {
namespace {

// The QoS of every topic, in one place. Why each is what it is:
//  - robot state and camera frames are periodic and only the newest matters: depth 1. Robot
//    state is transient local so a dashboard that starts late sees every robot at once, which
//    in Cyclone takes reliability (see below); frames are best effort.
//  - teleop is best effort too (a retransmitted old command is worse than none) with a deadline
//    so the agent's reader notices silence and stops the robot.
//  - episode chunks and their acks must all arrive: reliable keep-all. Limits bound the memory a
//    slow ingest can cost (32 chunks of at most 1 MiB each per reader or writer); a writer that
//    hits them blocks, which is the spool's back-pressure, for up to 10 s per chunk.
//  - mission commands/status, game commands/status and model releases are rare and must arrive;
//    transient local with a few samples per robot lets an agent (or operator console) that
//    restarts catch up on the recent sequence, e.g. a start followed by a pause, not just the
//    last op.
constexpr int32_t kChunkQueueSamples = 32;
constexpr int32_t kAckQueueSamples = 4096;
constexpr int32_t kControlHistoryDepth = 8;

QosSpec MakeSpec(QosPreset preset) {
  QosSpec s;
  switch (preset) {
    case QosPreset::kRobotState:
      // Reliable although the architecture table says best effort: Cyclone 0.10 replays
      // transient-local history to a late joiner in another process only over the reliable
      // protocol (measured: best effort writer or reader -> the late joiner gets nothing). With
      // keep last 1 this costs little: nothing queues, a lost state is resent only while it is
      // still the newest, and a writer never blocks.
      s.reliable = true;
      s.transient_local = true;
      break;
    case QosPreset::kCameraFrame:
      break;
    case QosPreset::kTeleopCommand:
      s.deadline = kTeleopDeadline;
      break;
    case QosPreset::kEpisodeChunk:
      s.reliable = true;
      s.keep_all = true;
      s.max_samples = kChunkQueueSamples;
      s.max_samples_per_instance = kChunkQueueSamples;
      s.max_blocking_time = std::chrono::seconds(10);
      break;
    case QosPreset::kChunkAck:
      s.reliable = true;
      s.keep_all = true;
      s.max_samples = kAckQueueSamples;
      s.max_samples_per_instance = kAckQueueSamples;
      s.max_blocking_time = std::chrono::seconds(1);
      break;
    case QosPreset::kMissionCommand:
    case QosPreset::kMissionStatus:
    case QosPreset::kModelRelease:
    case QosPreset::kGameCommand:
    case QosPreset::kGameStatus:
      s.reliable = true;
      s.depth = kControlHistoryDepth;
      s.transient_local = true;
      s.max_blocking_time = std::chrono::seconds(1);
      break;
  }
  return s;
}

struct PresetEntry {
  QosPreset preset;
  std::string_view name;
  std::string_view enumerator;
  QosSpec spec;
};

const std::vector<PresetEntry>& Table() {
  static const std::vector<PresetEntry> table = [] {
    std::vector<PresetEntry> t = {
        {QosPreset::kRobotState, "robot_state", "kRobotState", {}},
        {QosPreset::kCameraFrame, "camera_frame", "kCameraFrame", {}},
        {QosPreset::kTeleopCommand, "teleop_command", "kTeleopCommand", {}},
        {QosPreset::kEpisodeChunk, "episode_chunk", "kEpisodeChunk", {}},
        {QosPreset::kChunkAck, "chunk_ack", "kChunkAck", {}},
        {QosPreset::kMissionCommand, "mission_command", "kMissionCommand", {}},
        {QosPreset::kMissionStatus, "mission_status", "kMissionStatus", {}},
        {QosPreset::kModelRelease, "model_release", "kModelRelease", {}},
        {QosPreset::kGameCommand, "game_command", "kGameCommand", {}},
        {QosPreset::kGameStatus, "game_status", "kGameStatus", {}},
    };
    for (PresetEntry& e : t) e.spec = MakeSpec(e.preset);
    return t;
  }();
  return table;
}

const PresetEntry& Entry(QosPreset preset) {
  for (const PresetEntry& e : Table()) {
    if (e.preset == preset) return e;
  }
  throw std::invalid_argument("erz::dds: unknown QosPreset value " +
                              std::to_string(static_cast<int>(preset)));
}

// --- validation helpers ---

[[noreturn]] void Invalid(std::string_view type, std::string_view field, std::string_view why) {
  throw std::invalid_argument(std::string(type) + "." + std::string(field) + ": " +
                              std::string(why));
}

void RequireId(std::string_view type, std::string_view field, const char* value) {
  if (View(value).empty()) Invalid(type, field, "must not be empty");
}

void RequireFinite(std::string_view type, std::string_view field, double value) {
  if (!std::isfinite(value)) Invalid(type, field, "must be finite, got " + std::to_string(value));
}

void RequireRange(std::string_view type, std::string_view field, double value, double lo,
                  double hi) {
  if (!(value >= lo && value <= hi)) {  // also rejects NaN
    Invalid(type, field,
            "must be in [" + std::to_string(lo) + ", " + std::to_string(hi) + "], got " +
                std::to_string(value));
  }
}

// Takes the field by reference and reads its bytes as an integer: a C enum field may hold any
// 32-bit value (C code, memset, a bug), and loading an out-of-range value as the enum type is
// undefined behaviour in C++.
template <typename E>
void RequireEnum(std::string_view type, std::string_view field, const E& value, E last) {
  static_assert(sizeof(E) == sizeof(int32_t), "idlc enums are 32 bits");
  int32_t v;
  std::memcpy(&v, &value, sizeof v);
  if (v < 0 || v > static_cast<int32_t>(last)) {
    Invalid(type, field, "enumerator out of range: " + std::to_string(v));
  }
}

template <typename Seq>
void RequireSequence(std::string_view type, std::string_view field, const Seq& seq) {
  if (seq._length > 0 && seq._buffer == nullptr) {
    Invalid(type, field, "_length is " + std::to_string(seq._length) + " but _buffer is null");
  }
}

void RequireSha256(std::string_view type, std::string_view field, const char* value) {
  std::string_view v = View(value);
  const bool hex = std::all_of(
      v.begin(), v.end(), [](char c) { return (c >= '0' && c <= '9') || (c >= 'a' && c <= 'f'); });
  if (v.size() != kSha256HexChars || !hex) {
    Invalid(type, field,
            "must be 64 lower-case hex characters, got \"" + std::string(v.substr(0, 80)) + "\"");
  }
}

void RequireTagChars(std::string_view tag) {
  for (char c : tag) {
    const bool ok = (c >= 'a' && c <= 'z') || (c >= 'A' && c <= 'Z') || (c >= '0' && c <= '9') ||
                    c == '_' || c == '.' || c == '-';
    if (!ok) {
      throw std::invalid_argument("erz::dds::CycloneUri: discovery tag \"" + std::string(tag) +
                                  "\" may only contain [A-Za-z0-9_.-]");
    }
  }
}

uint32_t CheckedLength(std::size_t n) {
  if (n > std::numeric_limits<uint32_t>::max()) {
    throw std::length_error("erz::dds::Assign: " + std::to_string(n) +
                            " elements do not fit a DDS sequence");
  }
  return static_cast<uint32_t>(n);
}

void* AllocOrThrow(std::size_t bytes) {
  if (bytes == 0) return nullptr;
  void* p = dds_alloc(bytes);
  if (p == nullptr) throw std::bad_alloc();
  return p;
}

// Frees the buffer of a sequence of plain elements if the sequence owns it.
template <typename Seq>
void ReleaseBuffer(Seq& seq) {
  if (seq._release && seq._buffer != nullptr) dds_free(seq._buffer);
  seq._buffer = nullptr;
  seq._length = 0;
  seq._maximum = 0;
  seq._release = false;
}

template <typename Seq, typename E>
void AssignPlain(Seq& seq, std::span<const E> items) {
  const uint32_t n = CheckedLength(items.size());
  auto* buffer = static_cast<E*>(AllocOrThrow(items.size_bytes()));
  if (n > 0) std::memcpy(buffer, items.data(), items.size_bytes());
  ReleaseBuffer(seq);
  seq._buffer = buffer;
  seq._length = n;
  seq._maximum = n;
  seq._release = true;
}

spdlog::level::level_enum CycloneLevel(uint32_t priority) {
  if ((priority & DDS_LC_FATAL) != 0) return spdlog::level::critical;
  if ((priority & DDS_LC_ERROR) != 0) return spdlog::level::err;
  if ((priority & DDS_LC_WARNING) != 0) return spdlog::level::warn;
  return spdlog::level::info;
}

// Cyclone's log sink: called from Cyclone's threads, one call per message.
void CycloneLogSink(void* /*userdata*/, const dds_log_data_t* data) {
  static log::RepeatLimiter limiter(5, std::chrono::seconds(10));
  std::string_view text(data->message, data->size);
  while (!text.empty() && (text.back() == '\n' || text.back() == '\r')) text.remove_suffix(1);
  if (text.empty()) return;
  const std::string site = std::string(data->file == nullptr ? "?" : data->file) + ":" +
                           std::to_string(data->line);
  const auto d = limiter.Admit(site, log::RepeatLimiter::Clock::now());
  if (!d.write) return;
  const auto level = CycloneLevel(data->priority);
  if (d.suppressed_before > 0) {
    spdlog::log(level, "cyclone: {} ({} more like it left out before this one)", text,
                d.suppressed_before);
  } else {
    spdlog::log(level, "cyclone: {}", text);
  }
}

}  // namespace

void RouteCycloneLogsToSpdlog() { dds_set_log_sink(&CycloneLogSink, nullptr); }

// ---------------------------------------------------------------------------------------------

DdsError::DdsError(std::string_view call, dds_return_t code)
    : std::runtime_error(std::string(call) + ": " + dds_strretcode(code)), code_(code) {}

dds_return_t Check(dds_return_t rc, std::string_view call) {
  if (rc < 0) throw DdsError(call, rc);
  return rc;
}

const QosSpec& Spec(QosPreset preset) { return Entry(preset).spec; }

std::string_view Name(QosPreset preset) { return Entry(preset).name; }

QosPreset ParseQosPreset(std::string_view name) {
  std::string valid;
  for (const PresetEntry& e : Table()) {
    if (name == e.name || name == e.enumerator) return e.preset;
    valid += (valid.empty() ? "" : ", ") + std::string(e.name);
  }
  throw std::invalid_argument("unknown DDS topic/QoS preset \"" + std::string(name) +
                              "\"; valid: " + valid);
}

std::string TopicName(QosPreset preset) { return "erz/fleet/" + std::string(Name(preset)); }

QosPtr MakeQos(const QosSpec& spec) {
  QosPtr qos(dds_create_qos());
  if (!qos) throw std::bad_alloc();
  const dds_duration_t blocking = internal::ToDuration(spec.max_blocking_time);
  dds_qset_reliability(
      qos.get(), spec.reliable ? DDS_RELIABILITY_RELIABLE : DDS_RELIABILITY_BEST_EFFORT, blocking);
  if (spec.keep_all) {
    dds_qset_history(qos.get(), DDS_HISTORY_KEEP_ALL, 0);
  } else {
    dds_qset_history(qos.get(), DDS_HISTORY_KEEP_LAST, spec.depth);
  }
  dds_qset_durability(
      qos.get(), spec.transient_local ? DDS_DURABILITY_TRANSIENT_LOCAL : DDS_DURABILITY_VOLATILE);
  if (spec.transient_local) {
    // Cyclone serves late joiners from the writer's history cache, whose depth for that purpose
    // is the durability service history, not the writer's history: keep them the same.
    dds_qset_durability_service(qos.get(), 0,
                                spec.keep_all ? DDS_HISTORY_KEEP_ALL : DDS_HISTORY_KEEP_LAST,
                                spec.keep_all ? 0 : spec.depth, spec.max_samples,
                                spec.max_instances, spec.max_samples_per_instance);
  }
  if (spec.deadline) dds_qset_deadline(qos.get(), internal::ToDuration(*spec.deadline));
  dds_qset_resource_limits(qos.get(), spec.max_samples, spec.max_instances,
                           spec.max_samples_per_instance);
  return qos;
}

// ---------------------------------------------------------------------------------------------

std::string DiscoveryTagFromEnv() {
  const char* tag = std::getenv("ERZ_DDS_TAG");
  return tag == nullptr ? std::string() : std::string(tag);
}

std::string CycloneUri(const std::filesystem::path& config_file, std::optional<std::string> tag) {
  std::error_code ec;
  if (!std::filesystem::is_regular_file(config_file, ec)) {
    throw std::invalid_argument("erz::dds::CycloneUri: config file " + config_file.string() +
                                " does not exist");
  }
  const std::string path = std::filesystem::absolute(config_file).lexically_normal().string();
  if (path.find(',') != std::string::npos) {
    throw std::invalid_argument("erz::dds::CycloneUri: config path " + path +
                                " contains a comma, which Cyclone reads as a list separator");
  }
  const std::string t = tag ? *tag : DiscoveryTagFromEnv();
  RequireTagChars(t);
  std::string uri = "file://" + path;
  if (!t.empty()) {
    uri += ",<CycloneDDS><Domain><Discovery><Tag>" + t + "</Tag></Discovery></Domain></CycloneDDS>";
  }
  return uri;
}

// ---------------------------------------------------------------------------------------------

Participant::Participant(const ParticipantOptions& options) : domain_id_(options.domain_id) {
  RouteCycloneLogsToSpdlog();
  if (!options.config.empty()) {
    domain_ = Check(dds_create_domain(domain_id_, options.config.c_str()),
                    "dds_create_domain(" + std::to_string(domain_id_) + ")");
  }
  participant_ = dds_create_participant(domain_id_, nullptr, nullptr);
  if (participant_ < 0) {
    const dds_return_t rc = participant_;
    if (domain_ > 0) dds_delete(domain_);
    throw DdsError("dds_create_participant(" + std::to_string(domain_id_) + ")", rc);
  }
}

Participant::~Participant() {
  internal::DeleteEntity(participant_);
  if (domain_ > 0) internal::DeleteEntity(domain_);
}

namespace internal {

void DeleteEntity(dds_entity_t entity) noexcept {
  if (entity > 0) (void)dds_delete(entity);  // ALREADY_DELETED / BAD_PARAMETER are harmless here
}

dds_duration_t ToDuration(std::chrono::nanoseconds d) {
  if (d.count() <= 0) return 0;
  if (d >= std::chrono::nanoseconds(DDS_INFINITY)) return DDS_INFINITY;
  return static_cast<dds_duration_t>(d.count());
}

uint32_t MatchedCount(dds_entity_t entity, bool writer) {
  if (writer) {
    dds_publication_matched_status_t st;
    Check(dds_get_publication_matched_status(entity, &st), "dds_get_publication_matched_status");
    return st.current_count;
  }
  dds_subscription_matched_status_t st;
  Check(dds_get_subscription_matched_status(entity, &st), "dds_get_subscription_matched_status");
  return st.current_count;
}

bool WaitForMatched(dds_entity_t entity, bool writer, uint32_t at_least,
                    std::chrono::nanoseconds timeout) {
  const auto deadline = std::chrono::steady_clock::now() + timeout;
  const uint32_t mask = writer ? DDS_PUBLICATION_MATCHED_STATUS : DDS_SUBSCRIPTION_MATCHED_STATUS;
  Check(dds_set_status_mask(entity, mask), "dds_set_status_mask");
  const dds_entity_t participant = Check(dds_get_participant(entity), "dds_get_participant");
  const dds_entity_t waitset = Check(dds_create_waitset(participant), "dds_create_waitset");
  struct Guard {
    dds_entity_t ws;
    ~Guard() { DeleteEntity(ws); }
  } guard{waitset};
  Check(dds_waitset_attach(waitset, entity, 0), "dds_waitset_attach");
  while (true) {
    // Reading the status resets its trigger, so the next wait sleeps until the count changes.
    if (MatchedCount(entity, writer) >= at_least) return true;
    const auto left = deadline - std::chrono::steady_clock::now();
    if (left <= std::chrono::nanoseconds::zero()) return false;
    Check(dds_waitset_wait(waitset, nullptr, 0, ToDuration(left)), "dds_waitset_wait");
  }
}


namespace {
// dds_create_writer or dds_create_reader (`create`, named `call`) with the preset's QoS in
// `partition`.
dds_entity_t CreateEndpoint(dds_entity_t (*create)(dds_entity_t, dds_entity_t, const dds_qos_t*,
                                                   const dds_listener_t*),
                            const char* call, dds_entity_t participant, dds_entity_t topic,
                            const std::string& name, QosPreset preset,
                            const std::string& partition) {
  QosPtr qos = MakeQos(preset);
  if (!partition.empty()) dds_qset_partition1(qos.get(), partition.c_str());
  return Check(create(participant, topic, qos.get(), nullptr),
               std::string(call) + "(" + name + (partition.empty() ? "" : " in " + partition) + ")");
}
}  // namespace

dds_entity_t CreateWriter(dds_entity_t participant, dds_entity_t topic, const std::string& name,
                          QosPreset preset, const std::string& partition) {
  return CreateEndpoint(dds_create_writer, "dds_create_writer", participant, topic, name, preset,
                        partition);
}

dds_entity_t CreateReader(dds_entity_t participant, dds_entity_t topic, const std::string& name,
                          QosPreset preset, const std::string& partition) {
  return CreateEndpoint(dds_create_reader, "dds_create_reader", participant, topic, name, preset,
                        partition);
}

std::optional<std::string> WriterRobot(dds_entity_t reader, dds_instance_handle_t writer) {
  dds_builtintopic_endpoint_t* endpoint = dds_get_matched_publication_data(reader, writer);
  if (endpoint == nullptr) return std::nullopt;
  std::optional<std::string> robot;
  uint32_t n = 0;
  char** names = nullptr;
  if (endpoint->qos != nullptr && dds_qget_partition(endpoint->qos, &n, &names)) {
    // A writer in several partitions speaks for none: one robot partition or nothing.
    if (n == 1) robot = RobotOfPartition(names[0]);
    for (uint32_t i = 0; i < n; ++i) dds_free(names[i]);
    dds_free(names);
  }
  dds_builtintopic_free_endpoint(endpoint);
  return robot;
}

std::vector<std::string> MatchedWriterRobots(dds_entity_t reader) {
  std::vector<dds_instance_handle_t> handles(16);
  while (true) {
    const dds_return_t n = Check(dds_get_matched_publications(reader, handles.data(), handles.size()),
                                 "dds_get_matched_publications");
    if (static_cast<std::size_t>(n) <= handles.size()) {
      handles.resize(static_cast<std::size_t>(n));
      break;
    }
    handles.resize(static_cast<std::size_t>(n));  // more matched than room: ask again
  }
  std::vector<std::string> robots;
  for (const dds_instance_handle_t h : handles) {
    if (std::optional<std::string> robot = WriterRobot(reader, h)) robots.push_back(std::move(*robot));
  }
  std::sort(robots.begin(), robots.end());
  robots.erase(std::unique(robots.begin(), robots.end()), robots.end());
  return robots;
}

void LogRefused(const std::string& topic, std::string_view claimed,
                const std::string& writer_robot) {
  static log::RepeatLimiter limiter(5, std::chrono::seconds(10));
  const log::RepeatLimiter::Decision d = limiter.Admit(topic, log::RepeatLimiter::Clock::now());
  if (!d.write) return;
  spdlog::warn("dds: dropped a {} sample about robot '{}' from a writer {}{}", topic, claimed,
               writer_robot.empty() ? std::string("no longer matched or outside every robot partition")
                                    : "in robot '" + writer_robot + "''s partition",
               d.suppressed_before > 0
                   ? fmt::format(" ({} more left out before)", d.suppressed_before)
                   : std::string());
}

}  // namespace internal

// ---------------------------------------------------------------------------------------------
// Robot partitions

namespace {
constexpr std::string_view kRobotPrefix = "robot/";

// Why `robot_id` cannot name a partition, or "" when it can.
std::string PartitionProblem(std::string_view robot_id) {
  if (robot_id.empty()) return "is empty";
  for (const char c : robot_id) {
    if (c == '*' || c == '?' || c == '[' || c == ']' || c == '\\' || c == '/' ||
        static_cast<unsigned char>(c) < 0x20 || c == 0x7f) {
      return "holds '" + std::string(1, c) + "', which DDS partition matching reads as a pattern, "
             "separator or control character";
    }
  }
  return "";
}
}  // namespace

std::string RobotPartition(std::string_view robot_id) {
  const std::string problem = PartitionProblem(robot_id);
  if (!problem.empty()) {
    throw std::invalid_argument("robot id '" + std::string(robot_id) + "' " + problem);
  }
  return std::string(kRobotPrefix) + std::string(robot_id);
}

std::optional<std::string> RobotOfPartition(std::string_view partition) {
  if (!partition.starts_with(kRobotPrefix)) return std::nullopt;
  const std::string_view id = partition.substr(kRobotPrefix.size());
  if (!PartitionProblem(id).empty()) return std::nullopt;
  return std::string(id);
}

// ---------------------------------------------------------------------------------------------
// Input checks

void Validate(const erz_fleet_RobotState& s) {
  constexpr std::string_view t = "RobotState";
  RequireId(t, "robot_id", s.robot_id);
  RequireFinite(t, "t_unix_s", s.t_unix_s);
  RequireEnum(t, "fix", s.fix, erz_fleet_FIX_RTK_FIXED);
  RequireEnum(t, "mode", s.mode, erz_fleet_MODE_OFFLINE);
  if (s.fix != erz_fleet_FIX_NONE) {
    RequireRange(t, "lat_deg", s.lat_deg, -90.0, 90.0);
    RequireRange(t, "lon_deg", s.lon_deg, -180.0, 180.0);
  }
  RequireSequence(t, "issues", s.issues);
}

void Validate(const erz_fleet_CameraFrame& s) {
  constexpr std::string_view t = "CameraFrame";
  RequireId(t, "robot_id", s.robot_id);
  RequireEnum(t, "camera", s.camera, erz_fleet_CAMERA_REAR);
  RequireFinite(t, "t_unix_s", s.t_unix_s);
  RequireSequence(t, "jpeg", s.jpeg);
}

void Validate(const erz_fleet_TeleopCommand& s) {
  constexpr std::string_view t = "TeleopCommand";
  RequireId(t, "robot_id", s.robot_id);
  RequireId(t, "session_id", s.session_id);
  RequireFinite(t, "sent_unix_s", s.sent_unix_s);
  RequireRange(t, "linear", s.linear, -1.0, 1.0);
  RequireRange(t, "angular", s.angular, -1.0, 1.0);
}

void Validate(const erz_fleet_EpisodeChunk& s) {
  constexpr std::string_view t = "EpisodeChunk";
  RequireId(t, "robot_id", s.robot_id);
  RequireId(t, "episode_id", s.episode_id);
  RequireSha256(t, "sha256", s.sha256);
  RequireSequence(t, "payload", s.payload);
  if (s.payload._length > kMaxChunkPayloadBytes) {
    Invalid(t, "payload",
            std::to_string(s.payload._length) + " bytes exceed the limit of " +
                std::to_string(kMaxChunkPayloadBytes));
  }
  if (s.total_chunks > 0) {
    if (s.seq >= s.total_chunks) {
      Invalid(
          t, "seq",
          std::to_string(s.seq) + " is not below total_chunks " + std::to_string(s.total_chunks));
    }
    if (s.last != (s.seq + 1 == s.total_chunks)) {
      Invalid(t, "last", "must be true exactly on seq == total_chunks - 1");
    }
  }
}

void Validate(const erz_fleet_ChunkAck& s) {
  constexpr std::string_view t = "ChunkAck";
  RequireId(t, "robot_id", s.robot_id);
  RequireId(t, "episode_id", s.episode_id);
  RequireEnum(t, "status", s.status, erz_fleet_CHUNK_REJECTED);
}

void Validate(const erz_fleet_MissionCommand& s) {
  constexpr std::string_view t = "MissionCommand";
  RequireId(t, "robot_id", s.robot_id);
  RequireEnum(t, "op", s.op, erz_fleet_MISSION_ESTOP_CLEAR);
  if (s.op != erz_fleet_MISSION_ESTOP && s.op != erz_fleet_MISSION_ESTOP_CLEAR) {
    RequireId(t, "mission_id", s.mission_id);
  }
  RequireFinite(t, "sent_unix_s", s.sent_unix_s);
  RequireSequence(t, "waypoints", s.waypoints);
  if (s.op == erz_fleet_MISSION_START && s.waypoints._length == 0) {
    Invalid(t, "waypoints", "a MISSION_START needs at least one waypoint");
  }
  for (uint32_t i = 0; i < s.waypoints._length; ++i) {
    const erz_fleet_Waypoint& w = s.waypoints._buffer[i];
    const std::string f = "waypoints[" + std::to_string(i) + "]";
    RequireRange(t, f + ".lat_deg", w.lat_deg, -90.0, 90.0);
    RequireRange(t, f + ".lon_deg", w.lon_deg, -180.0, 180.0);
    if (!(w.radius_m > 0.0) || !std::isfinite(w.radius_m)) {
      Invalid(t, f + ".radius_m", "must be positive and finite, got " + std::to_string(w.radius_m));
    }
    if (w.has_heading) RequireFinite(t, f + ".heading_rad", w.heading_rad);
  }
}

void Validate(const erz_fleet_MissionStatus& s) {
  constexpr std::string_view t = "MissionStatus";
  RequireId(t, "robot_id", s.robot_id);
  RequireId(t, "mission_id", s.mission_id);
  RequireEnum(t, "state", s.state, erz_fleet_MISSION_CANCELED);
  RequireRange(t, "progress", s.progress, 0.0, 1.0);
  if (!(s.distance_left_m >= 0.0)) {
    Invalid(t, "distance_left_m", "must be >= 0, got " + std::to_string(s.distance_left_m));
  }
}

void Validate(const erz_fleet_ModelRelease& s) {
  constexpr std::string_view t = "ModelRelease";
  RequireId(t, "robot_id", s.robot_id);
  RequireId(t, "model_name", s.model_name);
  RequireId(t, "channel", s.channel);
  RequireId(t, "version", s.version);
  RequireSha256(t, "sha256", s.sha256);
  RequireRange(t, "rollout_percent", s.rollout_percent, 0.0, 100.0);
}

void Validate(const erz_fleet_GameCommand& s) {
  constexpr std::string_view t = "GameCommand";
  RequireId(t, "robot_id", s.robot_id);
  RequireId(t, "game_id", s.game_id);
  RequireEnum(t, "op", s.op, erz_fleet_GAME_CLAIM);
  RequireFinite(t, "sent_unix_s", s.sent_unix_s);
}

void Validate(const erz_fleet_GameStatus& s) {
  constexpr std::string_view t = "GameStatus";
  RequireId(t, "robot_id", s.robot_id);
  RequireId(t, "game_id", s.game_id);
  RequireEnum(t, "state", s.state, erz_fleet_GAME_FAILED);
  RequireSequence(t, "checkpoints", s.checkpoints);
  if (s.checkpoints._length > kMaxGameCheckpoints) {
    Invalid(t, "checkpoints",
            std::to_string(s.checkpoints._length) + " exceed the limit of " +
                std::to_string(kMaxGameCheckpoints));
  }
  uint32_t reached = 0;
  for (uint32_t i = 0; i < s.checkpoints._length; ++i) {
    const erz_fleet_GameCheckpoint& c = s.checkpoints._buffer[i];
    const std::string f = "checkpoints[" + std::to_string(i) + "]";
    RequireRange(t, f + ".lat_deg", c.lat_deg, -90.0, 90.0);
    RequireRange(t, f + ".lon_deg", c.lon_deg, -180.0, 180.0);
    RequireFinite(t, f + ".reached_unix_s", c.reached_unix_s);
    if (c.reached) ++reached;
  }
  if (s.reached != reached) {
    Invalid(
        t, "reached",
        std::to_string(s.reached) + " but " + std::to_string(reached) + " checkpoints say reached");
  }
  RequireFinite(t, "started_unix_s", s.started_unix_s);
  RequireFinite(t, "t_unix_s", s.t_unix_s);
}

// ---------------------------------------------------------------------------------------------
// Field helpers

void Assign(char*& field, std::string_view value) {
  auto* copy = static_cast<char*>(AllocOrThrow(value.size() + 1));
  std::memcpy(copy, value.data(), value.size());
  copy[value.size()] = '\0';
  if (field != nullptr) dds_free(field);
  field = copy;
}

void Assign(dds_sequence_octet& field, std::span<const uint8_t> bytes) {
  AssignPlain(field, bytes);
}

void Assign(dds_sequence_octet& field, std::string_view bytes) {
  AssignPlain(field, std::span<const uint8_t>(reinterpret_cast<const uint8_t*>(bytes.data()),
                                              bytes.size()));
}

void Assign(dds_sequence_string& field, const std::vector<std::string>& values) {
  const uint32_t n = CheckedLength(values.size());
  auto* buffer = static_cast<char**>(AllocOrThrow(values.size() * sizeof(char*)));
  for (uint32_t i = 0; i < n; ++i) buffer[i] = nullptr;
  try {
    for (uint32_t i = 0; i < n; ++i) Assign(buffer[i], values[i]);
  } catch (...) {
    for (uint32_t i = 0; i < n; ++i) dds_free(buffer[i]);
    dds_free(buffer);
    throw;
  }
  if (field._release && field._buffer != nullptr) {
    for (uint32_t i = 0; i < field._length; ++i) dds_free(field._buffer[i]);
  }
  ReleaseBuffer(field);
  field._buffer = buffer;
  field._length = n;
  field._maximum = n;
  field._release = true;
}

void Assign(dds_sequence_erz_fleet_Waypoint& field, std::span<const erz_fleet_Waypoint> waypoints) {
  AssignPlain(field, waypoints);
}

void Assign(dds_sequence_erz_fleet_GameCheckpoint& field,
            std::span<const erz_fleet_GameCheckpoint> checkpoints) {
  AssignPlain(field, checkpoints);
}

std::span<const uint8_t> View(const dds_sequence_octet& seq) {
  if (seq._buffer == nullptr) return {};
  return {seq._buffer, seq._length};
}

std::vector<uint8_t> ToBytes(const dds_sequence_octet& seq) {
  std::span<const uint8_t> v = View(seq);
  return {v.begin(), v.end()};
}

std::vector<std::string> ToStrings(const dds_sequence_string& seq) {
  std::vector<std::string> out;
  if (seq._buffer == nullptr) return out;
  out.reserve(seq._length);
  for (uint32_t i = 0; i < seq._length; ++i) out.emplace_back(View(seq._buffer[i]));
  return out;
}

std::span<const erz_fleet_Waypoint> View(const dds_sequence_erz_fleet_Waypoint& seq) {
  if (seq._buffer == nullptr) return {};
  return {seq._buffer, seq._length};
}

std::span<const erz_fleet_GameCheckpoint> View(const dds_sequence_erz_fleet_GameCheckpoint& seq) {
  if (seq._buffer == nullptr) return {};
  return {seq._buffer, seq._length};
}

namespace {
template <std::size_t N>
std::string EnumName(long long v, const std::string_view (&names)[N]) {
  if (v >= 0 && static_cast<std::size_t>(v) < N) return std::string(names[v]);
  return "unknown(" + std::to_string(v) + ")";
}
}  // namespace

std::string ToString(erz_fleet_FixQuality v) {
  static constexpr std::string_view kNames[] = {"none", "gps", "dgps", "rtk_float", "rtk_fixed"};
  return EnumName(v, kNames);
}
std::string ToString(erz_fleet_RobotMode v) {
  static constexpr std::string_view kNames[] = {"idle", "teleop", "mission", "error", "offline"};
  return EnumName(v, kNames);
}
std::string ToString(erz_fleet_CameraId v) {
  static constexpr std::string_view kNames[] = {"front", "rear"};
  return EnumName(v, kNames);
}
std::string ToString(erz_fleet_ChunkStatus v) {
  static constexpr std::string_view kNames[] = {"accepted", "duplicate", "rejected"};
  return EnumName(v, kNames);
}
std::string ToString(erz_fleet_MissionOp v) {
  static constexpr std::string_view kNames[] = {"start",  "abort", "pause",
                                                "resume", "estop", "estop_clear"};
  return EnumName(v, kNames);
}
std::string ToString(erz_fleet_MissionState v) {
  static constexpr std::string_view kNames[] = {"queued", "underway", "completed", "failed",
                                                "canceled"};
  return EnumName(v, kNames);
}
std::string ToString(erz_fleet_GameOp v) {
  static constexpr std::string_view kNames[] = {"start", "end", "claim"};
  return EnumName(v, kNames);
}
std::string ToString(erz_fleet_GameState v) {
  static constexpr std::string_view kNames[] = {"starting", "playing", "won", "ended", "failed"};
  return EnumName(v, kNames);
}

}  // namespace erz::dds
