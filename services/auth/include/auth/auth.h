// Who may use the fleet's API: roles, password hashing, bearer tokens, sign-in with a rate
// limit. The users and tokens themselves live in the Store (storage/records.h: User,
// AccessToken); this library decides what they mean. fleetd checks every request with an
// Authenticator; fleetctl's `users` and `tokens` commands create them.
//
// - Passwords are hashed with scrypt (OpenSSL's EVP_PBE_scrypt; memory-hard: N = 2^15, r = 8,
//   p = 1 is 32 MiB and ~0.1 s per hash) and a random 16-byte salt. The encoding names its
//   parameters, so stronger ones can come later without breaking stored hashes:
//     scrypt$<log2 N>$<r>$<p>$<salt, base64>$<32-byte key, base64>
// - Tokens are 32 random bytes (RAND_bytes) written as 64 hex digits; the Store keeps only
//   their SHA-256. A session (a login) expires; an API token (for a script) does not, unless
//   given a lifetime.
// - Comparisons of secrets are constant-time (CRYPTO_memcmp).
//
// Thread safety: the free functions are thread-safe; an Authenticator may be shared by threads
// (its rate limiter locks; the Store is thread-safe).
#pragma once

#include <cstdint>
#include <functional>
#include <map>
#include <mutex>
#include <optional>
#include <stdexcept>
#include <string>
#include <string_view>

#include "storage/store.h"

namespace erz::auth {

// Most to least allowed. A role may do what the roles below it may.
enum class Role { kAdmin, kOperator, kGamer, kViewer };

// "admin", "operator", "gamer", "viewer".
std::string RoleName(Role role);
// The role named `name`; std::invalid_argument naming it and the four roles otherwise.
Role ParseRole(std::string_view name);
// A stored token as people may see it: {"id" (the first 12 hex digits of its SHA-256, never
// more), "kind", "subject", "role", "created_unix_s", "expires_unix_s" (null: never)}.
nlohmann::json AccessTokenJson(const storage::AccessToken& token);
// True when `have` may act where `need` is required (admin >= operator >= gamer >= viewer).
bool RoleAllows(Role have, Role need);

// Passwords shorter than this are refused (std::invalid_argument) by HashPassword.
inline constexpr std::size_t kMinPasswordChars = 8;
// And longer than this (a bound on work for untrusted input).
inline constexpr std::size_t kMaxPasswordChars = 1024;

// The encoding above, with a fresh salt. Throws std::invalid_argument for a password outside
// [kMinPasswordChars, kMaxPasswordChars], std::runtime_error when OpenSSL fails.
std::string HashPassword(std::string_view password);
// True when `password` hashes to `encoded`; false for a wrong password and for an encoding
// that does not parse (never throws for bad input; a password over kMaxPasswordChars is false).
bool VerifyPassword(std::string_view password, std::string_view encoded);

// A new bearer token: 64 hex digits of 32 random bytes.
std::string NewToken();
// What the Store keeps of a token: its SHA-256, 64 lower-case hex digits.
std::string TokenHash(std::string_view token);
// `a == b` in time that depends only on their lengths.
bool ConstantTimeEqual(std::string_view a, std::string_view b);

// Failed sign-ins per key (a user name, an address): after max_failures within window_s the key
// is locked out for lockout_s; a success clears it. Keys are forgotten once idle, so the map
// stays bounded by the keys active within window_s + lockout_s.
struct LoginLimits {
  int max_failures = 5;
  double window_s = 60;
  double lockout_s = 60;
};

class LoginLimiter {
 public:
  explicit LoginLimiter(LoginLimits limits = {});
  // Seconds until `key` may try again; 0 when it may now.
  double RetryAfterS(const std::string& key, double now_s);
  void Failed(const std::string& key, double now_s);
  void Succeeded(const std::string& key);

 private:
  struct Entry {
    double first_s = 0;
    int failures = 0;
    double locked_until_s = 0;
  };
  void Forget(double now_s);
  LoginLimits limits_;
  std::mutex mu_;
  std::map<std::string, Entry> entries_;
  double last_forget_s_ = 0;
};

// Who a valid token belongs to.
struct Principal {
  std::string name;  // the user (session) or the API token's name
  Role role = Role::kViewer;
  std::string kind;  // "session" | "api"
};

struct Session {
  std::string token;  // give it to the client once; only its hash is stored
  Role role = Role::kViewer;
  double expires_unix_s = 0;
};

// Thrown by Login for a wrong name or password (one message for both: it does not tell which),
// and while the name is locked out (retry_after_s > 0).
struct LoginRefused : std::runtime_error {
  LoginRefused(const std::string& what, double retry_after_s)
      : std::runtime_error(what), retry_after_s(retry_after_s) {}
  double retry_after_s;
};

struct AuthenticatorOptions {
  double session_ttl_s = 12 * 3600;
  LoginLimits limits;
  // Unix seconds; empty: the wall clock.
  std::function<double()> clock;
};

class Authenticator {
 public:
  // `store` must outlive the Authenticator.
  Authenticator(storage::Store& store, AuthenticatorOptions options = {});

  // Checks the password and stores a new session. Throws LoginRefused (see above).
  Session Login(const std::string& name, std::string_view password);
  // The principal of `token`: a stored, unexpired token whose user (for a session) still
  // exists. nullopt otherwise.
  std::optional<Principal> Authenticate(std::string_view token);
  // Ends the session or revokes the API token `token`; false when it was not valid.
  bool Revoke(std::string_view token);
  // Creates an API token for a script named `name` (expires after ttl_s when given).
  std::string CreateApiToken(const std::string& name, Role role,
                             std::optional<double> ttl_s = std::nullopt);

 private:
  double Now() const;
  storage::Store& store_;
  AuthenticatorOptions options_;
  LoginLimiter limiter_;
  std::string dummy_hash_;  // verified against when the user does not exist (same time)
};

}  // namespace erz::auth
