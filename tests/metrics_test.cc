// The ops surface of the real services: /metrics (checked by Prometheus' own `promtool check
// metrics`, lint included), /healthz and /readyz, on the registry's and fleetd's API ports and on
// the --metrics-port of worker and ingest; and ingest's --log-format json on stderr.
#include <gtest/gtest.h>
#include <unistd.h>

#include <chrono>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <optional>
#include <random>
#include <sstream>
#include <string>
#include <thread>

#include "child_process.h"
#include "common/http.h"
#include "it_env.h"
#include "test_ports.h"

namespace erz::it::metrics_test {
namespace {

namespace fs = std::filesystem;
using namespace std::chrono_literals;
using erz::testing::ChildOptions;
using erz::testing::ChildProcess;
using erz::testing::kBin;
using erz::testing::kLoopback;
using erz::testing::RunShell;
using erz::testing::ShellQuote;
using erz::testing::UniqueTag;

class MetricsTest : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = fs::temp_directory_path() / ("metrics_it_" + std::to_string(::getpid()) + "_" +
                                        std::to_string(std::random_device{}()));
    fs::create_directories(dir_);
  }
  void TearDown() override {
    std::error_code ec;
    fs::remove_all(dir_, ec);
  }

  ChildOptions Options(bool capture_stderr = false) const {
    ChildOptions o;
    o.capture_stdout = true;
    o.capture_stderr = capture_stderr;
    o.unset_env = {"CYCLONEDDS_URI"};
    o.env = {{"ERZ_DDS_TAG", tag_}};
    return o;
  }

  // The port in the first line holding `marker` followed by digits; 0 when none came in time.
  static int PortAfter(ChildProcess& child, const std::string& marker) {
    std::string out;
    const bool seen = child.WaitForLine(
        [&](std::string_view line) { return line.find(marker) != std::string_view::npos; }, 30s,
        &out);
    EXPECT_TRUE(seen) << "no '" << marker << "' in:\n" << out;
    if (!seen) return 0;
    const std::size_t at = out.find(marker) + marker.size();
    return std::stoi(out.substr(at));
  }

  // promtool's verdict on an exposition: its exit status and whatever it printed (lint
  // complaints included).
  erz::testing::ShellResult Promtool(const std::string& exposition) {
    const fs::path file = dir_ / ("scrape-" + std::to_string(scrapes_++) + ".txt");
    std::ofstream(file) << exposition;
    return RunShell("promtool check metrics < " + ShellQuote(file) + " 2>&1");
  }

  // GET /metrics, checked by promtool: it must pass with nothing to say.
  std::string ScrapeChecked(http::Client& client) {
    const http::ClientResponse r = client.Get("/metrics");
    EXPECT_EQ(r.status, 200) << r.body;
    EXPECT_EQ(r.headers.at("content-type"), "text/plain; version=0.0.4; charset=utf-8");
    const erz::testing::ShellResult check = Promtool(r.body);
    EXPECT_EQ(check.rc, 0) << check.out << "\n--- exposition:\n" << r.body;
    EXPECT_EQ(check.out, "") << "promtool complained:\n" << check.out;
    return r.body;
  }

  // The value of the sample `series` (name and labels exactly as exposed), or nullopt.
  static std::optional<double> Value(const std::string& exposition, const std::string& series) {
    std::istringstream in(exposition);
    for (std::string line; std::getline(in, line);) {
      if (line.size() > series.size() && line.compare(0, series.size(), series) == 0 &&
          line[series.size()] == ' ') {
        return std::stod(line.substr(series.size() + 1));
      }
    }
    return std::nullopt;
  }

  std::string tag_ = UniqueTag("metrics-it");
  fs::path dir_;
  int scrapes_ = 0;
};

TEST_F(MetricsTest, RegistryAndFleetdServeThemOnTheirApiPortAndFleetdNeedsItsRegistry) {
  ChildProcess registry({kBin + "/registry", "--data", (dir_ / "registry").string(), "--port", "0",
                         "--dds-config", kLoopback.string(), "--log-level", "warn"},
                        Options());
  const int registry_port = PortAfter(registry, "registry ready on port ");
  ASSERT_NE(registry_port, 0);
  http::Client reg("http://127.0.0.1:" + std::to_string(registry_port));
  EXPECT_EQ(reg.Get("/healthz").status, 200);
  EXPECT_EQ(reg.Get("/readyz").status, 200);
  EXPECT_EQ(reg.Get("/v1/models/no-such-version").status, 404);
  // A scrape counts the scrapes before it (a request is counted once answered).
  const std::string scrapes =
      R"(erz_http_requests_total{method="GET",route="/metrics",status_class="2xx"})";
  EXPECT_EQ(Value(ScrapeChecked(reg), scrapes), std::nullopt);
  const std::string second = ScrapeChecked(reg);
  EXPECT_EQ(Value(second, scrapes), 1.0) << second;
  EXPECT_EQ(Value(ScrapeChecked(reg), scrapes), 2.0);
  EXPECT_EQ(
      Value(second,
            R"(erz_http_requests_total{method="GET",route="/v1/models/*",status_class="4xx"})"),
      1.0)
      << second;
  EXPECT_EQ(second.find("no-such-version"), std::string::npos) << "a raw path became a label";
  EXPECT_EQ(Value(second, "erz_registry_aliases"), 0.0) << second;

  // fleetd with a registry that answers is ready; its API requests count by template.
  const std::string fleet_data = (dir_ / "fleet").string();
  auto start_fleetd = [&](ChildProcess& p, const std::string& registry_url) {
    p.Start({kBin + "/fleetd", "--data", fleet_data, "--port", "0", "--dds-config",
             kLoopback.string(), "--registry", registry_url, "--log-level", "warn"},
            Options());
    return PortAfter(p, "fleetd ready on port ");
  };
  {
    ChildProcess fleetd;
    const int port = start_fleetd(fleetd, "http://127.0.0.1:" + std::to_string(registry_port));
    ASSERT_NE(port, 0);
    http::Client api("http://127.0.0.1:" + std::to_string(port));
    EXPECT_EQ(api.Get("/healthz").status, 200);
    EXPECT_EQ(api.Get("/readyz").status, 200) << api.Get("/readyz").body;
    EXPECT_EQ(api.Get("/api/v1/robots").status, 401);  // no token
    const std::string text = ScrapeChecked(api);
    EXPECT_EQ(
        Value(text,
              R"(erz_http_requests_total{method="GET",route="/api/v1/robots",status_class="4xx"})"),
        1.0)
        << text;
    EXPECT_NE(text.find("erz_missions{state=\"underway\"} 0"), std::string::npos) << text;
    EXPECT_NE(text.find("# TYPE erz_dds_samples_total counter"), std::string::npos) << text;
    EXPECT_NE(text.find("# TYPE erz_jobs gauge"), std::string::npos) << text;
    EXPECT_EQ(fleetd.Terminate(10s), 0);
  }
  // ... and not ready while that registry is away (alive all the same).
  ASSERT_EQ(registry.Terminate(10s), 0);
  ChildProcess fleetd;
  const int port = start_fleetd(fleetd, "http://127.0.0.1:" + std::to_string(registry_port));
  ASSERT_NE(port, 0);
  http::Client api("http://127.0.0.1:" + std::to_string(port));
  EXPECT_EQ(api.Get("/healthz").status, 200);
  const http::ClientResponse ready = api.Get("/readyz");
  EXPECT_EQ(ready.status, 503);
  EXPECT_NE(ready.body.find("registry unreachable"), std::string::npos) << ready.body;
  EXPECT_EQ(fleetd.Terminate(10s), 0);
}

TEST_F(MetricsTest, WorkerAndIngestServeThemOnTheirMetricsPort) {
  const std::string data = (dir_ / "data").string();
  // One short job, there before the worker starts.
  const auto enqueued = RunShell(ShellQuote(kBin + "/fleetctl") + " --data " + ShellQuote(data) +
                                 " jobs enqueue sleep --payload '{\"seconds\": 0.05}'");
  ASSERT_EQ(enqueued.rc, 0) << enqueued.out;

  ChildProcess worker({kBin + "/worker", "--data", data, "--no-schedule", "--poll-s", "0.05",
                       "--metrics-port", "0", "--log-level", "info"},
                      Options(true));
  const int worker_port = PortAfter(worker, "metrics on http://127.0.0.1:");
  ASSERT_NE(worker_port, 0);
  http::Client w("http://127.0.0.1:" + std::to_string(worker_port));
  EXPECT_EQ(w.Get("/healthz").status, 200);
  const std::string done_count = R"(erz_job_duration_seconds_count{kind="sleep",outcome="done"})";
  std::string text;
  for (const auto deadline = std::chrono::steady_clock::now() + 20s;
       std::chrono::steady_clock::now() < deadline;) {
    text = w.Get("/metrics").body;
    if (Value(text, done_count) == 1.0) break;
    std::this_thread::sleep_for(50ms);
  }
  text = ScrapeChecked(w);
  EXPECT_EQ(Value(text, done_count), 1.0) << text;
  EXPECT_EQ(Value(text, R"(erz_jobs{kind="sleep",state="done"})"), 1.0) << text;
  EXPECT_EQ(Value(text, R"(erz_jobs{kind="sleep",state="queued"})"), 0.0) << text;
  EXPECT_EQ(w.Get("/readyz").status, 200);
  EXPECT_EQ(worker.Terminate(10s), 0);

  ChildProcess ingest({kBin + "/ingest", "--data", data, "--dds-config", kLoopback.string(),
                       "--metrics-port", "0", "--log-format", "json"},
                      Options(true));
  const int ingest_port = PortAfter(ingest, "metrics on http://127.0.0.1:");
  ASSERT_NE(ingest_port, 0);
  http::Client in("http://127.0.0.1:" + std::to_string(ingest_port));
  // Ready once the store and the participant are up (the port is served before that).
  int ready = 0;
  for (const auto deadline = std::chrono::steady_clock::now() + 20s;
       std::chrono::steady_clock::now() < deadline && ready != 200;) {
    ready = in.Get("/readyz").status;
    if (ready != 200) std::this_thread::sleep_for(20ms);
  }
  EXPECT_EQ(ready, 200);
  text = ScrapeChecked(in);
  EXPECT_EQ(Value(text, R"(erz_ingest_chunks_total{result="accepted"})"), 0.0) << text;
  EXPECT_EQ(Value(text, "erz_ingest_bytes_total"), 0.0) << text;
  EXPECT_EQ(Value(text, R"(erz_dds_samples_total{direction="in",topic="erz/fleet/episode_chunk"})"),
            0.0)
      << text;
  EXPECT_EQ(ingest.Terminate(10s), 0);

  // --log-format json: every line on stderr is one JSON object with the four fields.
  std::istringstream lines(ingest.Output());
  int objects = 0;
  for (std::string line; std::getline(lines, line);) {
    if (line.empty()) continue;
    const nlohmann::json j = nlohmann::json::parse(line, nullptr, false);
    ASSERT_TRUE(j.is_object()) << "not a JSON line: " << line;
    EXPECT_EQ(j.at("logger"), "ingest");
    EXPECT_TRUE(j.contains("time") && j.contains("level") && j.contains("message")) << line;
    ++objects;
  }
  EXPECT_GE(objects, 2);  // at least "metrics on ..." and "storing chunks in ..."
}

TEST_F(MetricsTest, EdgeAgentServesThemOnItsMetricsPort) {
  ChildProcess sim({kBin + "/erz-sim", "--rovers", "1", "--http-port-base", "0", "--seed", "5",
                    "--log-level", "warn"},
                   Options());
  std::string out;
  ASSERT_TRUE(sim.WaitForLine("erz-sim ready", 30s, &out)) << out;
  const erz::testing::SimPorts ports = erz::testing::ParseSimPorts(out);
  ChildProcess agent({kBin + "/edge-agent", "--robot-id", "rover-0", "--sdk-url", ports.RoverUrl(0),
                      "--spool", (dir_ / "spool").string(), "--dds-config", kLoopback.string(),
                      "--metrics-port", "0", "--log-level", "info"},
                     Options(true));
  const int port = PortAfter(agent, "metrics on http://127.0.0.1:");
  ASSERT_NE(port, 0);
  http::Client client("http://127.0.0.1:" + std::to_string(port));
  EXPECT_EQ(client.Get("/healthz").status, 200);
  int ready = 0;
  for (const auto deadline = std::chrono::steady_clock::now() + 20s;
       std::chrono::steady_clock::now() < deadline && ready != 200;) {
    ready = client.Get("/readyz").status;
    if (ready != 200) std::this_thread::sleep_for(20ms);
  }
  EXPECT_EQ(ready, 200);
  // The agent publishes its RobotState: the DDS "out" figure of some topic grows.
  auto dds_out = [](const std::string& text) {
    double sum = 0;
    std::istringstream in(text);
    for (std::string line; std::getline(in, line);) {
      if (line.rfind("erz_dds_samples_total{direction=\"out\"", 0) == 0) {
        sum += std::stod(line.substr(line.rfind(' ') + 1));
      }
    }
    return sum;
  };
  const std::string first = ScrapeChecked(client);
  std::string text = first;
  for (const auto deadline = std::chrono::steady_clock::now() + 20s;
       std::chrono::steady_clock::now() < deadline && dds_out(text) <= dds_out(first);) {
    std::this_thread::sleep_for(100ms);
    text = client.Get("/metrics").body;
  }
  EXPECT_GT(dds_out(text), dds_out(first)) << text;
  text = ScrapeChecked(client);
  EXPECT_EQ(Value(text, R"(erz_agent_model_sync_state{state="active"})"), 0.0) << text;
  EXPECT_EQ(Value(text, R"(erz_agent_missions_total{state="started"})"), 0.0) << text;
  EXPECT_TRUE(Value(text, "erz_agent_controls_sent_total")) << text;
  // No chunk uploaded yet: an empty histogram, its +Inf bucket equal to its count.
  EXPECT_EQ(Value(text, R"(erz_agent_chunk_upload_seconds_bucket{le="+Inf"})"), 0.0) << text;
  EXPECT_EQ(Value(text, "erz_agent_chunk_upload_seconds_count"), 0.0) << text;
  EXPECT_EQ(agent.Terminate(10s), 0);
}

}  // namespace
}  // namespace erz::it::metrics_test
