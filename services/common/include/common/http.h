// HTTP/1.1 server and client on Boost.Beast, with JSON bodies.
//
// The server: routes by exact method + path or by path prefix, keep-alive, a body size limit
// (per server, raised per route), bodies streamed to a file for large uploads, file responses
// streamed from disk with sendfile(2) (with byte ranges, ServeFile), read/idle timeouts, and an
// optional `before` hook (authentication) run ahead of every handler. Handlers run on the
// server's event loop threads; they must be thread-safe if the loop has more than one thread.
// A handler that throws BadRequest answers 400 with its message; any other exception answers 500.
// Unknown paths answer 404, a known path with another method 405.
//
// The client: one keep-alive connection, reconnects once on a stale connection, timeouts on
// connect and on each request. Not thread-safe: one client per thread.
//
// WebSocket (RFC 6455, on Beast): Server::WebSocketRoute takes upgrade requests on one path. The
// `before` hook and then the route's WebSocketAccept decide on each one (authentication reads the
// headers or ?token=): a Response refuses it as plain HTTP, WebSocketHandlers accept it. Each
// accepted connection is a WebSocketConnection that any thread may send on or close; its
// outgoing messages wait in a bounded queue (a client that does not read is closed with 1008
// rather than make the server hold unbounded memory), and SendLatest keeps only the newest
// unsent message of a slot (camera frames: a slow client gets fewer, never older ones). Handlers
// run on the loop, one at a time per connection; on_close runs exactly once per opened
// connection, also for those Stop() ends. A plain request to a WebSocket path answers 426.
// WebSocketClient is a small blocking client for tests and tools, one per thread.
//
// TLS (OpenSSL through Boost.Asio's ssl::stream), only when configured. A server with
// ServerOptions::tls speaks HTTPS and WSS only: every connection starts with a TLS handshake
// (bounded by read_timeout), and a plain HTTP request to it fails the handshake and is never
// served. Everything above works the same over TLS; file responses are then read from disk in
// 64 KiB chunks and encrypted (sendfile(2) cannot encrypt), still never held whole in memory. A
// connection the server ends after an answer (Connection: close, 413, 400) gets a TLS
// close_notify first; Stop() and timeouts drop connections without one. TLS 1.2 is the oldest
// version either side speaks. The clients take "https://" (Client) or WebSocketClientOptions::tls
// and always verify the server: its certificate must chain to ClientOptions::ca_file (or to the
// system's trust store) and name the host they connected to (a DNS name, also sent as SNI, or an
// IP address); there is no way to turn that off. A TLS failure throws TlsError.
#pragma once

#include <chrono>
#include <cstdint>
#include <filesystem>
#include <functional>
#include <initializer_list>
#include <map>
#include <memory>
#include <nlohmann/json.hpp>
#include <optional>
#include <stdexcept>
#include <string>
#include <string_view>
#include <variant>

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
  // Set for a route with RouteOptions::body_dir: the body was streamed into this file (and
  // `body` is empty; both are empty for a request without a body). The server deletes the file
  // after the handler returns, unless the handler renamed it away (the way to keep it).
  std::filesystem::path body_file;

  // Header value or "" when absent; `name` is matched case-insensitively.
  std::string Header(const std::string& name) const;
  // Parses the body as JSON; throws BadRequest("invalid JSON body: ...") when it is not.
  Json JsonBody() const;
};

struct Response {
  // A body sent from disk: `length` bytes of `path` from `offset`, with sendfile(2) (over TLS in
  // 64 KiB pieces), so a large file is never held in memory. The file is opened when the reply
  // is sent; a file that cannot be opened or is shorter than offset + length by then answers 500
  // (before any header went out) or closes the connection (after).
  struct FileRange {
    std::filesystem::path path;
    std::uint64_t offset = 0;
    std::uint64_t length = 0;
  };

  int status = 200;
  std::string content_type = "application/json";
  std::string body;
  std::map<std::string, std::string> headers;
  std::optional<FileRange> file;  // when set, the body comes from here and `body` is ignored

  static Response MakeJson(const Json& j, int status = 200);
  // {"detail": message}, the FastAPI error shape the Earth Rovers SDK uses.
  static Response Error(int status, const std::string& message);
  static Response Bytes(std::string body, std::string content_type, int status = 200);
  static Response File(std::filesystem::path path, std::uint64_t offset, std::uint64_t length,
                       std::string content_type, int status = 200);
};

using Handler = std::function<Response(const Request&)>;

// ---- Byte ranges and conditional GET (RFC 9110 13, 14) ----

// What a Range header asks of a representation of `size` bytes.
struct RangeRequest {
  enum Kind {
    kFull,           // no Range, or one the server ignores (another unit, bad syntax, several
                     // ranges): answer 200 with everything
    kPartial,        // one satisfiable range: answer 206 with [offset, offset + length)
    kUnsatisfiable,  // one range starting at or beyond the end: answer 416
  };
  Kind kind = kFull;
  std::uint64_t offset = 0;
  std::uint64_t length = 0;
};
// Parses "bytes=a-b", "bytes=a-" and "bytes=-n" (a suffix of n bytes; -0 is unsatisfiable).
// A last position beyond the end is clamped to it. Several ranges ("bytes=0-1,5-6") are answered
// in full (kFull): a server may ignore Range, and multipart/byteranges buys our clients nothing.
RangeRequest ParseRange(std::string_view header, std::uint64_t size);

// True when an If-None-Match value ("*", or a list of entity tags, weak or strong) matches the
// strong entity tag `etag` (quoted, e.g. "\"abc\""), by the weak comparison RFC 9110 13.1.2
// prescribes for If-None-Match.
bool EtagListMatches(std::string_view if_none_match, std::string_view etag);

// The answer to GET or HEAD of a file on disk whose strong entity tag is `etag` (quoted):
//   If-None-Match matching -> 304 (ETag, no body);
//   Range (see ParseRange) -> 206 with Content-Range, or 416 with "Content-Range: bytes */SIZE";
//   If-Range with another entity tag (or an HTTP date: we do not send Last-Modified) -> the
//   Range is ignored, 200;
//   otherwise 200 with the whole file.
// Every answer carries ETag and "Accept-Ranges: bytes". Throws std::runtime_error naming the
// path when it is not a readable regular file.
Response ServeFile(const Request& req, const std::filesystem::path& path, const std::string& etag,
                   const std::string& content_type = "application/octet-stream");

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

// ---- WebSocket server (Server::WebSocketRoute) ----

namespace internal {
class WebSocketSession;
}  // namespace internal

// One accepted WebSocket connection. Thread-safe: any thread may send or close, also after the
// connection ended (the calls then do nothing and return false). Messages go out in the order
// they were queued, one write at a time. Holding a WebSocketConnection does not keep the
// connection open or its socket alive.
class WebSocketConnection {
 public:
  // Made by the server.
  WebSocketConnection(std::uint64_t id, Request request,
                      std::weak_ptr<internal::WebSocketSession> session);

  // Queue a text (valid UTF-8: the client fails the connection otherwise) or binary message.
  // Return false when the connection is closed or closing. When the queue would hold more than
  // WebSocketOptions::max_queued_bytes (counting the message being written), the queued
  // messages are dropped, the connection is closed with 1008 "client too slow", and false is
  // returned, also for this message.
  bool SendText(std::string message);
  bool SendBinary(std::string message);
  // Queues a binary message in the replace-latest slot `slot`: when a message of that slot is
  // queued and not yet being written, this one takes its place (and its place in the order);
  // otherwise it is queued like SendBinary. So a slot never holds more than one unsent message,
  // and a slow client gets fewer messages of it, never older ones. Returns as SendBinary.
  bool SendLatest(const std::string& slot, std::string message);
  // Starts the closing handshake with `code` (1000 normal; 4000-4999 for the application) and
  // `reason` (at most 123 bytes, cut otherwise) once the queued messages are written; the
  // sends after it return false. A client that does not answer within
  // WebSocketOptions::idle_timeout is dropped. Does nothing when already closing or closed.
  // Throws std::invalid_argument for a code an endpoint may not send (below 1000, 1004-1006,
  // 1015-2999, 5000 and up; RFC 6455 7.4).
  void Close(std::uint16_t code = 1000, std::string reason = "");
  // True from on_open until Close(), a failed send or the end of the connection.
  bool open() const;
  const Request& request() const { return request_; }  // the upgrade request (no body)
  std::uint64_t id() const { return id_; }             // unique per server, from 1

 private:
  bool Send(std::string message, bool binary, const std::string* slot);

  const std::uint64_t id_;
  const Request request_;
  const std::weak_ptr<internal::WebSocketSession> session_;
};

// What runs for an accepted connection. Each handler is optional, runs on the server's loop
// (one at a time per connection, in this order: on_open, on_message..., on_close; on_close on
// the thread calling Stop() when no loop thread runs) and is counted by Server::Stop() like an
// HTTP handler. A handler that throws is logged and the connection closed with 1011.
struct WebSocketHandlers {
  // After the 101 answer went out; messages may be sent from here on.
  std::function<void(const std::shared_ptr<WebSocketConnection>&)> on_open;
  // One complete incoming message; `message` is valid until the handler returns.
  std::function<void(const std::shared_ptr<WebSocketConnection>&, std::string_view message,
                     bool binary)>
      on_message;
  // Exactly once for every connection whose on_open ran, when it ends for any reason: the
  // client closed or went away, Close(), a failed send, a timeout, an oversized message,
  // Server::Stop(). The connection is closed by then (sends return false). Not called when the
  // handshake itself failed.
  std::function<void(const std::shared_ptr<WebSocketConnection>&)> on_close;
};

struct WebSocketOptions {
  // An incoming message larger than this closes the connection with 1009 (it is not delivered).
  std::size_t max_message_bytes = 64 * 1024;
  // Outgoing bytes waiting to be written (see WebSocketConnection::SendText).
  std::size_t max_queued_bytes = 4 << 20;
  // With nothing received for half of this the server pings; with nothing received for all of
  // it the connection is dropped. Also bounds the opening and the closing handshake.
  std::chrono::milliseconds idle_timeout{30'000};
};

// Decides on an upgrade request, after ServerOptions::before let it through (authentication:
// read the headers or ?token=): a Response refuses it (e.g. 401, 403; sent as plain HTTP), the
// handlers accept it. Runs on the loop; an exception answers 400 (BadRequest) or 500.
using WebSocketAccept = std::function<std::variant<Response, WebSocketHandlers>(const Request&)>;

struct ServerOptions {
  // The files of a TLS server, both PEM: the server's certificate first, then the intermediate
  // certificates up to (not including) the root; and its private key (unencrypted).
  struct Tls {
    std::filesystem::path cert_file;
    std::filesystem::path key_file;
  };

  std::string address = "127.0.0.1";
  uint16_t port = 0;  // 0 picks a free port; see Server::port()
  std::size_t max_body_bytes = 1 << 20;
  // Per request, including idle keep-alive, and for the TLS handshake of a new connection.
  std::chrono::milliseconds read_timeout{30'000};
  // Set: HTTPS and WSS only (see the file comment). Unset: plain HTTP and WS.
  std::optional<Tls> tls;
  // Runs before routing; returning a response answers with it (e.g. 401) and skips the handler.
  std::function<std::optional<Response>(const Request&)> before;
  // Runs after each answered request that reached routing (so not for a malformed request, a
  // refused body or a WebSocket path), on the loop thread, with its route pattern: the route's
  // path, a prefix route's "PREFIX*", or "unmatched"; the status; and the time from the whole
  // request to its answer. For metrics: keep it cheap and thread-safe.
  std::function<void(const Request&, std::string_view route, int status,
                     std::chrono::nanoseconds elapsed)>
      observe;
};

// Per-route settings (Server::Route / RoutePrefix).
struct RouteOptions {
  // The body limit of this route; 0 keeps ServerOptions::max_body_bytes. Raise it together with
  // body_dir, so that a big body never sits in memory.
  std::uint64_t max_body_bytes = 0;
  // Non-empty: the body is streamed into a fresh file in this directory (created when missing)
  // and handed over as Request::body_file.
  std::filesystem::path body_dir;
  // Runs once the header is in, before the body is read (the Request has no body): a response
  // returned here is sent at once and the connection closed, so a refused upload (401, 400) is
  // not received first. The server's `before` hook still runs after the body.
  std::function<std::optional<Response>(const Request&)> on_header;
};

class Server {
 public:
  // The server runs on `loop`, which must outlive it. With options.tls, loads the certificate
  // chain and the key; throws std::invalid_argument naming the file when one cannot be read or
  // parsed, or when the key does not belong to the certificate.
  Server(EventLoop& loop, ServerOptions options);
  ~Server();  // stops accepting and closes open connections
  Server(const Server&) = delete;
  Server& operator=(const Server&) = delete;

  // Register before Start(). `path` is matched exactly. For a HEAD route the handler answers
  // as for GET: the server sends the Content-Length and drops the body.
  void Route(const std::string& method, const std::string& path, Handler handler,
             RouteOptions options = {});
  // Matches every path that starts with `prefix` and has no exact route; the longest matching
  // prefix wins (and decides between 405 and the handler). The handler reads Request::path.
  void RoutePrefix(const std::string& method, const std::string& prefix, Handler handler,
                   RouteOptions options = {});
  // Takes WebSocket upgrades (GET with "Upgrade: websocket") on exactly `path`, ahead of any
  // prefix route. Another request to it answers 426 Upgrade Required (other methods 405), both
  // after the `before` hook. Throws std::logic_error after Start() or when `path` already has a
  // route or WebSocket route, std::invalid_argument for an empty `accept` or options that are
  // zero.
  void WebSocketRoute(const std::string& path, WebSocketAccept accept,
                      WebSocketOptions options = {});
  // Binds and starts accepting. Throws std::runtime_error naming the address on bind failure.
  void Start();
  // Stops accepting, closes open connections and waits for handlers already running to return
  // (unless called from a loop thread). WebSocket connections are dropped without a closing
  // handshake (the client sees 1006) and their on_close runs before Stop() returns (when not
  // called from a loop thread). Idempotent; the destructor calls it.
  void Stop();
  uint16_t port() const;  // the bound port, valid after Start()
  // Connections accepted since Start(), for tests and metrics (keep-alive reuse shows as 1).
  uint64_t connections_accepted() const;

 private:
  struct Impl;
  std::shared_ptr<Impl> impl_;
};

// What a Client call throws, so that a caller can tell a rover or service that is away from one
// that answered badly. All are std::runtime_error (older catch sites keep working), each message
// names the host, port and target:
//   TransportError   could not resolve, connect, write or read (the peer is away or hung up), or
//                    the answer was too large or malformed HTTP;
//   TimeoutError     a TransportError: the connect or the request ran past its timeout;
//   TlsError         a TransportError: the TLS handshake failed (the server's certificate is not
//                    trusted or does not name the host, the peer does not speak TLS, no common
//                    protocol version) or the TLS layer failed later; the message says "TLS" and
//                    OpenSSL's reason, with the certificate verification result when there is
//                    one ("certificate verify failed (self-signed certificate)");
//   StatusError      the peer answered with an unexpected status (ClientResponse::Expect), with
//                    the status and the start of the body;
//   BadBodyError     the answer's body is not what was expected (ClientResponse::JsonBody: not
//                    JSON).
class ClientError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};
class TransportError : public ClientError {
 public:
  using ClientError::ClientError;
};
class TimeoutError : public TransportError {
 public:
  using TransportError::TransportError;
};
class TlsError : public TransportError {
 public:
  using TransportError::TransportError;
};
class StatusError : public ClientError {
 public:
  StatusError(const std::string& what, int status, std::string body)
      : ClientError(what), status_(status), body_(std::move(body)) {}
  int status() const { return status_; }
  const std::string& body() const { return body_; }

 private:
  int status_;
  std::string body_;
};
class BadBodyError : public ClientError {
 public:
  using ClientError::ClientError;
};

struct ClientOptions {
  std::chrono::milliseconds connect_timeout{3'000};
  std::chrono::milliseconds request_timeout{10'000};
  std::size_t max_body_bytes = 32 << 20;
  std::map<std::string, std::string> default_headers;  // e.g. {"Authorization", "Bearer ..."}
  // For https:// only: the PEM certificates (CA or self-signed server certificates) the server's
  // certificate must chain to, instead of the system's default trust store (when empty).
  std::filesystem::path ca_file;
};

struct ClientResponse {
  int status = 0;
  std::map<std::string, std::string> headers;  // keys lower-cased
  std::string body;
  Json JsonBody() const;  // throws BadBodyError when the body is not JSON
  // Throws StatusError("<what> answered <status>: <start of body>") unless status is one of
  // `ok` (default: 200 only); returns *this.
  const ClientResponse& Expect(const std::string& what, std::initializer_list<int> ok = {200}) const;
};

class Client {
 public:
  // `base_url` like "http://127.0.0.1:8000" or "https://fleet.example:8443" (port default 80 or
  // 443), optionally with a path that prefixes every target. Throws std::invalid_argument for
  // another scheme or a bad host or port, and for an https:// URL whose options.ca_file cannot be
  // loaded (naming the file). Connects on the first call.
  explicit Client(const std::string& base_url, ClientOptions options = {});
  ~Client();
  Client(Client&&) noexcept;
  Client& operator=(Client&&) noexcept;

  // Throw TransportError on connection failure, TimeoutError on a timeout, TlsError when the
  // TLS handshake fails (message names host, port, target); any status is returned
  // (ClientResponse::Expect checks it).
  ClientResponse Get(const std::string& target,
                     const std::map<std::string, std::string>& headers = {});
  ClientResponse Post(const std::string& target, const Json& body,
                      const std::map<std::string, std::string>& headers = {});
  ClientResponse Send(const std::string& method, const std::string& target, std::string body,
                      const std::string& content_type,
                      const std::map<std::string, std::string>& headers = {});
  // Like Send, with the body streamed from `file` (never held in memory). Throws
  // std::runtime_error naming the file when it cannot be read, and as Send.
  ClientResponse SendFile(const std::string& method, const std::string& target,
                          const std::filesystem::path& file, const std::string& content_type,
                          const std::map<std::string, std::string>& headers = {});

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

// ---- WebSocket client ----

struct WebSocketClientOptions {
  // TCP connect, the TLS handshake and the upgrade handshake together.
  std::chrono::milliseconds connect_timeout{3'000};
  std::chrono::milliseconds write_timeout{10'000};  // each send, and the closing handshake
  std::size_t max_message_bytes = 32 << 20;         // a larger incoming message fails Read
  bool tls = false;  // wss://: TLS with the server's certificate verified (see the file comment)
  // With tls: as ClientOptions::ca_file (empty: the system's default trust store).
  std::filesystem::path ca_file;
};

struct WebSocketMessage {
  std::string data;
  bool binary = false;
};

// Thrown by WebSocketClient once the connection ended: the server closed it (code() and reason()
// from its close frame) or it dropped without a close frame (code() 1006, as RFC 6455 7.1.5
// reports it).
class WebSocketClosed : public TransportError {
 public:
  WebSocketClosed(const std::string& what, int code, std::string reason)
      : TransportError(what), code_(code), reason_(std::move(reason)) {}
  int code() const { return code_; }
  const std::string& reason() const { return reason_; }

 private:
  int code_;
  std::string reason_;
};

// A blocking WebSocket client (ws://, or wss:// with WebSocketClientOptions::tls). Not
// thread-safe: one client per thread. Pings are answered while Read runs.
class WebSocketClient {
 public:
  // Throws std::invalid_argument naming options.ca_file when options.tls is set and the file
  // cannot be loaded.
  explicit WebSocketClient(WebSocketClientOptions options = {});
  ~WebSocketClient();  // drops an open connection without a closing handshake
  WebSocketClient(WebSocketClient&&) noexcept;
  WebSocketClient& operator=(WebSocketClient&&) noexcept;

  // Connects to host:port and upgrades at `target` (path and query), sending `headers` with the
  // upgrade request; drops a connection that was open. With options.tls, `host` is what the
  // server's certificate must name. Throws TimeoutError (connect_timeout), TlsError (the TLS
  // handshake failed), TransportError (cannot resolve or connect, or a bad handshake answer), or
  // StatusError with the status and body of a refusal (e.g. 401).
  void Connect(const std::string& host, std::uint16_t port, const std::string& target,
               const std::map<std::string, std::string>& headers = {});
  // Send one message, within write_timeout. Throw WebSocketClosed when the connection has ended
  // or the write fails (code 1006), TimeoutError when the write takes longer (the connection is
  // dropped then), and std::logic_error when not connected.
  void SendText(const std::string& message);
  void SendBinary(const std::string& message);
  // The next message, or nullopt when none arrived within `timeout` (the read goes on: a later
  // Read returns what arrives meanwhile). Throws WebSocketClosed once the connection ended (and
  // on every call after), TransportError for a message over max_message_bytes, and
  // std::logic_error when not connected.
  std::optional<WebSocketMessage> Read(std::chrono::milliseconds timeout);
  // Sends a close frame and waits (write_timeout) for the server's answer, then drops the
  // connection (calls after it see "not connected"). Does nothing when not connected or already
  // closed; never throws.
  void Close(std::uint16_t code = 1000, const std::string& reason = "");
  // True between Connect and the end of the connection (Close, the server's close, an error).
  bool open() const;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace erz::http
