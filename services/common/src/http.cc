// The parts of http.h shared by server and client: Request/Response helpers and the EventLoop.
#include "common/http.h"

#include <algorithm>
#include <boost/asio/executor_work_guard.hpp>
#include <boost/asio/io_context.hpp>
#include <cctype>
#include <mutex>
#include <optional>
#include <thread>
#include <vector>

namespace erz::http {

namespace {

std::string Lower(std::string s) {
  std::transform(s.begin(), s.end(), s.begin(),
                 [](unsigned char c) { return static_cast<char>(std::tolower(c)); });
  return s;
}

}  // namespace

std::string Request::Header(const std::string& name) const {
  auto it = headers.find(Lower(name));
  return it == headers.end() ? std::string() : it->second;
}

Json Request::JsonBody() const {
  try {
    return Json::parse(body);
  } catch (const Json::parse_error& e) {
    throw BadRequest(std::string("invalid JSON body: ") + e.what());
  }
}

Response Response::MakeJson(const Json& j, int status) {
  Response r;
  r.status = status;
  // Strings from the network may hold invalid UTF-8 (echoed in error messages); replace such
  // bytes rather than throw, so building a reply can never fail.
  r.body = j.dump(-1, ' ', false, Json::error_handler_t::replace);
  return r;
}

Response Response::Error(int status, const std::string& message) {
  return MakeJson(Json{{"detail", message}}, status);
}

Response Response::Bytes(std::string body, std::string content_type, int status) {
  Response r;
  r.status = status;
  r.content_type = std::move(content_type);
  r.body = std::move(body);
  return r;
}

Json ClientResponse::JsonBody() const {
  try {
    return Json::parse(body);
  } catch (const Json::parse_error& e) {
    throw std::runtime_error("response body (status " + std::to_string(status) +
                             ") is not JSON: " + e.what());
  }
}

struct EventLoop::Impl {
  boost::asio::io_context io;
  std::optional<boost::asio::executor_work_guard<boost::asio::io_context::executor_type>> work;
  std::vector<std::thread> threads;
  std::mutex mu;  // serialises Stop() calls
};

EventLoop::EventLoop(int threads) : impl_(std::make_unique<Impl>()) {
  if (threads < 1) {
    throw std::invalid_argument("EventLoop needs at least one thread, got " +
                                std::to_string(threads));
  }
  impl_->work.emplace(impl_->io.get_executor());
  for (int i = 0; i < threads; ++i) {
    impl_->threads.emplace_back([io = &impl_->io] { io->run(); });
  }
}

EventLoop::~EventLoop() { Stop(); }

void EventLoop::Stop() {
  std::lock_guard lock(impl_->mu);
  impl_->work.reset();
  impl_->io.stop();
  for (auto& t : impl_->threads) {
    if (!t.joinable()) continue;
    // Stop() called from a handler cannot join its own thread; that thread exits on return.
    if (t.get_id() == std::this_thread::get_id()) {
      t.detach();
    } else {
      t.join();
    }
  }
  impl_->threads.clear();
}

void* EventLoop::native() { return &impl_->io; }

}  // namespace erz::http
