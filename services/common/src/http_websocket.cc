// The server side of http.h's WebSocket support: WebSocketConnection (the handle handlers get)
// and the WebSocketSession behind it.
//
// Threads: Send and Close may come from any thread; they touch only the queue and the state
// under the session's mutex and post the Beast work to the session's strand, where all reads,
// writes and the close run. One async_write is in flight at a time (Beast requires it); the
// read loop runs beside it, which Beast allows (one read, one write and one close at a time).
//
// Lifetime: the session is owned by its pending operations and by the server's registry (weakly,
// for Stop()); the WebSocketConnection handle holds it weakly too, so a handle kept by the
// application neither keeps a socket open nor outlives the loop with one.
#include "http_websocket.h"

#include <spdlog/spdlog.h>

#include <boost/asio/dispatch.hpp>
#include <boost/asio/post.hpp>
#include <stdexcept>
#include <utility>

namespace erz::http {

namespace beast = boost::beast;
namespace websocket = boost::beast::websocket;
namespace net = boost::asio;
using tcp = net::ip::tcp;

namespace internal {

namespace {

// RFC 6455 5.5: a control frame's payload is at most 125 bytes, two of them the code.
constexpr std::size_t kMaxCloseReasonBytes = 123;

// `reason` cut to what a close frame holds, at a UTF-8 character boundary.
std::string FitCloseReason(std::string reason) {
  if (reason.size() <= kMaxCloseReasonBytes) return reason;
  std::size_t end = kMaxCloseReasonBytes;
  while (end > 0 && (static_cast<unsigned char>(reason[end]) & 0xC0) == 0x80) --end;
  reason.resize(end);
  return reason;
}

// Codes an endpoint may send (RFC 6455 7.4.1 and the IANA registry; 3000-4999 for libraries and
// applications).
bool IsSendableCloseCode(std::uint16_t code) {
  return (code >= 1000 && code <= 1003) || (code >= 1007 && code <= 1014) ||
         (code >= 3000 && code <= 4999);
}

}  // namespace

void OutgoingQueue::Push(Message m) {
  if (!m.slot.empty()) {
    if (auto it = slots_.find(m.slot); it != slots_.end()) {
      Message& queued = *it->second;
      bytes_ = bytes_ - queued.data.size() + m.data.size();
      queued.data = std::move(m.data);
      queued.binary = m.binary;
      return;
    }
  }
  bytes_ += m.data.size();
  messages_.push_back(std::move(m));
  if (!messages_.back().slot.empty()) slots_[messages_.back().slot] = &messages_.back();
}

OutgoingQueue::Message OutgoingQueue::Pop() {
  Message m = std::move(messages_.front());
  messages_.pop_front();
  bytes_ -= m.data.size();
  if (!m.slot.empty()) slots_.erase(m.slot);
  return m;
}

void OutgoingQueue::Clear() {
  messages_.clear();
  slots_.clear();
  bytes_ = 0;
}

WebSocketSession::WebSocketSession(PlainStream stream, std::shared_ptr<WebSocketHost> host,
                                   WebSocketHandlers handlers, WebSocketOptions options)
    : ws_(std::in_place_index<0>, std::move(stream)),
      close_timer_(executor()),
      host_(std::move(host)),
      handlers_(std::move(handlers)),
      options_(options) {}

WebSocketSession::WebSocketSession(TlsStream stream, std::shared_ptr<WebSocketHost> host,
                                   WebSocketHandlers handlers, WebSocketOptions options)
    : ws_(std::in_place_index<1>, std::move(stream)),
      close_timer_(executor()),
      host_(std::move(host)),
      handlers_(std::move(handlers)),
      options_(options) {}

beast::tcp_stream& WebSocketSession::lowest() {
  return std::visit([](auto& ws) -> beast::tcp_stream& { return beast::get_lowest_layer(ws); },
                    ws_);
}

WebSocketSession::~WebSocketSession() { host_->Forget(this); }

void WebSocketSession::Start(UpgradeRequest upgrade) {
  upgrade_ = std::move(upgrade);
  net::dispatch(executor(), [self = shared_from_this()] {
    if (self->finished_) return;  // Abort came first
    // Small messages (telemetry, the close frame after the last message) go out at once rather
    // than wait for the client's delayed ACK.
    beast::error_code ec;
    self->lowest().socket().set_option(tcp::no_delay(true), ec);
    websocket::stream_base::timeout timeout{};
    timeout.handshake_timeout = self->options_.idle_timeout;
    timeout.idle_timeout = self->options_.idle_timeout;
    timeout.keep_alive_pings = true;
    std::visit(
        [&](auto& ws) {
          ws.set_option(timeout);
          ws.set_option(websocket::stream_base::decorator(
              [](websocket::response_type& res) { res.set(beast::http::field::server, "erz"); }));
          ws.read_message_max(self->options_.max_message_bytes);
          ws.async_accept(self->upgrade_,
                          beast::bind_front_handler(&WebSocketSession::OnAccept, self));
        },
        self->ws_);
  });
}

template <typename Fn>
bool WebSocketSession::RunHandler(const char* what, bool after_stop, Fn&& fn) {
  if (!host_->EnterHandler(after_stop)) return false;
  struct Leave {
    WebSocketHost* host;
    ~Leave() { host->LeaveHandler(); }
  } leave{host_.get()};
  try {
    fn();
  } catch (const std::exception& e) {
    spdlog::error("http: WebSocket {} handler for {} threw: {}", what, connection_->request().path,
                  e.what());
    Close(websocket::close_code::internal_error, "internal error");
  } catch (...) {
    spdlog::error("http: WebSocket {} handler for {} threw a non-exception", what,
                  connection_->request().path);
    Close(websocket::close_code::internal_error, "internal error");
  }
  return true;
}

void WebSocketSession::OnAccept(beast::error_code ec) {
  upgrade_ = {};
  if (finished_) return;
  if (ec) return Finish();  // a bad handshake (Beast answered it) or the client went away
  {
    std::lock_guard lock(mu_);
    state_ = State::kOpen;
  }
  opened_ = true;
  const bool ran = RunHandler("on_open", false, [&] {
    if (handlers_.on_open) handlers_.on_open(connection_);
  });
  if (!ran) {
    opened_ = false;  // stopped before on_open: no on_close either
    return Finish();
  }
  DoRead();
}

void WebSocketSession::DoRead() {
  std::visit(
      [&](auto& ws) {
        ws.async_read(read_buffer_,
                      beast::bind_front_handler(&WebSocketSession::OnRead, shared_from_this()));
      },
      ws_);
}

void WebSocketSession::OnRead(beast::error_code ec, std::size_t /*bytes*/) {
  if (finished_) return;
  // closed: the client closed (Beast answered its close frame, or it answered ours); otherwise
  // an oversized message (Beast sent 1009), a timeout, a bad frame or a dropped connection.
  if (ec) return Finish();
  const std::string_view message(static_cast<const char*>(read_buffer_.data().data()),
                                 read_buffer_.size());
  const bool binary = std::visit([](auto& ws) { return ws.got_binary(); }, ws_);
  const bool ran = RunHandler("on_message", false, [&] {
    if (handlers_.on_message) handlers_.on_message(connection_, message, binary);
  });
  read_buffer_.consume(read_buffer_.size());
  if (!ran) return Finish();  // stopped
  DoRead();
}

bool WebSocketSession::Send(std::string message, bool binary, const std::string* slot) {
  std::lock_guard lock(mu_);
  if (state_ != State::kOpen || close_requested_) return false;
  queue_.Push({std::move(message), binary, slot != nullptr ? *slot : std::string()});
  if (queue_.bytes() + writing_bytes_ > options_.max_queued_bytes) {
    spdlog::warn("http: WebSocket client of {} too slow: over {} bytes queued, closing",
                 connection_->request().path, options_.max_queued_bytes);
    queue_.Clear();
    close_requested_ =
        websocket::close_reason(websocket::close_code::policy_error, "client too slow");
    KickLocked();
    return false;
  }
  KickLocked();
  return true;
}

void WebSocketSession::Close(std::uint16_t code, std::string reason) {
  if (!IsSendableCloseCode(code)) {
    throw std::invalid_argument("WebSocketConnection::Close: " + std::to_string(code) +
                                " is not a close code an endpoint may send (RFC 6455 7.4)");
  }
  std::lock_guard lock(mu_);
  if (state_ != State::kOpen || close_requested_) return;
  close_requested_ = websocket::close_reason(static_cast<websocket::close_code>(code),
                                             FitCloseReason(std::move(reason)));
  KickLocked();
}

bool WebSocketSession::open() const {
  std::lock_guard lock(mu_);
  return state_ == State::kOpen && !close_requested_;
}

void WebSocketSession::KickLocked() {
  if (write_in_flight_ || write_posted_) return;
  write_posted_ = true;
  net::post(executor(), [self = shared_from_this()] { self->DoWrite(); });
}

void WebSocketSession::DoWrite() {
  {
    std::lock_guard lock(mu_);
    write_posted_ = false;
    if (write_in_flight_ || state_ != State::kOpen) return;
    if (queue_.empty()) {
      if (close_requested_) StartCloseLocked();
      return;
    }
    writing_ = queue_.Pop();
    writing_bytes_ = writing_.data.size();
    write_in_flight_ = true;
  }
  std::visit(
      [&](auto& ws) {
        ws.binary(writing_.binary);
        ws.async_write(net::buffer(writing_.data),
                       beast::bind_front_handler(&WebSocketSession::OnWrite, shared_from_this()));
      },
      ws_);
}

void WebSocketSession::OnWrite(beast::error_code ec, std::size_t /*bytes*/) {
  {
    std::lock_guard lock(mu_);
    write_in_flight_ = false;
    writing_bytes_ = 0;
  }
  writing_ = {};
  if (finished_) return;
  if (ec) return Finish();
  DoWrite();
}

void WebSocketSession::StartCloseLocked() {
  state_ = State::kClosing;
  // Beast bounds the handshake once the close frame is out; this also bounds the wait for it
  // to go out behind a write a client does not read.
  close_timer_.expires_after(options_.idle_timeout);
  close_timer_.async_wait([self = shared_from_this()](beast::error_code ec) {
    if (!ec) self->Finish();
  });
  // Over TLS Beast's teardown exchanges close_notify after the close frames.
  std::visit(
      [&](auto& ws) {
        ws.async_close(*close_requested_,
                       [self = shared_from_this()](beast::error_code) { self->Finish(); });
      },
      ws_);
}

void WebSocketSession::Abort() { Finish(); }

void WebSocketSession::Finish() {
  if (finished_) return;
  finished_ = true;
  {
    std::lock_guard lock(mu_);
    state_ = State::kClosed;
    queue_.Clear();
  }
  close_timer_.cancel();
  // Pending operations complete with operation_aborted; their handlers see finished_.
  auto& socket = lowest().socket();
  if (socket.is_open()) {
    beast::error_code ec;
    socket.shutdown(tcp::socket::shutdown_both, ec);
    socket.close(ec);
  }
  if (opened_) {
    RunHandler("on_close", true, [&] {
      if (handlers_.on_close) handlers_.on_close(connection_);
    });
  }
  handlers_ = {};  // nothing runs after on_close; drop what the handlers hold
}

}  // namespace internal

WebSocketConnection::WebSocketConnection(std::uint64_t id, Request request,
                                         std::weak_ptr<internal::WebSocketSession> session)
    : id_(id), request_(std::move(request)), session_(std::move(session)) {}

bool WebSocketConnection::Send(std::string message, bool binary, const std::string* slot) {
  const auto session = session_.lock();
  return session != nullptr && session->Send(std::move(message), binary, slot);
}

bool WebSocketConnection::SendText(std::string message) {
  return Send(std::move(message), false, nullptr);
}

bool WebSocketConnection::SendBinary(std::string message) {
  return Send(std::move(message), true, nullptr);
}

bool WebSocketConnection::SendLatest(const std::string& slot, std::string message) {
  if (slot.empty()) throw std::invalid_argument("WebSocketConnection::SendLatest: empty slot");
  return Send(std::move(message), true, &slot);
}

void WebSocketConnection::Close(std::uint16_t code, std::string reason) {
  if (const auto session = session_.lock()) session->Close(code, std::move(reason));
}

bool WebSocketConnection::open() const {
  const auto session = session_.lock();
  return session != nullptr && session->open();
}

}  // namespace erz::http
