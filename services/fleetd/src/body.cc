// Strict JSON body fields (body.h).
#include "body.h"

#include <cmath>
#include <cstdio>

namespace erz::fleetd::body {
namespace {

std::string Quote(std::string_view key) { return "'" + std::string(key) + "'"; }

std::string Fmt(double v) {
  char buf[32];
  std::snprintf(buf, sizeof buf, "%g", v);
  return buf;
}

const Json* Find(const Json& o, std::string_view key) {
  const auto it = o.find(key);
  return it == o.end() ? nullptr : &*it;
}

}  // namespace

const Json& Object(const Json& j, std::string_view what,
                   std::initializer_list<std::string_view> allowed) {
  if (!j.is_object()) {
    throw http::BadRequest(std::string(what) + " must be a JSON object, got " + j.type_name());
  }
  for (const auto& [k, v] : j.items()) {
    bool known = false;
    for (std::string_view a : allowed) known = known || k == a;
    if (!known) {
      std::string list;
      for (std::string_view a : allowed) list += (list.empty() ? "" : ", ") + std::string(a);
      throw http::BadRequest(std::string(what) + ": unknown field " + Quote(k) +
                             " (expected: " + list + ")");
    }
  }
  return j;
}

Json Object(const http::Request& req, std::initializer_list<std::string_view> allowed) {
  Json j = req.JsonBody();
  Object(j, "the body", allowed);
  return j;
}

std::string String(const Json& o, std::string_view key, std::size_t max_chars) {
  const Json* v = Find(o, key);
  if (!v || !v->is_string()) throw http::BadRequest(Quote(key) + " must be a string");
  const auto& s = v->get_ref<const std::string&>();
  if (s.empty() || s.size() > max_chars) {
    throw http::BadRequest(Quote(key) + " must have 1 to " + std::to_string(max_chars) +
                           " characters");
  }
  return s;
}

bool IsId(std::string_view s) {
  if (s.empty() || s.size() > 64) return false;
  for (char c : s) {
    const bool ok = (c >= 'a' && c <= 'z') || (c >= 'A' && c <= 'Z') || (c >= '0' && c <= '9') ||
                    c == '.' || c == '_' || c == ':' || c == '-';
    if (!ok) return false;
  }
  return true;
}

std::string Id(const Json& o, std::string_view key) {
  std::string s = String(o, key, 64);
  if (!IsId(s)) {
    throw http::BadRequest(Quote(key) + " must be 1 to 64 of A-Z a-z 0-9 . _ : -");
  }
  return s;
}

std::optional<double> OptNumber(const Json& o, std::string_view key, double lo, double hi) {
  const Json* v = Find(o, key);
  if (!v) return std::nullopt;
  if (!v->is_number()) throw http::BadRequest(Quote(key) + " must be a number");
  const double d = v->get<double>();
  if (!std::isfinite(d) || d < lo || d > hi) {
    throw http::BadRequest(Quote(key) + " must be within [" + Fmt(lo) + ", " + Fmt(hi) +
                           "], got " + v->dump());
  }
  return d;
}

double Number(const Json& o, std::string_view key, double lo, double hi) {
  const auto d = OptNumber(o, key, lo, hi);
  if (!d) throw http::BadRequest(Quote(key) + " is required (a number)");
  return *d;
}

bool OptBool(const Json& o, std::string_view key, bool fallback) {
  const Json* v = Find(o, key);
  if (!v) return fallback;
  if (!v->is_boolean()) throw http::BadRequest(Quote(key) + " must be true or false");
  return v->get<bool>();
}

const Json& Array(const Json& o, std::string_view key, std::size_t min, std::size_t max) {
  const Json* v = Find(o, key);
  if (!v || !v->is_array()) throw http::BadRequest(Quote(key) + " must be an array");
  if (v->size() < min || v->size() > max) {
    throw http::BadRequest(Quote(key) + " must have " + std::to_string(min) + " to " +
                           std::to_string(max) + " elements, got " + std::to_string(v->size()));
  }
  return *v;
}

}  // namespace erz::fleetd::body
