// The route table: template matching, authentication and role checks before any handler,
// 404 and 405.
#include "router.h"

#include <gtest/gtest.h>

namespace erz::fleetd::router_test {
namespace {

using http::Request;
using http::Response;

Request Req(std::string method, std::string path, std::string token = "") {
  Request r;
  r.method = std::move(method);
  r.path = std::move(path);
  r.target = r.path;
  if (!token.empty()) r.headers["authorization"] = "Bearer " + token;
  return r;
}

class RouterTest : public ::testing::Test {
 protected:
  RouterTest()
      : router_([](const std::string& token) -> std::optional<auth::Principal> {
          if (token == "op") return auth::Principal{"olga", auth::Role::kOperator, "session"};
          if (token == "view") return auth::Principal{"vic", auth::Role::kViewer, "api"};
          return std::nullopt;
        }) {
    const auto echo = [this](std::string name) {
      return [this, name](const Request&, const Caller& c, const PathParams& p) {
        ++calls_;
        std::string params;
        for (const auto& [k, v] : p) params += k + "=" + v + ";";
        return Response::MakeJson(
            {{"route", name}, {"params", params}, {"who", c ? c->name : "public"}});
      };
    };
    router_.Add({"POST", "/api/v1/login", std::nullopt, echo("login")});
    router_.Add({"GET", "/api/v1/games/{id}", auth::Role::kViewer, echo("game")});
    router_.Add({"GET", "/api/v1/games/leaderboard", auth::Role::kViewer, echo("leaderboard")});
    router_.Add({"GET", "/api/v1/robots/{id}/camera", auth::Role::kViewer, echo("camera")});
    router_.Add({"POST", "/api/v1/robots/{id}/estop", auth::Role::kOperator, echo("estop")});
  }
  ApiRouter router_;
  int calls_ = 0;
};

TEST_F(RouterTest, MatchesTemplatesAndPrefersLiteralSegments) {
  PathParams p;
  EXPECT_TRUE(ApiRouter::Match("/a/{id}/b", "/a/x1/b", &p));
  EXPECT_EQ(p.at("id"), "x1");
  EXPECT_FALSE(ApiRouter::Match("/a/{id}/b", "/a//b", &p)) << "an empty segment is no id";
  EXPECT_FALSE(ApiRouter::Match("/a/{id}/b", "/a/x/b/c", &p));
  EXPECT_FALSE(ApiRouter::Match("/a/{id}", "/a/x/", &p));
  EXPECT_FALSE(ApiRouter::Match("/a", "a", &p));

  const auto board = router_.Dispatch(Req("GET", "/api/v1/games/leaderboard", "view"));
  EXPECT_EQ(http::Json::parse(board.body)["route"], "leaderboard");
  const auto game = router_.Dispatch(Req("GET", "/api/v1/games/g-7", "view"));
  EXPECT_EQ(http::Json::parse(game.body)["params"], "id=g-7;");
  const auto cam = router_.Dispatch(Req("GET", "/api/v1/robots/rover-0/camera", "view"));
  EXPECT_EQ(http::Json::parse(cam.body)["who"], "vic");
}

TEST_F(RouterTest, AuthenticationAndRolesComeBeforeTheHandler) {
  EXPECT_EQ(router_.Dispatch(Req("POST", "/api/v1/login")).status, 200) << "public";
  const auto none = router_.Dispatch(Req("GET", "/api/v1/games/g"));
  EXPECT_EQ(none.status, 401);
  EXPECT_EQ(none.headers.at("WWW-Authenticate"), "Bearer");
  EXPECT_EQ(router_.Dispatch(Req("GET", "/api/v1/games/g", "forged")).status, 401);
  EXPECT_EQ(router_.Dispatch(Req("POST", "/api/v1/robots/r/estop", "view")).status, 403);
  EXPECT_EQ(calls_, 1) << "only the public login ran";
  EXPECT_EQ(router_.Dispatch(Req("POST", "/api/v1/robots/r/estop", "op")).status, 200);
  // The query may carry the token only where the caller allows it (the WebSocket).
  Request q = Req("GET", "/api/v1/games/g");
  q.query["token"] = "view";
  EXPECT_EQ(router_.Dispatch(q).status, 401);
  EXPECT_EQ(BearerToken(q, true), "view");
}

TEST_F(RouterTest, UnknownPathsAndMethodsAndBadTemplates) {
  EXPECT_EQ(router_.Dispatch(Req("GET", "/api/v1/nothing", "op")).status, 404);
  EXPECT_EQ(router_.Dispatch(Req("DELETE", "/api/v1/games/g", "op")).status, 405);
  EXPECT_EQ(router_.Dispatch(Req("HEAD", "/api/v1/games/g", "op")).status, 200) << "HEAD as GET";
  EXPECT_THROW(router_.Add({"GET", "api/x", std::nullopt, nullptr}), std::invalid_argument);
  EXPECT_THROW(router_.Add({"GET", "/api//x", std::nullopt, nullptr}), std::invalid_argument);
  EXPECT_THROW(router_.Add({"GET", "/api/{x", std::nullopt, nullptr}), std::invalid_argument);
  EXPECT_THROW(router_.Add({"GET", "/api/v1/games/{id}", std::nullopt, nullptr}),
               std::invalid_argument)
      << "twice";
  EXPECT_EQ(router_.methods(), (std::vector<std::string>{"GET", "POST"}));
}

}  // namespace
}  // namespace erz::fleetd::router_test
