// Prometheus metrics of a service, and its operations endpoints: GET /metrics (the text
// exposition format 0.0.4), GET /healthz and GET /readyz.
//
// The figures live in prometheus-cpp's core library (Debian's prometheus-cpp-dev): counters,
// gauges and histograms with labels, thread-safe, an atomic add per Increment. Figures that
// another part keeps already (a store's job counts, a DDS participant's TopicTraffic) are read
// when scraped, by a Collector, instead of being copied on every change.
//
//   erz::metrics::Metrics metrics;
//   auto& chunks = prometheus::BuildCounter().Name("erz_ingest_chunks_total")
//                      .Help("...").Register(metrics.registry()).Add({{"result", "accepted"}});
//   metrics.AddCollector([&] { return std::vector{erz::metrics::DdsTraffic(participant)}; });
//   erz::metrics::AddOpsRoutes(server, metrics, [&] { return store_ok ? "" : "store closed"; });
//
// Names follow Prometheus' conventions (an erz_ prefix, the unit as a suffix, counters end in
// _total), so that `promtool check metrics` finds nothing to lint; every family has HELP. No
// label holds a user's or robot's id or a secret: the endpoints are open.
#pragma once

#include <prometheus/counter.h>
#include <prometheus/family.h>
#include <prometheus/histogram.h>
#include <prometheus/metric_family.h>
#include <prometheus/registry.h>

#include <CLI/CLI.hpp>
#include <array>
#include <chrono>
#include <cstdint>
#include <functional>
#include <map>
#include <memory>
#include <mutex>
#include <string>
#include <string_view>
#include <vector>

#include "common/dds.h"
#include "common/http.h"

namespace erz::metrics {

// The Content-Type of GET /metrics.
inline constexpr char kContentType[] = "text/plain; version=0.0.4; charset=utf-8";

// Histogram buckets, seconds: HTTP requests (1 ms .. 10 s) and jobs (10 ms .. 1 h).
prometheus::Histogram::BucketBoundaries HttpBuckets();
prometheus::Histogram::BucketBoundaries JobBuckets();

// Makes families at scrape time. Runs on the scraping thread: it must be thread-safe. An
// exception it throws fails that scrape (500) and is logged.
using Collector = std::function<std::vector<prometheus::MetricFamily>()>;

// One service's metrics. Thread-safe.
class Metrics {
 public:
  Metrics();
  Metrics(const Metrics&) = delete;
  Metrics& operator=(const Metrics&) = delete;

  // Where counters, gauges and histograms are registered (prometheus::BuildCounter() ...).
  prometheus::Registry& registry() { return *registry_; }
  // Adds a collector; what it returns is part of every later Exposition().
  void AddCollector(Collector collector);
  // Everything registered and collected, in the text exposition format 0.0.4.
  std::string Exposition() const;

 private:
  std::shared_ptr<prometheus::Registry> registry_;
  mutable std::mutex mu_;
  std::vector<Collector> collectors_;  // guarded by mu_
};

// Builders for a collector's families. Label values are escaped by the serializer.
prometheus::MetricFamily CounterFamily(std::string name, std::string help);
prometheus::MetricFamily GaugeFamily(std::string name, std::string help);
void AddSample(prometheus::MetricFamily& family, const std::map<std::string, std::string>& labels,
               double value);

// erz_dds_samples_total{topic, direction="in"|"out"|"refused"}: the samples the participant's
// readers took, its writers wrote, and its readers dropped as claiming another robot than their
// writer's partition's (common/dds.h), per topic.
prometheus::MetricFamily DdsTraffic(const dds::Participant& participant);

// HTTP requests answered, by method, route pattern (a route's path, a prefix route as
// "PREFIX*", "unmatched" for none: never the raw path) and status class ("2xx"):
//   erz_http_requests_total{method, route, status_class}
//   erz_http_request_duration_seconds{method, route}  (histogram, HttpBuckets)
// Observe fits http::ServerOptions::observe. Thread-safe; a lookup under a lock per request.
class HttpMetrics {
 public:
  explicit HttpMetrics(Metrics& metrics);
  void Observe(const http::Request& request, std::string_view route, int status,
               std::chrono::nanoseconds elapsed);

 private:
  struct Route {
    std::array<prometheus::Counter*, 5> by_class{};  // 1xx .. 5xx
    prometheus::Histogram* latency = nullptr;
  };
  prometheus::Family<prometheus::Counter>& requests_;
  prometheus::Family<prometheus::Histogram>& latency_;
  std::mutex mu_;
  std::map<std::string, Route, std::less<>> routes_;  // "METHOD route" -> figures; mu_
};

// What GET /readyz checks: "" when the service can do its work, else a short reason (answered
// as 503 with it). Called on a server thread for every probe: keep it cheap, thread-safe.
using ReadyCheck = std::function<std::string()>;

// Routes GET /metrics (200, kContentType; 500 when a collector throws), GET /healthz (200 "ok"
// while the process serves) and GET /readyz (200 "ready", or 503 "not ready: REASON") on
// `server`, before its Start(). `metrics` must outlive the server.
void AddOpsRoutes(http::Server& server, Metrics& metrics, ReadyCheck ready);

// --metrics-port and --metrics-address, for services without an HTTP API of their own, and
// --tls-cert / --tls-key (config.h's AddTlsServerOptions): the port then speaks HTTPS only.
struct OpsServerOptions {
  std::string address = "127.0.0.1";
  int port = -1;              // -1: off; 0: a free port (logged); else that port
  std::string tls_cert_file;  // both set: HTTPS (http::ServerOptions::tls); both "": plain HTTP
  std::string tls_key_file;
};
void AddOpsOptions(CLI::App& app, OpsServerOptions& options);

// The ops endpoints on their own small HTTP server (one thread), with its own requests in
// HttpMetrics. Nothing runs while options.port is -1.
class OpsServer {
 public:
  OpsServer(OpsServerOptions options, Metrics& metrics, ReadyCheck ready);
  ~OpsServer();
  // Binds and serves (logs "metrics on http[s]://ADDRESS:PORT/metrics"); does nothing when off.
  // Throws std::runtime_error naming the address when it cannot bind, std::invalid_argument
  // naming the file when the TLS certificate or key cannot be used.
  void Start();
  void Stop();
  bool enabled() const { return options_.port >= 0; }
  std::uint16_t port() const;  // the bound port after Start(); 0 when off

 private:
  OpsServerOptions options_;
  Metrics& metrics_;
  ReadyCheck ready_;
  std::unique_ptr<HttpMetrics> http_metrics_;
  std::unique_ptr<http::EventLoop> loop_;
  std::unique_ptr<http::Server> server_;
};

}  // namespace erz::metrics
