// The HTTP server of http.h: an Asio accept loop and one Beast session per connection.
//
// Lifetime: every connection runs on its own strand and holds a shared_ptr to the server state,
// so the state outlives any completion handler still queued when Server is destroyed. Stop()
// closes the acceptor and each socket on its own strand (Asio sockets are not thread-safe) and
// then waits for handlers already running, so that user state captured by handlers may be
// destroyed as soon as Server is.
//
// Large bodies: a route with RouteOptions::body_dir has its body parsed into a file (the header
// is read with a string-body parser, which is then converted, so nothing of the body was
// consumed yet). File responses: the header goes out through Beast, then the bytes go with
// sendfile(2) on the non-blocking socket, waiting for writability on the session's strand.
//
// WebSocket: an upgrade request is read like any other; once `before` and the route's accept
// let it through, the session releases its stream to a WebSocketSession (http_websocket.h) on
// the same strand, which the server tracks beside the HTTP sessions so that Stop() ends it too.
//
// TLS: Session is a template over its stream, beast::tcp_stream or beast::ssl_stream over one
// (PlainStream, TlsStream in http_websocket.h), so that both run the same code; where they
// differ it says `if constexpr (kTls)`: the handshake first, file bodies written in chunks
// through the TLS stream instead of with sendfile(2), and close_notify before a close the server
// chose. Timeouts stay on the TCP layer (beast::get_lowest_layer), so they bound the TLS
// records too.
#include <fcntl.h>
#include <spdlog/spdlog.h>
#include <sys/sendfile.h>
#include <sys/stat.h>
#include <unistd.h>

#include <algorithm>
#include <array>
#include <atomic>
#include <boost/asio/dispatch.hpp>
#include <boost/asio/ip/tcp.hpp>
#include <boost/asio/post.hpp>
#include <boost/asio/steady_timer.hpp>
#include <boost/asio/strand.hpp>
#include <boost/beast/core.hpp>
#include <boost/beast/http.hpp>
#include <boost/beast/ssl.hpp>
#include <boost/beast/websocket/rfc6455.hpp>
#include <cerrno>
#include <chrono>
#include <condition_variable>
#include <cstring>
#include <limits>
#include <mutex>
#include <random>
#include <type_traits>
#include <unordered_map>
#include <vector>

#include "common/http.h"
#include "common/text.h"
#include "http_tls.h"
#include "http_websocket.h"

namespace erz::http {

namespace beast = boost::beast;
namespace bhttp = boost::beast::http;
namespace net = boost::asio;
using tcp = net::ip::tcp;

namespace {

using BeastRequest = bhttp::request<bhttp::string_body>;

// How long a connection closed by the server (413, 400) keeps reading what the client still
// sends, so the kernel does not answer unread data with a reset that destroys our response.
// Over TLS it also bounds the exchange of close_notify alerts before that.
constexpr std::chrono::milliseconds kMaxDrain{1'000};

// The piece of a file response read and encrypted at a time over TLS.
constexpr std::size_t kTlsFileChunkBytes = 64 * 1024;

int HexValue(char c) {
  if (c >= '0' && c <= '9') return c - '0';
  if (c >= 'a' && c <= 'f') return c - 'a' + 10;
  if (c >= 'A' && c <= 'F') return c - 'A' + 10;
  return -1;
}

// Percent-decodes `s`; in a query '+' also stands for a space (HTML form encoding).
std::string PercentDecode(std::string_view s, bool plus_is_space) {
  std::string out;
  out.reserve(s.size());
  for (std::size_t i = 0; i < s.size(); ++i) {
    const char c = s[i];
    if (c == '%') {
      const int hi = i + 2 < s.size() ? HexValue(s[i + 1]) : -1;
      const int lo = hi >= 0 ? HexValue(s[i + 2]) : -1;
      if (hi < 0 || lo < 0) {
        throw BadRequest("invalid percent-encoding in request target near '" +
                         std::string(s.substr(i, 3)) + "'");
      }
      out.push_back(static_cast<char>(hi * 16 + lo));
      i += 2;
    } else if (c == '+' && plus_is_space) {
      out.push_back(' ');
    } else {
      out.push_back(c);
    }
  }
  return out;
}

std::map<std::string, std::string> ParseQuery(std::string_view q) {
  std::map<std::string, std::string> out;
  while (!q.empty()) {
    const std::size_t amp = q.find('&');
    const std::string_view pair = q.substr(0, amp);
    q = amp == std::string_view::npos ? std::string_view() : q.substr(amp + 1);
    if (pair.empty()) continue;
    const std::size_t eq = pair.find('=');
    std::string key = PercentDecode(pair.substr(0, eq), true);
    std::string value =
        eq == std::string_view::npos ? std::string() : PercentDecode(pair.substr(eq + 1), true);
    out[std::move(key)] = std::move(value);  // a repeated key keeps its last value
  }
  return out;
}

// The request line and fields; the body is left to the caller.
Request ToRequest(const bhttp::request_header<>& msg) {
  Request r;
  r.method = std::string(msg.method_string());
  r.target = std::string(msg.target());
  const std::size_t qpos = r.target.find('?');
  r.path = PercentDecode(std::string_view(r.target).substr(0, qpos), false);
  if (qpos != std::string::npos) r.query = ParseQuery(std::string_view(r.target).substr(qpos + 1));
  for (const auto& field : msg) {
    std::string key = AsciiLower(std::string(field.name_string()));
    auto [it, inserted] = r.headers.emplace(std::move(key), std::string(field.value()));
    if (!inserted) it->second += ", " + std::string(field.value());  // RFC 9110 field combining
  }
  return r;
}

// A fresh name for a streamed request body in `dir`.
std::filesystem::path BodyFileName(const std::filesystem::path& dir) {
  thread_local std::mt19937_64 rng{std::random_device{}()};
  char buf[40];
  std::snprintf(buf, sizeof buf, ".body-%016llx", static_cast<unsigned long long>(rng()));
  return dir / buf;
}

struct RouteEntry {
  Handler handler;
  RouteOptions options;
};
using MethodMap = std::map<std::string, RouteEntry>;

struct WebSocketRouteEntry {
  WebSocketAccept accept;
  WebSocketOptions options;
};

bool IsParseError(const beast::error_code& ec) {
  return ec.category() == bhttp::make_error_code(bhttp::error::bad_target).category() &&
         ec != bhttp::error::partial_message && ec != bhttp::error::end_of_stream;
}

}  // namespace

struct Server::Impl : std::enable_shared_from_this<Server::Impl>, internal::WebSocketHost {
  // What Stop() needs of an HTTP session, whatever its stream.
  class Connection {
   public:
    virtual ~Connection() = default;
    virtual net::any_io_executor executor() = 0;  // the session's strand
    virtual void Close() = 0;                     // on that strand
  };
  template <typename Stream>
  class Session;

  Impl(net::io_context& io_in, ServerOptions options_in)
      : io(io_in), options(std::move(options_in)), acceptor(net::make_strand(io_in)) {
    if (options.tls) tls_context.emplace(internal::MakeServerTlsContext(*options.tls));
  }

  // The routes of `path`: its exact route, else its longest matching prefix; null when none.
  // With `pattern`, also says which: the path, "PREFIX*", or "unmatched".
  const MethodMap* FindPath(const std::string& path, std::string* pattern = nullptr) const {
    if (auto it = routes.find(path); it != routes.end()) {
      if (pattern != nullptr) *pattern = it->first;
      return &it->second;
    }
    const MethodMap* best = nullptr;
    const std::string* best_prefix = nullptr;
    for (const auto& [prefix, methods] : prefixes) {
      if (path.starts_with(prefix) && (best == nullptr || prefix.size() > best_prefix->size())) {
        best = &methods;
        best_prefix = &prefix;
      }
    }
    if (pattern != nullptr) *pattern = best_prefix ? *best_prefix + "*" : "unmatched";
    return best;
  }

  // The HTTP route of `req`; null for none and for a WebSocket path.
  const RouteEntry* FindRoute(const Request& req) const {
    if (FindWebSocket(req.path) != nullptr) return nullptr;
    const MethodMap* methods = FindPath(req.path);
    if (methods == nullptr) return nullptr;
    auto it = methods->find(req.method);
    return it == methods->end() ? nullptr : &it->second;
  }

  const WebSocketRouteEntry* FindWebSocket(const std::string& path) const {
    auto it = websocket_routes.find(path);
    return it == websocket_routes.end() ? nullptr : &it->second;
  }

  // Runs `fn` as a handler (counted in in_flight, so Stop() waits for it), turning exceptions
  // into 400/500 answers; nullopt once the server is stopped. `fn` returns a Response or a
  // type constructible from one.
  template <typename Fn>
  auto RunUser(const std::string& method, const std::string& target, Fn&& fn)
      -> std::optional<decltype(fn())> {
    using Result = decltype(fn());
    if (!EnterHandler(false)) return std::nullopt;
    struct Done {
      Impl* self;
      ~Done() { self->LeaveHandler(); }
    } done{this};
    try {
      return fn();
    } catch (const BadRequest& e) {
      return Result(Response::Error(400, e.what()));
    } catch (const std::exception& e) {
      spdlog::error("http: handler for {} {} threw: {}", method, target, e.what());
      return Result(Response::Error(500, "internal error"));
    } catch (...) {
      spdlog::error("http: handler for {} {} threw a non-exception", method, target);
      return Result(Response::Error(500, "internal error"));
    }
  }

  // internal::WebSocketHost
  bool EnterHandler(bool after_stop) override {
    std::lock_guard lock(mu);
    if (stopped && !after_stop) return false;
    ++in_flight;
    return true;
  }
  void LeaveHandler() override {
    std::lock_guard lock(mu);
    if (--in_flight == 0) idle_cv.notify_all();
  }
  void Forget(internal::WebSocketSession* session) override {
    std::lock_guard lock(mu);
    websockets.erase(session);
  }

  // The `before` hook and the route's decision on a request to a WebSocket path; `upgrade`
  // tells whether it asks for one. nullopt once stopped.
  std::optional<std::variant<Response, WebSocketHandlers>> DecideWebSocket(
      const Request& req, const WebSocketRouteEntry& route, bool upgrade) {
    return RunUser(req.method, req.target, [&]() -> std::variant<Response, WebSocketHandlers> {
      if (options.before) {
        if (auto early = options.before(req)) return std::move(*early);
      }
      if (!upgrade) {
        if (req.method != "GET" && req.method != "HEAD") {
          Response r = Response::Error(405, "Method Not Allowed");
          r.headers["Allow"] = "GET";
          return r;
        }
        Response r = Response::Error(
            426, "this path takes WebSocket connections only (GET with Upgrade: websocket)");
        r.headers["Upgrade"] = "websocket";
        return r;
      }
      std::variant<Response, WebSocketHandlers> decision = route.accept(req);
      if (auto* refusal = std::get_if<Response>(&decision); refusal && refusal->status == 101) {
        spdlog::error("http: WebSocket accept for {} refused with 101", req.path);
        return Response::Error(500, "internal error");
      }
      return decision;
    });
  }

  // Hands an accepted upgrade over to a WebSocketSession (on the stream's strand).
  template <typename Stream>
  void StartWebSocket(Stream stream, internal::WebSocketSession::UpgradeRequest upgrade,
                      Request req, const WebSocketRouteEntry& route, WebSocketHandlers handlers) {
    auto session = internal::WebSocketSession::Create(
        std::move(stream), shared_from_this(), next_websocket_id.fetch_add(1), std::move(req),
        std::move(handlers), route.options);
    {
      std::lock_guard lock(mu);
      if (stopped) return;  // `session` closes the socket as it goes (mu not held by then)
      websockets.emplace(session.get(), session);
    }
    session->Start(std::move(upgrade));
  }

  // Runs the `before` hook and the route for one whole request; nullopt once stopped.
  std::optional<Response> Handle(const Request& req) {
    const auto start = std::chrono::steady_clock::now();
    std::string pattern = "unmatched";
    std::optional<Response> answer = RunUser(req.method, req.target, [&]() -> Response {
      if (options.before) {
        if (auto early = options.before(req)) return std::move(*early);
      }
      const MethodMap* methods = FindPath(req.path, &pattern);
      if (methods == nullptr) return Response::Error(404, "Not Found");
      auto method_it = methods->find(req.method);
      if (method_it == methods->end()) {
        Response r = Response::Error(405, "Method Not Allowed");
        std::string allow;
        for (const auto& [m, h] : *methods) allow += (allow.empty() ? "" : ", ") + m;
        r.headers["Allow"] = allow;
        return r;
      }
      return method_it->second.handler(req);
    });
    if (answer && options.observe) {
      try {
        options.observe(req, pattern, answer->status, std::chrono::steady_clock::now() - start);
      } catch (const std::exception& e) {
        spdlog::error("http: observe hook for {} threw: {}", req.path, e.what());
      }
    }
    return answer;
  }

  void DoAccept() {
    acceptor.async_accept(net::make_strand(io),
                          beast::bind_front_handler(&Impl::OnAccept, shared_from_this()));
  }

  void OnAccept(beast::error_code ec, tcp::socket socket);
  // Registers and runs a session on `socket`; false once stopped.
  template <typename Stream>
  bool StartSession(tcp::socket socket);
  void Stop();

  net::io_context& io;
  const ServerOptions options;
  std::optional<net::ssl::context> tls_context;  // set when options.tls is
  std::map<std::string, MethodMap> routes;       // exact path -> method -> route
  std::map<std::string, MethodMap> prefixes;     // path prefix -> method -> route
  tcp::acceptor acceptor;                        // on its own strand
  // Exact path -> WebSocket route.
  std::map<std::string, WebSocketRouteEntry> websocket_routes;
  std::atomic<uint16_t> port{0};
  std::atomic<uint64_t> accepted{0};
  std::atomic<uint64_t> next_websocket_id{1};

  std::mutex mu;  // guards the members below
  std::condition_variable idle_cv;
  bool started = false;
  bool stopped = false;
  int in_flight = 0;  // handlers running now
  std::unordered_map<Connection*, std::weak_ptr<Connection>> sessions;
  std::unordered_map<internal::WebSocketSession*, std::weak_ptr<internal::WebSocketSession>>
      websockets;
};

template <typename Stream>
class Server::Impl::Session : public Server::Impl::Connection,
                              public std::enable_shared_from_this<Session<Stream>> {
 public:
  static constexpr bool kTls = std::is_same_v<Stream, internal::TlsStream>;

  Session(tcp::socket socket, std::shared_ptr<Impl> server)
      : executor_(socket.get_executor()),
        stream_(MakeStream(std::move(socket), *server)),
        timer_(executor_),
        server_(std::move(server)) {}

  ~Session() override {
    CloseFile();
    DiscardBodyFile();
    std::lock_guard lock(server_->mu);
    server_->sessions.erase(this);
  }

  // The TLS handshake (bounded by the read timeout), then the first request.
  void Run() {
    net::dispatch(executor_, [self = Self()] {
      if constexpr (kTls) {
        self->lowest().expires_after(self->server_->options.read_timeout);
        self->stream_.async_handshake(net::ssl::stream_base::server,
                                      beast::bind_front_handler(&Session::OnHandshake, self));
      } else {
        self->DoRead();
      }
    });
  }

  // Must run on the session's strand (or with no loop thread running).
  void Close() override {
    if (closed_) return;
    closed_ = true;
    timer_.cancel();
    CloseFile();
    beast::error_code ec;
    lowest().socket().shutdown(tcp::socket::shutdown_both, ec);
    lowest().close();
  }

  // Valid also once the stream went to a WebSocketSession.
  net::any_io_executor executor() override { return executor_; }

 private:
  static Stream MakeStream(tcp::socket socket, Impl& server) {
    if constexpr (kTls) {
      return Stream(std::move(socket), *server.tls_context);
    } else {
      return Stream(std::move(socket));
    }
  }

  std::shared_ptr<Session> Self() { return this->shared_from_this(); }
  beast::tcp_stream& lowest() { return beast::get_lowest_layer(stream_); }

  // A failed handshake (a plain HTTP request, a client that does not trust us, a timeout) ends
  // the connection before anything was read as HTTP.
  void OnHandshake(beast::error_code ec) {
    if (closed_) return;
    if (ec) {
      spdlog::debug("http: TLS handshake on port {} failed: {}", server_->port.load(),
                    internal::DescribeTlsError(ec, nullptr));
      return Close();
    }
    DoRead();
  }

  void DoRead() {
    if (closed_) return;
    parser_.emplace();
    file_parser_.reset();
    route_ = nullptr;
    // The limit is the route's, known once the header is in (OnHeader checks Content-Length
    // and sets it for a chunked body); unlimited until then. (Not boost::none: Beast 1.74
    // compares a Content-Length against the optional, and every number is above none.)
    parser_->body_limit(std::numeric_limits<std::uint64_t>::max());
    // One deadline covers the idle wait, the header and the body.
    lowest().expires_after(server_->options.read_timeout);
    // The header is read on its own because Beast 1.74's eager parsing in async_read drops the
    // body_limit error when header and body arrive in one segment.
    bhttp::async_read_header(stream_, buffer_, *parser_,
                             beast::bind_front_handler(&Session::OnHeader, Self()));
  }

  void OnHeader(beast::error_code ec, std::size_t /*bytes*/) {
    if (closed_) return;
    if (ec) return OnRead(ec, 0);
    auto& header = parser_->get();
    Request head;
    bool parsed = true;
    try {
      head = ToRequest(header);
    } catch (const BadRequest&) {
      parsed = false;  // read the body under the server's limit; OnRead answers the 400
    }
    route_ = parsed ? server_->FindRoute(head) : nullptr;
    limit_ = server_->options.max_body_bytes;
    if (route_ != nullptr && route_->options.max_body_bytes > 0) {
      limit_ = route_->options.max_body_bytes;
    }
    const auto length = parser_->content_length();
    if (length && *length > limit_) {
      return Reply(
          Response::Error(413, "request body exceeds " + std::to_string(limit_) + " bytes"), false);
    }
    parser_->body_limit(limit_);
    if (route_ != nullptr && route_->options.on_header) {
      // status 0 stands for "no early answer" (RunUser's nullopt means stopped).
      std::optional<Response> early = server_->RunUser(head.method, head.target, [&]() -> Response {
        std::optional<Response> e = route_->options.on_header(head);
        if (e) return std::move(*e);
        Response none;
        none.status = 0;
        return none;
      });
      if (!early) return Close();  // stopped
      // The body is not read: answer and close (Reply drains what the client still sends).
      if (early->status != 0) return Reply(std::move(*early), false);
    }
    if (parser_->is_done()) return OnRead({}, 0);
    if (route_ != nullptr && !route_->options.body_dir.empty()) {
      std::error_code fs_ec;
      std::filesystem::create_directories(route_->options.body_dir, fs_ec);
      body_file_ = BodyFileName(route_->options.body_dir);
      file_parser_.emplace(std::move(*parser_));
      parser_.reset();
      file_parser_->body_limit(limit_);
      beast::error_code open_ec;
      file_parser_->get().body().open(body_file_.c_str(), beast::file_mode::write_new, open_ec);
      if (open_ec) {
        spdlog::error("http: cannot create {}: {}", body_file_.string(), open_ec.message());
        body_file_.clear();
        return Reply(Response::Error(500, "cannot store the request body"), false);
      }
    }
    // curl and others wait (about a second) for this interim answer before sending a large body.
    if (beast::iequals(header_field(bhttp::field::expect), "100-continue")) {
      continue_ = {bhttp::status::continue_, 11};
      return bhttp::async_write(stream_, continue_,
                                [self = Self()](beast::error_code wec, std::size_t) {
                                  if (wec || self->closed_) return self->Close();
                                  self->ReadBody();
                                });
    }
    ReadBody();
  }

  beast::string_view header_field(bhttp::field f) const {
    return file_parser_ ? file_parser_->get()[f] : parser_->get()[f];
  }

  void ReadBody() {
    if (file_parser_) {
      bhttp::async_read(stream_, buffer_, *file_parser_,
                        beast::bind_front_handler(&Session::OnRead, Self()));
    } else {
      bhttp::async_read(stream_, buffer_, *parser_,
                        beast::bind_front_handler(&Session::OnRead, Self()));
    }
  }

  void OnRead(beast::error_code ec, std::size_t /*bytes*/) {
    if (closed_) return;
    if (ec) DiscardBodyFile();
    if (ec == bhttp::error::body_limit) {
      return Reply(
          Response::Error(413, "request body exceeds " + std::to_string(limit_) + " bytes"), false);
    }
    if (IsParseError(ec)) {
      return Reply(Response::Error(400, "malformed HTTP request: " + ec.message()), false);
    }
    if constexpr (kTls) {
      // The client sent close_notify between requests: answer it with ours.
      if (ec == bhttp::error::end_of_stream) {
        SetDrainDeadline();
        return ShutdownTls([](Session& s) { s.Close(); });
      }
    }
    // end_of_stream: the client closed; timeout: idle too long (the stream closed the socket).
    if (ec) return Close();

    bool keep_alive = false;
    bool head = false;
    std::optional<Response> r;
    Request req;
    try {
      if (file_parser_) {
        auto& msg = file_parser_->get();
        keep_alive = msg.keep_alive();
        head = msg.method() == bhttp::verb::head;
        msg.body().close();
        req = ToRequest(msg);
        req.body_file = body_file_;
      } else {
        auto& msg = parser_->get();
        keep_alive = msg.keep_alive();
        head = msg.method() == bhttp::verb::head;
        req = ToRequest(msg);
        req.body = std::move(msg.body());
      }
    } catch (const BadRequest& e) {
      DiscardBodyFile();
      return Reply(Response::Error(400, e.what()), keep_alive);  // the body was read: sane
    }
    if (const WebSocketRouteEntry* ws = server_->FindWebSocket(req.path)) {
      return Upgrade(std::move(req), *ws, keep_alive, head);
    }
    r = server_->Handle(req);
    DiscardBodyFile();       // gone already when the handler renamed it
    if (!r) return Close();  // stopped while reading
    Reply(std::move(*r), keep_alive, head);
  }

  // A request to a WebSocket path: refused as plain HTTP, or handed over to a WebSocketSession
  // (this session ends then). Routes with body_dir never match here, so the parser is parser_.
  void Upgrade(Request req, const WebSocketRouteEntry& route, bool keep_alive, bool head) {
    const bool upgrade = boost::beast::websocket::is_upgrade(parser_->get());
    auto decision = server_->DecideWebSocket(req, route, upgrade);
    if (!decision) return Close();  // stopped
    if (auto* refusal = std::get_if<Response>(&*decision)) {
      return Reply(std::move(*refusal), keep_alive, head);
    }
    closed_ = true;  // the stream is the WebSocketSession's from here on
    timer_.cancel();
    lowest().expires_never();
    auto handlers = std::move(std::get<WebSocketHandlers>(*decision));
    if constexpr (kTls) {
      // The TLS state goes along; stream_ is empty from here on (executor_ stays valid).
      server_->StartWebSocket(std::move(stream_), parser_->release(), std::move(req), route,
                              std::move(handlers));
    } else {
      server_->StartWebSocket(internal::PlainStream(stream_.release_socket()), parser_->release(),
                              std::move(req), route, std::move(handlers));
    }
  }

  // `head`: answer to a HEAD request, which carries the Content-Length of the body but not the
  // body itself.
  void Reply(Response r, bool keep_alive, bool head = false) {
    if (r.status < 100 || r.status > 999) {
      spdlog::error("http: handler answered invalid status {}", r.status);
      r = Response::Error(500, "internal error");
    }
    if (r.file) {
      if (OpenFile(*r.file)) return ReplyFile(std::move(r), keep_alive, head);
      r = Response::Error(500, "internal error");
    }
    res_ = {};
    res_.version(11);
    res_.result(static_cast<unsigned>(r.status));
    res_.set(bhttp::field::server, "erz");
    res_.set(bhttp::field::content_type, r.content_type);
    for (const auto& [k, v] : r.headers) res_.set(k, v);
    res_.body() = std::move(r.body);
    res_.keep_alive(keep_alive);
    res_.prepare_payload();
    if (head) res_.body().clear();
    lowest().expires_after(server_->options.read_timeout);
    bhttp::async_write(stream_, res_,
                       beast::bind_front_handler(&Session::OnWrite, Self(), keep_alive));
  }

  // Opens the file of a file response and checks the range lies inside it.
  bool OpenFile(const Response::FileRange& f) {
    CloseFile();
    file_fd_ = ::open(f.path.c_str(), O_RDONLY | O_CLOEXEC);
    if (file_fd_ < 0) {
      spdlog::error("http: cannot open {}: {}", f.path.string(), std::strerror(errno));
      return false;
    }
    struct stat st {};
    if (::fstat(file_fd_, &st) != 0 || !S_ISREG(st.st_mode) || f.offset + f.length < f.offset ||
        f.offset + f.length > static_cast<std::uint64_t>(st.st_size)) {
      spdlog::error("http: {} does not hold bytes {}+{}", f.path.string(), f.offset, f.length);
      CloseFile();
      return false;
    }
    file_offset_ = f.offset;
    file_left_ = f.length;
    return true;
  }

  void CloseFile() {
    if (file_fd_ >= 0) ::close(file_fd_);
    file_fd_ = -1;
  }

  void DiscardBodyFile() {
    if (file_parser_) file_parser_->get().body().close();
    if (body_file_.empty()) return;
    std::error_code ec;
    std::filesystem::remove(body_file_, ec);
    body_file_.clear();
  }

  void ReplyFile(Response r, bool keep_alive, bool head) {
    file_head_ = {};
    file_head_.version(11);
    file_head_.result(static_cast<unsigned>(r.status));
    file_head_.set(bhttp::field::server, "erz");
    file_head_.set(bhttp::field::content_type, r.content_type);
    for (const auto& [k, v] : r.headers) file_head_.set(k, v);
    file_head_.content_length(file_left_);
    file_head_.keep_alive(keep_alive);
    if (head) file_left_ = 0;
    lowest().expires_after(server_->options.read_timeout);
    bhttp::async_write(stream_, file_head_,
                       [self = Self(), keep_alive](beast::error_code ec, std::size_t) {
                         if (self->closed_) return;
                         if (ec) return self->Close();
                         if constexpr (kTls) {
                           self->SendFileChunk(keep_alive);
                         } else {
                           self->SendFileBytes(keep_alive);
                         }
                       });
  }

  // Pushes the file with sendfile(2) until the socket's buffer is full, then waits (bounded by
  // the read timeout) until it drains.
  void SendFileBytes(bool keep_alive) {
    if (closed_) return;
    tcp::socket& socket = lowest().socket();
    beast::error_code ec;
    socket.native_non_blocking(true, ec);
    if (ec) return Close();
    while (file_left_ > 0) {
      off_t offset = static_cast<off_t>(file_offset_);
      const std::size_t want =
          static_cast<std::size_t>(std::min<std::uint64_t>(file_left_, 1u << 30));
      const ssize_t n = ::sendfile(socket.native_handle(), file_fd_, &offset, want);
      if (n > 0) {
        file_offset_ += static_cast<std::uint64_t>(n);
        file_left_ -= static_cast<std::uint64_t>(n);
        continue;
      }
      if (n < 0 && errno == EINTR) continue;
      if (n < 0 && (errno == EAGAIN || errno == EWOULDBLOCK)) {
        timer_.expires_after(server_->options.read_timeout);
        timer_.async_wait([self = Self()](beast::error_code tec) {
          if (!tec) self->Close();  // the client stopped reading
        });
        socket.async_wait(tcp::socket::wait_write,
                          [self = Self(), keep_alive](beast::error_code wec) {
                            self->timer_.cancel();
                            if (wec || self->closed_) return self->Close();
                            self->SendFileBytes(keep_alive);
                          });
        return;
      }
      // n == 0: the file shrank under us; otherwise a socket error (the client went away).
      if (n == 0) spdlog::error("http: file ended early while sending it");
      return Close();
    }
    CloseFile();
    OnWrite(keep_alive, {}, 0);
  }

  // Over TLS: reads the next piece of the file and writes it through the TLS stream, each write
  // bounded by the read timeout, until the range is sent.
  void SendFileChunk(bool keep_alive) {
    if (closed_) return;
    if (file_left_ == 0) {
      CloseFile();
      return OnWrite(keep_alive, {}, 0);
    }
    if (chunk_.empty()) chunk_.resize(kTlsFileChunkBytes);
    const std::size_t want = static_cast<std::size_t>(
        std::min<std::uint64_t>(file_left_, static_cast<std::uint64_t>(chunk_.size())));
    ssize_t n;
    do {
      n = ::pread(file_fd_, chunk_.data(), want, static_cast<off_t>(file_offset_));
    } while (n < 0 && errno == EINTR);
    if (n <= 0) {
      spdlog::error("http: file ended early or failed while sending it: {}",
                    n == 0 ? "end of file" : std::strerror(errno));
      return Close();
    }
    file_offset_ += static_cast<std::uint64_t>(n);
    file_left_ -= static_cast<std::uint64_t>(n);
    lowest().expires_after(server_->options.read_timeout);
    net::async_write(stream_, net::buffer(chunk_.data(), static_cast<std::size_t>(n)),
                     [self = Self(), keep_alive](beast::error_code ec, std::size_t) {
                       if (self->closed_) return;
                       if (ec) return self->Close();
                       self->SendFileChunk(keep_alive);
                     });
  }

  void OnWrite(bool keep_alive, beast::error_code ec, std::size_t /*bytes*/) {
    if (closed_) return;
    if (ec) return Close();
    if (keep_alive) return DoRead();
    // Half-close, then read and discard until the client closes too (see kMaxDrain); over TLS
    // close_notify goes first.
    SetDrainDeadline();
    if constexpr (kTls) {
      ShutdownTls([](Session& s) { s.HalfCloseAndDrain(); });
    } else {
      HalfCloseAndDrain();
    }
  }

  // Sends close_notify and waits for the client's (OpenSSL's shutdown), then runs `next`; the
  // wait ends at drain_deadline_ or on any error (a client that closes the TCP connection
  // without close_notify, or keeps sending data).
  template <typename Next>
  void ShutdownTls(Next next) {
    lowest().expires_at(drain_deadline_);
    stream_.async_shutdown([self = Self(), next](beast::error_code) {
      if (self->closed_) return;
      next(*self);
    });
  }

  // The end of the server's closing of the connection (see kMaxDrain).
  void SetDrainDeadline() {
    drain_deadline_ = std::chrono::steady_clock::now() +
                      std::min<std::chrono::milliseconds>(kMaxDrain, server_->options.read_timeout);
  }

  void HalfCloseAndDrain() {
    beast::error_code ec;
    lowest().socket().shutdown(tcp::socket::shutdown_send, ec);
    DoDrain();
  }

  // Reads the TCP stream below any TLS: what the client still sends is discarded undecrypted.
  void DoDrain() {
    lowest().expires_at(drain_deadline_);
    lowest().async_read_some(net::buffer(scratch_),
                             [self = Self()](beast::error_code ec, std::size_t) {
                               if (ec || self->closed_) return self->Close();
                               self->DoDrain();
                             });
  }

  const net::any_io_executor executor_;  // the strand of the socket
  Stream stream_;
  net::steady_timer timer_;  // bounds the waits of a file response
  beast::flat_buffer buffer_;
  std::optional<bhttp::request_parser<bhttp::string_body>> parser_;
  std::optional<bhttp::request_parser<bhttp::file_body>> file_parser_;  // body_dir routes
  std::filesystem::path body_file_;  // the streamed body of the current request
  const RouteEntry* route_ = nullptr;
  std::uint64_t limit_ = 0;  // body limit of the current request
  bhttp::response<bhttp::string_body> res_;
  bhttp::response<bhttp::empty_body> file_head_;  // header of a file response
  int file_fd_ = -1;
  std::uint64_t file_offset_ = 0;
  std::uint64_t file_left_ = 0;
  std::vector<char> chunk_;                      // over TLS: the piece of the file being written
  bhttp::response<bhttp::empty_body> continue_;  // the interim 100 Continue
  std::array<char, 4096> scratch_{};
  std::chrono::steady_clock::time_point drain_deadline_;  // see SetDrainDeadline
  std::shared_ptr<Impl> server_;
  bool closed_ = false;
};

template <typename Stream>
bool Server::Impl::StartSession(tcp::socket socket) {
  auto session = std::make_shared<Session<Stream>>(std::move(socket), shared_from_this());
  {
    std::lock_guard lock(mu);
    if (stopped) return false;  // `session` closes its socket as it goes (mu not held)
    sessions.emplace(session.get(), session);
  }
  accepted.fetch_add(1);
  session->Run();
  return true;
}

void Server::Impl::OnAccept(beast::error_code ec, tcp::socket socket) {
  if (ec) {
    if (ec == net::error::operation_aborted || !acceptor.is_open()) return;
    spdlog::warn("http: accept on port {} failed: {}", port.load(), ec.message());
  } else {
    const bool started_now = tls_context ? StartSession<internal::TlsStream>(std::move(socket))
                                         : StartSession<internal::PlainStream>(std::move(socket));
    if (!started_now) return;
  }
  {
    std::lock_guard lock(mu);
    if (stopped) return;
  }
  DoAccept();
}

void Server::Impl::Stop() {
  std::vector<std::shared_ptr<Connection>> live;
  std::vector<std::shared_ptr<internal::WebSocketSession>> live_websockets;
  {
    std::lock_guard lock(mu);
    if (stopped) return;
    stopped = true;
    for (auto& [ptr, weak] : sessions) {
      if (auto s = weak.lock()) live.push_back(std::move(s));
    }
    for (auto& [ptr, weak] : websockets) {
      if (auto s = weak.lock()) live_websockets.push_back(std::move(s));
    }
  }
  const bool on_loop_thread = io.get_executor().running_in_this_thread();
  if (io.stopped()) {
    // No loop thread runs, so nothing else touches the sockets.
    beast::error_code ec;
    acceptor.close(ec);
    for (auto& s : live) s->Close();
    for (auto& s : live_websockets) s->Abort();
  } else {
    struct Pending {
      std::mutex mu;
      std::condition_variable cv;
      std::size_t left;
    };
    auto pending = std::make_shared<Pending>();
    pending->left = live.size() + live_websockets.size() + 1;
    auto finish_one = [pending] {
      std::lock_guard lock(pending->mu);
      if (--pending->left == 0) pending->cv.notify_all();
    };
    net::post(acceptor.get_executor(), [self = shared_from_this(), finish_one] {
      beast::error_code ec;
      self->acceptor.close(ec);
      finish_one();
    });
    for (auto& s : live) {
      net::post(s->executor(), [s, finish_one] {
        s->Close();
        finish_one();
      });
    }
    for (auto& s : live_websockets) {
      net::post(s->executor(), [s, finish_one] {
        s->Abort();  // runs on_close, which Stop() waits for like any handler
        finish_one();
      });
    }
    if (!on_loop_thread) {
      // Bounded in case the loop is being stopped concurrently and the posts never run.
      std::unique_lock lock(pending->mu);
      pending->cv.wait_for(lock, std::chrono::seconds(5), [&] { return pending->left == 0; });
    }
  }
  // Drop our references without holding mu (the sessions' destructors take it).
  live.clear();
  live_websockets.clear();
  if (!on_loop_thread) {
    std::unique_lock lock(mu);
    idle_cv.wait(lock, [&] { return in_flight == 0; });
  }
}

Server::Server(EventLoop& loop, ServerOptions options)
    : impl_(std::make_shared<Impl>(*static_cast<net::io_context*>(loop.native()),
                                   std::move(options))) {}

Server::~Server() { Stop(); }

void Server::Route(const std::string& method, const std::string& path, Handler handler,
                   RouteOptions options) {
  std::lock_guard lock(impl_->mu);
  if (impl_->started) {
    throw std::logic_error("Server::Route(" + method + " " + path + ") called after Start()");
  }
  if (!handler)
    throw std::invalid_argument("Server::Route(" + method + " " + path + "): empty handler");
  if (impl_->websocket_routes.count(path) != 0) {
    throw std::logic_error("Server::Route(" + method + " " + path +
                           "): the path has a WebSocket route");
  }
  impl_->routes[path][method] = RouteEntry{std::move(handler), std::move(options)};
}

void Server::RoutePrefix(const std::string& method, const std::string& prefix, Handler handler,
                         RouteOptions options) {
  std::lock_guard lock(impl_->mu);
  if (impl_->started) {
    throw std::logic_error("Server::RoutePrefix(" + method + " " + prefix +
                           ") called after Start()");
  }
  if (!handler || prefix.empty()) {
    throw std::invalid_argument("Server::RoutePrefix(" + method + " " + prefix +
                                "): empty handler or prefix");
  }
  impl_->prefixes[prefix][method] = RouteEntry{std::move(handler), std::move(options)};
}

void Server::WebSocketRoute(const std::string& path, WebSocketAccept accept,
                            WebSocketOptions options) {
  std::lock_guard lock(impl_->mu);
  const std::string what = "Server::WebSocketRoute(" + path + ")";
  if (impl_->started) throw std::logic_error(what + " called after Start()");
  if (impl_->routes.count(path) != 0 || impl_->websocket_routes.count(path) != 0) {
    throw std::logic_error(what + ": the path has a route already");
  }
  if (!accept) throw std::invalid_argument(what + ": empty accept function");
  if (options.max_message_bytes == 0 || options.max_queued_bytes == 0 ||
      options.idle_timeout <= std::chrono::milliseconds::zero()) {
    throw std::invalid_argument(what +
                                ": max_message_bytes, max_queued_bytes and idle_timeout must be "
                                "positive");
  }
  impl_->websocket_routes[path] = WebSocketRouteEntry{std::move(accept), options};
}

void Server::Start() {
  {
    std::lock_guard lock(impl_->mu);
    if (impl_->started || impl_->stopped) {
      throw std::logic_error("Server::Start() called twice or after Stop()");
    }
    impl_->started = true;
  }
  const std::string where = impl_->options.address + ":" + std::to_string(impl_->options.port);
  beast::error_code ec;
  const net::ip::address address = net::ip::make_address(impl_->options.address, ec);
  if (ec) throw std::runtime_error("HTTP server: invalid address '" + impl_->options.address + "'");
  const tcp::endpoint endpoint(address, impl_->options.port);
  auto fail = [&](const char* step) {
    beast::error_code ignored;
    impl_->acceptor.close(ignored);
    throw std::runtime_error(std::string("HTTP server: cannot ") + step + " " + where + ": " +
                             ec.message());
  };
  impl_->acceptor.open(endpoint.protocol(), ec);
  if (ec) fail("open a socket for");
  impl_->acceptor.set_option(net::socket_base::reuse_address(true), ec);
  if (ec) fail("set SO_REUSEADDR on");
  impl_->acceptor.bind(endpoint, ec);
  if (ec) fail("bind to");
  impl_->acceptor.listen(net::socket_base::max_listen_connections, ec);
  if (ec) fail("listen on");
  impl_->port = impl_->acceptor.local_endpoint().port();
  // The first accept is started on the acceptor's strand like every later one.
  net::post(impl_->acceptor.get_executor(), [impl = impl_] { impl->DoAccept(); });
}

void Server::Stop() { impl_->Stop(); }

uint16_t Server::port() const { return impl_->port.load(); }

uint64_t Server::connections_accepted() const { return impl_->accepted.load(); }

}  // namespace erz::http
