// HTTP/1.1 server and client on Boost.Beast, with JSON bodies.
//
// The server: routes by exact method + path, keep-alive, a body size limit, read/idle timeouts,
// and an optional `before` hook (authentication) run ahead of every handler. Handlers run on the
// server's event loop threads; they must be thread-safe if the loop has more than one thread.
// A handler that throws BadRequest answers 400 with its message; any other exception answers 500.
// Unknown paths answer 404, a known path with another method 405.
//
// The client: one keep-alive connection, reconnects once on a stale connection, timeouts on
// connect and on each request. Not thread-safe: one client per thread.
#pragma once

#include <chrono>
#include <cstdint>
#include <functional>
#include <map>
#include <memory>
#include <optional>
#include <stdexcept>
#include <string>

#include <nlohmann/json.hpp>

namespace erz::http {

using Json = nlohmann::json;

// Thrown by handlers (and by Request::JsonBody) for a client error; answered as 400 with
// {"detail": message}.
class BadRequest : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

struct Request {
  std::string method;                          // "GET", "POST", ...
  std::string target;                          // as sent: path plus query
  std::string path;                            // target without the query
  std::map<std::string, std::string> query;    // decoded query parameters
  std::map<std::string, std::string> headers;  // keys lower-cased
  std::string body;

  // Header value or "" when absent; `name` is matched case-insensitively.
  std::string Header(const std::string& name) const;
  // Parses the body as JSON; throws BadRequest("invalid JSON body: ...") when it is not.
  Json JsonBody() const;
};

struct Response {
  int status = 200;
  std::string content_type = "application/json";
  std::string body;
  std::map<std::string, std::string> headers;

  static Response MakeJson(const Json& j, int status = 200);
  // {"detail": message}, the FastAPI error shape the Earth Rovers SDK uses.
  static Response Error(int status, const std::string& message);
  static Response Bytes(std::string body, std::string content_type, int status = 200);
};

using Handler = std::function<Response(const Request&)>;

// A pool of threads running one Asio io_context; several servers can share one loop.
class EventLoop {
 public:
  explicit EventLoop(int threads = 1);
  ~EventLoop();  // stops and joins
  EventLoop(const EventLoop&) = delete;
  EventLoop& operator=(const EventLoop&) = delete;
  void Stop();
  void* native();  // boost::asio::io_context*, for the implementation

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

struct ServerOptions {
  std::string address = "127.0.0.1";
  uint16_t port = 0;  // 0 picks a free port; see Server::port()
  std::size_t max_body_bytes = 1 << 20;
  std::chrono::milliseconds read_timeout{30'000};  // per request, including idle keep-alive
  // Runs before routing; returning a response answers with it (e.g. 401) and skips the handler.
  std::function<std::optional<Response>(const Request&)> before;
};

class Server {
 public:
  // The server runs on `loop`, which must outlive it.
  Server(EventLoop& loop, ServerOptions options);
  ~Server();  // stops accepting and closes open connections
  Server(const Server&) = delete;
  Server& operator=(const Server&) = delete;

  // Register before Start(). `path` is matched exactly. For a HEAD route the handler answers
  // as for GET: the server sends the Content-Length and drops the body.
  void Route(const std::string& method, const std::string& path, Handler handler);
  // Binds and starts accepting. Throws std::runtime_error naming the address on bind failure.
  void Start();
  // Stops accepting, closes open connections and waits for handlers already running to return
  // (unless called from a loop thread). Idempotent; the destructor calls it.
  void Stop();
  uint16_t port() const;  // the bound port, valid after Start()
  // Connections accepted since Start(), for tests and metrics (keep-alive reuse shows as 1).
  uint64_t connections_accepted() const;

 private:
  struct Impl;
  std::shared_ptr<Impl> impl_;
};

struct ClientOptions {
  std::chrono::milliseconds connect_timeout{3'000};
  std::chrono::milliseconds request_timeout{10'000};
  std::size_t max_body_bytes = 32 << 20;
  std::map<std::string, std::string> default_headers;  // e.g. {"Authorization", "Bearer ..."}
};

struct ClientResponse {
  int status = 0;
  std::map<std::string, std::string> headers;  // keys lower-cased
  std::string body;
  Json JsonBody() const;  // throws std::runtime_error when the body is not JSON
};

class Client {
 public:
  // `base_url` like "http://127.0.0.1:8000" (http only). Throws std::invalid_argument otherwise.
  explicit Client(const std::string& base_url, ClientOptions options = {});
  ~Client();
  Client(Client&&) noexcept;
  Client& operator=(Client&&) noexcept;

  // Throw std::runtime_error on connection failure or timeout (message names host, port, target).
  ClientResponse Get(const std::string& target,
                     const std::map<std::string, std::string>& headers = {});
  ClientResponse Post(const std::string& target, const Json& body,
                      const std::map<std::string, std::string>& headers = {});
  ClientResponse Send(const std::string& method, const std::string& target, std::string body,
                      const std::string& content_type,
                      const std::map<std::string, std::string>& headers = {});

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace erz::http
