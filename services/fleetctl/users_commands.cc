// fleetctl users add | list | remove, tokens create | list: the people and scripts that may use
// fleetd's API (auth/auth.h; stored in DATA's Store).
#include <pwd.h>
#include <unistd.h>

#include <cmath>
#include <cstdio>
#include <iostream>
#include <memory>
#include <nlohmann/json.hpp>
#include <stdexcept>
#include <string>

#include "auth/auth.h"
#include "commands.h"
#include "common/files.h"
#include "storage/store.h"

namespace erz::fleetctl {
namespace {

namespace fs = std::filesystem;

struct UsersArgs {
  std::string name;
  std::string role;
  std::string password_file;
  double ttl_s = 0;
  bool json = false;
};

// Who ran this command, for the audit log: "fleetctl:<login>" (the account on the Store's host).
std::string LocalActor() {
  const passwd* pw = ::getpwuid(::geteuid());
  return "fleetctl:" + std::string(pw && pw->pw_name ? pw->pw_name : std::to_string(::geteuid()));
}

// The password in `file`: its whole content less one trailing line break.
std::string ReadPassword(const std::string& file) {
  std::string p = ReadFile(file);
  if (!p.empty() && p.back() == '\n') p.pop_back();
  if (!p.empty() && p.back() == '\r') p.pop_back();
  return p;
}

int UsersAdd(const DataLocation& data, const UsersArgs& a) {
  const auth::Role role = auth::ParseRole(a.role);
  std::string hash;
  try {
    hash = auth::HashPassword(ReadPassword(a.password_file));
  } catch (const std::invalid_argument& e) {
    throw std::invalid_argument("users add: the password in " + a.password_file + ": " + e.what());
  }
  auto store = data.OpenStore();
  try {
    store->WithTransaction([&] {
      store->CreateUser({.name = a.name, .role = auth::RoleName(role), .password_hash = hash});
      store->AppendAudit({.actor = LocalActor(),
                          .action = "user.add",
                          .target = a.name,
                          .detail = {{"role", auth::RoleName(role)}}});
    });
  } catch (const storage::AlreadyExistsError&) {
    throw std::runtime_error("users add: there is a user '" + a.name + "' already");
  }
  std::printf("user '%s' added (%s)\n", a.name.c_str(), auth::RoleName(role).c_str());
  return 0;
}

int UsersList(const DataLocation& data, bool json) {
  auto store = data.OpenStore();
  const auto users = store->ListUsers();
  if (json) {
    nlohmann::json arr = nlohmann::json::array();
    for (const auto& u : users) {
      arr.push_back({{"name", u.name}, {"role", u.role}, {"created_unix_s", u.created_unix_s}});
    }
    std::cout << arr.dump() << std::endl;
    return 0;
  }
  std::printf("%-32s %-9s %s\n", "NAME", "ROLE", "CREATED");
  for (const auto& u : users) {
    std::printf("%-32s %-9s %s\n", u.name.c_str(), u.role.c_str(),
                IsoTime(u.created_unix_s).c_str());
  }
  std::printf("%zu user(s)\n", users.size());
  return 0;
}

int UsersRemove(const DataLocation& data, const std::string& name) {
  auto store = data.OpenStore();
  bool removed = false;
  store->WithTransaction([&] {
    removed = store->DeleteUser(name);
    if (removed) store->AppendAudit({.actor = LocalActor(), .action = "user.remove", .target = name});
  });
  if (!removed) {
    std::fprintf(stderr, "fleetctl: users remove: no user '%s'\n", name.c_str());
    return 1;
  }
  std::printf("user '%s' removed; its sessions ended\n", name.c_str());
  return 0;
}

int TokensCreate(const DataLocation& data, const UsersArgs& a) {
  const auth::Role role = auth::ParseRole(a.role);
  auto store = data.OpenStore();
  auth::Authenticator authn(*store);
  const std::string token = authn.CreateApiToken(
      a.name, role, a.ttl_s > 0 ? std::optional<double>(a.ttl_s) : std::nullopt);
  store->AppendAudit({.actor = LocalActor(),
                      .action = "token.create",
                      .target = a.name,
                      .detail = {{"role", auth::RoleName(role)}}});
  // The token on stdout alone (for scripts: TOKEN=$(fleetctl tokens create ...)); it is shown
  // this once: only its hash is kept.
  std::cout << token << std::endl;
  std::fprintf(stderr, "API token for '%s' (%s) created; store it now, it is not shown again\n",
               a.name.c_str(), auth::RoleName(role).c_str());
  return 0;
}

int TokensList(const DataLocation& data, bool json) {
  auto store = data.OpenStore();
  const auto tokens = store->ListAccessTokens();
  if (json) {
    nlohmann::json arr = nlohmann::json::array();
    for (const auto& t : tokens) arr.push_back(auth::AccessTokenJson(t));
    std::cout << arr.dump() << std::endl;
    return 0;
  }
  std::printf("%-12s %-8s %-24s %-9s %-24s %s\n", "ID", "KIND", "SUBJECT", "ROLE", "CREATED",
              "EXPIRES");
  for (const auto& t : tokens) {
    std::printf("%-12s %-8s %-24s %-9s %-24s %s\n", t.hash.substr(0, 12).c_str(), t.kind.c_str(),
                t.subject.c_str(), t.role.c_str(), IsoTime(t.created_unix_s).c_str(),
                std::isnan(t.expires_unix_s) ? "never" : IsoTime(t.expires_unix_s).c_str());
  }
  std::printf("%zu token(s) (ID: the first digits of the token's SHA-256)\n", tokens.size());
  return 0;
}

}  // namespace

Runner AddUsersCommands(CLI::App& app) {
  auto a = std::make_shared<UsersArgs>();
  const std::string roles = "admin, operator, gamer or viewer";

  CLI::App* users = app.add_subcommand("users", "people who sign in to fleetd");
  users->require_subcommand(1);
  CLI::App* add = users->add_subcommand("add", "add a user");
  add->add_option("NAME", a->name, "user name")->required();
  add->add_option("--role", a->role, roles)->required();
  add->add_option("--password-file", a->password_file,
                  "a file holding the password (at least 8 characters; one trailing newline is "
                  "dropped)")
      ->required();
  CLI::App* list = users->add_subcommand("list", "list users");
  list->add_flag("--json", a->json, "print JSON");
  CLI::App* remove = users->add_subcommand("remove", "remove a user (ends its sessions)");
  remove->add_option("NAME", a->name, "user name")->required();

  CLI::App* tokens = app.add_subcommand("tokens", "API tokens for scripts");
  tokens->require_subcommand(1);
  CLI::App* create = tokens->add_subcommand("create", "create an API token; prints it once");
  create->add_option("NAME", a->name, "what the token is for (e.g. nightly-eval)")->required();
  create->add_option("--role", a->role, roles)->required();
  create->add_option("--ttl-s", a->ttl_s, "expire after this many seconds (default: never)")
      ->check(CLI::PositiveNumber);
  CLI::App* tlist = tokens->add_subcommand("list", "list API tokens and sessions");
  tlist->add_flag("--json", a->json, "print JSON");

  return [=](const DataLocation& data) -> std::optional<int> {
    if (*add) return UsersAdd(data, *a);
    if (*list) return UsersList(data, a->json);
    if (*remove) return UsersRemove(data, a->name);
    if (*create) return TokensCreate(data, *a);
    if (*tlist) return TokensList(data, a->json);
    return std::nullopt;
  };
}

}  // namespace erz::fleetctl
