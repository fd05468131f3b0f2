// edge-agent: the on-robot agent beside one rover's Earth Rovers SDK (telemetry, camera, teleop
// relay with dead-man, episode recording into the durable spool, chunk upload to ingest).
//
//   edge-agent --robot-id rover-0 --sdk-url http://127.0.0.1:8000 --spool /var/lib/erz/spool
//   edge-agent --spool DIR status [--json]     the spool's counters, without the robot
#include <signal.h>

#include <cstdio>
#include <iostream>
#include <string>

#include "common/config.h"
#include "common/dds.h"
#include "common/log.h"
#include "edge/agent.h"
#include "edge/spool.h"

namespace {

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
  bool status_json = false;
  CLI::App* status = app.add_subcommand("status", "print the spool's status and exit");
  status->add_flag("--json", status_json, "as JSON");
  erz::config::AddCommonOptions(app, common);
  try {
    if (!erz::config::ParseCommandLine(app, argc, argv)) return 0;
    erz::log::SetupLogging("edge-agent", common.log_level);
    if (status->parsed()) {
      const erz::edge::SpoolStatus s = erz::edge::Spool::ReadStatus(spool_dir);
      if (status_json) {
        std::cout << s.ToJson().dump() << "\n";
      } else {
        std::cout << "episodes recorded: " << s.episodes_recorded
                  << "\nsamples recorded: " << s.samples_recorded
                  << "\nchunks pending: " << s.chunks_pending << " (" << s.bytes_pending
                  << " bytes)\nopen episode: " << (s.open_episode.empty() ? "-" : s.open_episode)
                  << "\n";
      }
      return 0;
    }
    ParseFrameSize(frame_size, &o.frame_width, &o.frame_height);
    o.spool_dir = spool_dir;
    if (!dds_config.empty()) o.dds_config = erz::dds::CycloneUri(dds_config);

    // Block the stop signals in every thread (the agent's and Cyclone's inherit the mask) and
    // wait for them here.
    sigset_t stop_signals;
    sigemptyset(&stop_signals);
    sigaddset(&stop_signals, SIGINT);
    sigaddset(&stop_signals, SIGTERM);
    pthread_sigmask(SIG_BLOCK, &stop_signals, nullptr);

    erz::edge::Agent agent(o);
    agent.Start();
    spdlog::info("robot {} on {}, spool {}", o.robot_id, o.sdk_url, spool_dir);
    std::printf("edge-agent ready\n");
    std::fflush(stdout);
    int sig = 0;
    sigwait(&stop_signals, &sig);
    spdlog::info("signal {}: stopping", sig);
    agent.Stop();
    const erz::edge::AgentStats st = agent.stats();
    spdlog::info("stopped: {} controls sent, {} dead-man stops, {} episodes, {} chunks acked",
                 st.controls_sent, st.deadman_stops, st.episodes_started, st.chunks_acked);
    return 0;
  } catch (const std::exception& e) {
    std::fprintf(stderr, "edge-agent: %s\n", e.what());
    return 1;
  }
}
