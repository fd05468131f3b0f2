// Tests for common/http.h: a real server and client talking over 127.0.0.1.
#include "common/http.h"
#include "net_test_support.h"

#include <arpa/inet.h>
#include <gmock/gmock.h>
#include <gtest/gtest.h>
#include <netinet/in.h>
#include <sys/socket.h>
#include <sys/time.h>
#include <unistd.h>

#include <atomic>
#include <chrono>
#include <memory>
#include <mutex>
#include <thread>
#include <vector>

namespace erz::http {
namespace {

using ::testing::HasSubstr;
using Clock = std::chrono::steady_clock;
using namespace std::chrono_literals;

std::string BaseUrl(const Server& s) { return "http://127.0.0.1:" + std::to_string(s.port()); }

using test_support::RawSocket;

// A server with a few routes shared by most tests.
class HttpTest : public ::testing::Test {
 protected:
  void StartServer(ServerOptions options = {}, int threads = 2) {
    loop_ = std::make_unique<EventLoop>(threads);
    server_ = std::make_unique<Server>(*loop_, std::move(options));
    server_->Route("POST", "/echo", [](const Request& r) {
      Json j = r.JsonBody();
      j["seen_method"] = r.method;
      j["seen_content_type"] = r.Header("Content-Type");
      return Response::MakeJson(j);
    });
    server_->Route("GET", "/query", [](const Request& r) {
      return Response::MakeJson(Json{{"path", r.path}, {"target", r.target}, {"query", r.query}});
    });
    server_->Route("GET", "/bad", [](const Request&) -> Response {
      throw BadRequest("speed_mps must be finite");
    });
    server_->Route("GET", "/boom", [](const Request&) -> Response {
      throw std::runtime_error("database password is hunter2");
    });
    server_->Route("GET", "/big", [](const Request&) {
      return Response::Bytes(std::string(1000, 'x'), "application/octet-stream");
    });
    server_->Route("GET", "/count", [this](const Request&) {
      return Response::MakeJson(Json{{"n", ++count_}});
    });
    server_->Route("GET", "/sleep", [](const Request& r) {
      std::this_thread::sleep_for(std::chrono::milliseconds(std::stoi(r.query.at("ms"))));
      return Response::MakeJson(Json{{"slept", true}});
    });
    server_->Start();
  }

  void TearDown() override {
    server_.reset();
    loop_.reset();
  }

  std::unique_ptr<EventLoop> loop_;
  std::unique_ptr<Server> server_;
  std::atomic<int> count_{0};
};

TEST_F(HttpTest, JsonRoundTrip) {
  StartServer();
  Client client(BaseUrl(*server_));
  const ClientResponse r = client.Post("/echo", Json{{"speed_mps", 0.5}, {"name", "rover-1"}});
  EXPECT_EQ(r.status, 200);
  EXPECT_EQ(r.headers.at("content-type"), "application/json");
  const Json j = r.JsonBody();
  EXPECT_DOUBLE_EQ(j.at("speed_mps").get<double>(), 0.5);
  EXPECT_EQ(j.at("name"), "rover-1");
  EXPECT_EQ(j.at("seen_method"), "POST");
  EXPECT_EQ(j.at("seen_content_type"), "application/json");
}

TEST_F(HttpTest, QueryIsSplitAndPercentDecoded) {
  StartServer();
  Client client(BaseUrl(*server_));
  const Json j = client.Get("/query?name=rover%201&note=a+b&flag&pct=100%25&x=1&x=2").JsonBody();
  EXPECT_EQ(j.at("path"), "/query");
  EXPECT_EQ(j.at("target"), "/query?name=rover%201&note=a+b&flag&pct=100%25&x=1&x=2");
  EXPECT_EQ(j.at("query").at("name"), "rover 1");
  EXPECT_EQ(j.at("query").at("note"), "a b");
  EXPECT_EQ(j.at("query").at("flag"), "");
  EXPECT_EQ(j.at("query").at("pct"), "100%");
  EXPECT_EQ(j.at("query").at("x"), "2");  // last value wins
}

TEST_F(HttpTest, BrokenPercentEncodingIs400) {
  StartServer();
  Client client(BaseUrl(*server_));
  const ClientResponse r = client.Get("/query?name=%zz");
  EXPECT_EQ(r.status, 400);
  EXPECT_THAT(r.JsonBody().at("detail").get<std::string>(), HasSubstr("percent-encoding"));
}

TEST_F(HttpTest, NonUtf8BytesInABadTargetAre400AndTheServerLives) {
  // The error message echoes the raw bytes; building its JSON must not throw (that would take
  // the whole event loop down).
  StartServer();
  {
    RawSocket raw(server_->port());
    ASSERT_TRUE(raw.connected());
    ASSERT_TRUE(raw.Send("GET /query?name=%\xff\xfe HTTP/1.1\r\nHost: x\r\n\r\n"));
    EXPECT_THAT(raw.ReadUntil("}", 2s), HasSubstr("HTTP/1.1 400"));
  }
  Client client(BaseUrl(*server_));
  EXPECT_EQ(client.Get("/query?name=ok").status, 200);
}

TEST_F(HttpTest, KeepAliveUsesOneConnection) {
  StartServer();
  Client client(BaseUrl(*server_));
  for (int i = 1; i <= 50; ++i) {
    ASSERT_EQ(client.Get("/count").JsonBody().at("n"), i);
  }
  EXPECT_EQ(server_->connections_accepted(), 1u);
}

TEST_F(HttpTest, ErrorStatusesHaveDetailBodies) {
  StartServer();
  Client client(BaseUrl(*server_));

  ClientResponse r = client.Get("/nope");
  EXPECT_EQ(r.status, 404);
  EXPECT_EQ(r.JsonBody(), (Json{{"detail", "Not Found"}}));

  r = client.Send("PUT", "/echo", "{}", "application/json");
  EXPECT_EQ(r.status, 405);
  EXPECT_EQ(r.JsonBody(), (Json{{"detail", "Method Not Allowed"}}));
  EXPECT_EQ(r.headers.at("allow"), "POST");

  r = client.Get("/bad");
  EXPECT_EQ(r.status, 400);
  EXPECT_EQ(r.JsonBody(), (Json{{"detail", "speed_mps must be finite"}}));

  r = client.Send("POST", "/echo", "{not json", "application/json");
  EXPECT_EQ(r.status, 400);
  EXPECT_THAT(r.JsonBody().at("detail").get<std::string>(), HasSubstr("invalid JSON body"));

  // The exception text stays in the server log; the client only learns that it failed.
  r = client.Get("/boom");
  EXPECT_EQ(r.status, 500);
  EXPECT_EQ(r.JsonBody(), (Json{{"detail", "internal error"}}));

  // None of these closed the connection.
  EXPECT_EQ(server_->connections_accepted(), 1u);
}

TEST_F(HttpTest, OversizedBodyIs413AndTheClientRecovers) {
  ServerOptions options;
  options.max_body_bytes = 1024;
  StartServer(options);
  Client client(BaseUrl(*server_));

  const ClientResponse ok =
      client.Send("POST", "/echo", Json{{"pad", std::string(900, 'a')}}.dump(), "application/json");
  EXPECT_EQ(ok.status, 200);

  // 1100 bytes arrive with the header in one segment; 256 KiB take many.
  for (const std::size_t size : {std::size_t{1100}, std::size_t{256 * 1024}}) {
    const ClientResponse r = client.Send("POST", "/echo", std::string(size, 'a'), "text/plain");
    EXPECT_EQ(r.status, 413) << size;
    EXPECT_THAT(r.JsonBody().at("detail").get<std::string>(), HasSubstr("1024"));
    EXPECT_EQ(r.headers.at("connection"), "close");
  }

  // The server closed those connections; the next request opens a new one.
  EXPECT_EQ(client.Get("/count").status, 200);
  EXPECT_EQ(server_->connections_accepted(), 3u);
}

TEST_F(HttpTest, BeforeHookCanReject) {
  ServerOptions options;
  std::atomic<int> hook_calls{0};
  options.before = [&hook_calls](const Request& r) -> std::optional<Response> {
    ++hook_calls;
    if (r.Header("authorization") != "Bearer good") return Response::Error(401, "bad token");
    return std::nullopt;
  };
  StartServer(options);

  Client anonymous(BaseUrl(*server_));
  ClientResponse r = anonymous.Get("/count");
  EXPECT_EQ(r.status, 401);
  EXPECT_EQ(r.JsonBody(), (Json{{"detail", "bad token"}}));
  EXPECT_EQ(count_.load(), 0);  // the handler did not run
  // The hook runs ahead of routing, so unknown paths do not reveal themselves either.
  EXPECT_EQ(anonymous.Get("/nope").status, 401);

  ClientOptions copts;
  copts.default_headers["Authorization"] = "Bearer good";
  Client authorised(BaseUrl(*server_), copts);
  EXPECT_EQ(authorised.Get("/count").status, 200);
  EXPECT_EQ(authorised.Get("/nope").status, 404);
  // A per-call header overrides the default one.
  EXPECT_EQ(authorised.Get("/count", {{"Authorization", "Bearer bad"}}).status, 401);
  EXPECT_EQ(hook_calls.load(), 5);
}

TEST_F(HttpTest, ServerClosesIdleConnectionAfterReadTimeout) {
  ServerOptions options;
  options.read_timeout = 200ms;
  StartServer(options);

  RawSocket idle(server_->port());
  ASSERT_TRUE(idle.connected());
  const auto t0 = Clock::now();
  EXPECT_EQ(idle.WaitForClose(5s), 0);  // orderly close, not our own recv timeout
  const auto waited = Clock::now() - t0;
  EXPECT_GE(waited, 150ms);
  EXPECT_LT(waited, 3s);

  // A client whose kept connection timed out reconnects once, transparently.
  Client client(BaseUrl(*server_));
  EXPECT_EQ(client.Get("/count").status, 200);
  std::this_thread::sleep_for(400ms);
  EXPECT_EQ(client.Get("/count").status, 200);
  EXPECT_EQ(server_->connections_accepted(), 3u);
}

TEST_F(HttpTest, ClientTimesOutOnSlowHandler) {
  StartServer();
  ClientOptions copts;
  copts.request_timeout = 150ms;
  Client client(BaseUrl(*server_), copts);
  const auto t0 = Clock::now();
  try {
    client.Get("/sleep?ms=600");
    FAIL() << "expected a timeout";
  } catch (const TimeoutError& e) {  // a TransportError, told apart from other failures
    EXPECT_THAT(e.what(), HasSubstr("timed out after 150 ms"));
    EXPECT_THAT(e.what(), HasSubstr("/sleep?ms=600"));
    EXPECT_THAT(e.what(), HasSubstr("127.0.0.1:" + std::to_string(server_->port())));
  }
  EXPECT_LT(Clock::now() - t0, 550ms);
  // The client is usable again afterwards, on a fresh connection.
  EXPECT_EQ(client.Get("/count").status, 200);
}

TEST_F(HttpTest, ExpectContinueGetsAnInterimAnswer) {
  StartServer();
  RawSocket raw(server_->port());
  ASSERT_TRUE(raw.connected());
  const std::string body = R"({"a":1})";
  ASSERT_TRUE(raw.Send(
      "POST /echo HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\n"
      "Expect: 100-continue\r\nContent-Length: " +
      std::to_string(body.size()) + "\r\n\r\n"));
  // Without the interim answer this would wait the full 2 s and see nothing.
  EXPECT_THAT(raw.ReadUntil("\r\n\r\n", 2s), HasSubstr("HTTP/1.1 100 Continue"));
  ASSERT_TRUE(raw.Send(body));
  const std::string answer = raw.ReadUntil("}", 2s);
  EXPECT_THAT(answer, HasSubstr("HTTP/1.1 200 OK"));
  EXPECT_THAT(answer, HasSubstr(R"("a":1)"));
}

TEST_F(HttpTest, HeadRequestDoesNotWaitForABody) {
  StartServer();
  server_.reset();
  server_ = std::make_unique<Server>(*loop_, ServerOptions{});
  // The handler answers as for GET; the server sends the length but not the body.
  server_->Route("HEAD", "/thing",
                 [](const Request&) { return Response::Bytes("hello world!", "text/plain"); });
  server_->Route("GET", "/thing", [](const Request&) { return Response::MakeJson(1); });
  server_->Start();
  ClientOptions copts;
  copts.request_timeout = 1s;
  Client client(BaseUrl(*server_), copts);
  const ClientResponse r = client.Send("HEAD", "/thing", "", "");
  EXPECT_EQ(r.status, 200);
  EXPECT_EQ(r.headers.at("content-length"), "12");
  EXPECT_EQ(r.body, "");
  EXPECT_EQ(client.Get("/thing").JsonBody(), 1);  // the connection is still in step
}

TEST_F(HttpTest, ConcurrentClients) {
  StartServer({}, 4);
  constexpr int kThreads = 8;
  constexpr int kRequests = 25;
  std::atomic<int> ok{0};
  std::vector<std::thread> threads;
  for (int t = 0; t < kThreads; ++t) {
    threads.emplace_back([&, t] {
      Client client(BaseUrl(*server_));
      for (int i = 0; i < kRequests; ++i) {
        const Json sent{{"thread", t}, {"i", i}};
        const Json got = client.Post("/echo", sent).JsonBody();
        if (got.at("thread") == t && got.at("i") == i) ++ok;
      }
    });
  }
  for (auto& th : threads) th.join();
  EXPECT_EQ(ok.load(), kThreads * kRequests);
  EXPECT_EQ(server_->connections_accepted(), static_cast<uint64_t>(kThreads));
}

TEST_F(HttpTest, StopClosesOpenConnections) {
  StartServer();  // default read timeout is 30 s: only Stop can close this promptly
  const uint16_t port = server_->port();
  Client client(BaseUrl(*server_));
  ASSERT_EQ(client.Get("/count").status, 200);
  RawSocket idle(port);
  ASSERT_TRUE(idle.connected());
  std::this_thread::sleep_for(50ms);  // let the server accept it

  const auto t0 = Clock::now();
  server_->Stop();
  EXPECT_LT(Clock::now() - t0, 2s);
  EXPECT_EQ(idle.WaitForClose(3s), 0);  // closed by Stop, not by our 3 s recv limit
  EXPECT_LT(Clock::now() - t0, 2500ms);

  try {
    client.Get("/count");
    FAIL() << "expected the stopped server to refuse";
  } catch (const std::runtime_error& e) {
    EXPECT_THAT(e.what(), HasSubstr("cannot connect"));
  }
  server_->Stop();  // idempotent
}

TEST_F(HttpTest, DestroyWhileHandlerRuns) {
  // The handler touches state owned by the test; Server's destructor must wait for it.
  loop_ = std::make_unique<EventLoop>(2);
  auto state = std::make_unique<std::vector<int>>();
  server_ = std::make_unique<Server>(*loop_, ServerOptions{});
  std::atomic<bool> entered{false};
  server_->Route("GET", "/slow", [&state, &entered](const Request&) {
    entered = true;
    std::this_thread::sleep_for(200ms);
    state->push_back(1);
    return Response::MakeJson(Json{{"ok", true}});
  });
  server_->Start();
  std::thread caller([url = BaseUrl(*server_)] {
    Client client(url);
    try {
      client.Get("/slow");
    } catch (const std::runtime_error&) {
      // The connection may be closed before the answer is written; that is fine.
    }
  });
  while (!entered) std::this_thread::sleep_for(1ms);
  server_.reset();
  EXPECT_EQ(state->size(), 1u);  // the handler finished before the destructor returned
  state.reset();
  caller.join();
}

TEST_F(HttpTest, ClientRejectsOversizedResponse) {
  StartServer();
  ClientOptions copts;
  copts.max_body_bytes = 100;
  Client client(BaseUrl(*server_), copts);
  EXPECT_THROW(
      {
        try {
          client.Get("/big");
        } catch (const TransportError& e) {
          EXPECT_THAT(e.what(), HasSubstr("exceeds 100 bytes"));
          throw;
        }
      },
      TransportError);
  EXPECT_EQ(client.Get("/count").status, 200);
}

TEST_F(HttpTest, SecondServerOnSamePortFailsToBind) {
  StartServer();
  ServerOptions options;
  options.port = server_->port();
  Server second(*loop_, options);
  try {
    second.Start();
    FAIL() << "expected a bind failure";
  } catch (const std::runtime_error& e) {
    EXPECT_THAT(e.what(), HasSubstr("127.0.0.1:" + std::to_string(server_->port())));
  }
}

TEST(HttpClient, RejectsBadBaseUrls) {
  EXPECT_THROW(Client("ftp://example.com"), std::invalid_argument);
  EXPECT_THROW(Client("127.0.0.1:8000"), std::invalid_argument);
  EXPECT_THROW(Client("https://"), std::invalid_argument);
  EXPECT_THROW(Client("http://"), std::invalid_argument);
  EXPECT_THROW(Client("http://host:99999"), std::invalid_argument);
  EXPECT_THROW(Client("http://host:80x"), std::invalid_argument);
  EXPECT_NO_THROW(Client("http://127.0.0.1:8000"));
  EXPECT_NO_THROW(Client("http://localhost"));
  EXPECT_NO_THROW(Client("http://[::1]:8000/api/"));
  EXPECT_NO_THROW(Client("https://example.com"));  // tls_test.cc tests https:// itself
}

TEST(HttpClient, BasePathPrefixesTargets) {
  EventLoop loop;
  Server server(loop, {});
  server.Route("GET", "/api/v1/ping", [](const Request&) { return Response::MakeJson("pong"); });
  server.Start();
  Client client("http://127.0.0.1:" + std::to_string(server.port()) + "/api/v1/");
  EXPECT_EQ(client.Get("/ping").JsonBody(), "pong");
}

TEST(HttpClient, ConnectFailureNamesHostAndPort) {
  uint16_t port = 0;
  {
    EventLoop loop;
    Server s(loop, {});
    s.Start();
    port = s.port();
  }  // now nothing listens there
  Client client("http://127.0.0.1:" + std::to_string(port));
  try {
    client.Get("/x");
    FAIL() << "expected a connection failure";
  } catch (const TimeoutError& e) {
    FAIL() << "a refused connection is not a timeout: " << e.what();
  } catch (const TransportError& e) {
    EXPECT_THAT(e.what(), HasSubstr("127.0.0.1:" + std::to_string(port) + "/x"));
    EXPECT_THAT(e.what(), HasSubstr("cannot connect"));
  }
}

// A status the caller did not expect and a body that is not JSON are their own errors, apart
// from transport failures.
TEST(HttpClient, UnexpectedStatusAndBadBodyAreTypedErrors) {
  const ClientResponse not_found{.status = 404, .headers = {}, .body = R"({"detail":"no"})"};
  try {
    not_found.Expect("GET /models/x");
    FAIL() << "expected a StatusError";
  } catch (const StatusError& e) {
    EXPECT_EQ(e.status(), 404);
    EXPECT_EQ(e.body(), R"({"detail":"no"})");
    EXPECT_THAT(e.what(), HasSubstr("GET /models/x answered 404"));
  }
  EXPECT_NO_THROW(not_found.Expect("GET", {200, 404}));
  const ClientResponse ok{.status = 200, .headers = {}, .body = "<html>"};
  EXPECT_EQ(&ok.Expect("GET"), &ok);
  EXPECT_THROW(ok.JsonBody(), BadBodyError);
  try {
    ok.JsonBody();
  } catch (const TransportError&) {
    FAIL() << "a bad body is not a transport failure";
  } catch (const ClientError&) {
  }
}

TEST(HttpServer, RouteAfterStartIsAnError) {
  EventLoop loop;
  Server s(loop, {});
  s.Start();
  EXPECT_THROW(s.Route("GET", "/late", [](const Request&) { return Response{}; }),
               std::logic_error);
}

}  // namespace
}  // namespace erz::http
