// Roles, password hashes, tokens, the sign-in rate limit and the Authenticator over a real
// Store in a temp dir (auth/auth.h).
#include "auth/auth.h"

#include <gtest/gtest.h>
#include <unistd.h>

#include <filesystem>
#include <set>
#include <string>

namespace erz::auth {
namespace {

namespace fs = std::filesystem;

TEST(RoleTest, NamesParseAndOrder) {
  for (Role r : {Role::kAdmin, Role::kOperator, Role::kGamer, Role::kViewer}) {
    EXPECT_EQ(ParseRole(RoleName(r)), r);
  }
  EXPECT_THROW(ParseRole("root"), std::invalid_argument);
  EXPECT_THROW(ParseRole("Admin"), std::invalid_argument);
  EXPECT_TRUE(RoleAllows(Role::kAdmin, Role::kOperator));
  EXPECT_TRUE(RoleAllows(Role::kOperator, Role::kGamer));
  EXPECT_TRUE(RoleAllows(Role::kGamer, Role::kGamer));
  EXPECT_FALSE(RoleAllows(Role::kGamer, Role::kOperator));
  EXPECT_FALSE(RoleAllows(Role::kViewer, Role::kGamer));
}

TEST(PasswordTest, HashVerifiesOnlyItsPasswordAndIsSalted) {
  const std::string h = HashPassword("correct horse");
  EXPECT_EQ(h.rfind("scrypt$15$8$1$", 0), 0u) << h;
  EXPECT_EQ(h.find("correct"), std::string::npos);
  EXPECT_TRUE(VerifyPassword("correct horse", h));
  EXPECT_FALSE(VerifyPassword("correct horsE", h));
  EXPECT_FALSE(VerifyPassword("", h));
  EXPECT_NE(HashPassword("correct horse"), h) << "a fresh salt each time";
  EXPECT_THROW(HashPassword("short"), std::invalid_argument);
  EXPECT_THROW(HashPassword(std::string(kMaxPasswordChars + 1, 'x')), std::invalid_argument);
}

TEST(PasswordTest, MalformedOrHostileEncodingsAreFalseNotErrors) {
  const std::string h = HashPassword("correct horse");
  const std::string tail = h.substr(h.find('$', 14));  // "$<salt>$<key>"
  for (const std::string& bad :
       {std::string(""), std::string("scrypt"), std::string("bcrypt$15$8$1") + tail,
        std::string("scrypt$40$8$1") + tail,  // N = 2^40: refused, not attempted
        std::string("scrypt$15$99$1") + tail, std::string("scrypt$x$8$1") + tail,
        std::string("scrypt$15$8$1$!!!$???"), h.substr(0, h.size() - 4), h + "$extra"}) {
    EXPECT_FALSE(VerifyPassword("correct horse", bad)) << bad;
  }
}

TEST(TokenTest, RandomHexAndHashedForStorage) {
  std::set<std::string> seen;
  for (int i = 0; i < 100; ++i) {
    const std::string t = NewToken();
    ASSERT_EQ(t.size(), 64u);
    EXPECT_EQ(t.find_first_not_of("0123456789abcdef"), std::string::npos) << t;
    EXPECT_TRUE(seen.insert(t).second);
    EXPECT_EQ(TokenHash(t).size(), 64u);
    EXPECT_NE(TokenHash(t), t);
  }
  EXPECT_TRUE(ConstantTimeEqual("abc", "abc"));
  EXPECT_FALSE(ConstantTimeEqual("abc", "abd"));
  EXPECT_FALSE(ConstantTimeEqual("abc", "abcd"));
  EXPECT_TRUE(ConstantTimeEqual("", ""));
}

TEST(LoginLimiterTest, LocksOutAfterRepeatedFailuresAndForgives) {
  LoginLimiter l({.max_failures = 3, .window_s = 10, .lockout_s = 30});
  EXPECT_EQ(l.RetryAfterS("ann", 0), 0);
  l.Failed("ann", 0);
  l.Failed("ann", 1);
  EXPECT_EQ(l.RetryAfterS("ann", 2), 0);
  l.Failed("ann", 2);
  EXPECT_DOUBLE_EQ(l.RetryAfterS("ann", 2), 30);
  EXPECT_DOUBLE_EQ(l.RetryAfterS("ann", 22), 10);
  EXPECT_EQ(l.RetryAfterS("bob", 2), 0) << "per key";
  EXPECT_EQ(l.RetryAfterS("ann", 33), 0);
  // Failures further apart than the window do not add up.
  l.Failed("cat", 100);
  l.Failed("cat", 115);
  l.Failed("cat", 130);
  EXPECT_EQ(l.RetryAfterS("cat", 130), 0);
  l.Failed("dan", 0);
  l.Failed("dan", 1);
  l.Succeeded("dan");
  l.Failed("dan", 2);
  EXPECT_EQ(l.RetryAfterS("dan", 2), 0) << "a success clears the count";
  EXPECT_THROW(LoginLimiter({.max_failures = 0}), std::invalid_argument);
}

class AuthenticatorTest : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = fs::temp_directory_path() /
           ("erz_auth_test_" + std::to_string(::getpid()) + "_" +
            ::testing::UnitTest::GetInstance()->current_test_info()->name());
    fs::remove_all(dir_);
    store_ = storage::OpenStore(dir_, {.clock = [this] { return now_; }});
    store_->CreateUser(
        {.name = "olga", .role = "operator", .password_hash = HashPassword("olga's password")});
  }
  void TearDown() override {
    store_.reset();
    fs::remove_all(dir_);
  }
  AuthenticatorOptions Options() {
    AuthenticatorOptions o;
    o.session_ttl_s = 100;
    o.limits = {.max_failures = 3, .window_s = 60, .lockout_s = 60};
    o.clock = [this] { return now_; };
    return o;
  }
  double now_ = 1.7e9;
  fs::path dir_;
  std::unique_ptr<storage::Store> store_;
};

TEST_F(AuthenticatorTest, LoginGivesAnExpiringSessionStoredOnlyAsItsHash) {
  Authenticator a(*store_, Options());
  const Session s = a.Login("olga", "olga's password");
  EXPECT_EQ(s.role, Role::kOperator);
  EXPECT_DOUBLE_EQ(s.expires_unix_s, now_ + 100);
  const auto p = a.Authenticate(s.token);
  ASSERT_TRUE(p);
  EXPECT_EQ(p->name, "olga");
  EXPECT_EQ(p->role, Role::kOperator);
  EXPECT_EQ(p->kind, "session");
  for (const auto& t : store_->ListAccessTokens()) EXPECT_NE(t.hash, s.token);
  EXPECT_TRUE(store_->GetAccessToken(TokenHash(s.token)));
  now_ += 100;
  EXPECT_FALSE(a.Authenticate(s.token)) << "expired";
  EXPECT_EQ(store_->DeleteExpiredAccessTokens(now_ + 1), 1);
}

TEST_F(AuthenticatorTest, WrongPasswordsAreRefusedAlikeAndRateLimited) {
  Authenticator a(*store_, Options());
  std::string unknown_msg, wrong_msg;
  try {
    a.Login("nobody", "whatever password");
  } catch (const LoginRefused& e) {
    unknown_msg = e.what();
  }
  try {
    a.Login("olga", "not her password");
  } catch (const LoginRefused& e) {
    wrong_msg = e.what();
  }
  EXPECT_FALSE(wrong_msg.empty());
  EXPECT_EQ(unknown_msg, wrong_msg) << "a refusal does not tell which part was wrong";
  EXPECT_THROW(a.Login("olga", "not her password"), LoginRefused);
  EXPECT_THROW(a.Login("olga", "not her password"), LoginRefused);
  // Locked now: even the right password is refused until the lockout ends.
  try {
    a.Login("olga", "olga's password");
    FAIL() << "signed in while locked out";
  } catch (const LoginRefused& e) {
    EXPECT_GT(e.retry_after_s, 0);
  }
  now_ += 61;
  EXPECT_NO_THROW(a.Login("olga", "olga's password"));
  EXPECT_TRUE(store_->ListAccessTokens().size() == 1) << "no session for a refused sign-in";
}

TEST_F(AuthenticatorTest, ApiTokensRevocationAndRemovedUsers) {
  Authenticator a(*store_, Options());
  const std::string api = a.CreateApiToken("nightly-eval", Role::kViewer);
  auto p = a.Authenticate(api);
  ASSERT_TRUE(p);
  EXPECT_EQ(p->kind, "api");
  EXPECT_EQ(p->role, Role::kViewer);
  now_ += 1e6;
  EXPECT_TRUE(a.Authenticate(api)) << "an API token does not expire unless given a lifetime";
  const std::string brief = a.CreateApiToken("ci", Role::kOperator, 10.0);
  now_ += 11;
  EXPECT_FALSE(a.Authenticate(brief));
  EXPECT_TRUE(a.Revoke(api));
  EXPECT_FALSE(a.Authenticate(api));
  EXPECT_FALSE(a.Revoke(api));

  const Session s = a.Login("olga", "olga's password");
  ASSERT_TRUE(a.Authenticate(s.token));
  EXPECT_TRUE(store_->DeleteUser("olga"));
  EXPECT_FALSE(a.Authenticate(s.token)) << "the user's sessions end with the user";
  EXPECT_FALSE(a.Authenticate("")) << "empty";
  EXPECT_FALSE(a.Authenticate(std::string(64, 'z'))) << "unknown";
  EXPECT_FALSE(a.Authenticate(std::string(100000, 'a'))) << "oversized";
}

}  // namespace
}  // namespace erz::auth
