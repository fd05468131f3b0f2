// Strict bodies: each wrong type, range, size or unknown field is a 400 that names it.
#include "body.h"

#include <gtest/gtest.h>

namespace erz::fleetd::body_test {
namespace {

using http::Json;

std::string Why(const std::function<void()>& fn) {
  try {
    fn();
  } catch (const http::BadRequest& e) {
    return e.what();
  }
  return "(accepted)";
}

TEST(BodyTest, EachBadFieldIsNamed) {
  http::Request req;
  req.body = R"({"robot": "rover-0", "speed": 3})";
  EXPECT_NE(Why([&] { body::Object(req, {"robot"}); }).find("unknown field 'speed'"),
            std::string::npos);
  req.body = "[1]";
  EXPECT_NE(Why([&] { body::Object(req, {"robot"}); }).find("must be a JSON object"),
            std::string::npos);
  req.body = "{nope";
  EXPECT_NE(Why([&] { body::Object(req, {"robot"}); }).find("invalid JSON"), std::string::npos);

  const Json o = {{"robot", "rover 0"}, {"n", 5}, {"s", ""}, {"b", 1}, {"a", Json::array()}};
  EXPECT_NE(Why([&] { body::Id(o, "robot"); }).find("'robot' must be 1 to 64"), std::string::npos);
  EXPECT_NE(Why([&] { body::Number(o, "n", 0, 1); }).find("'n' must be within [0, 1], got 5"),
            std::string::npos);
  EXPECT_NE(Why([&] { body::Number(o, "robot", 0, 1); }).find("'robot' must be a number"),
            std::string::npos);
  EXPECT_NE(Why([&] { body::Number(o, "missing", 0, 1); }).find("'missing' is required"),
            std::string::npos);
  EXPECT_NE(Why([&] { body::String(o, "s", 10); }).find("1 to 10 characters"), std::string::npos);
  EXPECT_NE(Why([&] { body::OptBool(o, "b", false); }).find("true or false"), std::string::npos);
  EXPECT_NE(Why([&] { body::Array(o, "a", 1, 3); }).find("1 to 3 elements, got 0"),
            std::string::npos);
  EXPECT_EQ(body::OptNumber(o, "missing", 0, 1), std::nullopt);
  EXPECT_TRUE(body::OptBool(o, "missing", true));
  EXPECT_TRUE(body::IsId("rover-0.a_b:c"));
  EXPECT_FALSE(body::IsId(std::string(65, 'a')));
  EXPECT_FALSE(body::IsId("a/b"));
  EXPECT_FALSE(body::IsId(""));
}

}  // namespace
}  // namespace erz::fleetd::body_test
