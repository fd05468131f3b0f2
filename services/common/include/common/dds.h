// A thin C++ layer over the Cyclone DDS C API for the fleet's topics (proto/fleet.idl).
//
// What it gives:
//   - RAII entities: Participant (a domain, optionally with its own Cyclone configuration),
//     Topic<T>, Writer<T>, Reader<T>, templated on an idlc-generated C struct T.
//   - One QoS preset per topic, all defined in one table (QosPreset, Spec, MakeQos in dds.cc).
//   - Owned<T>: a heap sample whose strings and sequences are freed with it, and Assign helpers
//     that fill those fields from std::string / std::vector without leaking the old contents.
//   - Reader<T>::Take returns owning Sample<T>s; WaitFor(reader, timeout) blocks on a waitset.
//   - CycloneUri: a CYCLONEDDS_URI value from a config file plus a discovery Tag.
//   - Robot partitions: every topic but model_release is robot-scoped. A sample about robot R
//     travels in the DDS partition "robot/R" (RobotPartition), so that DDS Security's
//     permissions (pki/dds_security.h) can let a robot's certificate write only its own
//     partition and read only its own commands. A robot's own entities are made ForRobot{R};
//     a service's writer makes one DDS writer per robot it writes to, and a service's reader
//     reads every robot's partition and drops a sample whose robot_id is not the robot of the
//     partition its writer wrote in (so, under DDS Security, a robot cannot speak for another).
//
// Errors: a failing Cyclone call throws DdsError naming the call and dds_strretcode(rc);
// a sample or argument that breaks a documented limit throws std::invalid_argument naming the
// field. Thread safety: Cyclone entities are thread-safe, so one Writer or Reader may be used
// from several threads; Owned<T> and Sample<T> are plain values (one thread at a time).
// Lifetime: a Participant must outlive the Topics, Writers and Readers made from it.
#pragma once

#include <dds/dds.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cstdint>
#include <cstring>
#include <filesystem>
#include <map>
#include <memory>
#include <mutex>
#include <new>
#include <optional>
#include <span>
#include <stdexcept>
#include <string>
#include <string_view>
#include <thread>
#include <utility>
#include <vector>

#include "fleet.h"  // idlc output of proto/fleet.idl: erz_fleet_* structs and descriptors

namespace erz::dds {

// ---------------------------------------------------------------------------------------------
// Errors

// A Cyclone call failed. what() reads like "dds_create_writer(erz/fleet/robot_state):
// DDS_RETCODE_INCONSISTENT_POLICY"; code() is the raw dds_return_t.
class DdsError : public std::runtime_error {
 public:
  DdsError(std::string_view call, dds_return_t code);
  dds_return_t code() const { return code_; }

 private:
  dds_return_t code_;
};

// Returns rc when it is >= 0 (a count or an entity handle); throws DdsError(call, rc) otherwise.
dds_return_t Check(dds_return_t rc, std::string_view call);

// Routes Cyclone's own log (fatal, error, warning and info messages) into spdlog's default
// logger at the matching level, through a log::RepeatLimiter (at most 5 lines per source
// location per 10 s, then one saying how many were left out), instead of Cyclone writing it
// raw to stderr. Every Participant calls it; calling it again changes nothing.
void RouteCycloneLogsToSpdlog();

// ---------------------------------------------------------------------------------------------
// Limits of the data model (enforced by Writer<T>::Write through Validate below)

inline constexpr std::size_t kMaxChunkPayloadBytes = std::size_t{1} << 20;  // 1 MiB
inline constexpr std::size_t kSha256HexChars = 64;
inline constexpr std::size_t kMaxGameCheckpoints = 64;  // GameStatus.checkpoints

// ---------------------------------------------------------------------------------------------
// QoS presets: one per topic. The table lives in dds.cc (Spec); nothing else picks QoS.

enum class QosPreset {
  // Reliable although the architecture says best effort: Cyclone replays transient-local
  // history to late joiners of other processes only over the reliable protocol (see dds.cc).
  kRobotState,     // reliable, keep last 1, transient local: a late joiner sees the latest
  kCameraFrame,    // best effort, keep last 1: stale frames are worthless
  kTeleopCommand,  // best effort, keep last 1, deadline kTeleopDeadline: the agent stops on silence
  kEpisodeChunk,   // reliable, keep all, bounded: the spool deletes a chunk only after its ack
  kChunkAck,       // reliable, keep all
  kMissionCommand,  // reliable, keep last 8, transient local: an agent that restarts catches up
  kMissionStatus,   // reliable, keep last 8, transient local
  kModelRelease,    // reliable, keep last 8, transient local
  kGameCommand,     // reliable, keep last 8, transient local: as mission commands
  kGameStatus,      // reliable, keep last 8, transient local
};

inline constexpr QosPreset kAllQosPresets[] = {
    QosPreset::kRobotState,    QosPreset::kCameraFrame,  QosPreset::kTeleopCommand,
    QosPreset::kEpisodeChunk,  QosPreset::kChunkAck,     QosPreset::kMissionCommand,
    QosPreset::kMissionStatus, QosPreset::kModelRelease, QosPreset::kGameCommand,
    QosPreset::kGameStatus,
};

// Teleop writers should publish well inside this period; readers see a missed deadline after it.
inline constexpr std::chrono::milliseconds kTeleopDeadline{250};

// The policies of a preset, as plain values (what MakeQos turns into a dds_qos_t).
struct QosSpec {
  bool reliable = false;
  bool keep_all = false;         // false: keep last `depth` samples per instance
  int32_t depth = 1;             // history depth when !keep_all
  bool transient_local = false;  // writers keep `depth` samples per instance for late joiners
  std::optional<std::chrono::milliseconds> deadline;  // per instance, writer and reader
  // Resource limits (DDS_LENGTH_UNLIMITED = -1). Bounded for keep-all topics so that a slow
  // reader applies back-pressure instead of growing without limit (1 MiB per chunk sample).
  int32_t max_samples = DDS_LENGTH_UNLIMITED;
  int32_t max_instances = DDS_LENGTH_UNLIMITED;
  int32_t max_samples_per_instance = DDS_LENGTH_UNLIMITED;
  // How long a reliable Write may block when the writer's history is full before it throws.
  std::chrono::milliseconds max_blocking_time{100};
};

// The table. Never throws for a valid enumerator.
const QosSpec& Spec(QosPreset preset);

// "robot_state", "camera_frame", "teleop_command", "episode_chunk", "chunk_ack",
// "mission_command", "mission_status", "model_release", "game_command", "game_status".
std::string_view Name(QosPreset preset);
// The inverse of Name; also accepts the enumerator spelling ("kRobotState").
// Throws std::invalid_argument listing the valid names.
QosPreset ParseQosPreset(std::string_view name);
// The DDS topic name of the preset's topic: "erz/fleet/" + Name(preset).
std::string TopicName(QosPreset preset);

struct QosDeleter {
  void operator()(dds_qos_t* qos) const { dds_delete_qos(qos); }
};
using QosPtr = std::unique_ptr<dds_qos_t, QosDeleter>;
QosPtr MakeQos(const QosSpec& spec);
inline QosPtr MakeQos(QosPreset preset) { return MakeQos(Spec(preset)); }

// ---------------------------------------------------------------------------------------------
// Configuration

// The discovery tag from the environment variable ERZ_DDS_TAG, or "" when unset.
std::string DiscoveryTagFromEnv();

// A value for CYCLONEDDS_URI (or ParticipantOptions::config): "file://<absolute path>" and,
// when `tag` is non-empty, an inline fragment
// ",<CycloneDDS><Domain><Discovery><Tag>TAG</Tag></Discovery></Domain></CycloneDDS>" that Cyclone
// merges over the file, so that participants with different tags ignore each other.
// `tag` defaults to DiscoveryTagFromEnv(). Throws std::invalid_argument when the file does not
// exist, its path contains a comma (Cyclone splits the list on commas), or the tag has
// characters other than [A-Za-z0-9_.-].
std::string CycloneUri(const std::filesystem::path& config_file,
                       std::optional<std::string> tag = std::nullopt);

// ---------------------------------------------------------------------------------------------
// Entities

struct ParticipantOptions {
  dds_domainid_t domain_id = 0;
  // A Cyclone configuration in CYCLONEDDS_URI syntax (file URIs and/or XML, comma-separated).
  // Empty: the domain is configured the way Cyclone always does it, from CYCLONEDDS_URI in the
  // environment (or built-in defaults), or an existing domain of this process is joined.
  std::string config;
};

// Samples the readers and writers of one participant moved, per topic (for metrics). Counting
// is one relaxed atomic add per sample; For() takes a lock (once per Reader or Writer).
// Thread-safe.
class TopicTraffic {
 public:
  struct Counts {
    std::atomic<std::uint64_t> taken{0};    // samples with data Reader::Take returned
    std::atomic<std::uint64_t> written{0};  // samples Writer::Write published
    // samples a reader dropped because their robot_id was not their writer's partition's robot
    std::atomic<std::uint64_t> refused{0};
  };
  struct Snapshot {
    std::uint64_t taken = 0;
    std::uint64_t written = 0;
    std::uint64_t refused = 0;
  };

  // The counts of `topic`, made on first use; the reference stays valid as long as this does.
  Counts& For(const std::string& topic) {
    std::lock_guard lock(mu_);
    std::unique_ptr<Counts>& c = counts_[topic];
    if (!c) c = std::make_unique<Counts>();
    return *c;
  }
  // Every topic a reader or writer was made for, with its counts now.
  std::map<std::string, Snapshot> Read() const {
    std::lock_guard lock(mu_);
    std::map<std::string, Snapshot> out;
    for (const auto& [topic, c] : counts_) {
      out[topic] = {c->taken.load(std::memory_order_relaxed),
                    c->written.load(std::memory_order_relaxed),
                    c->refused.load(std::memory_order_relaxed)};
    }
    return out;
  }

 private:
  mutable std::mutex mu_;
  std::map<std::string, std::unique_ptr<Counts>> counts_;  // guarded by mu_
};

// A domain participant. With a config it also creates (and on destruction deletes) the domain
// itself; that throws DdsError(dds_create_domain: DDS_RETCODE_PRECONDITION_NOT_MET) when this
// process already has that domain: make the other participants of the domain without a config.
// Deleting the participant deletes everything made from it.
class Participant {
 public:
  explicit Participant(const ParticipantOptions& options = {});
  ~Participant();
  Participant(const Participant&) = delete;
  Participant& operator=(const Participant&) = delete;

  dds_entity_t handle() const { return participant_; }
  dds_domainid_t domain_id() const { return domain_id_; }
  // What this participant's readers and writers moved (see TopicTraffic).
  TopicTraffic& traffic() const { return traffic_; }

 private:
  mutable TopicTraffic traffic_;
  dds_domainid_t domain_id_;
  dds_entity_t domain_ = 0;  // > 0 only when this participant created the domain
  dds_entity_t participant_ = 0;
};

// Maps an idlc type to its descriptor, its topic's preset and its input checks. Specialized
// once per type, below, with ERZ_DDS_TOPIC; using an unmapped type fails to compile.
template <typename T>
struct TopicTraits;

// Input checks run by Writer<T>::Write. Each throws std::invalid_argument naming the type and
// field: empty robot_id (and other ids), a sequence with _length > 0 but no buffer, an
// enumerator out of range, a non-finite number where one is required, a chunk payload over
// kMaxChunkPayloadBytes, a sha256 that is not 64 lower-case hex characters, progress outside
// 0..1, rollout_percent outside 0..100, a mission start without waypoints, chunk seq/last
// inconsistent with total_chunks, more than kMaxGameCheckpoints checkpoints, a reached count
// that is not the number of reached checkpoints.
void Validate(const erz_fleet_RobotState& s);
void Validate(const erz_fleet_CameraFrame& s);
void Validate(const erz_fleet_TeleopCommand& s);
void Validate(const erz_fleet_EpisodeChunk& s);
void Validate(const erz_fleet_ChunkAck& s);
void Validate(const erz_fleet_MissionCommand& s);
void Validate(const erz_fleet_MissionStatus& s);
void Validate(const erz_fleet_ModelRelease& s);
void Validate(const erz_fleet_GameCommand& s);
void Validate(const erz_fleet_GameStatus& s);

// kRobotScoped: the topic's samples travel in their robot's partition (see the top of this
// file); false only for model_release, whose robot_id may be "*" (the whole fleet) and which
// every robot reads in the default partition.
#define ERZ_DDS_TOPIC(CType, preset, robot_scoped)                              \
  template <>                                                                   \
  struct TopicTraits<CType> {                                                   \
    static const dds_topic_descriptor_t* descriptor() { return &CType##_desc; } \
    static constexpr QosPreset kPreset = QosPreset::preset;                     \
    static constexpr bool kRobotScoped = robot_scoped;                          \
    static void Validate(const CType& sample) { ::erz::dds::Validate(sample); } \
  };

// The single place that ties each type to its topic.
ERZ_DDS_TOPIC(erz_fleet_RobotState, kRobotState, true)
ERZ_DDS_TOPIC(erz_fleet_CameraFrame, kCameraFrame, true)
ERZ_DDS_TOPIC(erz_fleet_TeleopCommand, kTeleopCommand, true)
ERZ_DDS_TOPIC(erz_fleet_EpisodeChunk, kEpisodeChunk, true)
ERZ_DDS_TOPIC(erz_fleet_ChunkAck, kChunkAck, true)
ERZ_DDS_TOPIC(erz_fleet_MissionCommand, kMissionCommand, true)
ERZ_DDS_TOPIC(erz_fleet_MissionStatus, kMissionStatus, true)
ERZ_DDS_TOPIC(erz_fleet_ModelRelease, kModelRelease, false)
ERZ_DDS_TOPIC(erz_fleet_GameCommand, kGameCommand, true)
ERZ_DDS_TOPIC(erz_fleet_GameStatus, kGameStatus, true)
#undef ERZ_DDS_TOPIC

// A sample's string field; a null string reads as "".
inline std::string_view View(const char* s) { return s == nullptr ? std::string_view{} : s; }

// ---------------------------------------------------------------------------------------------
// Robot partitions

// "robot/" + robot_id. Throws std::invalid_argument for an empty id or one holding a character
// that DDS partition matching reads as a pattern or separator (* ? [ ] \ /) or a control
// character, naming it.
std::string RobotPartition(std::string_view robot_id);
// The robot of partition "robot/<id>" (a valid id as above), or nullopt for any other name.
std::optional<std::string> RobotOfPartition(std::string_view partition);
// Every robot's partition, as a reader's partition pattern.
inline constexpr const char* kEveryRobotPartition = "robot/*";
// The most DDS writers a fleet-wide Writer makes (one per robot written to) before Write throws.
inline constexpr std::size_t kMaxRobotsPerWriter = 4096;

// Makes a Writer or Reader of a robot-scoped topic one robot's: in that robot's partition only.
struct ForRobot {
  std::string robot_id;
};

namespace internal {
// Deletes a Cyclone entity, ignoring the error of an already deleted one (the participant
// deletes its children first when it goes out of scope before them).
void DeleteEntity(dds_entity_t entity) noexcept;
// Blocks until `count` of the status (PUBLICATION_/SUBSCRIPTION_MATCHED) reaches `at_least`.
bool WaitForMatched(dds_entity_t entity, bool writer, uint32_t at_least,
                    std::chrono::nanoseconds timeout);
uint32_t MatchedCount(dds_entity_t entity, bool writer);
dds_duration_t ToDuration(std::chrono::nanoseconds d);
// dds_create_writer / dds_create_reader with the preset's QoS, in `partition` when non-empty
// (else the default partition). Throw DdsError naming the topic (and partition).
dds_entity_t CreateWriter(dds_entity_t participant, dds_entity_t topic, const std::string& name,
                          QosPreset preset, const std::string& partition);
dds_entity_t CreateReader(dds_entity_t participant, dds_entity_t topic, const std::string& name,
                          QosPreset preset, const std::string& partition);
// The robot of the partition that publication `writer` (a sample's publication_handle) of
// `reader` writes in, or nullopt when it is no longer matched or writes in no robot partition.
std::optional<std::string> WriterRobot(dds_entity_t reader, dds_instance_handle_t writer);
// The robots of the partitions the writers matched with `reader` write in, sorted, each once.
std::vector<std::string> MatchedWriterRobots(dds_entity_t reader);
// Logs (rate-limited) that a reader dropped a sample claiming robot `claimed` from a writer in
// the partition of `writer_robot` ("" when unknown).
void LogRefused(const std::string& topic, std::string_view claimed,
                const std::string& writer_robot);
}  // namespace internal

// A topic of type T, by default named TopicName(TopicTraits<T>::kPreset).
template <typename T>
class Topic {
 public:
  explicit Topic(const Participant& participant, std::string name = {})
      : name_(name.empty() ? TopicName(TopicTraits<T>::kPreset) : std::move(name)) {
    QosPtr qos = MakeQos(TopicTraits<T>::kPreset);
    topic_ = Check(dds_create_topic(participant.handle(), TopicTraits<T>::descriptor(),
                                    name_.c_str(), qos.get(), nullptr),
                   "dds_create_topic(" + name_ + ")");
  }
  ~Topic() { internal::DeleteEntity(topic_); }
  Topic(const Topic&) = delete;
  Topic& operator=(const Topic&) = delete;

  dds_entity_t handle() const { return topic_; }
  const std::string& name() const { return name_; }

 private:
  std::string name_;
  dds_entity_t topic_ = 0;
};

// A heap-allocated, zero-initialized sample that owns its strings and sequences: they are freed
// with dds_sample_free(DDS_FREE_ALL), so fill them only with Cyclone's allocator (dds_alloc,
// dds_string_dup), which is what the Assign helpers below do. Move-only; a moved-from Owned is
// empty (get() == nullptr).
template <typename T>
class Owned {
 public:
  Owned() : p_(static_cast<T*>(dds_alloc(sizeof(T)))) {
    if (p_ == nullptr) throw std::bad_alloc();
    std::memset(static_cast<void*>(p_), 0, sizeof(T));
  }
  ~Owned() { reset(); }
  Owned(Owned&& other) noexcept : p_(std::exchange(other.p_, nullptr)) {}
  Owned& operator=(Owned&& other) noexcept {
    if (this != &other) {
      reset();
      p_ = std::exchange(other.p_, nullptr);
    }
    return *this;
  }
  Owned(const Owned&) = delete;
  Owned& operator=(const Owned&) = delete;

  T* get() const { return p_; }
  T& operator*() const { return *p_; }
  T* operator->() const { return p_; }

 private:
  void reset() noexcept {
    if (p_ != nullptr) dds_sample_free(p_, TopicTraits<T>::descriptor(), DDS_FREE_ALL);
    p_ = nullptr;
  }
  T* p_;
};

// One sample taken from a reader, with its metadata (source timestamp, instance state, ...).
template <typename T>
struct Sample {
  Owned<T> data;
  dds_sample_info_t info;

  const T& operator*() const { return *data; }
  const T* operator->() const { return data.get(); }
};

// Publishes samples of T. For a robot-scoped topic (TopicTraits<T>::kRobotScoped) a writer is
// either one robot's (made ForRobot{R}: one DDS writer in R's partition, and Write refuses a
// sample about another robot) or fleet-wide (made without: one DDS writer per robot written to,
// made on that robot's first sample, at most kMaxRobotsPerWriter). A topic that is not
// robot-scoped has one DDS writer in the default partition.
template <typename T>
class Writer {
 public:
  // QoS from `preset` (default: the type's own); topic name as in Topic<T>.
  explicit Writer(const Participant& participant, QosPreset preset = TopicTraits<T>::kPreset,
                  std::string topic_name = {})
      : Writer(participant, std::nullopt, preset, std::move(topic_name)) {}
  // One robot's writer of a robot-scoped topic. Throws std::invalid_argument for an id that
  // RobotPartition refuses.
  Writer(const Participant& participant, ForRobot robot,
         QosPreset preset = TopicTraits<T>::kPreset, std::string topic_name = {})
      : Writer(participant, std::optional<std::string>(std::move(robot.robot_id)), preset,
               std::move(topic_name)) {}
  ~Writer() {
    internal::DeleteEntity(writer_);
    for (const auto& [robot, writer] : per_robot_) internal::DeleteEntity(writer);
  }
  Writer(const Writer&) = delete;
  Writer& operator=(const Writer&) = delete;

  // Checks the sample (Validate; std::invalid_argument, also for a one-robot writer given a
  // sample about another robot or a fleet-wide writer past kMaxRobotsPerWriter robots) and
  // publishes it. A reliable writer whose history is full blocks up to the preset's
  // max_blocking_time, then throws DdsError (DDS_RETCODE_TIMEOUT). The sample stays owned by the
  // caller.
  void Write(const T& sample) {
    TopicTraits<T>::Validate(sample);
    Check(dds_write(EntityFor(sample), &sample), "dds_write(" + topic_.name() + ")");
    counts_->written.fetch_add(1, std::memory_order_relaxed);
  }

  // A fleet-wide writer: makes robot_id's DDS writer now, before its first sample (so that
  // WaitForReaders can wait for that robot's readers), and returns it; returns the existing one
  // when there is one. Throws std::invalid_argument for an id RobotPartition refuses or past
  // kMaxRobotsPerWriter robots, std::logic_error for a one-robot writer or a topic that is not
  // robot-scoped.
  dds_entity_t AddRobot(std::string_view robot_id) {
    if (writer_ != 0) {
      throw std::logic_error("Writer(" + topic_.name() + "): AddRobot needs a fleet-wide writer");
    }
    std::lock_guard lock(mu_);
    auto it = per_robot_.find(robot_id);
    if (it != per_robot_.end()) return it->second;
    if (per_robot_.size() >= kMaxRobotsPerWriter) {
      throw std::invalid_argument(topic_.name() + ": more than " +
                                  std::to_string(kMaxRobotsPerWriter) + " robots written to");
    }
    const std::string partition = RobotPartition(robot_id);
    const dds_entity_t e =
        internal::CreateWriter(participant_, topic_.handle(), topic_.name(), preset_, partition);
    per_robot_.emplace(std::string(robot_id), e);
    return e;
  }

  // Readers currently matched (discovered, QoS compatible); for a fleet-wide writer, summed over
  // its robots' writers.
  uint32_t MatchedReaders() const {
    uint32_t n = 0;
    for (dds_entity_t e : Entities()) n += internal::MatchedCount(e, true);
    return n;
  }
  // True once at least `n` readers are matched; false after `timeout`. A fleet-wide writer that
  // has not written yet has no DDS writer to wait on: it throws std::logic_error (make it
  // ForRobot to wait for one robot's readers before writing).
  bool WaitForReaders(uint32_t n, std::chrono::nanoseconds timeout) {
    if (writer_ != 0) return internal::WaitForMatched(writer_, true, n, timeout);
    const auto deadline = std::chrono::steady_clock::now() + timeout;
    if (Entities().empty()) {
      throw std::logic_error("Writer(" + topic_.name() +
                             "): a fleet-wide writer has no readers before it writes; make it "
                             "ForRobot, or AddRobot first, to wait for one robot's");
    }
    while (MatchedReaders() < n) {
      if (std::chrono::steady_clock::now() >= deadline) return false;
      std::this_thread::sleep_for(std::chrono::milliseconds(10));
    }
    return true;
  }
  // True when every matched reliable reader acknowledged everything written; false on timeout.
  bool WaitForAcks(std::chrono::nanoseconds timeout) {
    const auto deadline = std::chrono::steady_clock::now() + timeout;
    for (dds_entity_t e : Entities()) {
      const auto left = std::max(std::chrono::nanoseconds::zero(),
                                 std::chrono::nanoseconds(deadline - std::chrono::steady_clock::now()));
      dds_return_t rc = dds_wait_for_acks(e, internal::ToDuration(left));
      if (rc == DDS_RETCODE_TIMEOUT) return false;
      Check(rc, "dds_wait_for_acks(" + topic_.name() + ")");
    }
    return true;
  }

  // The DDS writer of a one-robot writer or of a topic that is not robot-scoped; a fleet-wide
  // writer has one per robot and throws std::logic_error.
  dds_entity_t handle() const {
    if (writer_ == 0) throw std::logic_error("Writer(" + topic_.name() + "): fleet-wide, no one handle");
    return writer_;
  }
  const std::string& topic_name() const { return topic_.name(); }

 private:
  Writer(const Participant& participant, std::optional<std::string> robot, QosPreset preset,
         std::string topic_name)
      : topic_(participant, std::move(topic_name)),
        counts_(&participant.traffic().For(topic_.name())),
        participant_(participant.handle()),
        preset_(preset),
        robot_(std::move(robot)) {
    if (robot_ && !TopicTraits<T>::kRobotScoped) {
      throw std::invalid_argument("Writer(" + topic_.name() + "): not a robot-scoped topic");
    }
    if (!TopicTraits<T>::kRobotScoped || robot_) {
      writer_ = internal::CreateWriter(participant_, topic_.handle(), topic_.name(), preset_,
                                       robot_ ? RobotPartition(*robot_) : std::string());
    }
  }

  dds_entity_t EntityFor(const T& sample) {
    if constexpr (!TopicTraits<T>::kRobotScoped) {
      return writer_;
    } else {
      const std::string_view robot = View(sample.robot_id);
      if (robot_) {
        if (robot != *robot_) {
          throw std::invalid_argument(topic_.name() + ": this writer is robot " + *robot_ +
                                      "'s, not " + std::string(robot) + "'s");
        }
        return writer_;
      }
      return AddRobot(robot);
    }
  }
  std::vector<dds_entity_t> Entities() const {
    if (writer_ != 0) return {writer_};
    std::lock_guard lock(mu_);
    std::vector<dds_entity_t> out;
    for (const auto& [robot, e] : per_robot_) out.push_back(e);
    return out;
  }

  Topic<T> topic_;
  TopicTraffic::Counts* counts_;  // the participant's, for topic_
  dds_entity_t participant_;
  QosPreset preset_;
  std::optional<std::string> robot_;  // a one-robot writer's robot
  dds_entity_t writer_ = 0;           // 0 only for a fleet-wide writer
  mutable std::mutex mu_;
  std::map<std::string, dds_entity_t, std::less<>> per_robot_;  // fleet-wide; guarded by mu_
};

// Takes samples of T. For a robot-scoped topic a reader is either one robot's (ForRobot{R}: it
// reads R's partition only and drops a sample about another robot) or fleet-wide (every robot's
// partition, kEveryRobotPartition; it drops a sample whose robot_id is not the robot of the
// partition its writer writes in, or whose writer it can no longer look up). Dropped samples
// count as `refused` in the participant's traffic and are logged (rate-limited). A topic that
// is not robot-scoped is read in the default partition.
template <typename T>
class Reader {
 public:
  explicit Reader(const Participant& participant, QosPreset preset = TopicTraits<T>::kPreset,
                  std::string topic_name = {})
      : Reader(participant, std::nullopt, preset, std::move(topic_name)) {}
  Reader(const Participant& participant, ForRobot robot,
         QosPreset preset = TopicTraits<T>::kPreset, std::string topic_name = {})
      : Reader(participant, std::optional<std::string>(std::move(robot.robot_id)), preset,
               std::move(topic_name)) {}
  ~Reader() {
    internal::DeleteEntity(waitset_);
    internal::DeleteEntity(reader_);  // also deletes the read condition
  }
  Reader(const Reader&) = delete;
  Reader& operator=(const Reader&) = delete;

  // Removes and returns up to `max_samples` samples with data, oldest first per instance.
  // Dispose/unregister notifications (no data) are consumed and skipped, and so are samples this
  // reader refuses (see the class comment). Each returned Sample owns its memory: Cyclone
  // deserializes into a buffer we allocated (no loan is held), and the buffer is freed with the
  // Sample. Throws DdsError if dds_take fails.
  std::vector<Sample<T>> Take(std::size_t max_samples = 64) {
    std::vector<Sample<T>> out;
    while (out.size() < max_samples) {
      Owned<T> buffer;
      void* ptr = buffer.get();
      dds_sample_info_t info;
      dds_return_t n =
          Check(dds_take(reader_, &ptr, &info, 1, 1), "dds_take(" + topic_.name() + ")");
      if (n == 0) break;
      if (!info.valid_data) continue;  // `buffer` frees whatever key fields were filled in
      if (!Admits(*buffer, info)) continue;
      out.push_back(Sample<T>{std::move(buffer), info});
    }
    if (!out.empty()) counts_->taken.fetch_add(out.size(), std::memory_order_relaxed);
    return out;
  }

  // True as soon as the reader holds a sample (possibly one taken already by another thread);
  // false after `timeout`. Throws DdsError if the wait fails.
  bool WaitForData(std::chrono::nanoseconds timeout) {
    dds_return_t n = dds_waitset_wait(waitset_, nullptr, 0, internal::ToDuration(timeout));
    return Check(n, "dds_waitset_wait(" + topic_.name() + ")") > 0;
  }

  uint32_t MatchedWriters() const { return internal::MatchedCount(reader_, false); }
  bool WaitForWriters(uint32_t n, std::chrono::nanoseconds timeout) {
    return internal::WaitForMatched(reader_, false, n, timeout);
  }
  // Total number of deadline periods in which an instance received no sample (teleop watchdog).
  uint32_t DeadlineMissedTotal() const {
    dds_requested_deadline_missed_status_t status;
    Check(dds_get_requested_deadline_missed_status(reader_, &status),
          "dds_get_requested_deadline_missed_status");
    return status.total_count;
  }
  // Samples this reader dropped as not their writer's robot's.
  std::uint64_t Refused() const { return refused_.load(std::memory_order_relaxed); }
  // The robots whose partition a matched writer writes in (sorted, each once): who can be
  // answered. A service makes its writers of replies for them ahead (Writer::AddRobot), so that a
  // robot has discovered the reply writer before the first reply.
  std::vector<std::string> WriterRobots() const { return internal::MatchedWriterRobots(reader_); }

  dds_entity_t handle() const { return reader_; }
  const std::string& topic_name() const { return topic_.name(); }

 private:
  Reader(const Participant& participant, std::optional<std::string> robot, QosPreset preset,
         std::string topic_name)
      : topic_(participant, std::move(topic_name)),
        counts_(&participant.traffic().For(topic_.name())),
        robot_(std::move(robot)) {
    if (robot_ && !TopicTraits<T>::kRobotScoped) {
      throw std::invalid_argument("Reader(" + topic_.name() + "): not a robot-scoped topic");
    }
    std::string partition;
    if (TopicTraits<T>::kRobotScoped) partition = robot_ ? RobotPartition(*robot_) : kEveryRobotPartition;
    reader_ = internal::CreateReader(participant.handle(), topic_.handle(), topic_.name(), preset,
                                     partition);
    condition_ =
        Check(dds_create_readcondition(reader_, DDS_ANY_STATE), "dds_create_readcondition");
    waitset_ = Check(dds_create_waitset(participant.handle()), "dds_create_waitset");
    Check(dds_waitset_attach(waitset_, condition_, 0), "dds_waitset_attach");
  }

  bool Admits(const T& sample, const dds_sample_info_t& info) {
    if constexpr (!TopicTraits<T>::kRobotScoped) {
      return true;
    } else {
      const std::string_view claimed = View(sample.robot_id);
      std::string writer_robot;  // "" while unknown: the writer is not matched any more
      if (robot_) {
        writer_robot = *robot_;  // Cyclone matched only writers in this robot's partition
      } else {
        std::lock_guard lock(mu_);
        auto it = writer_robots_.find(info.publication_handle);
        if (it != writer_robots_.end()) {
          writer_robot = it->second;
        } else if (std::optional<std::string> found =
                       internal::WriterRobot(reader_, info.publication_handle)) {
          if (writer_robots_.size() >= kMaxRobotsPerWriter) writer_robots_.clear();
          writer_robot = *found;
          writer_robots_.emplace(info.publication_handle, std::move(*found));
        }
      }
      if (!writer_robot.empty() && claimed == writer_robot) return true;
      refused_.fetch_add(1, std::memory_order_relaxed);
      counts_->refused.fetch_add(1, std::memory_order_relaxed);
      internal::LogRefused(topic_.name(), claimed, writer_robot);
      return false;
    }
  }

  Topic<T> topic_;
  TopicTraffic::Counts* counts_;  // the participant's, for topic_
  std::optional<std::string> robot_;  // a one-robot reader's robot
  dds_entity_t reader_ = 0;
  dds_entity_t condition_ = 0;
  dds_entity_t waitset_ = 0;
  std::atomic<std::uint64_t> refused_{0};
  std::mutex mu_;
  // fleet-wide: each writer's partition's robot, by publication handle; guarded by mu_
  std::map<dds_instance_handle_t, std::string> writer_robots_;
};

// Blocks until `reader` has data or `timeout` passes; returns whether it has data.
template <typename T>
bool WaitFor(Reader<T>& reader, std::chrono::nanoseconds timeout) {
  return reader.WaitForData(timeout);
}

// ---------------------------------------------------------------------------------------------
// Field helpers. Assign replaces a field's contents, freeing the old ones; the new memory comes
// from Cyclone's allocator, so Owned<T> (or dds_sample_free) releases it. Each throws
// std::bad_alloc when allocation fails and std::length_error beyond 2^32-1 elements.

void Assign(char*& field, std::string_view value);
void Assign(dds_sequence_octet& field, std::span<const uint8_t> bytes);
void Assign(dds_sequence_octet& field, std::string_view bytes);
void Assign(dds_sequence_string& field, const std::vector<std::string>& values);
void Assign(dds_sequence_erz_fleet_Waypoint& field, std::span<const erz_fleet_Waypoint> waypoints);
void Assign(dds_sequence_erz_fleet_GameCheckpoint& field,
            std::span<const erz_fleet_GameCheckpoint> checkpoints);

// Read-side views and copies; a null string reads as "" (View(const char*) is above).
std::span<const uint8_t> View(const dds_sequence_octet& seq);
std::vector<uint8_t> ToBytes(const dds_sequence_octet& seq);
std::vector<std::string> ToStrings(const dds_sequence_string& seq);
std::span<const erz_fleet_Waypoint> View(const dds_sequence_erz_fleet_Waypoint& seq);
std::span<const erz_fleet_GameCheckpoint> View(const dds_sequence_erz_fleet_GameCheckpoint& seq);

// Operator-readable enumerator names ("idle", "rtk_fixed", "front", "accepted", "underway",
// "playing"...);
// "unknown(N)" for a value outside the enum.
std::string ToString(erz_fleet_FixQuality v);
std::string ToString(erz_fleet_RobotMode v);
std::string ToString(erz_fleet_CameraId v);
std::string ToString(erz_fleet_ChunkStatus v);
std::string ToString(erz_fleet_MissionOp v);
std::string ToString(erz_fleet_MissionState v);
std::string ToString(erz_fleet_GameOp v);
std::string ToString(erz_fleet_GameState v);

}  // namespace erz::dds
