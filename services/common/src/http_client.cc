// The HTTP client of http.h: blocking calls over one kept-alive Beast connection.
//
// Beast's timeouts (tcp_stream::expires_after) only apply to asynchronous operations, so each
// blocking call starts an async operation on the client's private io_context and runs it to
// completion on the calling thread.
//
// https://: the connection is a beast::ssl_stream over the TCP stream, its handshake part of
// connecting (within connect_timeout); the exchange code is the same template for both. The
// client drops a connection without close_notify: every answer it reads is delimited by HTTP
// itself (Content-Length or chunked), so a truncation cannot pass for a whole answer.
#include <boost/asio/connect.hpp>
#include <boost/asio/io_context.hpp>
#include <boost/asio/ip/tcp.hpp>
#include <boost/beast/core.hpp>
#include <boost/beast/http.hpp>
#include <boost/beast/ssl.hpp>
#include <charconv>
#include <optional>

#include "common/http.h"
#include "common/text.h"
#include "http_tls.h"

namespace erz::http {

namespace beast = boost::beast;
namespace bhttp = boost::beast::http;
namespace net = boost::asio;
using tcp = net::ip::tcp;

namespace {

// Errors that mean the server closed a kept-alive connection while it sat idle; the request
// never reached a handler, so sending it again on a fresh connection is safe.
// Over TLS a server that closed without close_notify shows as stream_truncated.
bool IsStaleConnection(const beast::error_code& ec) {
  return ec == bhttp::error::end_of_stream || ec == net::error::eof ||
         ec == net::error::connection_reset || ec == net::error::broken_pipe ||
         ec == net::error::connection_aborted || ec == net::error::bad_descriptor ||
         ec == net::ssl::error::stream_truncated;
}

// A failure of the TLS layer itself; not a truncation, which is the peer hanging up.
bool IsTlsError(const beast::error_code& ec) {
  return ec.category() == net::error::get_ssl_category() ||
         (ec.category() == net::ssl::error::get_stream_category() &&
          ec != net::ssl::error::stream_truncated);
}

}  // namespace

struct Client::Impl {
  using TlsStream = beast::ssl_stream<beast::tcp_stream>;

  std::string host;
  std::string port;
  std::string base_path;  // prefix for every target, without a trailing '/'
  ClientOptions options;
  std::optional<net::ssl::context> tls_context;  // set for https://
  bool must_close = false;  // the last exchange's write failed: its connection is done

  net::io_context io;
  // One of them is engaged while a connection is kept: `stream` for http, `tls_stream` for https.
  std::optional<beast::tcp_stream> stream;
  std::optional<TlsStream> tls_stream;
  beast::flat_buffer buffer;

  std::string Url(const std::string& target) const {
    return (tls_context ? "https://" : "http://") + host + ":" + port + target;
  }

  bool connected() const { return stream.has_value() || tls_stream.has_value(); }
  beast::tcp_stream& lowest() {
    return tls_stream ? beast::get_lowest_layer(*tls_stream) : *stream;
  }

  // Runs the async operation started just before to completion on this thread.
  void RunIo() {
    io.restart();
    io.run();
  }

  void Disconnect() {
    if (connected()) {
      beast::error_code ec;
      lowest().socket().shutdown(tcp::socket::shutdown_both, ec);
      lowest().close();
    }
    stream.reset();
    tls_stream.reset();
    buffer.clear();
  }

  std::string Describe(const beast::error_code& ec, std::chrono::milliseconds timeout) {
    if (ec == beast::error::timeout)
      return "timed out after " + std::to_string(timeout.count()) + " ms";
    if (ec == net::ssl::error::stream_truncated) {
      return "connection closed by the server (without TLS close_notify)";
    }
    if (IsTlsError(ec)) {
      return "TLS error: " +
             internal::DescribeTlsError(ec, tls_stream ? tls_stream->native_handle() : nullptr);
    }
    return ec.message();
  }

  // Connects (and for https:// completes the TLS handshake) within connect_timeout.
  void Connect(const std::string& what) {
    Disconnect();
    beast::error_code ec;
    tcp::resolver resolver(io);
    const auto endpoints = resolver.resolve(host, port, ec);
    if (ec) throw TransportError(what + ": cannot resolve " + host + ": " + ec.message());
    if (tls_context) {
      tls_stream.emplace(io, *tls_context);
    } else {
      stream.emplace(io);
    }
    const auto deadline = std::chrono::steady_clock::now() + options.connect_timeout;
    lowest().expires_at(deadline);
    lowest().async_connect(endpoints, [&ec](beast::error_code e, const tcp::endpoint&) { ec = e; });
    RunIo();
    if (ec) {
      Disconnect();
      const std::string text = what + ": cannot connect: " + Describe(ec, options.connect_timeout);
      if (ec == beast::error::timeout) throw TimeoutError(text);
      throw TransportError(text);
    }
    lowest().socket().set_option(tcp::no_delay(true), ec);
    if (tls_context) Handshake(what, deadline);
  }

  void Handshake(const std::string& what, std::chrono::steady_clock::time_point deadline) {
    const std::string setup = internal::ExpectServerName(tls_stream->native_handle(), host);
    if (!setup.empty()) {
      Disconnect();
      throw TlsError(what + ": TLS: " + setup);
    }
    beast::error_code ec;
    lowest().expires_at(deadline);
    tls_stream->async_handshake(net::ssl::stream_base::client,
                                [&ec](beast::error_code e) { ec = e; });
    RunIo();
    if (!ec) return;
    const std::string why =
        ec == beast::error::timeout
            ? "timed out after " + std::to_string(options.connect_timeout.count()) + " ms"
            : internal::DescribeTlsError(ec, tls_stream->native_handle());
    Disconnect();
    const std::string text = what + ": TLS handshake failed: " + why;
    if (ec == beast::error::timeout) throw TimeoutError(text);
    throw TlsError(text);
  }

  // One write + read on the current connection, both within request_timeout.
  template <typename Req>
  beast::error_code Exchange(Req& req,
                             std::optional<bhttp::response_parser<bhttp::string_body>>& parser) {
    if (tls_stream) return Exchange(*tls_stream, req, parser);
    return Exchange(*stream, req, parser);
  }

  template <typename Stream, typename Req>
  beast::error_code Exchange(Stream& s, Req& req,
                             std::optional<bhttp::response_parser<bhttp::string_body>>& parser) {
    const bool head = req.method() == bhttp::verb::head;
    beast::error_code ec;
    beast::get_lowest_layer(s).expires_after(options.request_timeout);
    bhttp::async_write(s, req, [&ec](beast::error_code e, std::size_t) { ec = e; });
    RunIo();
    // A server may answer before it has read the whole body (a refusal after the header: 401,
    // 413) and hang up; the write then fails, but its answer may be waiting: read it.
    const beast::error_code write_ec = ec;
    const bool peer_hung_up = write_ec == net::error::broken_pipe ||
                              write_ec == net::error::connection_reset ||
                              write_ec == net::ssl::error::stream_truncated;
    if (write_ec && !peer_hung_up) return write_ec;
    must_close = static_cast<bool>(write_ec);
    ec = {};
    parser.emplace();
    parser->body_limit(options.max_body_bytes);
    if (head) parser->skip(true);  // a HEAD answer has Content-Length but no body
    // Header first: Beast 1.74's eager async_read loses the body_limit error when the header
    // and the body arrive together.
    bhttp::async_read_header(s, buffer, *parser,
                             [&ec](beast::error_code e, std::size_t) { ec = e; });
    RunIo();
    if (ec && write_ec) return write_ec;  // no answer either: the write's failure is the cause
    if (ec || parser->is_done()) return ec;
    bhttp::async_read(s, buffer, *parser, [&ec](beast::error_code e, std::size_t) { ec = e; });
    RunIo();
    return ec;
  }

  // Sends `req` (reconnecting once on a stale kept-alive connection; `rewind` makes the body
  // readable again before that second try) and reads the answer.
  template <typename Req, typename Rewind>
  ClientResponse Perform(Req& req, const std::string& what, Rewind rewind) {
    Impl& d = *this;
    req.keep_alive(true);
    req.prepare_payload();
    std::optional<bhttp::response_parser<bhttp::string_body>> parser;
    for (int attempt = 0;; ++attempt) {
      const bool reused = d.connected();
      if (!reused) d.Connect(what);
      const beast::error_code ec = d.Exchange(req, parser);
      if (!ec) break;
      const std::string why = d.Describe(ec, d.options.request_timeout);  // before the stream goes
      d.Disconnect();
      if (reused && attempt == 0 && IsStaleConnection(ec)) {
        rewind();
        continue;
      }
      if (ec == bhttp::error::body_limit) {
        throw TransportError(what + ": response body exceeds " +
                             std::to_string(d.options.max_body_bytes) + " bytes");
      }
      std::string text = what + ": " + why;
      // A TLS server drops a plain request without a word (nothing it could send is HTTP).
      if (!d.tls_context && !reused &&
          (ec == bhttp::error::end_of_stream || ec == net::error::connection_reset ||
           ec == net::error::eof)) {
        text += " (the server hung up without answering: if it serves HTTPS only, use https://)";
      }
      if (ec == beast::error::timeout) throw TimeoutError(text);
      if (IsTlsError(ec)) throw TlsError(text);
      throw TransportError(text);
    }

    auto& msg = parser->get();
    ClientResponse out;
    out.status = static_cast<int>(msg.result_int());
    for (const auto& field : msg) {
      auto [it, inserted] = out.headers.emplace(AsciiLower(std::string(field.name_string())),
                                                std::string(field.value()));
      if (!inserted) it->second += ", " + std::string(field.value());
    }
    out.body = std::move(msg.body());
    if (!msg.keep_alive() || d.must_close) d.Disconnect();
    return out;
  }
};

Client::Client(const std::string& base_url, ClientOptions options)
    : impl_(std::make_unique<Impl>()) {
  impl_->options = std::move(options);
  const bool tls = base_url.rfind("https://", 0) == 0;
  if (!tls && base_url.rfind("http://", 0) != 0) {
    throw std::invalid_argument(
        "http::Client: base URL must start with http:// or https:// (got '" + base_url + "')");
  }
  std::string rest = base_url.substr(tls ? 8 : 7);
  const std::size_t slash = rest.find('/');
  std::string authority = rest.substr(0, slash);
  if (slash != std::string::npos) {
    impl_->base_path = rest.substr(slash);
    while (!impl_->base_path.empty() && impl_->base_path.back() == '/') impl_->base_path.pop_back();
  }
  std::string port = tls ? "443" : "80";
  if (!authority.empty() && authority.front() == '[') {  // IPv6 literal, [::1]:8000
    const std::size_t close = authority.find(']');
    if (close == std::string::npos) {
      throw std::invalid_argument("http::Client: unterminated IPv6 host in '" + base_url + "'");
    }
    impl_->host = authority.substr(1, close - 1);
    if (close + 1 < authority.size()) {
      if (authority[close + 1] != ':') {
        throw std::invalid_argument("http::Client: bad authority in '" + base_url + "'");
      }
      port = authority.substr(close + 2);
    }
  } else {
    const std::size_t colon = authority.rfind(':');
    impl_->host = authority.substr(0, colon);
    if (colon != std::string::npos) port = authority.substr(colon + 1);
  }
  int port_number = 0;
  const auto [end, err] = std::from_chars(port.data(), port.data() + port.size(), port_number);
  if (impl_->host.empty() || err != std::errc() || end != port.data() + port.size() ||
      port_number < 1 || port_number > 65535) {
    throw std::invalid_argument(
        "http::Client: base URL needs a host and a port in 1..65535 (got '" + base_url + "')");
  }
  impl_->port = port;
  if (tls) {
    impl_->tls_context.emplace(
        internal::MakeClientTlsContext(impl_->options.ca_file, "http::Client(" + base_url + ")"));
  }
}

Client::~Client() = default;
Client::Client(Client&&) noexcept = default;
Client& Client::operator=(Client&&) noexcept = default;

ClientResponse Client::Get(const std::string& target,
                           const std::map<std::string, std::string>& headers) {
  return Send("GET", target, "", "", headers);
}

ClientResponse Client::Post(const std::string& target, const Json& body,
                            const std::map<std::string, std::string>& headers) {
  return Send("POST", target, body.dump(), "application/json", headers);
}

namespace {

template <typename Body>
void PrepareRequest(bhttp::request<Body>& req, const std::string& method,
                    const std::string& full_target, const std::string& host_port,
                    const ClientOptions& options, const std::string& content_type,
                    const std::map<std::string, std::string>& headers) {
  const bhttp::verb verb = bhttp::string_to_verb(method);
  if (verb == bhttp::verb::unknown) {
    req.method_string(method);
  } else {
    req.method(verb);
  }
  req.target(full_target);
  req.version(11);
  req.set(bhttp::field::host, host_port);
  req.set(bhttp::field::user_agent, "erz-http");
  for (const auto& [k, v] : options.default_headers) req.set(k, v);
  for (const auto& [k, v] : headers) req.set(k, v);
  if (!content_type.empty()) req.set(bhttp::field::content_type, content_type);
}

}  // namespace

ClientResponse Client::Send(const std::string& method, const std::string& target, std::string body,
                            const std::string& content_type,
                            const std::map<std::string, std::string>& headers) {
  Impl& d = *impl_;
  const std::string full_target = d.base_path + (target.empty() ? "/" : target);
  const std::string what = method + " " + d.Url(full_target);
  bhttp::request<bhttp::string_body> req;
  PrepareRequest(req, method, full_target, d.host + ":" + d.port, d.options, content_type, headers);
  req.body() = std::move(body);
  return d.Perform(req, what, [] {});
}

ClientResponse Client::SendFile(const std::string& method, const std::string& target,
                                const std::filesystem::path& file, const std::string& content_type,
                                const std::map<std::string, std::string>& headers) {
  Impl& d = *impl_;
  const std::string full_target = d.base_path + (target.empty() ? "/" : target);
  const std::string what = method + " " + d.Url(full_target);
  bhttp::request<bhttp::file_body> req;
  PrepareRequest(req, method, full_target, d.host + ":" + d.port, d.options, content_type, headers);
  beast::error_code ec;
  req.body().open(file.c_str(), beast::file_mode::scan, ec);
  if (ec) throw std::runtime_error(what + ": cannot read " + file.string() + ": " + ec.message());
  return d.Perform(req, what, [&] {
    beast::error_code seek_ec;
    req.body().file().seek(0, seek_ec);
    if (seek_ec) {
      throw std::runtime_error(what + ": cannot rewind " + file.string() + ": " +
                               seek_ec.message());
    }
  });
}

}  // namespace erz::http
