// Roles, scrypt password hashes, tokens and sign-in (auth/auth.h), on OpenSSL.
#include "auth/auth.h"

#include <openssl/crypto.h>
#include <openssl/evp.h>
#include <openssl/rand.h>

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdio>
#include <vector>

#include "common/base64.h"
#include "common/clock.h"
#include "common/sha256.h"

namespace erz::auth {
namespace {

constexpr int kLogN = 15;  // N = 32768
constexpr int kR = 8;
constexpr int kP = 1;
constexpr std::size_t kSaltBytes = 16;
constexpr std::size_t kKeyBytes = 32;
// Bounds on the parameters a stored hash may name (a hash is data, not a reason to use 4 GiB).
constexpr int kMaxLogN = 20;
constexpr int kMaxR = 16;
constexpr int kMaxP = 4;

std::string RandomBytes(std::size_t n) {
  std::string out(n, '\0');
  if (RAND_bytes(reinterpret_cast<unsigned char*>(out.data()), static_cast<int>(n)) != 1) {
    throw std::runtime_error("auth: RAND_bytes failed");
  }
  return out;
}

// scrypt of (password, salt); nullopt when OpenSSL refuses (e.g. out of memory).
std::optional<std::string> Scrypt(std::string_view password, std::string_view salt, int log_n,
                                  int r, int p) {
  std::string key(kKeyBytes, '\0');
  const std::uint64_t n = std::uint64_t{1} << log_n;
  // maxmem: what N, r and p need (128 * N * r * p bytes) plus headroom.
  const std::uint64_t maxmem =
      128 * n * static_cast<std::uint64_t>(r) * static_cast<std::uint64_t>(p) + (1 << 20);
  if (EVP_PBE_scrypt(password.data(), password.size(),
                     reinterpret_cast<const unsigned char*>(salt.data()), salt.size(), n,
                     static_cast<std::uint64_t>(r), static_cast<std::uint64_t>(p), maxmem,
                     reinterpret_cast<unsigned char*>(key.data()), key.size()) != 1) {
    return std::nullopt;
  }
  return key;
}

std::vector<std::string_view> Split(std::string_view s, char sep) {
  std::vector<std::string_view> out;
  std::size_t start = 0;
  while (true) {
    const std::size_t end = s.find(sep, start);
    out.push_back(s.substr(start, end == std::string_view::npos ? end : end - start));
    if (end == std::string_view::npos) return out;
    start = end + 1;
  }
}

std::optional<int> SmallInt(std::string_view s) {
  if (s.empty() || s.size() > 3) return std::nullopt;
  int v = 0;
  for (char c : s) {
    if (c < '0' || c > '9') return std::nullopt;
    v = v * 10 + (c - '0');
  }
  return v;
}

}  // namespace

std::string RoleName(Role role) {
  switch (role) {
    case Role::kAdmin:
      return "admin";
    case Role::kOperator:
      return "operator";
    case Role::kGamer:
      return "gamer";
    case Role::kViewer:
      return "viewer";
  }
  return "viewer";
}

Role ParseRole(std::string_view name) {
  for (Role r : {Role::kAdmin, Role::kOperator, Role::kGamer, Role::kViewer}) {
    if (name == RoleName(r)) return r;
  }
  throw std::invalid_argument("unknown role '" + std::string(name) +
                              "'; expected one of admin, operator, gamer, viewer");
}

bool RoleAllows(Role have, Role need) { return static_cast<int>(have) <= static_cast<int>(need); }

nlohmann::json AccessTokenJson(const storage::AccessToken& t) {
  return {{"id", t.hash.substr(0, 12)},
          {"kind", t.kind},
          {"subject", t.subject},
          {"role", t.role},
          {"created_unix_s", t.created_unix_s},
          {"expires_unix_s",
           std::isnan(t.expires_unix_s) ? nlohmann::json(nullptr) : nlohmann::json(t.expires_unix_s)}};
}

std::string HashPassword(std::string_view password) {
  if (password.size() < kMinPasswordChars) {
    throw std::invalid_argument("a password needs at least " + std::to_string(kMinPasswordChars) +
                                " characters");
  }
  if (password.size() > kMaxPasswordChars) {
    throw std::invalid_argument("a password may have at most " + std::to_string(kMaxPasswordChars) +
                                " characters");
  }
  const std::string salt = RandomBytes(kSaltBytes);
  const auto key = Scrypt(password, salt, kLogN, kR, kP);
  if (!key) throw std::runtime_error("auth: scrypt failed");
  return "scrypt$" + std::to_string(kLogN) + "$" + std::to_string(kR) + "$" + std::to_string(kP) +
         "$" + Base64Encode(salt) + "$" + Base64Encode(*key);
}

bool VerifyPassword(std::string_view password, std::string_view encoded) {
  if (password.size() > kMaxPasswordChars) return false;
  const auto parts = Split(encoded, '$');
  if (parts.size() != 6 || parts[0] != "scrypt") return false;
  const auto log_n = SmallInt(parts[1]), r = SmallInt(parts[2]), p = SmallInt(parts[3]);
  if (!log_n || !r || !p || *log_n < 1 || *log_n > kMaxLogN || *r < 1 || *r > kMaxR || *p < 1 ||
      *p > kMaxP) {
    return false;
  }
  std::string salt, want;
  try {
    salt = Base64Decode(parts[4]);
    want = Base64Decode(parts[5]);
  } catch (const std::exception&) {
    return false;
  }
  if (salt.empty() || want.size() != kKeyBytes) return false;
  const auto got = Scrypt(password, salt, *log_n, *r, *p);
  return got && ConstantTimeEqual(*got, want);
}

std::string NewToken() {
  const std::string bytes = RandomBytes(32);
  std::string hex;
  hex.reserve(64);
  char buf[3];
  for (unsigned char c : bytes) {
    std::snprintf(buf, sizeof buf, "%02x", c);
    hex += buf;
  }
  return hex;
}

std::string TokenHash(std::string_view token) { return Sha256Hex(token); }

bool ConstantTimeEqual(std::string_view a, std::string_view b) {
  if (a.size() != b.size()) return false;
  return a.empty() || CRYPTO_memcmp(a.data(), b.data(), a.size()) == 0;
}

// ---- LoginLimiter ----

LoginLimiter::LoginLimiter(LoginLimits limits) : limits_(limits) {
  if (limits_.max_failures < 1 || !(limits_.window_s > 0) || !(limits_.lockout_s > 0)) {
    throw std::invalid_argument("LoginLimiter: max_failures, window_s and lockout_s must be > 0");
  }
}

double LoginLimiter::RetryAfterS(const std::string& key, double now_s) {
  std::lock_guard lock(mu_);
  Forget(now_s);
  const auto it = entries_.find(key);
  if (it == entries_.end()) return 0;
  return std::max(0.0, it->second.locked_until_s - now_s);
}

void LoginLimiter::Failed(const std::string& key, double now_s) {
  std::lock_guard lock(mu_);
  Entry& e = entries_[key];
  if (e.failures == 0 || now_s - e.first_s > limits_.window_s) {
    e.first_s = now_s;
    e.failures = 0;
  }
  if (++e.failures >= limits_.max_failures) {
    e.locked_until_s = now_s + limits_.lockout_s;
    e.failures = 0;
  }
}

void LoginLimiter::Succeeded(const std::string& key) {
  std::lock_guard lock(mu_);
  entries_.erase(key);
}

void LoginLimiter::Forget(double now_s) {
  if (now_s - last_forget_s_ < limits_.window_s) return;
  last_forget_s_ = now_s;
  std::erase_if(entries_, [&](const auto& kv) {
    return kv.second.locked_until_s <= now_s && now_s - kv.second.first_s > limits_.window_s;
  });
}

// ---- Authenticator ----

Authenticator::Authenticator(storage::Store& store, AuthenticatorOptions options)
    : store_(store), options_(std::move(options)), limiter_(options_.limits) {
  if (!(options_.session_ttl_s > 0) || !std::isfinite(options_.session_ttl_s)) {
    throw std::invalid_argument("Authenticator: session_ttl_s must be positive");
  }
  dummy_hash_ = HashPassword(NewToken());
}

double Authenticator::Now() const { return options_.clock ? options_.clock() : NowUnixS(); }

Session Authenticator::Login(const std::string& name, std::string_view password) {
  const double now = Now();
  if (const double wait = limiter_.RetryAfterS(name, now); wait > 0) {
    throw LoginRefused("too many failed sign-ins for '" + name + "'; try again later", wait);
  }
  const auto user = store_.GetUser(name);
  // A missing user costs the same scrypt as a wrong password.
  const bool ok = VerifyPassword(password, user ? user->password_hash : dummy_hash_) && user;
  if (!ok) {
    limiter_.Failed(name, now);
    throw LoginRefused("wrong user name or password", 0);
  }
  limiter_.Succeeded(name);
  Session s;
  s.token = NewToken();
  s.role = ParseRole(user->role);
  s.expires_unix_s = now + options_.session_ttl_s;
  store_.CreateAccessToken({.hash = TokenHash(s.token),
                            .kind = "session",
                            .subject = user->name,
                            .role = user->role,
                            .created_unix_s = now,
                            .expires_unix_s = s.expires_unix_s});
  return s;
}

std::optional<Principal> Authenticator::Authenticate(std::string_view token) {
  if (token.size() != 64) return std::nullopt;
  const auto t = store_.GetAccessToken(TokenHash(token));
  if (!t) return std::nullopt;
  if (!std::isnan(t->expires_unix_s) && !(Now() < t->expires_unix_s)) return std::nullopt;
  Principal p{.name = t->subject, .role = ParseRole(t->role), .kind = t->kind};
  if (t->kind == "session") {
    // A user removed (or changed role) since: the session no longer speaks for them.
    const auto user = store_.GetUser(t->subject);
    if (!user || user->role != t->role) return std::nullopt;
  }
  return p;
}

bool Authenticator::Revoke(std::string_view token) {
  if (!Authenticate(token)) return false;
  return store_.DeleteAccessToken(TokenHash(token));
}

std::string Authenticator::CreateApiToken(const std::string& name, Role role,
                                          std::optional<double> ttl_s) {
  if (ttl_s && !(*ttl_s > 0 && std::isfinite(*ttl_s))) {
    throw std::invalid_argument("an API token's lifetime must be positive");
  }
  const double now = Now();
  const std::string token = NewToken();
  store_.CreateAccessToken({.hash = TokenHash(token),
                            .kind = "api",
                            .subject = name,
                            .role = RoleName(role),
                            .created_unix_s = now,
                            .expires_unix_s = ttl_s ? now + *ttl_s : storage::kUnknownTime});
  return token;
}

}  // namespace erz::auth
