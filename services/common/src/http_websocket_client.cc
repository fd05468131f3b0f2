// The WebSocket client of http.h: blocking calls over one Beast websocket stream.
//
// As in http_client.cc, each call starts an asynchronous operation on the client's private
// io_context and runs it on the calling thread, here until the operation completes or the
// call's deadline passes. A read that outlives its Read call stays pending (Beast fails a stream
// whose operation is cancelled) and the next Read picks up its result; the completion handlers
// write into Impl only, never into a caller's locals.
#include <boost/asio/io_context.hpp>
#include <boost/asio/ip/tcp.hpp>
#include <boost/beast/core.hpp>
#include <boost/beast/websocket.hpp>
#include <chrono>
#include <optional>

#include "common/http.h"

namespace erz::http {

namespace beast = boost::beast;
namespace websocket = boost::beast::websocket;
namespace net = boost::asio;
using tcp = net::ip::tcp;

struct WebSocketClient::Impl {
  using Clock = std::chrono::steady_clock;

  WebSocketClientOptions options;
  net::io_context io;
  std::optional<websocket::stream<beast::tcp_stream>> ws;  // engaged while connected
  std::string where;                                       // "ws://host:port/target"
  std::optional<WebSocketClosed> closed;                   // once the connection ended

  // The operation in progress of each kind; its handler sets `done` and `ec`.
  struct Op {
    bool pending = false;
    bool done = false;
    beast::error_code ec;
    void Begin() {
      pending = true;
      done = false;
      ec = {};
    }
    auto Handler() {
      return [this](beast::error_code e, auto&&...) {
        ec = e;
        done = true;
      };
    }
  };
  Op connect_op, handshake_op, read_op, write_op, close_op;
  websocket::response_type handshake_response;
  beast::flat_buffer read_buffer;

  ~Impl() { Drop(); }  // before `io` goes, so that no handler is left to it

  // Runs the io_context until `op` completes or `deadline` passes; true when it completed.
  bool RunUntil(Op& op, Clock::time_point deadline) {
    while (!op.done) {
      if (io.stopped()) io.restart();
      if (io.run_one_until(deadline) == 0) break;  // deadline passed, or nothing left to run
    }
    if (op.done) op.pending = false;
    return op.done;
  }

  // Closes the socket and lets every pending operation finish (with operation_aborted).
  void Drop() {
    if (!ws) return;
    beast::error_code ec;
    auto& socket = beast::get_lowest_layer(*ws).socket();
    socket.shutdown(tcp::socket::shutdown_both, ec);
    socket.close(ec);
    io.restart();
    io.run_for(std::chrono::seconds(1));  // returns at once when nothing is left
    ws.reset();
    read_buffer.clear();
    for (Op* op : {&connect_op, &handshake_op, &read_op, &write_op, &close_op}) *op = Op{};
  }

  void RequireOpen(const char* call) const {
    if (closed) throw *closed;
    if (!ws) throw std::logic_error(std::string("WebSocketClient::") + call + ": not connected");
  }

  // The connection ended with `ec` (a read or a write saw it): records it, drops the socket and
  // throws WebSocketClosed.
  [[noreturn]] void Ended(const beast::error_code& ec) {
    if (ec == websocket::error::closed) {
      const websocket::close_reason& cr = ws->reason();
      std::string reason(cr.reason.data(), cr.reason.size());
      const std::string text = where + ": closed by the server with " + std::to_string(cr.code) +
                               (reason.empty() ? "" : " " + reason);
      closed.emplace(text, cr.code, std::move(reason));
    } else {
      closed.emplace(where + ": connection dropped without a close frame: " + ec.message(),
                     websocket::close_code::abnormal, "");
    }
    Drop();
    throw *closed;
  }

  void Write(const std::string& message, bool binary, const char* call) {
    RequireOpen(call);
    ws->binary(binary);
    write_op.Begin();
    ws->async_write(net::buffer(message), write_op.Handler());
    if (!RunUntil(write_op, Clock::now() + options.write_timeout)) {
      Drop();
      throw TimeoutError(where + ": " + call + " timed out after " +
                         std::to_string(options.write_timeout.count()) + " ms");
    }
    if (write_op.ec) Ended(write_op.ec);
  }
};

WebSocketClient::WebSocketClient(WebSocketClientOptions options) : impl_(std::make_unique<Impl>()) {
  impl_->options = options;
}

WebSocketClient::~WebSocketClient() = default;

WebSocketClient::WebSocketClient(WebSocketClient&&) noexcept = default;
WebSocketClient& WebSocketClient::operator=(WebSocketClient&&) noexcept = default;

void WebSocketClient::Connect(const std::string& host, std::uint16_t port,
                              const std::string& target,
                              const std::map<std::string, std::string>& headers) {
  Impl& d = *impl_;
  d.Drop();
  d.closed.reset();
  const std::string host_port = host + ":" + std::to_string(port);
  d.where = "ws://" + host_port + (target.empty() ? "/" : target);
  const auto deadline = Impl::Clock::now() + d.options.connect_timeout;
  const std::string timed_out = d.where + ": connect timed out after " +
                                std::to_string(d.options.connect_timeout.count()) + " ms";

  beast::error_code ec;
  tcp::resolver resolver(d.io);
  const auto endpoints = resolver.resolve(host, std::to_string(port), ec);
  if (ec) throw TransportError(d.where + ": cannot resolve " + host + ": " + ec.message());
  d.ws.emplace(d.io);
  d.connect_op.Begin();
  beast::get_lowest_layer(*d.ws).async_connect(endpoints, d.connect_op.Handler());
  if (!d.RunUntil(d.connect_op, deadline)) {
    d.Drop();
    throw TimeoutError(timed_out);
  }
  if (d.connect_op.ec) {
    const std::string text = d.where + ": cannot connect: " + d.connect_op.ec.message();
    d.Drop();
    throw TransportError(text);
  }
  beast::get_lowest_layer(*d.ws).socket().set_option(tcp::no_delay(true), ec);

  // The deadlines here bound every call; Beast's own timers stay off.
  d.ws->set_option(websocket::stream_base::timeout{websocket::stream_base::none(),
                                                   websocket::stream_base::none(), false});
  d.ws->set_option(websocket::stream_base::decorator([headers](websocket::request_type& req) {
    req.set(beast::http::field::user_agent, "erz-http");
    for (const auto& [k, v] : headers) req.set(k, v);
  }));
  d.ws->read_message_max(d.options.max_message_bytes);
  d.handshake_response = {};
  d.handshake_op.Begin();
  d.ws->async_handshake(d.handshake_response, host_port, target.empty() ? "/" : target,
                        d.handshake_op.Handler());
  if (!d.RunUntil(d.handshake_op, deadline)) {
    d.Drop();
    throw TimeoutError(timed_out);
  }
  if (const beast::error_code hec = d.handshake_op.ec) {
    d.Drop();
    if (hec == websocket::error::upgrade_declined) {
      const int status = static_cast<int>(d.handshake_response.result_int());
      std::string body = std::move(d.handshake_response.body());
      throw StatusError(
          d.where + " refused the upgrade: " + std::to_string(status) + ": " + body.substr(0, 200),
          status, std::move(body));
    }
    throw TransportError(d.where + ": WebSocket handshake failed: " + hec.message());
  }
}

void WebSocketClient::SendText(const std::string& message) {
  impl_->Write(message, false, "SendText");
}

void WebSocketClient::SendBinary(const std::string& message) {
  impl_->Write(message, true, "SendBinary");
}

std::optional<WebSocketMessage> WebSocketClient::Read(std::chrono::milliseconds timeout) {
  Impl& d = *impl_;
  d.RequireOpen("Read");
  if (!d.read_op.pending) {
    d.read_op.Begin();
    d.ws->async_read(d.read_buffer, d.read_op.Handler());
  }
  if (!d.RunUntil(d.read_op, Impl::Clock::now() + timeout)) return std::nullopt;
  if (d.read_op.ec == websocket::error::message_too_big) {
    d.closed.emplace(d.where + ": incoming message over " +
                         std::to_string(d.options.max_message_bytes) + " bytes",
                     websocket::close_code::too_big, "");
    d.Drop();
    throw TransportError(d.closed->what());
  }
  if (d.read_op.ec) d.Ended(d.read_op.ec);
  WebSocketMessage m{beast::buffers_to_string(d.read_buffer.data()), d.ws->got_binary()};
  d.read_buffer.consume(d.read_buffer.size());
  return m;
}

void WebSocketClient::Close(std::uint16_t code, const std::string& reason) {
  Impl& d = *impl_;
  if (!d.ws || d.closed) return;
  // A close frame holds at most 123 bytes of reason (RFC 6455 5.5).
  const std::string fitted = reason.substr(0, 123);
  d.close_op.Begin();
  d.ws->async_close(websocket::close_reason(static_cast<websocket::close_code>(code), fitted),
                    d.close_op.Handler());
  d.RunUntil(d.close_op, Impl::Clock::now() + d.options.write_timeout);
  d.Drop();
}

bool WebSocketClient::open() const { return impl_ && impl_->ws && !impl_->closed; }

}  // namespace erz::http
