// fleetd as a process on loopback: sign-in, 401 without a valid token, 403 for a role that may
// not act, the login rate limit, malformed and oversized bodies refused, and a robot heard on
// DDS (dds-probe publishes its RobotState) shown by GET /api/v1/robots.
#include <gtest/gtest.h>
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <filesystem>
#include <fstream>
#include <map>
#include <optional>
#include <random>
#include <set>
#include <string>
#include <thread>

#include "child_process.h"
#include "common/http.h"
#include "it_env.h"

namespace erz::it::fleetd_test {
namespace {

namespace fs = std::filesystem;
using namespace std::chrono_literals;
using erz::testing::ChildOptions;
using erz::testing::ChildProcess;
using erz::testing::kBin;
using erz::testing::kLoopback;
using erz::testing::RunShell;
using erz::testing::ShellQuote;
using erz::testing::UniqueTag;
using Json = nlohmann::json;

class FleetdTest : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = fs::temp_directory_path() / ("fleetd_it_" + std::to_string(::getpid()) + "_" +
                                        std::to_string(std::random_device{}()));
    fs::create_directories(dir_);
    std::ofstream(dir_ / "pw") << "a long enough password\n";
    for (const auto& [name, role] :
         {std::pair{"ann", "admin"}, std::pair{"olga", "operator"}, std::pair{"gus", "gamer"},
          std::pair{"vic", "viewer"}}) {
      ASSERT_EQ(Fleetctl(std::string("users add ") + name + " --role " + role +
                         " --password-file " + ShellQuote(dir_ / "pw"))
                    .rc,
                0);
    }
    StartFleetd({});
  }
  // (Re)starts fleetd on the test's data dir with `extra` arguments.
  void StartFleetd(const std::vector<std::string>& extra) {
    if (fleetd_.running()) ASSERT_EQ(fleetd_.Terminate(10s), 0);
    ChildOptions o;
    o.capture_stdout = true;
    o.unset_env = {"CYCLONEDDS_URI"};
    o.env = {{"ERZ_DDS_TAG", tag_}};
    std::vector<std::string> argv = {kBin + "/fleetd", "--data", (dir_ / "data").string(),
                                     "--port", "0", "--dds-config", kLoopback.string(),
                                     "--log-level", "warn"};
    argv.insert(argv.end(), extra.begin(), extra.end());
    fleetd_.Start(argv, o);
    std::string out;
    ASSERT_TRUE(fleetd_.WaitForLine("fleetd ready on port ", 30s, &out)) << out;
    const std::string line = out.substr(out.find("fleetd ready on port "));
    port_ = std::stoi(line.substr(std::string("fleetd ready on port ").size()));
    // With --tls-cert the test's certificate is also the client's trust anchor.
    const auto cert = std::find(extra.begin(), extra.end(), "--tls-cert");
    if (cert != extra.end()) {
      client_.emplace("https://127.0.0.1:" + std::to_string(port_),
                      http::ClientOptions{.ca_file = *(cert + 1)});
    } else {
      client_.emplace("http://127.0.0.1:" + std::to_string(port_));
    }
  }
  void TearDown() override {
    EXPECT_EQ(fleetd_.Terminate(10s), 0) << "fleetd stops cleanly on SIGTERM";
    std::error_code ec;
    fs::remove_all(dir_, ec);
  }
  erz::testing::ShellResult Fleetctl(const std::string& args) {
    return RunShell(ShellQuote(kBin + "/fleetctl") + " --data " + ShellQuote(dir_ / "data") + " " +
                    args);
  }
  std::string Login(const std::string& user) {
    const auto r = client_->Post("/api/v1/login",
                                 {{"username", user}, {"password", "a long enough password"}});
    EXPECT_EQ(r.status, 200) << r.body;
    const Json j = Json::parse(r.body);
    EXPECT_GT(j["expires_unix_s"].get<double>(), 0);
    return j["token"];
  }
  static std::map<std::string, std::string> Bearer(const std::string& token) {
    return {{"Authorization", "Bearer " + token}};
  }
  // The actions in the audit log.
  std::set<std::string> ApiAuditActions(const std::string& admin_token) {
    std::set<std::string> out;
    for (const Json& a : Json::parse(client_->Get("/api/v1/audit", Bearer(admin_token)).body))
      out.insert(a["action"].get<std::string>());
    return out;
  }

  std::string tag_ = UniqueTag("fleetd-it");
  fs::path dir_;
  ChildProcess fleetd_;
  int port_ = 0;
  std::optional<http::Client> client_;
};

TEST_F(FleetdTest, SignInRolesAndTokens) {
  // Every route but login answers 401 without a valid token.
  for (const char* route : {"/api/v1/me", "/api/v1/robots", "/api/v1/robots/r1", "/api/v1/episodes",
                            "/api/v1/episodes/x", "/api/v1/jobs", "/api/v1/users"}) {
    const auto none = client_->Get(route);
    EXPECT_EQ(none.status, 401) << route;
    EXPECT_EQ(none.headers.count("www-authenticate"), 1u) << route;
    EXPECT_EQ(client_->Get(route, Bearer(std::string(64, 'a'))).status, 401) << route;
    EXPECT_EQ(client_->Get(route, {{"Authorization", "Basic YW5uOng="}}).status, 401) << route;
  }
  EXPECT_EQ(client_->Post("/api/v1/logout", Json::object()).status, 401);

  const std::string vic = Login("vic"), ann = Login("ann");
  const auto me = client_->Get("/api/v1/me", Bearer(vic));
  ASSERT_EQ(me.status, 200) << me.body;
  EXPECT_EQ(Json::parse(me.body)["role"], "viewer");
  EXPECT_EQ(client_->Get("/api/v1/episodes", Bearer(vic)).status, 200);
  EXPECT_EQ(client_->Get("/api/v1/jobs", Bearer(vic)).status, 200);
  EXPECT_EQ(client_->Get("/api/v1/episodes/none", Bearer(vic)).status, 404);
  // Users are for admins.
  EXPECT_EQ(client_->Get("/api/v1/users", Bearer(vic)).status, 403);
  EXPECT_EQ(client_->Get("/api/v1/users", Bearer(Login("olga"))).status, 403);
  const auto users = client_->Get("/api/v1/users", Bearer(ann));
  ASSERT_EQ(users.status, 200) << users.body;
  EXPECT_EQ(Json::parse(users.body).size(), 4u);
  EXPECT_EQ(users.body.find("scrypt"), std::string::npos);

  // An API token from fleetctl works with its role; logout ends a session.
  const auto made = Fleetctl("tokens create nightly --role admin");
  ASSERT_EQ(made.rc, 0);
  const std::string api = made.out.substr(0, 64);
  EXPECT_EQ(client_->Get("/api/v1/users", Bearer(api)).status, 200);
  EXPECT_EQ(Json::parse(client_->Get("/api/v1/me", Bearer(api)).body)["kind"], "api");
  // An admin makes, lists and revokes a script's token over the API (the secret shown once).
  const auto created = client_->Post("/api/v1/tokens", {{"name", "ci-job"}, {"role", "viewer"}},
                                     Bearer(ann));
  ASSERT_EQ(created.status, 201) << created.body;
  const Json c = Json::parse(created.body);
  const std::string ci = c["token"];
  EXPECT_EQ(Json::parse(client_->Get("/api/v1/me", Bearer(ci)).body)["role"], "viewer");
  EXPECT_EQ(client_->Get("/api/v1/users", Bearer(ci)).status, 403);
  const std::string listed = client_->Get("/api/v1/tokens", Bearer(ann)).body;
  EXPECT_NE(listed.find(c["id"].get<std::string>()), std::string::npos) << listed;
  EXPECT_EQ(listed.find(ci), std::string::npos) << "never the secret";
  EXPECT_EQ(listed.find(ci.substr(0, 20)), std::string::npos);
  EXPECT_EQ(client_->Post("/api/v1/tokens", {{"name", "x"}, {"role", "root"}}, Bearer(ann)).status,
            400);
  EXPECT_EQ(client_->Send("DELETE", "/api/v1/tokens/" + c["id"].get<std::string>(), "", "",
                          Bearer(ann))
                .status,
            200);
  EXPECT_EQ(client_->Get("/api/v1/me", Bearer(ci)).status, 401) << "revoked";
  EXPECT_EQ(client_->Send("DELETE", "/api/v1/tokens/abc", "", "", Bearer(ann)).status, 404);
  EXPECT_EQ(client_->Post("/api/v1/logout", Json::object(), Bearer(vic)).status, 200);
  EXPECT_EQ(client_->Get("/api/v1/me", Bearer(vic)).status, 401);
  // A removed user's sessions end with it.
  EXPECT_EQ(Fleetctl("users remove ann").rc, 0);
  EXPECT_EQ(client_->Get("/api/v1/me", Bearer(ann)).status, 401);
}

TEST_F(FleetdTest, BadSignInsAreRefusedAndRateLimited) {
  for (const std::string& body :
       {std::string("not json"), std::string("[]"), std::string("{\"username\": \"vic\"}"),
        std::string("{\"username\": 5, \"password\": \"x\"}"),
        std::string("{\"username\": \"\", \"password\": \"a long enough password\"}"),
        Json{{"username", std::string(65, 'u')}, {"password", "a long enough password"}}.dump()}) {
    const auto r = client_->Send("POST", "/api/v1/login", body, "application/json");
    EXPECT_EQ(r.status, 400) << body << " -> " << r.body;
    EXPECT_TRUE(Json::parse(r.body).contains("detail")) << r.body;
  }
  const auto huge = client_->Send(
      "POST", "/api/v1/login",
      Json{{"username", "vic"}, {"password", std::string(20000, 'p')}}.dump(), "application/json");
  EXPECT_EQ(huge.status, 413) << huge.body;
  // Wrong passwords: 401 with one message for a wrong name and a wrong password, then 429.
  const auto unknown =
      client_->Post("/api/v1/login", {{"username", "nobody"}, {"password", "whatever123"}});
  const auto wrong =
      client_->Post("/api/v1/login", {{"username", "vic"}, {"password", "whatever123"}});
  EXPECT_EQ(unknown.status, 401);
  EXPECT_EQ(wrong.status, 401);
  EXPECT_EQ(Json::parse(unknown.body)["detail"], Json::parse(wrong.body)["detail"]);
  int status = 0;
  for (int i = 0; i < 10 && status != 429; ++i) {
    status =
        client_->Post("/api/v1/login", {{"username", "vic"}, {"password", "whatever123"}}).status;
  }
  EXPECT_EQ(status, 429);
  const auto locked =
      client_->Post("/api/v1/login", {{"username", "vic"}, {"password", "a long enough password"}});
  EXPECT_EQ(locked.status, 429) << "locked out: even the right password waits";
  EXPECT_GT(std::stoi(locked.headers.at("retry-after")), 0);
  EXPECT_EQ(
      client_->Post("/api/v1/login", {{"username", "olga"}, {"password", "a long enough password"}})
          .status,
      200)
      << "the lockout is per user";
}

TEST_F(FleetdTest, RobotsHeardOnDdsAreListed) {
  const std::string token = Login("vic");
  ChildOptions o;
  o.unset_env = {"CYCLONEDDS_URI"};
  o.env = {{"ERZ_DDS_TAG", tag_}};
  ChildProcess probe(
      {kBin + "/dds-probe", "pub", "--topic", "robot_state", "--count", "50", "--robot-id",
       "rover-7", "--interval-ms", "50", "--config", kLoopback.string()},
      o);
  Json robot;
  const auto deadline = std::chrono::steady_clock::now() + 20s;
  while (std::chrono::steady_clock::now() < deadline) {
    const auto r = client_->Get("/api/v1/robots/rover-7", Bearer(token));
    if (r.status == 200) {
      robot = Json::parse(r.body);
      break;
    }
    EXPECT_EQ(r.status, 404) << r.body;
    std::this_thread::sleep_for(100ms);  // the poll period of this wait
  }
  ASSERT_FALSE(robot.is_null()) << "fleetd never heard rover-7";
  EXPECT_EQ(robot["online"], true);
  EXPECT_EQ(robot["id"], "rover-7");
  EXPECT_TRUE(robot["state"].contains("battery_pct"));
  const auto all = Json::parse(client_->Get("/api/v1/robots", Bearer(token)).body);
  ASSERT_EQ(all.size(), 1u) << all.dump();
  // Its command writers were made when it was first heard (not at its first command: an e-stop
  // would then wait out discovery), and an e-stop reaches rover-7's own mission reader.
  const std::string metrics = client_->Get("/metrics").body;
  EXPECT_NE(metrics.find("\nerz_fleetd_commandable_robots 1\n"), std::string::npos) << metrics;
  ChildOptions so = o;
  so.capture_stdout = true;
  ChildProcess rover(
      {kBin + "/dds-probe", "sub", "--topic", "mission_command", "--count", "1", "--robot-id",
       "rover-7", "--partition-robot", "rover-7", "--timeout-s", "20", "--config",
       kLoopback.string()},
      so);
  const auto estop = client_->Post("/api/v1/robots/rover-7/estop", Json::object(),
                                   Bearer(Login("olga")));
  EXPECT_EQ(estop.status, 202) << estop.body;
  EXPECT_EQ(rover.WaitExit(30s), 0) << "rover-7 never got the e-stop: " << rover.Output();
  EXPECT_NE(rover.Output().find("\"op\":\"estop\""), std::string::npos) << rover.Output();
  probe.Kill9();
}

// Every operation of the API document, called without a token, with a forged one and with
// each role below the one it needs: 401, 401, 403, and the handler never runs (nothing is
// dispatched, nothing audited).
TEST_F(FleetdTest, EveryRouteRefusesMissingTokensAndLesserRoles) {
  const auto doc_r = client_->Get("/api/v1/openapi.json");
  ASSERT_EQ(doc_r.status, 200) << "the document is public";
  const Json doc = Json::parse(doc_r.body);
  const std::map<std::string, std::string> tokens = {
      {"viewer", Login("vic")}, {"gamer", Login("gus")}, {"operator", Login("olga")}};
  const std::vector<std::string> order = {"viewer", "gamer", "operator", "admin"};
  int checked = 0;
  for (const auto& [templ, item] : doc["paths"].items()) {
    std::string path = templ;
    for (std::size_t at; (at = path.find('{')) != std::string::npos;) {
      path.replace(at, path.find('}', at) - at + 1, "x");
    }
    for (const auto& [method_lower, op] : item.items()) {
      std::string method = method_lower;
      for (char& c : method) c = static_cast<char>(std::toupper(static_cast<unsigned char>(c)));
      const std::string role = op["x-erz-role"];
      SCOPED_TRACE(method + " " + path + " (" + role + ")");
      if (role == "public") continue;
      const auto none = client_->Send(method, path, "{}", "application/json");
      EXPECT_EQ(none.status, 401) << none.body;
      EXPECT_EQ(none.headers.count("www-authenticate"), 1u);
      EXPECT_EQ(client_->Send(method, path, "{}", "application/json", Bearer(std::string(64, 'f')))
                    .status,
                401);
      for (const std::string& lesser : order) {
        if (lesser == role) break;
        const auto r =
            client_->Send(method, path, "{}", "application/json", Bearer(tokens.at(lesser)));
        EXPECT_EQ(r.status, 403) << lesser << ": " << r.body;
      }
      ++checked;
    }
  }
  EXPECT_GE(checked, 20);
  // Nothing ran: no mission, no audit entry beyond fleetctl's user.add of the set-up.
  const std::string ann = Login("ann");
  EXPECT_EQ(Json::parse(client_->Get("/api/v1/missions", Bearer(ann)).body).size(), 0u);
  EXPECT_EQ(ApiAuditActions(ann), std::set<std::string>{"user.add"});
}

// Malformed and oversized bodies are refused with a 400 (or 413) naming the problem, and
// change nothing.
TEST_F(FleetdTest, BadBodiesAreRefusedAndChangeNothing) {
  const std::string olga = Login("olga");
  const Json wp = {{"lat", 37.0}, {"lon", -122.0}};
  const std::vector<std::pair<std::string, std::string>> missions = {
      {"not json", "invalid JSON"},
      {"[]", "JSON object"},
      {Json{{"waypoints", {wp}}}.dump(), "'robot'"},
      {Json{{"robot", "rover 0"}, {"waypoints", {wp}}}.dump(), "'robot'"},
      {Json{{"robot", "r"}, {"waypoints", Json::array()}}.dump(), "1 to 200 elements"},
      {Json{{"robot", "r"}, {"waypoints", {{{"lat", 91}, {"lon", 0}}}}}.dump(),
       "waypoints[0]: 'lat' must be within [-90, 90]"},
      {Json{{"robot", "r"}, {"waypoints", {{{"lat", "37"}, {"lon", 0}}}}}.dump(), "'lat'"},
      {Json{{"robot", "r"}, {"waypoints", {wp}}, {"priority", 1}}.dump(), "unknown field"},
      {Json{{"robot", "r"}, {"waypoints", {{{"lat", 1}, {"lon", 2}, {"alt", 3}}}}}.dump(),
       "unknown field 'alt'"},
      {Json{{"robot", "r"}, {"waypoints", Json::array({wp, 3})}}.dump(), "waypoints[1]"},
      {Json{{"robot", "r"}, {"waypoints", {wp}}, {"deadline_s", 0}}.dump(), "'deadline_s'"},
      {Json{{"robot", "r"}, {"waypoints", {wp}}, {"deadline_s", "60"}}.dump(), "'deadline_s'"},
  };
  for (const auto& [body, why] : missions) {
    const auto r = client_->Send("POST", "/api/v1/missions", body, "application/json",
                                 Bearer(olga));
    EXPECT_EQ(r.status, 400) << body << " -> " << r.body;
    EXPECT_NE(r.body.find(why), std::string::npos) << body << " -> " << r.body;
  }
  Json many = Json::array();
  for (int i = 0; i < 201; ++i) many.push_back(wp);
  EXPECT_EQ(client_->Post("/api/v1/missions", {{"robot", "r"}, {"waypoints", many}}, Bearer(olga))
                .status,
            400);
  Json huge = Json::array();
  for (int i = 0; i < 1000; ++i) huge.push_back(wp);
  EXPECT_EQ(client_->Post("/api/v1/missions", {{"robot", "r"}, {"waypoints", huge}}, Bearer(olga))
                .status,
            413);
  // A well-formed mission to a robot nobody heard is a conflict, not a dispatch.
  const auto offline =
      client_->Post("/api/v1/missions", {{"robot", "r"}, {"waypoints", {wp}}}, Bearer(olga));
  EXPECT_EQ(offline.status, 409) << offline.body;
  for (const std::string& body :
       {std::string("{}"), Json{{"robot", 7}}.dump(), Json{{"robot", "r"}, {"takeover", "yes"}}.dump()}) {
    EXPECT_EQ(client_->Send("POST", "/api/v1/teleop/sessions", body, "application/json",
                            Bearer(Login("gus")))
                  .status,
              400)
        << body;
  }
  EXPECT_EQ(client_->Get("/api/v1/audit?limit=0", Bearer(Login("ann"))).status, 400);
  EXPECT_EQ(client_->Get("/api/v1/audit?after=-1", Bearer(Login("ann"))).status, 400);
  const std::string ann = Login("ann");
  EXPECT_EQ(Json::parse(client_->Get("/api/v1/missions", Bearer(ann)).body).size(), 0u);
  EXPECT_EQ(ApiAuditActions(ann), std::set<std::string>{"user.add"});
  EXPECT_EQ(Json::parse(client_->Get("/api/v1/teleop/sessions", Bearer(ann)).body).size(), 0u);
}

// Models and aliases come from the registry: viewers read them, operators set an alias with
// fleetd's own registry token (audited); without --registry the routes answer 503, and a
// registry that refuses fleetd's token is a 502, never the caller's 401.
TEST_F(FleetdTest, ModelsAndAliasesGoThroughTheRegistry) {
  EXPECT_EQ(client_->Get("/api/v1/models", Bearer(Login("vic"))).status, 503);
  std::ofstream(dir_ / "token") << "fleetd-it-registry-token\n";
  std::ofstream(dir_ / "wrong-token") << "not-the-token\n";
  ChildOptions o;
  o.capture_stdout = true;
  o.unset_env = {"CYCLONEDDS_URI"};
  o.env = {{"ERZ_DDS_TAG", tag_}};
  ChildProcess registry({kBin + "/registry", "--data", (dir_ / "registry").string(), "--port", "0",
                         "--token-file", (dir_ / "token").string(), "--dds-config",
                         kLoopback.string()},
                        o);
  std::string out;
  ASSERT_TRUE(registry.WaitForLine("registry ready on port", 30s, &out)) << out;
  const std::string url =
      "http://127.0.0.1:" + std::to_string(std::stoi(out.substr(out.find("port ") + 5)));
  std::string version = "no-such-version";
#ifdef ERZ_FLEETCTL_HAS_TORCH
  const auto init = RunShell(ShellQuote(kBin + "/fleetctl") + " --data " +
                             ShellQuote(dir_ / "models") + " models init logonav --json --seed 1");
  ASSERT_EQ(init.rc, 0) << init.out;
  version = Json::parse(init.out)["model"];
  ASSERT_EQ(RunShell(ShellQuote(kBin + "/fleetctl") + " --data " + ShellQuote(dir_ / "models") +
                     " registry push " + version + " --registry " + url + " --token-file " +
                     ShellQuote(dir_ / "token"))
                .rc,
            0);
#endif
  StartFleetd({"--registry", url, "--registry-token-file", (dir_ / "token").string()});
  const std::string vic = Login("vic"), olga = Login("olga"), ann = Login("ann");
  const auto models = client_->Get("/api/v1/models", Bearer(vic));
  ASSERT_EQ(models.status, 200) << models.body;
  EXPECT_TRUE(Json::parse(models.body).contains("versions"));
  const Json set = {{"version", version}, {"rollout_percent", 25}};
  EXPECT_EQ(client_->Send("PUT", "/api/v1/aliases/stable", set.dump(), "application/json",
                          Bearer(vic))
                .status,
            403);
  EXPECT_EQ(client_->Send("PUT", "/api/v1/aliases/stable",
                          Json{{"version", version}, {"rollout_percent", 120}}.dump(),
                          "application/json", Bearer(olga))
                .status,
            400);
#ifdef ERZ_FLEETCTL_HAS_TORCH
  const auto r =
      client_->Send("PUT", "/api/v1/aliases/stable", set.dump(), "application/json", Bearer(olga));
  ASSERT_EQ(r.status, 200) << r.body;
  const Json aliases = Json::parse(client_->Get("/api/v1/aliases", Bearer(vic)).body);
  ASSERT_EQ(aliases["aliases"].size(), 1u) << aliases.dump();
  EXPECT_EQ(aliases["aliases"][0]["version"], version);
  EXPECT_DOUBLE_EQ(aliases["aliases"][0]["rollout_percent"].get<double>(), 25);
  const Json log = Json::parse(client_->Get("/api/v1/aliases/stable/log", Bearer(vic)).body);
  EXPECT_NE(log.dump().find("by olga"), std::string::npos) << log.dump();
  EXPECT_EQ(client_->Get("/api/v1/models/" + version, Bearer(vic)).status, 200);
  EXPECT_TRUE(ApiAuditActions(ann).count("alias.set"));
  // The registry announces the alias on DDS (ModelRelease); fleetd hears it as the agents do.
  Json releases;
  const auto until = std::chrono::steady_clock::now() + 10s;
  do {
    releases = Json::parse(client_->Get("/api/v1/releases", Bearer(vic)).body);
    if (!releases.empty()) break;
    std::this_thread::sleep_for(50ms);
  } while (std::chrono::steady_clock::now() < until);
  ASSERT_EQ(releases.size(), 1u) << releases.dump();
  EXPECT_EQ(releases[0]["version"], version);
  EXPECT_EQ(releases[0]["channel"], "stable");
  EXPECT_DOUBLE_EQ(releases[0]["rollout_percent"].get<double>(), 25);
#else
  // Without libtorch there is no model to point at: the registry's refusal is passed on.
  const auto r =
      client_->Send("PUT", "/api/v1/aliases/stable", set.dump(), "application/json", Bearer(olga));
  EXPECT_EQ(r.status, 400) << r.body;
  EXPECT_FALSE(ApiAuditActions(ann).count("alias.set"));
#endif
  // A wrong registry token is fleetd's problem, told as 502.
  StartFleetd({"--registry", url, "--registry-token-file", (dir_ / "wrong-token").string()});
  const auto refused = client_->Send("PUT", "/api/v1/aliases/stable", set.dump(),
                                     "application/json", Bearer(Login("olga")));
  EXPECT_EQ(refused.status, 502) << refused.body;
  EXPECT_EQ(registry.Terminate(10s), 0);
}

// --web serves a folder at / (index.html for the folder), with content types, and nothing
// outside it; /api/ stays the API.
TEST_F(FleetdTest, TheWebFolderIsServedAndNothingOutsideIt) {
  const fs::path web = dir_ / "web";
  fs::create_directories(web / "assets");
  std::ofstream(web / "index.html") << "<!doctype html><title>fleet</title>";
  std::ofstream(web / "assets" / "app.js") << "console.log('fleet');";
  std::ofstream(dir_ / "secret.txt") << "outside";
  fs::create_symlink(dir_ / "secret.txt", web / "link.txt");
  StartFleetd({"--web", web.string()});
  const auto index = client_->Get("/");
  ASSERT_EQ(index.status, 200);
  EXPECT_EQ(index.body, "<!doctype html><title>fleet</title>");
  EXPECT_EQ(index.headers.at("content-type"), "text/html; charset=utf-8");
  const auto js = client_->Get("/assets/app.js");
  EXPECT_EQ(js.status, 200);
  EXPECT_EQ(js.headers.at("content-type"), "text/javascript; charset=utf-8");
  for (const char* bad : {"/../secret.txt", "/assets/../../secret.txt", "/link.txt", "/none"}) {
    const auto r = client_->Get(bad);
    EXPECT_EQ(r.status, 404) << bad;
    EXPECT_EQ(r.body.find("outside"), std::string::npos) << bad;
  }
  EXPECT_EQ(client_->Get("/api/v1/robots").status, 401) << "the API is not a file";
}

// Evaluation reports as fleetctl eval leaves them (DATA/eval/<run>/report.json, plots/*.png):
// listed with their policies, one run with its plots, a plot as PNG, nothing outside.
TEST_F(FleetdTest, EvaluationReportsAndTheirPlots) {
  const fs::path run = dir_ / "data" / "eval" / "run-7f3a";
  fs::create_directories(run / "plots");
  const Json report = {{"policies", {{"mbra", {{"goal_success", 0.8}}}, {"raw", {{"goal_success", 0.5}}}}},
                       {"trials", Json::array()}};
  std::ofstream(run / "report.json") << report.dump();
  std::ofstream(run / "plots" / "t0.mbra.png") << "\x89PNG fake";
  std::ofstream(run / "notes.txt") << "not a plot";
  fs::create_directories(dir_ / "data" / "eval" / "unfinished");  // no report: not listed
  const std::string vic = Login("vic");
  const Json runs = Json::parse(client_->Get("/api/v1/eval", Bearer(vic)).body);
  ASSERT_EQ(runs.size(), 1u) << runs.dump();
  EXPECT_EQ(runs[0]["run"], "run-7f3a");
  EXPECT_DOUBLE_EQ(runs[0]["policies"]["mbra"]["goal_success"].get<double>(), 0.8);
  const auto one = client_->Get("/api/v1/eval/run-7f3a", Bearer(vic));
  ASSERT_EQ(one.status, 200);
  EXPECT_EQ(Json::parse(one.body)["plots"], Json::array({"t0.mbra.png"}));
  EXPECT_EQ(Json::parse(one.body)["report"], report);
  const auto png = client_->Get("/api/v1/eval/run-7f3a/plots/t0.mbra.png", Bearer(vic));
  ASSERT_EQ(png.status, 200);
  EXPECT_EQ(png.headers.at("content-type"), "image/png");
  EXPECT_EQ(png.body, "\x89PNG fake");
  for (const char* bad : {"/api/v1/eval/run-7f3a/plots/notes.txt", "/api/v1/eval/run-7f3a/plots/..",
                          "/api/v1/eval/unfinished", "/api/v1/eval/..%2Fdata"}) {
    EXPECT_EQ(client_->Get(bad, Bearer(vic)).status, 404) << bad;
  }
}

// With --tls-cert and --tls-key fleetd speaks HTTPS and WSS only: sign-in and the API over
// HTTPS with the certificate verified, the WebSocket over WSS, plain HTTP to the port never
// served, a client that does not trust the certificate refused; a bad key file stops fleetd
// with an error naming it.
TEST_F(FleetdTest, WithTlsItSpeaksHttpsAndWssOnly) {
  const fs::path cert = dir_ / "cert.pem", key = dir_ / "key.pem";
  ASSERT_EQ(RunShell("openssl req -x509 -newkey ec -pkeyopt ec_paramgen_curve:P-256 -nodes -days 1 "
                     "-subj /CN=fleetd-test -addext subjectAltName=IP:127.0.0.1,DNS:localhost "
                     "-keyout " + ShellQuote(key) + " -out " + ShellQuote(cert) + " 2>&1")
                .rc,
            0);
  StartFleetd({"--tls-cert", cert.string(), "--tls-key", key.string()});
  const std::string olga = Login("olga");
  const auto robots = client_->Get("/api/v1/robots", Bearer(olga));
  EXPECT_EQ(robots.status, 200) << robots.body;
  EXPECT_EQ(client_->Get("/api/v1/robots").status, 401);

  http::WebSocketClient wss({.tls = true, .ca_file = cert});
  wss.Connect("127.0.0.1", static_cast<std::uint16_t>(port_), "/api/v1/ws?token=" + olga);
  wss.SendText(R"({"type":"ping","id":3,"t":1.5})");
  bool pong = false;
  const auto deadline = std::chrono::steady_clock::now() + 10s;
  while (!pong && std::chrono::steady_clock::now() < deadline) {
    const auto m = wss.Read(500ms);
    if (m && !m->binary) pong = Json::parse(m->data)["type"] == "pong";
  }
  EXPECT_TRUE(pong) << "the WebSocket answers over WSS";

  http::Client plain("http://127.0.0.1:" + std::to_string(port_),
                     {.connect_timeout = 2s, .request_timeout = 3s});
  EXPECT_THROW(plain.Get("/api/v1/openapi.json"), http::TransportError)
      << "plain HTTP to the TLS port is not served";
  http::WebSocketClient ws_plain({.connect_timeout = 3s});
  EXPECT_THROW(ws_plain.Connect("127.0.0.1", static_cast<std::uint16_t>(port_), "/api/v1/ws"),
               http::TransportError);
  const fs::path other_cert = dir_ / "other.pem", other_key = dir_ / "other-key.pem";
  ASSERT_EQ(RunShell("openssl req -x509 -newkey ec -pkeyopt ec_paramgen_curve:P-256 -nodes -days 1 "
                     "-subj /CN=other -addext subjectAltName=IP:127.0.0.1 -keyout " +
                     ShellQuote(other_key) + " -out " + ShellQuote(other_cert) + " 2>&1")
                .rc,
            0);
  http::Client untrusting("https://127.0.0.1:" + std::to_string(port_),
                          {.ca_file = other_cert});
  EXPECT_THROW(untrusting.Get("/api/v1/openapi.json"), http::TlsError);
  ASSERT_EQ(fleetd_.Terminate(10s), 0);

  // The key of another certificate: fleetd refuses to start and names the file.
  // (stderr into the captured stdout, inside the group RunShell redirects)
  const auto bad = RunShell("((" + ShellQuote(kBin + "/fleetd") + " --data " +
                            ShellQuote(dir_ / "data") + " --port 0 --tls-cert " + ShellQuote(cert) +
                            " --tls-key " + ShellQuote(other_key) + ") 2>&1)");
  EXPECT_NE(bad.rc, 0) << bad.out;
  EXPECT_NE(bad.out.find("other-key.pem"), std::string::npos) << bad.rc << ": " << bad.out;
  StartFleetd({});  // for TearDown
}

}  // namespace
}  // namespace erz::it::fleetd_test
