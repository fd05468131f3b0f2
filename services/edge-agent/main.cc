// edge-agent: the on-robot agent beside one rover's Earth Rovers SDK (telemetry, camera, teleop
// relay with dead-man, episode recording into the durable spool, chunk upload to ingest, GPS
// waypoint missions with safety stops and an operator e-stop, model sync from the registry).
//
//   edge-agent --robot-id rover-0 --sdk-url http://127.0.0.1:8000 --spool /var/lib/erz/spool
//              [--geofence "lat,lon;lat,lon;lat,lon"] [--max-command 0.3]
//              [--full-speed-mps 0.8] [--gps-stale-s 3]
//              [--camera-stale-s 1] [--max-hold-s 60] [--subgoal-switch-m 5]
//              [--mission-frame-hz 10]
//              [--registry URL --registry-key PUBKEY_PEM_FILE [--channel stable]
//               [--tls-ca CA_PEM (required for an https:// registry)]
//               [--models DIR (default <spool>/../models)] [--sync-interval-s 30]
//               [--assignment-skew-s 60]]
//              [--metrics-port P [--metrics-address A] [--tls-cert F --tls-key F]]
//              [--log-format text|json]
//   edge-agent --spool DIR status [--json]     the spool's counters, without the robot
#include <algorithm>
#include <atomic>
#include <cstdio>
#include <iostream>
#include <limits>
#include <string>
#include <vector>

#include "common/config.h"
#include "common/dds.h"
#include "common/files.h"
#include "common/log.h"
#include "common/metrics.h"
#include "common/signals.h"
#include "common/systemd_notify.h"
#include "edge/agent.h"
#include "edge/spool.h"

namespace {

// The agent's figures at a scrape: its counters, the missions by outcome, the model sync state
// and the DDS traffic.
std::vector<prometheus::MetricFamily> AgentFamilies(const erz::edge::Agent& agent) {
  namespace m = erz::metrics;
  const erz::edge::AgentStats st = agent.stats();
  auto counter = [](const char* name, const char* help, std::int64_t v) {
    auto f = m::CounterFamily(name, help);
    m::AddSample(f, {}, static_cast<double>(v));
    return f;
  };
  std::vector<prometheus::MetricFamily> out;
  out.push_back(counter("erz_agent_controls_sent_total", "Drive and stop commands sent to the SDK.",
                        st.controls_sent));
  out.push_back(
      counter("erz_agent_deadman_stops_total", "Teleop dead-man stops.", st.deadman_stops));
  {
    prometheus::MetricFamily upload{
        "erz_agent_chunk_upload_seconds",
        "Acknowledged chunks' upload time, from the first send to ingest's ack (resends and "
        "backoffs included).",
        prometheus::MetricType::Histogram,
        {}};
    prometheus::ClientMetric h;
    h.histogram.sample_count = static_cast<std::uint64_t>(st.chunk_upload_count);
    h.histogram.sample_sum = st.chunk_upload_seconds_sum;
    for (std::size_t i = 0; i < erz::edge::kChunkUploadBucketsS.size(); ++i) {
      h.histogram.bucket.push_back({static_cast<std::uint64_t>(st.chunk_upload_le[i]),
                                    erz::edge::kChunkUploadBucketsS[i]});
    }
    h.histogram.bucket.push_back({h.histogram.sample_count,
                                  std::numeric_limits<double>::infinity()});
    upload.metric.push_back(std::move(h));
    out.push_back(std::move(upload));
  }
  out.push_back(
      counter("erz_agent_episodes_started_total", "Episodes recorded.", st.episodes_started));
  auto chunks = m::CounterFamily("erz_agent_chunks_total",
                                 "Episode chunks: sent (resends included), acked, rejected.");
  m::AddSample(chunks, {{"event", "sent"}}, static_cast<double>(st.chunks_sent));
  m::AddSample(chunks, {{"event", "acked"}}, static_cast<double>(st.chunks_acked));
  m::AddSample(chunks, {{"event", "rejected"}}, static_cast<double>(st.chunks_rejected));
  out.push_back(chunks);
  auto missions =
      m::CounterFamily("erz_agent_missions_total",
                       "Missions by what happened: started, completed, failed, canceled.");
  m::AddSample(missions, {{"state", "started"}}, static_cast<double>(st.missions_started));
  m::AddSample(missions, {{"state", "completed"}}, static_cast<double>(st.missions_completed));
  m::AddSample(missions, {{"state", "failed"}}, static_cast<double>(st.missions_failed));
  m::AddSample(missions, {{"state", "canceled"}}, static_cast<double>(st.missions_canceled));
  out.push_back(missions);
  out.push_back(counter("erz_agent_estops_total", "Operator e-stops acted on.", st.estops));

  const erz::edge::ModelSyncStatus ms = agent.model_sync().status();
  auto model = m::GaugeFamily("erz_agent_model_sync_state",
                              "Model sync: 1 for each state that holds (active: a model drives; "
                              "pending: one waits to be applied; issue: the latest sync failed).");
  m::AddSample(model, {{"state", "active"}}, ms.active.empty() ? 0 : 1);
  m::AddSample(model, {{"state", "pending"}}, ms.pending.empty() ? 0 : 1);
  m::AddSample(model, {{"state", "issue"}}, ms.issue.empty() ? 0 : 1);
  out.push_back(model);
  auto bad = m::GaugeFamily("erz_agent_model_bad_versions", "Model versions marked bad.");
  m::AddSample(bad, {}, static_cast<double>(ms.bad.size()));
  out.push_back(bad);
  auto sync = m::CounterFamily("erz_agent_model_sync_events_total",
                               "Model sync events: polls, downloads, refused, activations, "
                               "rollbacks.");
  m::AddSample(sync, {{"event", "poll"}}, static_cast<double>(ms.polls));
  m::AddSample(sync, {{"event", "download"}}, static_cast<double>(ms.downloads));
  m::AddSample(sync, {{"event", "refused"}}, static_cast<double>(ms.refused));
  m::AddSample(sync, {{"event", "activation"}}, static_cast<double>(ms.activations));
  m::AddSample(sync, {{"event", "rollback"}}, static_cast<double>(ms.rollbacks));
  out.push_back(sync);
  auto refusals = m::CounterFamily(
      "erz_agent_assignment_refusals_total",
      "Signed assignments the agent refused, by reason (bad_signature, malformed, wrong_robot, "
      "wrong_channel, expired, not_yet_valid, replay, below_minimum); it keeps its model.");
  for (const auto& [reason, n] : ms.assignment_refusals) {
    m::AddSample(refusals, {{"reason", reason}}, static_cast<double>(n));
  }
  out.push_back(refusals);
  out.push_back(m::DdsTraffic(agent.participant()));
  return out;
}

void ParseFrameSize(const std::string& text, int* width, int* height) {
  const auto x = text.find('x');
  try {
    if (x == std::string::npos) throw std::invalid_argument("no 'x'");
    std::size_t used_w = 0, used_h = 0;
    *width = std::stoi(text.substr(0, x), &used_w);
    *height = std::stoi(text.substr(x + 1), &used_h);
    if (used_w != x || used_h != text.size() - x - 1 || *width <= 0 || *height <= 0) {
      throw std::invalid_argument("bad number");
    }
  } catch (const std::exception&) {
    throw erz::config::ConfigError("--frame-size: '" + text + "' is not WxH, e.g. 320x180");
  }
}

}  // namespace

int main(int argc, char** argv) {
  CLI::App app{"edge-agent: the on-robot agent beside the Earth Rovers SDK"};
  app.fallthrough();
  erz::config::CommonOptions common;
  erz::edge::AgentOptions o;
  std::string spool_dir, dds_config, frame_size = "320x180";
  app.add_option("--robot-id", o.robot_id, "this robot's id (the DDS key)");
  app.add_option("--sdk-url", o.sdk_url, "the rover's SDK API, e.g. http://127.0.0.1:8000");
  app.add_option("--api-key", o.api_key, "SDK key, sent as 'Authorization: Bearer KEY'");
  app.add_option("--spool", spool_dir, "durable episode spool directory")->required();
  app.add_option("--dds-config", dds_config,
                 "Cyclone DDS XML file (discovery Tag from ERZ_DDS_TAG); default: CYCLONEDDS_URI");
  app.add_option("--frame-hz", o.frame_hz, "recorded front frames per second")
      ->capture_default_str();
  app.add_option("--frame-size", frame_size, "recorded and published frame size WxH")
      ->capture_default_str();
  app.add_option("--state-hz", o.state_hz, "GET /data and RobotState rate")->capture_default_str();
  app.add_option("--camera-hz", o.camera_hz, "CameraFrame rate")->capture_default_str();
  app.add_option("--deadman-s", o.deadman_s, "stop the rover after this much teleop silence")
      ->capture_default_str();
  app.add_option("--session-end-s", o.session_end_s, "end a session after this much silence")
      ->capture_default_str();
  app.add_option("--ack-timeout-s", o.ack_timeout_s, "resend an unacknowledged chunk after this")
      ->capture_default_str();
  // Missions.
  std::string geofence, registry_key_file, models_dir;
  double max_command = o.mission.controller.max_command;
  // The ERZ's speed at SDK linear 1.0; another embodiment states its own, so that the mission
  // speed cap (max_command x this) is known in m/s: what deadlines plan with and statuses say.
  double full_speed_mps = 0.8;
  app.add_option(
      "--geofence", geofence,
      "missions fail when the GPS leaves this polygon: \"lat,lon;lat,lon;lat,lon[;...]\"");
  app.add_option("--subgoal-switch-m", o.mission.subgoal_switch_m,
                 "a waypoint is passed within this distance (or its own radius)")
      ->capture_default_str();
  app.add_option("--gps-stale-s", o.mission.gps_stale_s,
                 "hold a mission when the GPS position has not changed for this long")
      ->capture_default_str();
  app.add_option("--camera-stale-s", o.mission.camera_stale_s,
                 "hold a mission when the newest front frame is older than this")
      ->capture_default_str();
  app.add_option("--max-hold-s", o.mission.max_hold_s, "a safety hold longer than this fails it")
      ->capture_default_str();
  app.add_option("--max-command", max_command,
                 "cap on the normalized |linear| and |angular| a mission sends (the GPS fallback "
                 "drives at it)")
      ->check(CLI::Range(0.01, 1.0))
      ->capture_default_str();
  app.add_option("--full-speed-mps", full_speed_mps,
                 "the robot's speed in m/s at SDK linear 1.0 (the ERZ: 0.8); the mission speed "
                 "cap is --max-command times this")
      ->check(CLI::Range(0.05, 20.0))
      ->capture_default_str();
  app.add_option("--mission-frame-hz", o.mission_frame_hz,
                 "front frames fetched for the policy while a mission runs")
      ->capture_default_str();
  app.add_option("--mission-max-age-s", o.mission_max_age_s,
                 "refuse a mission START sent longer ago than this")
      ->capture_default_str();
  // Model sync.
  app.add_option("--registry", o.model_sync.registry_url,
                 "model registry URL, e.g. http://127.0.0.1:8600 (default: no model sync)");
  app.add_option("--registry-key", registry_key_file, "the registry's public key (PEM file)");
  app.add_option("--channel", o.model_sync.channel, "registry channel (alias) to follow")
      ->capture_default_str();
  std::string registry_ca_file;
  erz::config::AddTlsCaOption(app, registry_ca_file);
  app.add_option("--models", models_dir, "local model store (default: <spool>/../models)");
  app.add_option("--sync-interval-s", o.model_sync.sync_interval_s,
                 "seconds between registry polls (a ModelRelease announcement polls at once)")
      ->capture_default_str();
  app.add_option("--assignment-skew-s", o.model_sync.max_clock_skew_s,
                 "clock difference to the registry tolerated when checking a signed "
                 "assignment's issue and expiry times")
      ->check(CLI::Range(0.0, 3600.0))
      ->capture_default_str();
  bool status_json = false;
  CLI::App* status = app.add_subcommand("status", "print the spool's status and exit");
  status->add_flag("--json", status_json, "as JSON");
  erz::metrics::OpsServerOptions ops;
  erz::metrics::AddOpsOptions(app, ops);
  erz::config::AddCommonOptions(app, common);
  try {
    if (!erz::config::ParseCommandLine(app, argc, argv)) return 0;
    erz::log::SetupLogging("edge-agent", common.log_level, common.log_format);
    if (status->parsed()) {
      const erz::edge::SpoolStatus s = erz::edge::Spool::ReadStatus(spool_dir);
      if (status_json) {
        std::cout << s.ToJson().dump() << "\n";
      } else {
        std::cout << "episodes recorded: " << s.episodes_recorded
                  << "\nsamples recorded: " << s.samples_recorded
                  << " (control and telemetry, as an episode's n_samples)"
                  << "\nframes recorded: " << s.frames_recorded << " (as an episode's n_frames)"
                  << "\nchunks pending: " << s.chunks_pending << " (" << s.bytes_pending
                  << " bytes)\nopen episode: " << (s.open_episode.empty() ? "-" : s.open_episode)
                  << "\n";
      }
      return 0;
    }
    ParseFrameSize(frame_size, &o.frame_width, &o.frame_height);
    o.spool_dir = spool_dir;
    if (!geofence.empty()) {
      try {
        o.mission.geofence = erz::mission::Geofence::Parse(geofence);
      } catch (const std::invalid_argument& e) {
        throw erz::config::ConfigError(std::string("--geofence: ") + e.what());
      }
    }
    o.mission.controller.max_command = max_command;
    o.mission.controller.max_linear = std::max(o.mission.controller.max_linear, max_command);
    o.mission.pursuit_linear = max_command;
    o.mission.nominal_speed_mps = max_command * full_speed_mps;
    if (!models_dir.empty()) o.model_sync.models_dir = models_dir;
    if (!o.model_sync.registry_url.empty() && registry_key_file.empty()) {
      throw erz::config::ConfigError("--registry needs --registry-key PUBKEY_PEM_FILE");
    }
    erz::config::RequireTlsCaForHttps("--registry", o.model_sync.registry_url, registry_ca_file);
    o.model_sync.registry_ca_file = registry_ca_file;
    if (!registry_key_file.empty()) {
      try {
        o.model_sync.public_key_pem = erz::ReadFile(registry_key_file);
      } catch (const std::runtime_error& e) {
        throw erz::config::ConfigError(std::string("--registry-key: ") + e.what());
      }
    }
    if (!dds_config.empty()) o.dds_config = erz::dds::CycloneUri(dds_config);

    // Block the stop signals in every thread (the agent's and Cyclone's inherit the mask) and
    // wait for them here.
    const erz::StopSignals stop_signals;

    // systemd's watchdog (WatchdogSec= in deploy/systemd/erz-edge-agent.service) is fed by the
    // control loop that drives the rover: a wedged loop stops the pings and systemd restarts
    // the agent (the rover's own 3 s dead-man stops it meanwhile).
    erz::systemd::Watchdog watchdog;
    o.on_control_pass = [&watchdog] { watchdog.Ping(); };
    erz::edge::Agent agent(o);
    erz::metrics::Metrics metrics;
    metrics.AddCollector([&agent] { return AgentFamilies(agent); });
    std::atomic<bool> started{false};
    const bool syncs = !o.model_sync.registry_url.empty();
    erz::metrics::OpsServer ops_server(ops, metrics, [&]() -> std::string {
      if (!started) return "agent not started";
      // Model sync needs the registry: ready once it has answered.
      if (syncs && agent.model_sync().status().polls == 0) return "registry not reached yet";
      return "";
    });
    ops_server.Start();
    agent.Start();
    started = true;
    spdlog::info("robot {} on {}, spool {}, model {}, mission speed cap {:.2f} m/s ({} x {} m/s)",
                 o.robot_id, o.sdk_url, spool_dir,
                 agent.model_sync().active_version().empty() ? "none (GPS fallback)"
                                                             : agent.model_sync().active_version(),
                 o.mission.nominal_speed_mps, max_command, full_speed_mps);
    std::printf("edge-agent ready\n");
    std::fflush(stdout);
    erz::systemd::NotifyReady("driving " + o.robot_id);
    const int sig = stop_signals.Wait();
    spdlog::info("signal {}: stopping", sig);
    erz::systemd::NotifyStopping();
    ops_server.Stop();
    agent.Stop();
    const erz::edge::AgentStats st = agent.stats();
    spdlog::info(
        "stopped: {} controls sent, {} dead-man stops, {} episodes, {} chunks acked, "
        "{} missions ({} completed), {} e-stops",
        st.controls_sent, st.deadman_stops, st.episodes_started, st.chunks_acked,
        st.missions_started, st.missions_completed, st.estops);
    return 0;
  } catch (const std::exception& e) {
    std::fprintf(stderr, "edge-agent: %s\n", e.what());
    return 1;
  }
}
