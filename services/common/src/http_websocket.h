// Internal to the HTTP server: one accepted WebSocket connection (http.h's WebSocketRoute), from
// the 101 answer to its end. http_server.cc reads the upgrade request, asks the route, then
// hands the stream over to a WebSocketSession (a plain TCP stream, or a TLS stream past its
// handshake); the session runs on the stream's strand and reaches back to the server only
// through WebSocketHost.
#pragma once

#include <boost/asio/ip/tcp.hpp>
#include <boost/asio/steady_timer.hpp>
#include <boost/beast/core.hpp>
#include <boost/beast/http.hpp>
#include <boost/beast/ssl.hpp>
#include <boost/beast/websocket.hpp>
#include <boost/beast/websocket/ssl.hpp>
#include <cstdint>
#include <deque>
#include <memory>
#include <mutex>
#include <optional>
#include <string>
#include <unordered_map>
#include <variant>

#include "common/http.h"

namespace erz::http::internal {

// The two streams a server connection runs on (ServerOptions::tls decides).
using PlainStream = boost::beast::tcp_stream;
using TlsStream = boost::beast::ssl_stream<boost::beast::tcp_stream>;

class WebSocketSession;

// What a WebSocketSession needs of its server (Server::Impl implements it).
class WebSocketHost {
 public:
  virtual ~WebSocketHost() = default;
  // Counts a user handler as running, so that Server::Stop() waits for it; false once the
  // server is stopped, unless `after_stop` (on_close runs also for connections Stop() ends).
  virtual bool EnterHandler(bool after_stop) = 0;
  virtual void LeaveHandler() = 0;
  // Called by the session's destructor.
  virtual void Forget(WebSocketSession* session) = 0;
};

// Messages accepted by Send and not yet handed to Beast, in order, with the replace-latest
// slots of SendLatest. Not thread-safe (WebSocketSession guards it).
class OutgoingQueue {
 public:
  struct Message {
    std::string data;
    bool binary = false;
    std::string slot;  // "" for a plain message
  };

  // Appends `m`, or, when m.slot names a slot whose message is still queued, replaces that one
  // in its place.
  void Push(Message m);
  // Removes and returns the first message; the queue must not be empty. Its slot is free again
  // (the next message of that slot queues behind it).
  Message Pop();
  void Clear();
  bool empty() const { return messages_.empty(); }
  std::size_t bytes() const { return bytes_; }  // sum of the data sizes queued

 private:
  std::deque<Message> messages_;  // references stay valid at push_back and pop_front
  std::unordered_map<std::string, Message*> slots_;  // slot -> its queued message
  std::size_t bytes_ = 0;
};

class WebSocketSession : public std::enable_shared_from_this<WebSocketSession> {
 public:
  using UpgradeRequest = boost::beast::http::request<boost::beast::http::string_body>;

  // `stream` (PlainStream or TlsStream) has read `request`, an upgrade the route accepted with
  // `handlers`; `id` is the connection's WebSocketConnection::id().
  template <typename Stream>
  static std::shared_ptr<WebSocketSession> Create(Stream stream,
                                                  std::shared_ptr<WebSocketHost> host,
                                                  std::uint64_t id, Request request,
                                                  WebSocketHandlers handlers,
                                                  WebSocketOptions options) {
    auto session = std::make_shared<WebSocketSession>(std::move(stream), std::move(host),
                                                      std::move(handlers), options);
    session->connection_ = std::make_shared<WebSocketConnection>(id, std::move(request), session);
    return session;
  }
  // Use Create.
  WebSocketSession(PlainStream stream, std::shared_ptr<WebSocketHost> host,
                   WebSocketHandlers handlers, WebSocketOptions options);
  WebSocketSession(TlsStream stream, std::shared_ptr<WebSocketHost> host,
                   WebSocketHandlers handlers, WebSocketOptions options);
  ~WebSocketSession();
  WebSocketSession(const WebSocketSession&) = delete;
  WebSocketSession& operator=(const WebSocketSession&) = delete;

  // Answers `upgrade` with 101 on the session's strand and, once that went out, runs on_open and
  // reads messages. Call once.
  void Start(UpgradeRequest upgrade);
  // Drops the connection now, without a closing handshake, and runs on_close when on_open ran.
  // Must run on the session's strand, or with no loop thread running (Server::Stop).
  void Abort();
  boost::asio::any_io_executor executor() {
    return std::visit([](auto& ws) -> boost::asio::any_io_executor { return ws.get_executor(); },
                      ws_);
  }

  // Thread-safe; see WebSocketConnection.
  bool Send(std::string message, bool binary, const std::string* slot);
  void Close(std::uint16_t code, std::string reason);
  bool open() const;

 private:
  enum class State { kHandshake, kOpen, kClosing, kClosed };

  void OnAccept(boost::beast::error_code ec);
  void DoRead();
  void OnRead(boost::beast::error_code ec, std::size_t bytes);
  void DoWrite();
  void OnWrite(boost::beast::error_code ec, std::size_t bytes);
  // Sends the close frame of close_requested_ (mu_ held; on the strand, no write in flight).
  void StartCloseLocked();
  // Posts DoWrite unless a write runs or one is posted already.
  void KickLocked();
  // Runs a user handler counted by the host; false when the server is stopped (not run). A
  // handler that throws closes the connection with 1011.
  template <typename Fn>
  bool RunHandler(const char* what, bool after_stop, Fn&& fn);
  // Ends the connection (closing the socket when still open) and runs on_close once.
  void Finish();
  boost::beast::tcp_stream& lowest();  // below the WebSocket and any TLS layer

  // Beast's WebSocket stream over one of the two; the code is the same for both (std::visit).
  std::variant<boost::beast::websocket::stream<PlainStream>,
               boost::beast::websocket::stream<TlsStream>>
      ws_;
  boost::asio::steady_timer close_timer_;  // bounds the closing handshake
  std::shared_ptr<WebSocketHost> host_;
  std::shared_ptr<WebSocketConnection> connection_;  // what the handlers see
  WebSocketHandlers handlers_;
  const WebSocketOptions options_;

  // On the strand only.
  UpgradeRequest upgrade_;
  boost::beast::flat_buffer read_buffer_;
  OutgoingQueue::Message writing_;  // the message async_write is sending
  bool opened_ = false;             // on_open ran (or was about to)
  bool finished_ = false;           // Finish ran

  mutable std::mutex mu_;  // guards the members below
  State state_ = State::kHandshake;
  OutgoingQueue queue_;
  std::size_t writing_bytes_ = 0;  // size of `writing_` while a write runs
  bool write_in_flight_ = false;
  bool write_posted_ = false;
  std::optional<boost::beast::websocket::close_reason> close_requested_;
};

}  // namespace erz::http::internal
