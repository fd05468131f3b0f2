// The WebSocket client of http.h: blocking calls over one Beast websocket stream.
//
// As in http_client.cc, each call starts an asynchronous operation on the client's private
// io_context and runs it on the calling thread, here until the operation completes or the
// call's deadline passes. A read that outlives its Read call stays pending (Beast fails a stream
// whose operation is cancelled) and the next Read picks up its result; the completion handlers
// write into Impl only, never into a caller's locals.
//
// wss://: the WebSocket stream runs over a beast::ssl_stream; Connect does the TLS handshake
// between the TCP connect and the upgrade, and Beast's teardown exchanges close_notify at Close.
// The two stream types sit in a variant that every call visits.
#include <boost/asio/io_context.hpp>
#include <boost/asio/ip/tcp.hpp>
#include <boost/beast/core.hpp>
#include <boost/beast/ssl.hpp>
#include <boost/beast/websocket.hpp>
#include <boost/beast/websocket/ssl.hpp>
#include <chrono>
#include <optional>
#include <variant>

#include "common/http.h"
#include "http_tls.h"

namespace erz::http {

namespace beast = boost::beast;
namespace websocket = boost::beast::websocket;
namespace net = boost::asio;
using tcp = net::ip::tcp;

struct WebSocketClient::Impl {
  using Clock = std::chrono::steady_clock;
  using PlainWs = websocket::stream<beast::tcp_stream>;
  using TlsWs = websocket::stream<beast::ssl_stream<beast::tcp_stream>>;

  WebSocketClientOptions options;
  std::optional<net::ssl::context> tls_context;  // set with options.tls
  net::io_context io;
  std::variant<std::monostate, PlainWs, TlsWs> ws;  // a stream while connected
  std::string where;                                // "ws[s]://host:port/target"
  std::optional<WebSocketClosed> closed;            // once the connection ended

  bool connected() const { return !std::holds_alternative<std::monostate>(ws); }

  // Runs fn(stream) on the connection's stream; requires connected().
  template <typename Fn>
  decltype(auto) Visit(Fn&& fn) {
    if (auto* tls = std::get_if<TlsWs>(&ws)) return fn(*tls);
    return fn(std::get<PlainWs>(ws));
  }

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
    if (!connected()) return;
    beast::error_code ec;
    auto& socket =
        Visit([](auto& s) -> tcp::socket& { return beast::get_lowest_layer(s).socket(); });
    socket.shutdown(tcp::socket::shutdown_both, ec);
    socket.close(ec);
    io.restart();
    io.run_for(std::chrono::seconds(1));  // returns at once when nothing is left
    ws = std::monostate{};
    read_buffer.clear();
    for (Op* op : {&connect_op, &handshake_op, &read_op, &write_op, &close_op}) *op = Op{};
  }

  void RequireOpen(const char* call) const {
    if (closed) throw *closed;
    if (!connected()) {
      throw std::logic_error(std::string("WebSocketClient::") + call + ": not connected");
    }
  }

  // The connection ended with `ec` (a read or a write saw it): records it, drops the socket and
  // throws WebSocketClosed.
  [[noreturn]] void Ended(const beast::error_code& ec) {
    if (ec == websocket::error::closed) {
      const websocket::close_reason cr = Visit([](auto& s) { return s.reason(); });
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
    write_op.Begin();
    Visit([&](auto& s) {
      s.binary(binary);
      s.async_write(net::buffer(message), write_op.Handler());
    });
    if (!RunUntil(write_op, Clock::now() + options.write_timeout)) {
      Drop();
      throw TimeoutError(where + ": " + call + " timed out after " +
                         std::to_string(options.write_timeout.count()) + " ms");
    }
    if (write_op.ec) Ended(write_op.ec);
  }
};

WebSocketClient::WebSocketClient(WebSocketClientOptions options) : impl_(std::make_unique<Impl>()) {
  impl_->options = std::move(options);
  if (impl_->options.tls) {
    impl_->tls_context.emplace(
        internal::MakeClientTlsContext(impl_->options.ca_file, "WebSocketClient"));
  }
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
  d.where = (d.tls_context ? "wss://" : "ws://") + host_port + (target.empty() ? "/" : target);
  const auto deadline = Impl::Clock::now() + d.options.connect_timeout;
  const std::string timed_out = d.where + ": connect timed out after " +
                                std::to_string(d.options.connect_timeout.count()) + " ms";

  beast::error_code ec;
  tcp::resolver resolver(d.io);
  const auto endpoints = resolver.resolve(host, std::to_string(port), ec);
  if (ec) throw TransportError(d.where + ": cannot resolve " + host + ": " + ec.message());
  if (d.tls_context) {
    d.ws.emplace<Impl::TlsWs>(d.io, *d.tls_context);
  } else {
    d.ws.emplace<Impl::PlainWs>(d.io);
  }
  d.connect_op.Begin();
  d.Visit([&](auto& s) {
    beast::get_lowest_layer(s).async_connect(endpoints, d.connect_op.Handler());
  });
  if (!d.RunUntil(d.connect_op, deadline)) {
    d.Drop();
    throw TimeoutError(timed_out);
  }
  if (d.connect_op.ec) {
    const std::string text = d.where + ": cannot connect: " + d.connect_op.ec.message();
    d.Drop();
    throw TransportError(text);
  }
  d.Visit(
      [&](auto& s) { beast::get_lowest_layer(s).socket().set_option(tcp::no_delay(true), ec); });

  if (auto* tls = std::get_if<Impl::TlsWs>(&d.ws)) {
    SSL* ssl = tls->next_layer().native_handle();
    const std::string setup = internal::ExpectServerName(ssl, host);
    if (!setup.empty()) {
      d.Drop();
      throw TlsError(d.where + ": TLS: " + setup);
    }
    d.handshake_op.Begin();
    tls->next_layer().async_handshake(net::ssl::stream_base::client, d.handshake_op.Handler());
    if (!d.RunUntil(d.handshake_op, deadline)) {
      d.Drop();
      throw TimeoutError(timed_out);
    }
    if (d.handshake_op.ec) {
      const std::string text =
          d.where + ": TLS handshake failed: " + internal::DescribeTlsError(d.handshake_op.ec, ssl);
      d.Drop();
      throw TlsError(text);
    }
  }

  d.handshake_response = {};
  d.handshake_op.Begin();
  d.Visit([&](auto& s) {
    // The deadlines here bound every call; Beast's own timers stay off.
    s.set_option(websocket::stream_base::timeout{websocket::stream_base::none(),
                                                 websocket::stream_base::none(), false});
    s.set_option(websocket::stream_base::decorator([headers](websocket::request_type& req) {
      req.set(beast::http::field::user_agent, "erz-http");
      for (const auto& [k, v] : headers) req.set(k, v);
    }));
    s.read_message_max(d.options.max_message_bytes);
    s.async_handshake(d.handshake_response, host_port, target.empty() ? "/" : target,
                      d.handshake_op.Handler());
  });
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
    d.Visit([&](auto& s) { s.async_read(d.read_buffer, d.read_op.Handler()); });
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
  WebSocketMessage m{beast::buffers_to_string(d.read_buffer.data()),
                     d.Visit([](auto& s) { return s.got_binary(); })};
  d.read_buffer.consume(d.read_buffer.size());
  return m;
}

void WebSocketClient::Close(std::uint16_t code, const std::string& reason) {
  Impl& d = *impl_;
  if (!d.connected() || d.closed) return;
  // A close frame holds at most 123 bytes of reason (RFC 6455 5.5).
  const std::string fitted = reason.substr(0, 123);
  d.close_op.Begin();
  d.Visit([&](auto& s) {
    s.async_close(websocket::close_reason(static_cast<websocket::close_code>(code), fitted),
                  d.close_op.Handler());
  });
  d.RunUntil(d.close_op, Impl::Clock::now() + d.options.write_timeout);
  d.Drop();
}

bool WebSocketClient::open() const { return impl_ && impl_->connected() && !impl_->closed; }

}  // namespace erz::http
