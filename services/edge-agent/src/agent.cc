// The edge agent's threads: telemetry, camera, teleop relay with recording, chunk upload
// (see edge/agent.h).
#include "edge/agent.h"

#include <spdlog/spdlog.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <condition_variable>
#include <map>
#include <mutex>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <random>
#include <stdexcept>
#include <thread>
#include <utility>
#include <vector>

#include "common/geodesy.h"
#include "common/http.h"
#include "edge/teleop_relay.h"
#include "storage/blob_store.h"

namespace erz::edge {
namespace {

using Json = nlohmann::json;
using SteadyClock = std::chrono::steady_clock;

double UnixNow() {
  return std::chrono::duration<double>(std::chrono::system_clock::now().time_since_epoch()).count();
}

double SteadyNow() {
  return std::chrono::duration<double>(SteadyClock::now().time_since_epoch()).count();
}

std::string Base64Decode(std::string_view in) {
  static const auto kTable = [] {
    std::array<int8_t, 256> t{};
    t.fill(-1);
    const char* alphabet = "ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    for (int i = 0; i < 64; ++i) t[static_cast<uint8_t>(alphabet[i])] = static_cast<int8_t>(i);
    return t;
  }();
  std::string out;
  out.reserve(in.size() * 3 / 4);
  uint32_t acc = 0;
  int bits = 0;
  for (char c : in) {
    const int v = kTable[static_cast<uint8_t>(c)];
    if (v < 0) continue;  // padding, whitespace
    acc = (acc << 6) | static_cast<uint32_t>(v);
    bits += 6;
    if (bits >= 8) {
      bits -= 8;
      out.push_back(static_cast<char>((acc >> bits) & 0xff));
    }
  }
  return out;
}

// A number field of an SDK answer, which old SDK versions sent as a string (e.g. "timestamp");
// `fallback` when missing or unreadable.
double NumberOr(const Json& j, const char* key, double fallback) {
  auto it = j.find(key);
  if (it == j.end()) return fallback;
  if (it->is_number()) return it->get<double>();
  if (it->is_string()) {
    try {
      return std::stod(it->get<std::string>());
    } catch (const std::exception&) {
    }
  }
  return fallback;
}

// An episode id never used before: robot id (restricted to the spool's alphabet), unix ms and a
// random suffix.
std::string NewEpisodeId(const std::string& robot_id) {
  std::string id;
  for (char c : robot_id) {
    const bool ok = std::isalnum(static_cast<unsigned char>(c)) != 0 || c == '-' || c == '_';
    id.push_back(ok ? c : '_');
  }
  static std::mt19937_64 rng(std::random_device{}());
  const auto ms = static_cast<int64_t>(UnixNow() * 1000);
  char suffix[16];
  std::snprintf(suffix, sizeof suffix, "%04x", static_cast<unsigned>(rng() & 0xffff));
  return id + "_" + std::to_string(ms) + "_" + suffix;
}

}  // namespace

erz_fleet_FixQuality FixQualityFromSdk(double lat_deg, double lon_deg, double gps_signal) {
  if (!geo::IsValidLatLon(lat_deg, lon_deg)) return erz_fleet_FIX_NONE;  // includes 1000/1000
  if (!(gps_signal > 0)) return erz_fleet_FIX_NONE;
  return erz_fleet_FIX_GPS;
}

struct Agent::Impl {
  explicit Impl(AgentOptions o)
      : options(std::move(o)),
        spool(options.spool_dir, options.spool),
        participant(dds::ParticipantOptions{0, options.dds_config}),
        state_writer(participant),
        frame_writer(participant),
        teleop_reader(participant),
        chunk_writer(participant),
        ack_reader(participant),
        relay(RelayOptions{options.deadman_s, options.session_end_s}) {}

  AgentOptions options;
  std::mutex spool_mu;  // guards spool
  Spool spool;
  dds::Participant participant;
  dds::Writer<erz_fleet_RobotState> state_writer;
  dds::Writer<erz_fleet_CameraFrame> frame_writer;
  dds::Reader<erz_fleet_TeleopCommand> teleop_reader;
  dds::Writer<erz_fleet_EpisodeChunk> chunk_writer;
  dds::Reader<erz_fleet_ChunkAck> ack_reader;
  TeleopRelay relay;  // control thread only

  std::atomic<bool> session_active{false};
  std::atomic<bool> recording{false};

  std::mutex run_mu;
  std::condition_variable run_cv;
  bool running = false;
  bool started = false;
  std::vector<std::thread> threads;

  mutable std::mutex stats_mu;
  AgentStats stats;

  void Count(int64_t AgentStats::*field, int64_t n = 1) {
    std::lock_guard<std::mutex> lock(stats_mu);
    stats.*field += n;
  }

  // Sleeps until `deadline` (steady seconds); false when the agent is stopping.
  bool SleepUntil(double deadline_s) {
    std::unique_lock<std::mutex> lock(run_mu);
    const auto until = SteadyClock::time_point(std::chrono::duration_cast<SteadyClock::duration>(
        std::chrono::duration<double>(deadline_s)));
    run_cv.wait_until(lock, until, [&] { return !running; });
    return running;
  }
  bool Running() {
    std::lock_guard<std::mutex> lock(run_mu);
    return running;
  }

  http::Client MakeSdkClient() const {
    http::ClientOptions co;
    const auto timeout =
        std::chrono::milliseconds(static_cast<int64_t>(options.sdk_timeout_s * 1000));
    co.connect_timeout = timeout;
    co.request_timeout = timeout;
    if (!options.api_key.empty()) co.default_headers["Authorization"] = "Bearer " + options.api_key;
    return http::Client(options.sdk_url, co);
  }

  // Appends to the open episode, if any; returns whether it did.
  bool AppendIfRecording(RecordType type, double t_unix_s, std::string_view payload) {
    std::lock_guard<std::mutex> lock(spool_mu);
    if (spool.open_episode().empty()) return false;
    spool.Append(type, t_unix_s, payload);
    return true;
  }

  // ---- telemetry ------------------------------------------------------------------------------
  void TelemetryLoop() {
    http::Client sdk = MakeSdkClient();
    const double period_s = 1.0 / options.state_hz;
    std::string last_error;
    Json last;  // the latest good /data answer
    double next_s = SteadyNow();
    while (Running()) {
      std::vector<std::string> issues;
      try {
        const http::ClientResponse r = sdk.Get("/data");
        if (r.status != 200) {
          throw std::runtime_error("GET /data answered " + std::to_string(r.status) + ": " +
                                   r.body.substr(0, 200));
        }
        Json j = r.JsonBody();
        if (!j.is_object()) throw std::runtime_error("GET /data answered a non-object");
        last = j;
        if (!last_error.empty()) spdlog::info("SDK /data is back");
        last_error.clear();
        if (AppendIfRecording(RecordType::kTelemetry, NumberOr(j, "timestamp", UnixNow()),
                              r.body)) {
          Count(&AgentStats::telemetry_records);
        }
      } catch (const std::exception& e) {
        if (last_error != e.what()) spdlog::warn("SDK {}: {}", options.sdk_url, e.what());
        last_error = e.what();
        issues.push_back(std::string("sdk: ") + e.what());
      }
      PublishState(last, issues);
      next_s = std::max(next_s + period_s, SteadyNow());
      if (!SleepUntil(next_s)) break;
    }
  }

  void PublishState(const Json& data, const std::vector<std::string>& issues) {
    dds::Owned<erz_fleet_RobotState> s;
    dds::Assign(s->robot_id, options.robot_id);
    s->t_unix_s = UnixNow();
    const double lat = NumberOr(data, "latitude", 1000);
    const double lon = NumberOr(data, "longitude", 1000);
    s->fix = FixQualityFromSdk(lat, lon, NumberOr(data, "gps_signal", 0));
    if (s->fix != erz_fleet_FIX_NONE) {
      s->lat_deg = lat;
      s->lon_deg = lon;
    }
    const double compass_deg = NumberOr(data, "orientation", NAN);
    s->heading_rad = std::isfinite(compass_deg) ? geo::CompassDegToEnuRad(compass_deg) : 0.0;
    s->battery_pct = std::clamp(NumberOr(data, "battery", 0), 0.0, 100.0);
    const double speed = NumberOr(data, "speed", 0);
    s->speed_mps = std::isfinite(speed) ? speed : 0.0;
    s->mode = session_active.load() ? erz_fleet_MODE_TELEOP : erz_fleet_MODE_IDLE;
    dds::Assign(s->mission_id, "");
    dds::Assign(s->model_version, "");
    dds::Assign(s->issues, issues);
    try {
      state_writer.Write(*s);
      Count(&AgentStats::states_published);
    } catch (const std::exception& e) {
      spdlog::warn("publishing RobotState: {}", e.what());
    }
  }

  // ---- camera ---------------------------------------------------------------------------------
  void CameraLoop() {
    http::Client sdk = MakeSdkClient();
    const double publish_period_s = 1.0 / options.camera_hz;
    double last_publish_s = -1e9;
    uint32_t seq = 0;
    std::string last_error;
    const std::vector<int> params = {cv::IMWRITE_JPEG_QUALITY, options.jpeg_quality};
    double next_s = SteadyNow();
    while (Running()) {
      const bool rec = recording.load();
      const double period_s =
          1.0 / (rec ? std::max(options.frame_hz, options.camera_hz) : options.camera_hz);
      try {
        const http::ClientResponse r = sdk.Get("/v2/front");
        if (r.status != 200) {
          throw std::runtime_error("GET /v2/front answered " + std::to_string(r.status) + ": " +
                                   r.body.substr(0, 200));
        }
        const Json j = r.JsonBody();
        const std::string jpeg = Base64Decode(j.at("front_frame").get<std::string>());
        const double t_unix_s = NumberOr(j, "timestamp", UnixNow());
        const cv::Mat raw(1, static_cast<int>(jpeg.size()), CV_8UC1,
                          const_cast<char*>(jpeg.data()));
        cv::Mat image = cv::imdecode(raw, cv::IMREAD_COLOR);
        if (image.empty()) throw std::runtime_error("GET /v2/front: front_frame is not a JPEG");
        if (image.cols != options.frame_width || image.rows != options.frame_height) {
          cv::Mat resized;
          cv::resize(image, resized, cv::Size(options.frame_width, options.frame_height), 0, 0,
                     cv::INTER_AREA);
          image = resized;
        }
        std::vector<uchar> out;
        if (!cv::imencode(".jpg", image, out, params)) {
          throw std::runtime_error("JPEG encoding of the front frame failed");
        }
        const std::string_view bytes(reinterpret_cast<const char*>(out.data()), out.size());
        if (rec && AppendIfRecording(RecordType::kFrame, t_unix_s, bytes)) {
          Count(&AgentStats::frame_records);
        }
        const double now_s = SteadyNow();
        if (now_s - last_publish_s >= publish_period_s * 0.95) {
          last_publish_s = now_s;
          dds::Owned<erz_fleet_CameraFrame> f;
          dds::Assign(f->robot_id, options.robot_id);
          f->camera = erz_fleet_CAMERA_FRONT;
          f->t_unix_s = t_unix_s;
          f->seq = seq++;
          f->width = static_cast<uint16_t>(image.cols);
          f->height = static_cast<uint16_t>(image.rows);
          dds::Assign(f->jpeg, bytes);
          frame_writer.Write(*f);
          Count(&AgentStats::frames_published);
        }
        last_error.clear();
      } catch (const std::exception& e) {
        if (last_error != e.what()) spdlog::warn("camera: {}", e.what());
        last_error = e.what();
      }
      next_s = std::max(next_s + period_s, SteadyNow());
      if (!SleepUntil(next_s)) break;
    }
  }

  // ---- teleop relay and recording ---------------------------------------------------------------
  int64_t episode_commands = 0;

  void BeginEpisode(const TeleopValue& c) {
    const std::string id = NewEpisodeId(options.robot_id);
    const Json meta = {{"robot_id", options.robot_id},       {"session_id", c.session_id},
                       {"started_unix_s", UnixNow()},        {"source", "teleop"},
                       {"frame_width", options.frame_width}, {"frame_height", options.frame_height},
                       {"frame_hz", options.frame_hz}};
    {
      std::lock_guard<std::mutex> lock(spool_mu);
      spool.BeginEpisode(id, meta);
    }
    episode_commands = 0;
    recording = true;
    Count(&AgentStats::episodes_started);
    spdlog::info("teleop session '{}' began: recording episode {}", c.session_id, id);
  }

  void EndEpisode(const std::string& reason, const std::string& session_id) {
    std::string id;
    {
      std::lock_guard<std::mutex> lock(spool_mu);
      id = spool.open_episode();
      if (id.empty()) return;
      spool.EndEpisode({{"reason", reason},
                        {"session_id", session_id},
                        {"commands", episode_commands},
                        {"ended_unix_s", UnixNow()}});
    }
    recording = false;
    spdlog::info("teleop session '{}' ended ({}): episode {} sealed", session_id, reason, id);
  }

  // POST /control; records a kControl when it succeeded.
  void SendControl(http::Client& sdk, const TeleopValue& c, const char* source) {
    const Json body = {
        {"command", {{"linear", c.linear}, {"angular", c.angular}, {"lamp", c.lamp ? 1 : 0}}}};
    try {
      const http::ClientResponse r = sdk.Post("/control", body);
      const double applied_unix_s = UnixNow();
      if (r.status != 200) {
        throw std::runtime_error("POST /control answered " + std::to_string(r.status) + ": " +
                                 r.body.substr(0, 200));
      }
      Count(&AgentStats::controls_sent);
      ++episode_commands;
      const Json rec = {{"session_id", c.session_id},
                        {"seq", c.seq},
                        {"sent_unix_s", c.sent_unix_s},
                        {"applied_unix_s", applied_unix_s},
                        {"linear", c.linear},
                        {"angular", c.angular},
                        {"lamp", c.lamp},
                        {"source", source}};
      AppendIfRecording(RecordType::kControl, applied_unix_s, rec.dump());
      control_error.clear();
    } catch (const std::exception& e) {
      if (control_error != e.what()) spdlog::warn("SDK {}: {}", options.sdk_url, e.what());
      control_error = e.what();
    }
  }
  std::string control_error;

  void ControlLoop() {
    http::Client sdk = MakeSdkClient();
    const double period_s = 1.0 / options.control_hz;
    double next_tick_s = SteadyNow() + period_s;
    while (Running()) {
      const double wait_s = std::clamp(next_tick_s - SteadyNow(), 0.0, 0.02);
      try {
        teleop_reader.WaitForData(std::chrono::microseconds(static_cast<int64_t>(wait_s * 1e6)));
      } catch (const std::exception& e) {
        spdlog::warn("teleop reader: {}", e.what());
      }
      bool send_now = false;
      for (auto& s : teleop_reader.Take()) {
        if (dds::View(s->robot_id) != options.robot_id) continue;
        TeleopValue v;
        v.session_id = std::string(dds::View(s->session_id));
        v.seq = s->seq;
        v.sent_unix_s = s->sent_unix_s;
        v.linear = std::isfinite(s->linear) ? std::clamp(s->linear, -1.0, 1.0) : 0.0;
        v.angular = std::isfinite(s->angular) ? std::clamp(s->angular, -1.0, 1.0) : 0.0;
        v.lamp = s->lamp;
        if (v.session_id.empty()) continue;
        const std::string previous = relay.active() ? relay.session_id() : "";
        switch (relay.Offer(v, SteadyNow())) {
          case TeleopRelay::Verdict::kNewSession:
            EndEpisode("new_session", previous);
            BeginEpisode(v);
            session_active = true;
            send_now = true;
            break;
          case TeleopRelay::Verdict::kAccepted:
            send_now = true;
            break;
          case TeleopRelay::Verdict::kOutOfOrder:
            spdlog::debug("teleop: ignored stale seq {} of session '{}'", v.seq, v.session_id);
            break;
          case TeleopRelay::Verdict::kClosedSession:
            spdlog::debug("teleop: ignored command of closed session '{}'", v.session_id);
            break;
        }
      }
      const double now_s = SteadyNow();
      if (!send_now && now_s < next_tick_s) continue;
      next_tick_s = now_s + period_s;
      const TeleopRelay::Step step = relay.Tick(now_s);
      if (step.deadman_tripped) {
        Count(&AgentStats::deadman_stops);
        spdlog::warn("dead-man: no teleop command of session '{}' for {:.1f} s, stopping the rover",
                     step.command.session_id, options.deadman_s);
      }
      if (step.kind == TeleopRelay::Step::Kind::kDrive) {
        SendControl(sdk, step.command, "teleop");
      } else if (step.kind == TeleopRelay::Step::Kind::kStop) {
        SendControl(sdk, step.command, "deadman");
      }
      if (step.session_ended) {
        session_active = false;
        EndEpisode("silence", step.command.session_id);
      }
    }
    if (relay.active()) {
      TeleopValue stop;
      stop.session_id = relay.session_id();
      SendControl(sdk, stop, "shutdown");
      const std::string session = relay.session_id();
      relay.EndSession();
      session_active = false;
      EndEpisode("shutdown", session);
    }
  }

  // ---- upload -----------------------------------------------------------------------------------
  struct Tracked {
    double sent_s = -1;  // steady time of the last send; < 0: not in flight
    double retry_at_s = 0;
    double backoff_s = 0;
  };

  void UploadLoop() {
    std::map<std::pair<std::string, uint32_t>, Tracked> tracked;
    double next_scan_s = 0;
    while (Running()) {
      try {
        ack_reader.WaitForData(std::chrono::milliseconds(50));
        HandleAcks(tracked);
        const double now_s = SteadyNow();
        if (now_s >= next_scan_s) {
          next_scan_s = now_s + 0.1;
          SendPending(tracked, now_s);
        }
      } catch (const std::exception& e) {
        spdlog::warn("upload: {}", e.what());
        if (!SleepUntil(SteadyNow() + 0.5)) break;
      }
    }
  }

  void HandleAcks(std::map<std::pair<std::string, uint32_t>, Tracked>& tracked) {
    for (auto& a : ack_reader.Take()) {
      if (dds::View(a->robot_id) != options.robot_id) continue;
      const std::string episode(dds::View(a->episode_id));
      const auto key = std::make_pair(episode, a->seq);
      if (a->status == erz_fleet_CHUNK_ACCEPTED || a->status == erz_fleet_CHUNK_DUPLICATE) {
        bool deleted = false;
        {
          std::lock_guard<std::mutex> lock(spool_mu);
          deleted = spool.Ack(episode, a->seq);
        }
        tracked.erase(key);
        if (deleted) {
          Count(&AgentStats::chunks_acked);
          spdlog::debug("chunk {}#{} acknowledged ({})", episode, a->seq, dds::ToString(a->status));
        }
      } else {
        Tracked& t = tracked[key];
        t.sent_s = -1;
        t.backoff_s = t.backoff_s <= 0 ? options.retry_backoff_s : std::min(2 * t.backoff_s, 60.0);
        t.retry_at_s = SteadyNow() + t.backoff_s;
        Count(&AgentStats::chunks_rejected);
        spdlog::warn("chunk {}#{} rejected by ingest: '{}'; kept, retry in {:.1f} s", episode,
                     a->seq, dds::View(a->reason), t.backoff_s);
      }
    }
  }

  void SendPending(std::map<std::pair<std::string, uint32_t>, Tracked>& tracked, double now_s) {
    if (chunk_writer.MatchedReaders() == 0) {
      for (auto& [key, t] : tracked) t.sent_s = -1;  // send again once ingest is there
      return;
    }
    std::vector<SealedChunk> pending;
    {
      std::lock_guard<std::mutex> lock(spool_mu);
      pending = spool.Pending();
    }
    std::map<std::pair<std::string, uint32_t>, Tracked> kept;
    for (const SealedChunk& c : pending) {
      auto key = std::make_pair(c.episode_id, c.seq);
      auto it = tracked.find(key);
      kept[key] = it == tracked.end() ? Tracked{} : it->second;
    }
    tracked.swap(kept);
    int in_flight = 0;
    for (const auto& [key, t] : tracked) {
      if (t.sent_s >= 0 && now_s - t.sent_s < options.ack_timeout_s) ++in_flight;
    }
    for (const SealedChunk& c : pending) {
      Tracked& t = tracked[{c.episode_id, c.seq}];
      if (t.sent_s >= 0 && now_s - t.sent_s < options.ack_timeout_s) continue;  // in flight
      if (now_s < t.retry_at_s) continue;                                       // backing off
      if (in_flight >= options.max_chunks_in_flight) break;
      if (t.sent_s >= 0) {
        spdlog::info("chunk {}#{} not acknowledged within {:.0f} s: sending again", c.episode_id,
                     c.seq, options.ack_timeout_s);
      }
      std::string bytes;
      {
        std::lock_guard<std::mutex> lock(spool_mu);
        bytes = spool.ReadChunk(c);
      }
      dds::Owned<erz_fleet_EpisodeChunk> s;
      dds::Assign(s->robot_id, options.robot_id);
      dds::Assign(s->episode_id, c.episode_id);
      s->seq = c.seq;
      s->last = c.last;
      s->total_chunks = c.last ? c.seq + 1 : 0;  // known only on the last chunk
      dds::Assign(s->sha256, storage::Sha256Hex(bytes));
      dds::Assign(s->payload, std::string_view(bytes));
      try {
        chunk_writer.Write(*s);
      } catch (const dds::DdsError& e) {
        spdlog::debug("chunk {}#{}: {} (writer busy, later)", c.episode_id, c.seq, e.what());
        break;
      }
      t.sent_s = now_s;
      ++in_flight;
      Count(&AgentStats::chunks_sent);
      spdlog::debug("chunk {}#{} sent ({} bytes{})", c.episode_id, c.seq, bytes.size(),
                    c.last ? ", last" : "");
    }
  }
};

Agent::Agent(AgentOptions options) {
  if (options.robot_id.empty()) throw std::invalid_argument("edge agent: --robot-id is required");
  if (options.sdk_url.empty()) throw std::invalid_argument("edge agent: --sdk-url is required");
  if (options.spool_dir.empty()) throw std::invalid_argument("edge agent: --spool is required");
  auto positive = [](double v, const char* name) {
    if (!(v > 0) || !std::isfinite(v)) {
      throw std::invalid_argument(std::string("edge agent: ") + name + " must be positive, got " +
                                  std::to_string(v));
    }
  };
  positive(options.state_hz, "--state-hz");
  positive(options.camera_hz, "--camera-hz");
  positive(options.frame_hz, "--frame-hz");
  positive(options.control_hz, "control rate");
  positive(options.deadman_s, "dead-man time");
  positive(options.session_end_s, "session end time");
  positive(options.ack_timeout_s, "ack timeout");
  if (options.frame_width <= 0 || options.frame_height <= 0 || options.frame_width > 65535 ||
      options.frame_height > 65535) {
    throw std::invalid_argument("edge agent: --frame-size must be WxH with positive sides");
  }
  if (options.session_end_s < options.deadman_s) {
    throw std::invalid_argument(
        "edge agent: the session end time must not be below the dead-man time");
  }
  impl_ = std::make_unique<Impl>(std::move(options));
}

Agent::~Agent() { Stop(); }

void Agent::Start() {
  std::lock_guard<std::mutex> lock(impl_->run_mu);
  if (impl_->started) throw std::logic_error("Agent::Start called twice");
  impl_->started = true;
  impl_->running = true;
  Impl* p = impl_.get();
  impl_->threads.emplace_back([p] { p->TelemetryLoop(); });
  impl_->threads.emplace_back([p] { p->CameraLoop(); });
  impl_->threads.emplace_back([p] { p->ControlLoop(); });
  impl_->threads.emplace_back([p] { p->UploadLoop(); });
}

void Agent::Stop() {
  {
    std::lock_guard<std::mutex> lock(impl_->run_mu);
    impl_->running = false;
  }
  impl_->run_cv.notify_all();
  for (std::thread& t : impl_->threads) {
    if (t.joinable()) t.join();
  }
  impl_->threads.clear();
}

AgentStats Agent::stats() const {
  std::lock_guard<std::mutex> lock(impl_->stats_mu);
  return impl_->stats;
}

}  // namespace erz::edge
