// fleetd's route table and dispatch (router.h).
#include "router.h"

#include <set>
#include <stdexcept>
#include <string_view>

namespace erz::fleetd {
namespace {

std::vector<std::string_view> Segments(std::string_view path) {
  std::vector<std::string_view> out;
  std::size_t i = 1;  // after the leading '/'
  while (i <= path.size()) {
    const std::size_t j = path.find('/', i);
    const std::size_t end = j == std::string_view::npos ? path.size() : j;
    out.push_back(path.substr(i, end - i));
    if (j == std::string_view::npos) break;
    i = j + 1;
  }
  return out;
}

bool IsParam(std::string_view segment) {
  return segment.size() > 2 && segment.front() == '{' && segment.back() == '}';
}

}  // namespace

std::string BearerToken(const http::Request& req, bool allow_query) {
  const std::string h = req.Header("authorization");
  constexpr std::string_view kScheme = "Bearer ";
  if (h.size() > kScheme.size() && h.compare(0, kScheme.size(), kScheme) == 0) {
    return h.substr(kScheme.size());
  }
  if (allow_query) {
    const auto it = req.query.find("token");
    if (it != req.query.end()) return it->second;
  }
  return "";
}

http::Response Unauthorized(const std::string& why) {
  http::Response r = http::Response::Error(401, why);
  r.headers["WWW-Authenticate"] = "Bearer";
  return r;
}

void ApiRouter::Add(ApiRoute route) {
  const std::string& t = route.path;
  if (t.empty() || t[0] != '/') {
    throw std::invalid_argument("route '" + t + "': a template must start with '/'");
  }
  for (std::string_view seg : Segments(t)) {
    if (seg.empty()) throw std::invalid_argument("route '" + t + "': empty segment");
    const bool braces = seg.find('{') != std::string_view::npos ||
                        seg.find('}') != std::string_view::npos;
    if (braces && !IsParam(seg)) {
      throw std::invalid_argument("route '" + t + "': malformed parameter '" + std::string(seg) +
                                  "'");
    }
  }
  for (const ApiRoute& r : routes_) {
    if (r.method == route.method && r.path == route.path) {
      throw std::invalid_argument("route " + route.method + " " + t + " added twice");
    }
  }
  routes_.push_back(std::move(route));
}

bool ApiRouter::Match(const std::string& templ, const std::string& path, PathParams* params) {
  if (path.empty() || path[0] != '/') return false;
  const auto want = Segments(templ);
  const auto have = Segments(path);
  if (want.size() != have.size()) return false;
  PathParams found;
  for (std::size_t i = 0; i < want.size(); ++i) {
    if (IsParam(want[i])) {
      if (have[i].empty()) return false;
      found[std::string(want[i].substr(1, want[i].size() - 2))] = std::string(have[i]);
    } else if (want[i] != have[i]) {
      return false;
    }
  }
  if (params) *params = std::move(found);
  return true;
}

std::optional<http::Response> ApiRouter::Check(const std::string& token, auth::Role role,
                                               auth::Principal* who) const {
  if (token.empty()) return Unauthorized("this route needs Authorization: Bearer TOKEN");
  const auto p = authenticate_(token);
  if (!p) return Unauthorized("the token is not valid (expired, revoked or unknown)");
  if (!auth::RoleAllows(p->role, role)) {
    return http::Response::Error(403, "role '" + auth::RoleName(p->role) +
                                          "' may not do this (needs " + auth::RoleName(role) +
                                          ")");
  }
  *who = *p;
  return std::nullopt;
}

http::Response ApiRouter::Dispatch(const http::Request& req) const {
  // HEAD is answered as GET (the server drops the body).
  const std::string method = req.method == "HEAD" ? "GET" : req.method;
  // Of the templates matching, the one with the most literal segments wins ("games/leaderboard"
  // before "games/{id}").
  const ApiRoute* best = nullptr;
  int best_literals = -1;
  PathParams best_params;
  bool other_method = false;
  for (const ApiRoute& r : routes_) {
    PathParams params;
    if (!Match(r.path, req.path, &params)) continue;
    if (r.method != method) {
      other_method = true;
      continue;
    }
    const int literals = static_cast<int>(Segments(r.path).size() - params.size());
    if (literals > best_literals) {
      best = &r;
      best_literals = literals;
      best_params = std::move(params);
    }
  }
  if (!best) {
    if (other_method) {
      return http::Response::Error(405, req.method + " is not allowed on " + req.path);
    }
    return http::Response::Error(404, "no route " + req.path);
  }
  Caller caller;
  if (best->role) {
    auth::Principal who;
    if (auto refused = Check(BearerToken(req), *best->role, &who)) return *refused;
    caller = who;
  }
  return best->handler(req, caller, best_params);
}

std::vector<std::string> ApiRouter::methods() const {
  std::set<std::string> m;
  for (const ApiRoute& r : routes_) m.insert(r.method);
  return {m.begin(), m.end()};
}

}  // namespace erz::fleetd
