// The parts of http.h shared by server and client: Request/Response helpers and the EventLoop.
#include "common/http.h"

#include <algorithm>
#include <boost/asio/executor_work_guard.hpp>
#include <boost/asio/io_context.hpp>
#include <cctype>
#include <charconv>
#include <mutex>
#include <optional>
#include <thread>
#include <vector>

#include "common/text.h"

namespace erz::http {

std::string Request::Header(const std::string& name) const {
  auto it = headers.find(AsciiLower(name));
  return it == headers.end() ? std::string() : it->second;
}

Json Request::JsonBody() const {
  try {
    return Json::parse(body);
  } catch (const Json::exception& e) {  // parse_error, and out_of_range for a number like 1e400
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

Response Response::File(std::filesystem::path path, std::uint64_t offset, std::uint64_t length,
                        std::string content_type, int status) {
  Response r;
  r.status = status;
  r.content_type = std::move(content_type);
  r.file = FileRange{std::move(path), offset, length};
  return r;
}

namespace {

std::string_view Trim(std::string_view s) {
  while (!s.empty() && (s.front() == ' ' || s.front() == '\t')) s.remove_prefix(1);
  while (!s.empty() && (s.back() == ' ' || s.back() == '\t')) s.remove_suffix(1);
  return s;
}

// All digits, at least one, fitting 64 bits.
std::optional<std::uint64_t> ParseDigits(std::string_view s) {
  if (s.empty()) return std::nullopt;
  std::uint64_t v = 0;
  const auto [end, err] = std::from_chars(s.data(), s.data() + s.size(), v);
  if (err != std::errc() || end != s.data() + s.size()) return std::nullopt;
  return v;
}

}  // namespace

RangeRequest ParseRange(std::string_view header, std::uint64_t size) {
  RangeRequest full;
  std::string_view v = Trim(header);
  constexpr std::string_view kUnit = "bytes=";
  if (v.size() < kUnit.size() || AsciiLower(std::string(v.substr(0, kUnit.size()))) != kUnit) {
    return full;  // absent, or a unit we do not serve: ignored
  }
  v = Trim(v.substr(kUnit.size()));
  if (v.find(',') != std::string_view::npos) return full;  // several ranges: answered in full
  const std::size_t dash = v.find('-');
  if (dash == std::string_view::npos) return full;
  const std::string_view first_text = Trim(v.substr(0, dash));
  const std::string_view last_text = Trim(v.substr(dash + 1));
  RangeRequest r;
  if (first_text.empty()) {  // suffix: the last n bytes
    const auto n = ParseDigits(last_text);
    if (!n) return full;
    if (*n == 0 || size == 0) {
      r.kind = RangeRequest::kUnsatisfiable;
      return r;
    }
    r.kind = RangeRequest::kPartial;
    r.length = std::min(*n, size);
    r.offset = size - r.length;
    return r;
  }
  const auto first = ParseDigits(first_text);
  if (!first) return full;
  std::uint64_t last = size == 0 ? 0 : size - 1;
  if (!last_text.empty()) {
    const auto l = ParseDigits(last_text);
    if (!l || *l < *first) return full;  // invalid: RFC 9110 says ignore it
    last = std::min(last, *l);
  }
  if (*first >= size) {
    r.kind = RangeRequest::kUnsatisfiable;
    return r;
  }
  r.kind = RangeRequest::kPartial;
  r.offset = *first;
  r.length = last - *first + 1;
  return r;
}

bool EtagListMatches(std::string_view if_none_match, std::string_view etag) {
  const auto opaque = [](std::string_view t) {
    t = Trim(t);
    if (t.size() >= 2 && (t[0] == 'W' || t[0] == 'w') && t[1] == '/') t.remove_prefix(2);
    return t;
  };
  const std::string_view want = opaque(etag);
  std::string_view rest = if_none_match;
  while (!rest.empty()) {
    const std::size_t comma = rest.find(',');
    const std::string_view item = Trim(rest.substr(0, comma));
    rest = comma == std::string_view::npos ? std::string_view() : rest.substr(comma + 1);
    if (item == "*") return true;
    if (!item.empty() && opaque(item) == want) return true;
  }
  return false;
}

Response ServeFile(const Request& req, const std::filesystem::path& path, const std::string& etag,
                   const std::string& content_type) {
  std::error_code ec;
  if (!std::filesystem::is_regular_file(path, ec)) {
    throw std::runtime_error("ServeFile: " + path.string() + " is not a regular file");
  }
  const std::uint64_t size = std::filesystem::file_size(path, ec);
  if (ec) throw std::runtime_error("ServeFile: " + path.string() + ": " + ec.message());
  const auto with_validators = [&](Response r) {
    r.headers["ETag"] = etag;
    r.headers["Accept-Ranges"] = "bytes";
    return r;
  };
  const std::string if_none_match = req.Header("if-none-match");
  if (!if_none_match.empty() && EtagListMatches(if_none_match, etag)) {
    return with_validators(Response::Bytes("", content_type, 304));
  }
  RangeRequest range = ParseRange(req.Header("range"), size);
  const std::string if_range = std::string(Trim(req.Header("if-range")));
  // If-Range uses the strong comparison: a weak tag or a date never matches ours.
  if (range.kind != RangeRequest::kFull && !if_range.empty() && if_range != etag) {
    range = RangeRequest{};
  }
  if (range.kind == RangeRequest::kUnsatisfiable) {
    Response r = Response::Error(
        416, "range not satisfiable: the file has " + std::to_string(size) + " bytes");
    r.headers["Content-Range"] = "bytes */" + std::to_string(size);
    return with_validators(std::move(r));
  }
  if (range.kind == RangeRequest::kPartial) {
    Response r = Response::File(path, range.offset, range.length, content_type, 206);
    r.headers["Content-Range"] = "bytes " + std::to_string(range.offset) + "-" +
                                 std::to_string(range.offset + range.length - 1) + "/" +
                                 std::to_string(size);
    return with_validators(std::move(r));
  }
  return with_validators(Response::File(path, 0, size, content_type, 200));
}

Json ClientResponse::JsonBody() const {
  try {
    return Json::parse(body);
  } catch (const Json::exception& e) {  // parse_error, and out_of_range for a number like 1e400
    throw BadBodyError("response body (status " + std::to_string(status) + ") is not JSON: " +
                       e.what());
  }
}

const ClientResponse& ClientResponse::Expect(const std::string& what,
                                             std::initializer_list<int> ok) const {
  for (const int s : ok) {
    if (status == s) return *this;
  }
  throw StatusError(what + " answered " + std::to_string(status) + ": " + body.substr(0, 200),
                    status, body);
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
