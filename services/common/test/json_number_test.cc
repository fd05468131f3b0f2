// Numbers from JSON written by others (common/json_number.h).
#include "common/json_number.h"

#include <gtest/gtest.h>

namespace erz {
namespace {

using nlohmann::json;

TEST(JsonNumberTest, NumbersAndWholeNumericStringsCount) {
  EXPECT_EQ(JsonNumber(json(12.5)), 12.5);
  EXPECT_EQ(JsonNumber(json(-3)), -3.0);
  EXPECT_EQ(JsonNumber(json("1700000000.25")), 1700000000.25);
  EXPECT_FALSE(JsonNumber(json("12abc")));
  EXPECT_FALSE(JsonNumber(json("abc")));
  EXPECT_FALSE(JsonNumber(json("")));
  EXPECT_FALSE(JsonNumber(json(nullptr)));
  EXPECT_FALSE(JsonNumber(json(true)));
  EXPECT_FALSE(JsonNumber(json::object()));
}

TEST(JsonNumberTest, NumberOrFallsBackForWhatIsNotANumberField) {
  const json j = {{"lat", 31.2}, {"ts", "17.5"}, {"bad", "x"}, {"obj", json::object()}};
  EXPECT_EQ(NumberOr(j, "lat", 0), 31.2);
  EXPECT_EQ(NumberOr(j, "ts", 0), 17.5);
  EXPECT_EQ(NumberOr(j, "bad", 7), 7);
  EXPECT_EQ(NumberOr(j, "obj", 7), 7);
  EXPECT_EQ(NumberOr(j, "missing", 1000), 1000);
  EXPECT_EQ(NumberOr(json::array({1, 2}), "lat", -1), -1);
  EXPECT_EQ(NumberOr(json(5), "lat", -1), -1);
}

}  // namespace
}  // namespace erz
