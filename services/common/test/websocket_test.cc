// Tests for the WebSocket part of common/http.h: a real server and WebSocketClient over
// 127.0.0.1, and the server's outgoing queue (src/http_websocket.h) on its own.
#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <atomic>
#include <chrono>
#include <condition_variable>
#include <cstdint>
#include <map>
#include <memory>
#include <mutex>
#include <string>
#include <thread>
#include <vector>

#include "../src/http_websocket.h"
#include "common/http.h"

namespace erz::http::websocket_test {

using ::testing::HasSubstr;
using namespace std::chrono_literals;

constexpr auto kWait = 10s;  // bound of every wait for something that must happen

// What the handlers saw, for the test thread to wait on.
class Events {
 public:
  // Runs `change` under the lock and wakes the waiters.
  template <typename Fn>
  void Update(Fn&& change) {
    std::lock_guard lock(mu_);
    change();
    cv_.notify_all();
  }

  // Waits until `pred` (run under the lock) holds; false when kWait passed first.
  template <typename Pred>
  bool WaitFor(Pred&& pred) {
    std::unique_lock lock(mu_);
    return cv_.wait_for(lock, kWait, pred);
  }

  template <typename Fn>
  auto Read(Fn&& fn) {
    std::lock_guard lock(mu_);
    return fn();
  }

  // Guarded by mu_ (through Update, WaitFor and Read).
  int opened = 0;
  int closed = 0;
  std::map<std::uint64_t, int> closes_by_id;
  std::vector<std::shared_ptr<WebSocketConnection>> connections;  // in order of on_open
  std::vector<std::string> messages;
  std::vector<std::string> order;  // "open", "message", "close" as they ran

 private:
  std::mutex mu_;
  std::condition_variable cv_;
};

// Handlers that record into `events` and, with `echo`, send each message back as it came.
WebSocketHandlers Recording(Events& events, bool echo) {
  WebSocketHandlers h;
  h.on_open = [&events](const std::shared_ptr<WebSocketConnection>& c) {
    events.Update([&] {
      ++events.opened;
      events.connections.push_back(c);
      events.order.push_back("open");
    });
  };
  h.on_message = [&events, echo](const std::shared_ptr<WebSocketConnection>& c,
                                 std::string_view message, bool binary) {
    if (echo) {
      const bool sent =
          binary ? c->SendBinary(std::string(message)) : c->SendText(std::string(message));
      EXPECT_TRUE(sent);
    }
    events.Update([&] {
      events.messages.emplace_back(message);
      events.order.push_back("message");
    });
  };
  h.on_close = [&events](const std::shared_ptr<WebSocketConnection>& c) {
    EXPECT_FALSE(c->open());
    EXPECT_FALSE(c->SendText("too late"));
    events.Update([&] {
      ++events.closed;
      EXPECT_EQ(++events.closes_by_id[c->id()], 1) << "on_close ran again for " << c->id();
      events.order.push_back("close");
    });
  };
  return h;
}

class WebSocketTest : public ::testing::Test {
 protected:
  // A server with one WebSocket route at /ws.
  void StartServer(WebSocketAccept accept, WebSocketOptions options = {},
                   ServerOptions server_options = {}) {
    loop_ = std::make_unique<EventLoop>(2);
    server_ = std::make_unique<Server>(*loop_, std::move(server_options));
    server_->WebSocketRoute("/ws", std::move(accept), options);
    server_->Route("GET", "/plain", [](const Request&) { return Response::MakeJson({{"ok", 1}}); });
    server_->Start();
  }

  // The common case: every upgrade accepted with Recording(events_, echo).
  void StartRecording(bool echo, WebSocketOptions options = {}) {
    StartServer(
        [this, echo](const Request&) -> std::variant<Response, WebSocketHandlers> {
          return Recording(events_, echo);
        },
        options);
  }

  void Connect(WebSocketClient& client, const std::string& target = "/ws",
               const std::map<std::string, std::string>& headers = {}) {
    client.Connect("127.0.0.1", server_->port(), target, headers);
  }

  // The connection the server opened `index`-th, once it is open.
  std::shared_ptr<WebSocketConnection> ServerSide(std::size_t index = 0) {
    EXPECT_TRUE(events_.WaitFor([&] { return events_.connections.size() > index; }));
    return events_.Read(
        [&] { return index < events_.connections.size() ? events_.connections[index] : nullptr; });
  }

  // Reads until the connection ends; returns how it ended (code 0: it did not within kWait).
  static WebSocketClosed ReadUntilClosed(WebSocketClient& client,
                                         std::vector<WebSocketMessage>* got = nullptr) {
    const auto deadline = std::chrono::steady_clock::now() + kWait;
    while (std::chrono::steady_clock::now() < deadline) {
      try {
        auto m = client.Read(100ms);
        if (m && got != nullptr) got->push_back(std::move(*m));
      } catch (const WebSocketClosed& e) {
        return e;
      }
    }
    return WebSocketClosed("still open", 0, "");
  }

  // Every test ends with Stop(), which ends what is still open: by then every opened connection
  // saw on_close exactly once.
  void TearDown() override {
    server_.reset();
    loop_.reset();
    events_.Read([&] {
      EXPECT_EQ(events_.closed, events_.opened);
      for (const auto& [id, n] : events_.closes_by_id) EXPECT_EQ(n, 1) << "connection " << id;
    });
  }

  Events events_;
  std::unique_ptr<EventLoop> loop_;
  std::unique_ptr<Server> server_;
};

TEST_F(WebSocketTest, EchoesTextAndBinary) {
  StartRecording(/*echo=*/true);
  WebSocketClient client;
  Connect(client);
  EXPECT_TRUE(client.open());

  client.SendText("hello rover");
  auto text = client.Read(kWait);
  ASSERT_TRUE(text);
  EXPECT_EQ(text->data, "hello rover");
  EXPECT_FALSE(text->binary);

  const std::string bytes("\x00\x01\xff\x7f zero", 9);
  client.SendBinary(bytes);
  auto binary = client.Read(kWait);
  ASSERT_TRUE(binary);
  EXPECT_EQ(binary->data, bytes);
  EXPECT_TRUE(binary->binary);

  EXPECT_EQ(events_.Read([&] { return events_.opened; }), 1);
  EXPECT_EQ(events_.Read([&] { return events_.messages; }),
            (std::vector<std::string>{"hello rover", bytes}));
}

TEST_F(WebSocketTest, ReadTimesOutAndTheNextReadGetsTheLateMessage) {
  StartRecording(/*echo=*/false);
  WebSocketClient client;
  Connect(client);
  auto conn = ServerSide();
  ASSERT_TRUE(conn);

  EXPECT_FALSE(client.Read(20ms));  // nothing sent yet
  ASSERT_TRUE(conn->SendText("late"));
  auto m = client.Read(kWait);
  ASSERT_TRUE(m);
  EXPECT_EQ(m->data, "late");
}

TEST_F(WebSocketTest, AcceptSeesQueryAndHeadersAndConnectionsHaveIds) {
  Events& events = events_;
  std::vector<Request> seen;
  std::mutex seen_mu;
  StartServer([&](const Request& r) -> std::variant<Response, WebSocketHandlers> {
    std::lock_guard lock(seen_mu);
    seen.push_back(r);
    return Recording(events, false);
  });
  WebSocketClient a;
  Connect(a, "/ws?robot=rover%2007&token=abc", {{"X-Operator", "ana"}});
  auto first = ServerSide(0);  // before b connects: the two open on different loop threads
  WebSocketClient b;
  Connect(b, "/ws");
  auto second = ServerSide(1);
  ASSERT_TRUE(first && second);

  {
    std::lock_guard lock(seen_mu);
    ASSERT_EQ(seen.size(), 2u);
    EXPECT_EQ(seen[0].method, "GET");
    EXPECT_EQ(seen[0].path, "/ws");
    EXPECT_EQ(seen[0].query.at("robot"), "rover 07");
    EXPECT_EQ(seen[0].query.at("token"), "abc");
    EXPECT_EQ(seen[0].Header("X-Operator"), "ana");
    EXPECT_EQ(seen[0].Header("upgrade"), "websocket");
  }
  // The connection carries the upgrade request too.
  const Request& r = first->request();
  EXPECT_EQ(r.query.at("robot"), "rover 07");
  EXPECT_EQ(r.Header("x-operator"), "ana");
  EXPECT_NE(first->id(), second->id());
  EXPECT_GE(first->id(), 1u);
}

TEST_F(WebSocketTest, RefusalAnswersItsStatusAndSkipsOnOpen) {
  Events& events = events_;
  StartServer([&](const Request& r) -> std::variant<Response, WebSocketHandlers> {
    auto it = r.query.find("token");
    if (it == r.query.end()) return Response::Error(401, "token required");
    if (it->second != "good") return Response::Error(403, "token not valid");
    return Recording(events, false);
  });

  WebSocketClient client;
  try {
    Connect(client, "/ws");
    FAIL() << "an upgrade without a token was accepted";
  } catch (const StatusError& e) {
    EXPECT_EQ(e.status(), 401);
    EXPECT_THAT(e.body(), HasSubstr("token required"));
  }
  EXPECT_FALSE(client.open());
  try {
    Connect(client, "/ws?token=bad");
    FAIL() << "an upgrade with a bad token was accepted";
  } catch (const StatusError& e) {
    EXPECT_EQ(e.status(), 403);
  }
  EXPECT_EQ(events_.Read([&] { return events_.opened; }), 0);

  Connect(client, "/ws?token=good");  // the same client, now let in
  EXPECT_TRUE(events_.WaitFor([&] { return events_.opened == 1; }));
}

TEST_F(WebSocketTest, BeforeHookRunsAheadOfAccept) {
  std::atomic<int> accept_calls{0};
  ServerOptions so;
  so.before = [](const Request& r) -> std::optional<Response> {
    if (r.Header("Authorization") != "Bearer ok") return Response::Error(401, "sign in first");
    return std::nullopt;
  };
  Events& events = events_;
  StartServer(
      [&](const Request&) -> std::variant<Response, WebSocketHandlers> {
        ++accept_calls;
        return Recording(events, false);
      },
      {}, so);

  WebSocketClient client;
  try {
    Connect(client);
    FAIL() << "the before hook did not refuse the upgrade";
  } catch (const StatusError& e) {
    EXPECT_EQ(e.status(), 401);
    EXPECT_THAT(e.body(), HasSubstr("sign in first"));
  }
  EXPECT_EQ(accept_calls.load(), 0);
  Connect(client, "/ws", {{"Authorization", "Bearer ok"}});
  EXPECT_EQ(accept_calls.load(), 1);
}

TEST_F(WebSocketTest, PlainRequestToTheWebSocketPathAnswers426) {
  StartRecording(/*echo=*/false);
  Client http("http://127.0.0.1:" + std::to_string(server_->port()));
  const ClientResponse get = http.Get("/ws");
  EXPECT_EQ(get.status, 426);
  EXPECT_THAT(get.JsonBody().at("detail").get<std::string>(), HasSubstr("WebSocket"));
  EXPECT_EQ(get.headers.at("upgrade"), "websocket");
  const ClientResponse post = http.Post("/ws", Json::object());
  EXPECT_EQ(post.status, 405);
  EXPECT_EQ(post.headers.at("allow"), "GET");
  EXPECT_EQ(http.Get("/plain").status, 200);  // the connection is still good for others
  EXPECT_EQ(events_.Read([&] { return events_.opened; }), 0);
}

TEST_F(WebSocketTest, OversizedMessageClosesWith1009) {
  WebSocketOptions options;
  options.max_message_bytes = 1024;
  StartRecording(/*echo=*/true, options);
  WebSocketClient client;
  Connect(client);

  client.SendBinary(std::string(1024, 'a'));  // at the limit: delivered
  auto echo = client.Read(kWait);
  ASSERT_TRUE(echo);
  EXPECT_EQ(echo->data.size(), 1024u);

  client.SendBinary(std::string(1025, 'b'));
  const WebSocketClosed end = ReadUntilClosed(client);
  EXPECT_EQ(end.code(), 1009) << end.what();
  EXPECT_TRUE(events_.WaitFor([&] { return events_.closed == 1; }));
  EXPECT_EQ(events_.Read([&] { return events_.messages.size(); }), 1u);
}

// Frames of `size` bytes whose first 4 bytes are the sequence number `seq` (big-endian).
std::string Frame(std::uint32_t seq, std::size_t size) {
  std::string f(size, '\0');
  for (int i = 0; i < 4; ++i) f[i] = static_cast<char>((seq >> (24 - 8 * i)) & 0xff);
  return f;
}

std::uint32_t FrameSeq(const std::string& f) {
  std::uint32_t seq = 0;
  for (int i = 0; i < 4; ++i) seq = (seq << 8) | static_cast<unsigned char>(f.at(i));
  return seq;
}

TEST_F(WebSocketTest, SendLatestReplacesFramesTheClientHasNotTaken) {
  StartRecording(/*echo=*/false);
  WebSocketClient client;
  Connect(client);
  auto conn = ServerSide();
  ASSERT_TRUE(conn);

  // The client reads nothing while 100 frames of 1 MiB go into one slot: the socket buffers
  // (a few MiB on loopback) take the first few, then the writes stall and each later frame
  // replaces the unsent one. Queued stays at two frames, under max_queued_bytes (4 MiB).
  constexpr std::uint32_t kFrames = 100;
  constexpr std::size_t kFrameBytes = 1 << 20;
  for (std::uint32_t seq = 0; seq < kFrames; ++seq) {
    ASSERT_TRUE(conn->SendLatest("camera", Frame(seq, kFrameBytes))) << "frame " << seq;
  }

  std::vector<std::uint32_t> seqs;
  const auto deadline = std::chrono::steady_clock::now() + kWait;
  while ((seqs.empty() || seqs.back() != kFrames - 1) &&
         std::chrono::steady_clock::now() < deadline) {
    if (auto m = client.Read(100ms)) {
      ASSERT_TRUE(m->binary);
      ASSERT_EQ(m->data.size(), kFrameBytes);
      seqs.push_back(FrameSeq(m->data));
    }
  }
  ASSERT_FALSE(seqs.empty());
  EXPECT_EQ(seqs.back(), kFrames - 1) << "the newest frame must arrive";
  for (std::size_t i = 1; i < seqs.size(); ++i) {
    EXPECT_LT(seqs[i - 1], seqs[i]) << "frames out of order at " << i;
  }
  EXPECT_LT(seqs.size(), kFrames / 2) << "frames were not replaced";
  EXPECT_FALSE(client.Read(50ms)) << "a frame after the newest";
  EXPECT_TRUE(conn->open());
}

TEST_F(WebSocketTest, ClientThatDoesNotReadIsClosedWith1008) {
  WebSocketOptions options;
  options.max_queued_bytes = 256 * 1024;
  StartRecording(/*echo=*/false, options);
  WebSocketClient client;
  Connect(client);
  auto conn = ServerSide();
  ASSERT_TRUE(conn);

  // 64 KiB messages until the server gives up: the socket buffers fill, then the queue does.
  // 4000 of them (250 MiB) is far more than loopback buffers hold.
  const std::string message(64 * 1024, 'x');
  int accepted = 0;
  while (accepted < 4000 && conn->SendBinary(message)) ++accepted;
  ASSERT_LT(accepted, 4000) << "the queue was never full";
  EXPECT_FALSE(conn->open());
  EXPECT_FALSE(conn->SendBinary("more"));

  // What was in the socket buffers arrives, then the close frame.
  std::vector<WebSocketMessage> got;
  const WebSocketClosed end = ReadUntilClosed(client, &got);
  EXPECT_EQ(end.code(), 1008) << end.what();
  EXPECT_EQ(end.reason(), "client too slow");
  EXPECT_LE(got.size(), static_cast<std::size_t>(accepted));
  EXPECT_TRUE(events_.WaitFor([&] { return events_.closed == 1; }));
}

TEST_F(WebSocketTest, OnCloseRunsOnceWhenTheClientCloses) {
  StartRecording(/*echo=*/true);
  WebSocketClient client;
  Connect(client);
  client.SendText("ping");
  ASSERT_TRUE(client.Read(kWait));
  client.Close(1000, "bye");
  EXPECT_FALSE(client.open());
  EXPECT_TRUE(events_.WaitFor([&] { return events_.closed == 1; }));
  server_->Stop();  // must not report the connection a second time
  EXPECT_EQ(events_.Read([&] { return events_.closed; }), 1);
  EXPECT_EQ(events_.Read([&] { return events_.order; }),
            (std::vector<std::string>{"open", "message", "close"}));
}

TEST_F(WebSocketTest, StopEndsConnectionsAndRunsOnCloseBeforeReturning) {
  StartRecording(/*echo=*/false);
  WebSocketClient a;
  WebSocketClient b;
  Connect(a);
  Connect(b);
  auto conn = ServerSide(1);
  ASSERT_TRUE(conn);

  server_->Stop();
  // Stop waited for the on_close handlers: no waiting here.
  EXPECT_EQ(events_.Read([&] { return events_.closed; }), 2);
  EXPECT_EQ(events_.Read([&] { return events_.closes_by_id.size(); }), 2u);
  EXPECT_FALSE(conn->open());
  EXPECT_FALSE(conn->SendText("after stop"));
  EXPECT_EQ(ReadUntilClosed(a).code(), 1006);  // dropped without a closing handshake
  EXPECT_EQ(ReadUntilClosed(b).code(), 1006);
  server_->Stop();
  EXPECT_EQ(events_.Read([&] { return events_.closed; }), 2);
}

TEST_F(WebSocketTest, StopWaitsForARunningOnMessage) {
  std::mutex mu;
  std::condition_variable cv;
  bool entered = false;
  bool release = false;
  Events& events = events_;
  StartServer([&](const Request&) -> std::variant<Response, WebSocketHandlers> {
    WebSocketHandlers h = Recording(events, false);
    h.on_message = [&](const std::shared_ptr<WebSocketConnection>&, std::string_view, bool) {
      std::unique_lock lock(mu);
      entered = true;
      cv.notify_all();
      cv.wait(lock, [&] { return release; });
      events.Update([&] { events.order.push_back("message done"); });
    };
    return h;
  });
  WebSocketClient client;
  Connect(client);
  client.SendText("block");
  {
    std::unique_lock lock(mu);
    ASSERT_TRUE(cv.wait_for(lock, kWait, [&] { return entered; }));
  }
  std::atomic<bool> stopped{false};
  std::thread stopper([&] {
    server_->Stop();
    stopped = true;
  });
  EXPECT_FALSE(stopped.load());  // cannot have returned: on_message still runs
  {
    std::lock_guard lock(mu);
    release = true;
    cv.notify_all();
  }
  stopper.join();
  EXPECT_EQ(events_.Read([&] { return events_.order; }),
            (std::vector<std::string>{"open", "message done", "close"}));
}

TEST_F(WebSocketTest, ServerCloseSendsQueuedMessagesThenItsCode) {
  Events& events = events_;
  StartServer([&](const Request&) -> std::variant<Response, WebSocketHandlers> {
    WebSocketHandlers h = Recording(events, false);
    h.on_message = [](const std::shared_ptr<WebSocketConnection>& c, std::string_view, bool) {
      EXPECT_TRUE(c->SendText("last words"));
      c->Close(4000, "mission over");
      EXPECT_FALSE(c->open());
      EXPECT_FALSE(c->SendText("after close"));
    };
    return h;
  });
  WebSocketClient client;
  Connect(client);
  client.SendText("bye?");
  std::vector<WebSocketMessage> got;
  const WebSocketClosed end = ReadUntilClosed(client, &got);
  ASSERT_EQ(got.size(), 1u);
  EXPECT_EQ(got[0].data, "last words");
  EXPECT_EQ(end.code(), 4000) << end.what();
  EXPECT_EQ(end.reason(), "mission over");
  EXPECT_TRUE(events_.WaitFor([&] { return events_.closed == 1; }));
  EXPECT_THROW(client.Read(10ms), WebSocketClosed);  // and on every call after
}

TEST_F(WebSocketTest, HandlerThatThrowsClosesWith1011) {
  Events& events = events_;
  StartServer([&](const Request&) -> std::variant<Response, WebSocketHandlers> {
    WebSocketHandlers h = Recording(events, false);
    h.on_message = [](const std::shared_ptr<WebSocketConnection>&, std::string_view, bool) {
      throw std::runtime_error("bug");
    };
    return h;
  });
  WebSocketClient client;
  Connect(client);
  client.SendText("boom");
  EXPECT_EQ(ReadUntilClosed(client).code(), 1011);
  EXPECT_TRUE(events_.WaitFor([&] { return events_.closed == 1; }));
}

TEST_F(WebSocketTest, IdleClientIsDropped) {
  WebSocketOptions options;
  options.idle_timeout = 200ms;
  StartRecording(/*echo=*/false, options);
  WebSocketClient client;
  Connect(client);
  // The client never reads, so it never answers the server's ping.
  EXPECT_TRUE(events_.WaitFor([&] { return events_.closed == 1; }));
}

TEST_F(WebSocketTest, ClientThatAnswersPingsStaysConnected) {
  WebSocketOptions options;
  // Generous against a loaded machine (sanitizers, ctest -j): a pong must be late by half the
  // timeout, 750 ms, to fail this.
  options.idle_timeout = 1500ms;
  StartRecording(/*echo=*/false, options);
  WebSocketClient client;
  Connect(client);
  auto conn = ServerSide();
  ASSERT_TRUE(conn);
  // Three idle timeouts with nothing sent but the server's pings and the client's pongs.
  const auto until = std::chrono::steady_clock::now() + 4500ms;
  while (std::chrono::steady_clock::now() < until) EXPECT_FALSE(client.Read(50ms));
  EXPECT_TRUE(conn->open());
  EXPECT_EQ(events_.Read([&] { return events_.closed; }), 0);
}

TEST_F(WebSocketTest, SendsFromManyThreadsKeepEachThreadsOrder) {
  StartRecording(/*echo=*/false);
  WebSocketClient client;
  Connect(client);
  auto conn = ServerSide();
  ASSERT_TRUE(conn);

  constexpr int kThreads = 4;
  constexpr int kEach = 250;
  std::vector<std::thread> senders;
  for (int t = 0; t < kThreads; ++t) {
    senders.emplace_back([&, t] {
      for (int i = 0; i < kEach; ++i) {
        EXPECT_TRUE(conn->SendText(std::to_string(t) + ":" + std::to_string(i)));
      }
    });
  }
  std::vector<int> next(kThreads, 0);
  int received = 0;
  const auto deadline = std::chrono::steady_clock::now() + kWait;
  while (received < kThreads * kEach && std::chrono::steady_clock::now() < deadline) {
    auto m = client.Read(100ms);
    if (!m) continue;
    const std::size_t colon = m->data.find(':');
    ASSERT_NE(colon, std::string::npos);
    const int t = std::stoi(m->data.substr(0, colon));
    const int i = std::stoi(m->data.substr(colon + 1));
    ASSERT_GE(t, 0);
    ASSERT_LT(t, kThreads);
    EXPECT_EQ(i, next[t]) << "thread " << t;
    next[t] = i + 1;
    ++received;
  }
  for (auto& s : senders) s.join();
  EXPECT_EQ(received, kThreads * kEach);
}

TEST_F(WebSocketTest, RouteMisuseIsRefused) {
  EventLoop loop(1);
  Server server(loop, {});
  auto accept = [](const Request&) -> std::variant<Response, WebSocketHandlers> {
    return WebSocketHandlers{};
  };
  server.Route("GET", "/taken", [](const Request&) { return Response::MakeJson({}); });
  EXPECT_THROW(server.WebSocketRoute("/taken", accept), std::logic_error);
  server.WebSocketRoute("/ws", accept);
  EXPECT_THROW(server.WebSocketRoute("/ws", accept), std::logic_error);
  EXPECT_THROW(server.Route("GET", "/ws", [](const Request&) { return Response::MakeJson({}); }),
               std::logic_error);
  EXPECT_THROW(server.WebSocketRoute("/empty", nullptr), std::invalid_argument);
  WebSocketOptions zero;
  zero.max_queued_bytes = 0;
  EXPECT_THROW(server.WebSocketRoute("/zero", accept, zero), std::invalid_argument);
  server.Start();
  EXPECT_THROW(server.WebSocketRoute("/late", accept), std::logic_error);
}

TEST_F(WebSocketTest, CloseRefusesCodesAnEndpointMayNotSend) {
  StartRecording(/*echo=*/false);
  WebSocketClient client;
  Connect(client);
  auto conn = ServerSide();
  ASSERT_TRUE(conn);
  EXPECT_THROW(conn->Close(1006), std::invalid_argument);  // reserved for "no close frame"
  EXPECT_THROW(conn->Close(999), std::invalid_argument);
  EXPECT_TRUE(conn->open());
  conn->Close(1001, std::string(300, 'r'));  // a long reason is cut to fit the frame
  const WebSocketClosed end = ReadUntilClosed(client);
  EXPECT_EQ(end.code(), 1001);
  EXPECT_EQ(end.reason(), std::string(123, 'r'));
}

TEST_F(WebSocketTest, ClientReportsARefusedConnection) {
  StartRecording(/*echo=*/false);
  const std::uint16_t port = server_->port();
  server_.reset();  // nothing listens there now
  WebSocketClient client;
  EXPECT_THROW(client.Connect("127.0.0.1", port, "/ws"), TransportError);
  EXPECT_THROW(client.Read(10ms), std::logic_error);
}

// ---- The server's outgoing queue ----

using Message = internal::OutgoingQueue::Message;

TEST(WebSocketOutgoingQueue, SlotMessageReplacesTheQueuedOneInItsPlace) {
  internal::OutgoingQueue q;
  q.Push({"a", false, ""});
  q.Push({"frame1", true, "camera"});
  q.Push({"b", false, ""});
  q.Push({"frame22", true, "camera"});  // replaces frame1, keeps its place
  q.Push({"map1", true, "map"});
  EXPECT_EQ(q.bytes(), 1 + 7 + 1 + 4u);

  EXPECT_EQ(q.Pop().data, "a");
  const Message frame = q.Pop();
  EXPECT_EQ(frame.data, "frame22");
  EXPECT_TRUE(frame.binary);
  // frame22 is being written now: the next camera frame queues behind the rest.
  q.Push({"frame3", true, "camera"});
  q.Push({"frame4", true, "camera"});
  EXPECT_EQ(q.Pop().data, "b");
  EXPECT_EQ(q.Pop().data, "map1");
  EXPECT_EQ(q.Pop().data, "frame4");
  EXPECT_TRUE(q.empty());
  EXPECT_EQ(q.bytes(), 0u);
}

TEST(WebSocketOutgoingQueue, PlainMessagesAreNeverReplaced) {
  internal::OutgoingQueue q;
  q.Push({"one", false, ""});
  q.Push({"two", false, ""});
  EXPECT_EQ(q.bytes(), 6u);
  EXPECT_EQ(q.Pop().data, "one");
  EXPECT_EQ(q.Pop().data, "two");
  q.Push({"x", true, "s"});
  q.Clear();
  EXPECT_TRUE(q.empty());
  EXPECT_EQ(q.bytes(), 0u);
  q.Push({"y", true, "s"});  // Clear freed the slot too
  EXPECT_EQ(q.Pop().data, "y");
}

}  // namespace erz::http::websocket_test
