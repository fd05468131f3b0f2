// The edge agent: runs beside one rover's Earth Rovers SDK and connects it to the fleet.
//
// What it does, each on its own thread:
//   telemetry  GET /data at state_hz; publishes RobotState (heading converted once from the SDK
//              compass, fix from gps_signal and the lat = lon = 1000 no-fix sentinel, mode teleop
//              while a session is active); while an episode records, appends the answer as a
//              kTelemetry record.
//   camera     GET /v2/front at camera_hz (frame_hz while recording); resizes each frame to
//              frame_width x frame_height, publishes CameraFrame at camera_hz and, while
//              recording, appends kFrame records at frame_hz.
//   control    takes TeleopCommand samples for robot_id and relays them through TeleopRelay to
//              POST /control every control period (repeating the latest); dead-man stop on
//              silence; begins and ends episodes with sessions; appends kControl records.
//   upload     sends the spool's sealed chunks as EpisodeChunk samples once a reader is matched,
//              deletes a chunk on a ChunkAck accepted/duplicate, keeps a rejected one and retries
//              it with exponential backoff, resends an unacked one after ack_timeout_s. Chunks
//              left by an earlier run are sent too (resume).
//
// Errors: the constructor throws (std::runtime_error, std::invalid_argument, erz::dds::DdsError)
// with a message naming the bad option, the spool path or the failing DDS call; SDK failures at
// run time are logged (and shown in RobotState.issues) and retried, never fatal.
// Thread safety: Start/Stop/stats from one thread; the agent's threads share the spool under a
// mutex.
#pragma once

#include <cstdint>
#include <filesystem>
#include <memory>
#include <string>

#include "common/dds.h"
#include "edge/spool.h"

namespace erz::edge {

struct AgentOptions {
  std::string robot_id;             // required; the DDS key of every sample
  std::string sdk_url;              // required, e.g. "http://127.0.0.1:8000"
  std::string api_key;              // sent as "Authorization: Bearer KEY" when not empty
  std::filesystem::path spool_dir;  // required
  // A CYCLONEDDS_URI value for the agent's own domain; "" joins the process's domain as
  // configured by the environment (or one another participant of this process created).
  std::string dds_config;
  double state_hz = 10;   // GET /data and RobotState
  double camera_hz = 3;   // CameraFrame
  double frame_hz = 10;   // kFrame records while recording
  int frame_width = 320;  // recorded and published frame size
  int frame_height = 180;
  int jpeg_quality = 80;
  double control_hz = 10;      // POST /control while a session is active
  double deadman_s = 0.5;      // stop after this much teleop silence
  double session_end_s = 5;    // end the session (episode) after this much silence
  double ack_timeout_s = 10;   // resend a chunk not acknowledged within this time
  double retry_backoff_s = 1;  // first retry delay of a rejected chunk (doubles, up to 60 s)
  int max_chunks_in_flight = 32;
  double sdk_timeout_s = 2;  // per SDK HTTP request
  SpoolOptions spool;
};

// Counters since Start(), for tests and logs.
struct AgentStats {
  int64_t controls_sent = 0;  // successful POST /control calls (drive and stop)
  int64_t deadman_stops = 0;
  int64_t episodes_started = 0;
  int64_t telemetry_records = 0;
  int64_t frame_records = 0;
  int64_t states_published = 0;
  int64_t frames_published = 0;
  int64_t chunks_sent = 0;   // EpisodeChunk writes, resends included
  int64_t chunks_acked = 0;  // deleted after accepted/duplicate
  int64_t chunks_rejected = 0;
};

class Agent {
 public:
  // Validates the options, opens the spool (recovering after a crash) and creates the DDS
  // entities. Throws as described above. Does not contact the SDK.
  explicit Agent(AgentOptions options);
  ~Agent();  // Stop()
  Agent(const Agent&) = delete;
  Agent& operator=(const Agent&) = delete;

  // Starts the threads. Call once.
  void Start();
  // Stops the threads; an active session is stopped on the rover (0/0) and its episode ended.
  // Idempotent.
  void Stop();

  AgentStats stats() const;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

// Fix quality from a /data answer: none for the no-fix sentinel, invalid coordinates or
// gps_signal <= 0; otherwise an autonomous GPS fix.
erz_fleet_FixQuality FixQualityFromSdk(double lat_deg, double lon_deg, double gps_signal);

}  // namespace erz::edge
