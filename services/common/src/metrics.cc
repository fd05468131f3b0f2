// Metrics and the ops endpoints of metrics.h.
#include "common/metrics.h"

#include <prometheus/text_serializer.h>
#include <spdlog/spdlog.h>

#include <stdexcept>
#include <utility>

#include "common/config.h"

namespace erz::metrics {

prometheus::Histogram::BucketBoundaries HttpBuckets() {
  return {0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1, 2.5, 5, 10};
}

prometheus::Histogram::BucketBoundaries JobBuckets() {
  return {0.01, 0.05, 0.1, 0.5, 1, 5, 10, 30, 60, 300, 900, 3600};
}

Metrics::Metrics() : registry_(std::make_shared<prometheus::Registry>()) {}

void Metrics::AddCollector(Collector collector) {
  if (!collector) throw std::invalid_argument("Metrics::AddCollector: empty collector");
  std::lock_guard lock(mu_);
  collectors_.push_back(std::move(collector));
}

std::string Metrics::Exposition() const {
  std::vector<prometheus::MetricFamily> families = registry_->Collect();
  std::vector<Collector> collectors;
  {
    std::lock_guard lock(mu_);
    collectors = collectors_;
  }
  for (const Collector& c : collectors) {
    for (prometheus::MetricFamily& f : c()) families.push_back(std::move(f));
  }
  return prometheus::TextSerializer().Serialize(families);
}

namespace {

prometheus::MetricFamily Family(std::string name, std::string help, prometheus::MetricType type) {
  prometheus::MetricFamily f;
  f.name = std::move(name);
  f.help = std::move(help);
  f.type = type;
  return f;
}

}  // namespace

prometheus::MetricFamily CounterFamily(std::string name, std::string help) {
  return Family(std::move(name), std::move(help), prometheus::MetricType::Counter);
}

prometheus::MetricFamily GaugeFamily(std::string name, std::string help) {
  return Family(std::move(name), std::move(help), prometheus::MetricType::Gauge);
}

void AddSample(prometheus::MetricFamily& family, const std::map<std::string, std::string>& labels,
               double value) {
  prometheus::ClientMetric m;
  for (const auto& [name, v] : labels) m.label.push_back({name, v});
  if (family.type == prometheus::MetricType::Counter) {
    m.counter.value = value;
  } else {
    m.gauge.value = value;
  }
  family.metric.push_back(std::move(m));
}

prometheus::MetricFamily DdsTraffic(const dds::Participant& participant) {
  prometheus::MetricFamily f = CounterFamily(
      "erz_dds_samples_total",
      "DDS samples this process took (in), wrote (out) and dropped as claiming another robot "
      "than their writer's partition's (refused), per topic.");
  for (const auto& [topic, c] : participant.traffic().Read()) {
    AddSample(f, {{"topic", topic}, {"direction", "in"}}, static_cast<double>(c.taken));
    AddSample(f, {{"topic", topic}, {"direction", "out"}}, static_cast<double>(c.written));
    AddSample(f, {{"topic", topic}, {"direction", "refused"}}, static_cast<double>(c.refused));
  }
  return f;
}

HttpMetrics::HttpMetrics(Metrics& metrics)
    : requests_(prometheus::BuildCounter()
                    .Name("erz_http_requests_total")
                    .Help("HTTP requests answered, by method, route pattern and status class.")
                    .Register(metrics.registry())),
      latency_(prometheus::BuildHistogram()
                   .Name("erz_http_request_duration_seconds")
                   .Help("Time from a whole request to its answer, by method and route pattern.")
                   .Register(metrics.registry())) {}

void HttpMetrics::Observe(const http::Request& request, std::string_view route, int status,
                          std::chrono::nanoseconds elapsed) {
  static constexpr std::array<const char*, 5> kClasses = {"1xx", "2xx", "3xx", "4xx", "5xx"};
  std::string key = request.method;
  key += ' ';
  key += route;
  const int cls = status >= 100 && status < 600 ? status / 100 - 1 : 4;
  prometheus::Counter* counter;
  prometheus::Histogram* latency;
  {
    std::lock_guard lock(mu_);
    auto it = routes_.find(key);
    if (it == routes_.end()) {
      Route r;
      const std::string route_label(route);
      for (std::size_t i = 0; i < kClasses.size(); ++i) {
        r.by_class[i] = &requests_.Add(
            {{"method", request.method}, {"route", route_label}, {"status_class", kClasses[i]}});
      }
      r.latency =
          &latency_.Add({{"method", request.method}, {"route", route_label}}, HttpBuckets());
      it = routes_.emplace(std::move(key), r).first;
    }
    counter = it->second.by_class[static_cast<std::size_t>(cls)];
    latency = it->second.latency;
  }
  counter->Increment();
  latency->Observe(std::chrono::duration<double>(elapsed).count());
}

void AddOpsRoutes(http::Server& server, Metrics& metrics, ReadyCheck ready) {
  server.Route("GET", "/metrics", [&metrics](const http::Request&) {
    try {
      return http::Response::Bytes(metrics.Exposition(), kContentType);
    } catch (const std::exception& e) {
      spdlog::error("metrics: a collector failed: {}", e.what());
      return http::Response::Bytes("metrics unavailable\n", "text/plain; charset=utf-8", 500);
    }
  });
  server.Route("GET", "/healthz", [](const http::Request&) {
    return http::Response::Bytes("ok\n", "text/plain; charset=utf-8");
  });
  server.Route("GET", "/readyz", [check = std::move(ready)](const http::Request&) {
    std::string reason;
    try {
      reason = check ? check() : "";
    } catch (const std::exception& e) {
      reason = e.what();
    }
    if (reason.empty()) return http::Response::Bytes("ready\n", "text/plain; charset=utf-8");
    return http::Response::Bytes("not ready: " + reason + "\n", "text/plain; charset=utf-8", 503);
  });
}

void AddOpsOptions(CLI::App& app, OpsServerOptions& options) {
  app.add_option("--metrics-port", options.port,
                 "serve /metrics, /healthz and /readyz on this port (0 picks a free one and "
                 "logs it; default: off)")
      ->check(CLI::Range(0, 65535));
  app.add_option("--metrics-address", options.address, "address for --metrics-port")
      ->capture_default_str();
  config::AddTlsServerOptions(app, options.tls_cert_file, options.tls_key_file, "metrics");
}

OpsServer::OpsServer(OpsServerOptions options, Metrics& metrics, ReadyCheck ready)
    : options_(std::move(options)), metrics_(metrics), ready_(std::move(ready)) {}

OpsServer::~OpsServer() { Stop(); }

void OpsServer::Start() {
  if (!enabled() || server_) return;
  http_metrics_ = std::make_unique<HttpMetrics>(metrics_);
  loop_ = std::make_unique<http::EventLoop>(1);
  http::ServerOptions so;
  so.address = options_.address;
  so.port = static_cast<std::uint16_t>(options_.port);
  so.max_body_bytes = 4096;
  if (!options_.tls_cert_file.empty() || !options_.tls_key_file.empty()) {
    so.tls = http::ServerOptions::Tls{options_.tls_cert_file, options_.tls_key_file};
  }
  so.observe = [m = http_metrics_.get()](const http::Request& req, std::string_view route,
                                         int status, std::chrono::nanoseconds elapsed) {
    m->Observe(req, route, status, elapsed);
  };
  server_ = std::make_unique<http::Server>(*loop_, so);
  AddOpsRoutes(*server_, metrics_, ready_);
  server_->Start();
  spdlog::info("metrics on {}://{}:{}/metrics", so.tls ? "https" : "http", options_.address,
               server_->port());
}

void OpsServer::Stop() {
  if (server_) server_->Stop();
}

std::uint16_t OpsServer::port() const { return server_ ? server_->port() : 0; }

}  // namespace erz::metrics
