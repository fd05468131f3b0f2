// fleetd's API routes: one table of (method, path template, role, handler) that the server
// dispatches on and that the OpenAPI check compares with proto/fleetd-openapi.json.
//
// A template is a path whose segments are literals or "{name}" (one non-empty segment, handed
// to the handler in PathParams). Dispatch authenticates first: a route with a role needs
// "Authorization: Bearer TOKEN" (401 without a valid one, with WWW-Authenticate; 403 when the
// token's role may not act); a route without one is public (login, the API document). A path no
// template matches answers 404; one that matches only under another method 405.
#pragma once

#include <functional>
#include <map>
#include <optional>
#include <string>
#include <vector>

#include "auth/auth.h"
#include "common/http.h"

namespace erz::fleetd {

using PathParams = std::map<std::string, std::string>;

// Who is calling; nullopt on a public route.
using Caller = std::optional<auth::Principal>;

using ApiHandler =
    std::function<http::Response(const http::Request&, const Caller&, const PathParams&)>;

struct ApiRoute {
  std::string method;               // "GET", "POST", "DELETE"
  std::string path;                 // a template, e.g. "/api/v1/robots/{id}/camera"
  std::optional<auth::Role> role;   // the least role that may call it; nullopt: public
  ApiHandler handler;
};

// The bearer token of a request: "Authorization: Bearer TOKEN", or (when `allow_query`) the
// query parameter "token" (for the WebSocket, which browsers cannot give headers); "" if none.
std::string BearerToken(const http::Request& req, bool allow_query = false);

// 401 with "WWW-Authenticate: Bearer" and {"detail": why}.
http::Response Unauthorized(const std::string& why);

class ApiRouter {
 public:
  using Authenticate = std::function<std::optional<auth::Principal>(const std::string& token)>;

  explicit ApiRouter(Authenticate authenticate) : authenticate_(std::move(authenticate)) {}

  // Throws std::invalid_argument for a template that is not absolute, has an empty segment or
  // a malformed "{name}", or repeats a (method, template) already added.
  void Add(ApiRoute route);

  // Authenticates, matches and runs the handler (see the top of this file).
  http::Response Dispatch(const http::Request& req) const;

  // Whether `path` matches `templ`; fills `params` when it does.
  static bool Match(const std::string& templ, const std::string& path, PathParams* params);

  // The authentication and role check of a route needing `role`: nullopt and the principal when
  // allowed, else the 401 or 403 to answer.
  std::optional<http::Response> Check(const std::string& token, auth::Role role,
                                      auth::Principal* who) const;

  const std::vector<ApiRoute>& routes() const { return routes_; }
  // The distinct methods of the routes (each is registered with the HTTP server once).
  std::vector<std::string> methods() const;

 private:
  Authenticate authenticate_;
  std::vector<ApiRoute> routes_;
};

}  // namespace erz::fleetd
