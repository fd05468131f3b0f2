// Tests for common/metrics.h: the HTTP figures by route pattern, the ops routes and collectors.
#include "common/metrics.h"

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <atomic>
#include <mutex>
#include <string>

namespace erz::metrics {
namespace {

using ::testing::HasSubstr;
using ::testing::Not;

class MetricsTest : public ::testing::Test {
 protected:
  void SetUp() override {
    http_ = std::make_unique<HttpMetrics>(metrics_);
    loop_ = std::make_unique<http::EventLoop>(1);
    http::ServerOptions options;
    options.observe = [this](const http::Request& req, std::string_view route, int status,
                             std::chrono::nanoseconds elapsed) {
      http_->Observe(req, route, status, elapsed);
    };
    server_ = std::make_unique<http::Server>(*loop_, options);
    server_->Route("GET", "/exact", [](const http::Request&) {
      return http::Response::MakeJson({{"ok", true}});
    });
    server_->RoutePrefix("GET", "/items/", [](const http::Request& r) {
      if (r.path == "/items/missing") return http::Response::Error(404, "no such item");
      return http::Response::MakeJson({{"ok", true}});
    });
    AddOpsRoutes(*server_, metrics_, [this] {
      std::lock_guard lock(reason_mu_);
      return reason_;
    });
    server_->Start();
    client_ = std::make_unique<http::Client>("http://127.0.0.1:" + std::to_string(server_->port()));
  }
  void TearDown() override {
    client_.reset();
    server_.reset();
    loop_.reset();
  }

  std::string Scrape() {
    const http::ClientResponse r = client_->Get("/metrics");
    EXPECT_EQ(r.status, 200);
    EXPECT_EQ(r.headers.at("content-type"), kContentType);
    return r.body;
  }

  Metrics metrics_;
  std::unique_ptr<HttpMetrics> http_;
  std::unique_ptr<http::EventLoop> loop_;
  std::unique_ptr<http::Server> server_;
  std::unique_ptr<http::Client> client_;
  std::mutex reason_mu_;
  std::string reason_;  // guarded by reason_mu_
};

TEST_F(MetricsTest, RequestsAreCountedByRoutePatternAndStatusClassNeverByRawPath) {
  client_->Get("/exact");
  client_->Get("/exact");
  client_->Get("/items/a1b2");
  client_->Get("/items/missing");
  client_->Get("/no/such/path");
  const std::string text = Scrape();
  EXPECT_THAT(text, HasSubstr("# TYPE erz_http_requests_total counter"));
  EXPECT_THAT(
      text,
      HasSubstr(R"(erz_http_requests_total{method="GET",route="/exact",status_class="2xx"} 2)"));
  EXPECT_THAT(
      text,
      HasSubstr(R"(erz_http_requests_total{method="GET",route="/items/*",status_class="2xx"} 1)"));
  EXPECT_THAT(
      text,
      HasSubstr(R"(erz_http_requests_total{method="GET",route="/items/*",status_class="4xx"} 1)"));
  EXPECT_THAT(
      text,
      HasSubstr(R"(erz_http_requests_total{method="GET",route="unmatched",status_class="4xx"} 1)"));
  EXPECT_THAT(
      text, HasSubstr(R"(erz_http_request_duration_seconds_count{method="GET",route="/exact"} 2)"));
  EXPECT_THAT(text, HasSubstr(R"(route="/exact",le="+Inf"} 2)"));
  EXPECT_THAT(text, Not(HasSubstr("a1b2")));
  EXPECT_THAT(text, Not(HasSubstr("/no/such/path")));
  // The scrape before this one is counted too.
  EXPECT_THAT(
      Scrape(),
      HasSubstr(R"(erz_http_requests_total{method="GET",route="/metrics",status_class="2xx"} 1)"));
}

TEST_F(MetricsTest, HealthzIsAlways200AndReadyzSays503WithTheReason) {
  EXPECT_EQ(client_->Get("/healthz").status, 200);
  EXPECT_EQ(client_->Get("/readyz").status, 200);
  {
    std::lock_guard lock(reason_mu_);
    reason_ = "store not open";
  }
  const http::ClientResponse r = client_->Get("/readyz");
  EXPECT_EQ(r.status, 503);
  EXPECT_THAT(r.body, HasSubstr("store not open"));
  EXPECT_EQ(client_->Get("/healthz").status, 200);
}

TEST_F(MetricsTest, CollectorsAreReadAtEachScrapeAndAFailingOneAnswers500) {
  std::atomic<int> queued{3};
  std::atomic<bool> fail{false};
  metrics_.AddCollector([&] {
    if (fail) throw std::runtime_error("store gone");
    prometheus::MetricFamily f = GaugeFamily("erz_test_jobs", "Jobs by state.");
    AddSample(f, {{"state", "queued"}}, queued);
    return std::vector{f};
  });
  EXPECT_THAT(Scrape(), HasSubstr(R"(erz_test_jobs{state="queued"} 3)"));
  queued = 5;
  EXPECT_THAT(Scrape(), HasSubstr(R"(erz_test_jobs{state="queued"} 5)"));
  fail = true;
  EXPECT_EQ(client_->Get("/metrics").status, 500);
}

TEST(OpsServer, OffByDefaultAndServesWhenGivenAPort) {
  Metrics metrics;
  OpsServer off(OpsServerOptions{}, metrics, nullptr);
  off.Start();
  EXPECT_FALSE(off.enabled());
  EXPECT_EQ(off.port(), 0);

  OpsServer on(OpsServerOptions{.address = "127.0.0.1", .port = 0}, metrics,
               [] { return std::string("registry unreachable"); });
  on.Start();
  ASSERT_NE(on.port(), 0);
  http::Client client("http://127.0.0.1:" + std::to_string(on.port()));
  EXPECT_EQ(client.Get("/healthz").status, 200);
  EXPECT_EQ(client.Get("/readyz").status, 503);
  EXPECT_THAT(client.Get("/metrics").body, HasSubstr("erz_http_requests_total"));
}

}  // namespace
}  // namespace erz::metrics
