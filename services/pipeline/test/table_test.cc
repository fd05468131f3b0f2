// Tests of table.h: columnar tables and their strict CBOR encoding.
#include "pipeline/table.h"

#include <gtest/gtest.h>

#include <cmath>
#include <cstdint>
#include <limits>
#include <nlohmann/json.hpp>
#include <stdexcept>
#include <string>
#include <vector>

namespace erz::pipeline::table_test {
namespace {

using nlohmann::json;
constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();
constexpr double kInf = std::numeric_limits<double>::infinity();

// The message of the std::invalid_argument that `f` throws ("" when it throws none).
template <typename F>
std::string InvalidArgument(F f) {
  try {
    f();
  } catch (const std::invalid_argument& e) {
    return e.what();
  }
  return "";
}

std::string DecodeError(const json& j) {
  const std::vector<std::uint8_t> bytes = json::to_cbor(j);
  return InvalidArgument([&] { DecodeTables(bytes); });
}

json GoodDoc() {
  return {{"format", "erz-tables/1"},
          {"tables",
           {{"t", {{"columns", {"a", "b"}}, {"rows", 2}, {"data", {{1.0, 2.0}, {3.0, 4.0}}}}}}}};
}

TEST(TableTest, AddColCoherent) {
  Table t;
  std::vector<double>& a = t.Add("a");
  for (int i = 0; i < 20; ++i) t.Add("c" + std::to_string(i)) = {1.0};
  a = {1.0};  // still valid after later Adds
  EXPECT_EQ(t.Col("a"), std::vector<double>{1.0});
  EXPECT_EQ(&t.Add("a"), &a);  // the existing column
  EXPECT_EQ(t.columns().size(), 21u);
  EXPECT_EQ(t.columns().front(), "a");
  EXPECT_TRUE(t.Has("c3"));
  EXPECT_FALSE(t.Has("zz"));
  EXPECT_EQ(InvalidArgument([&] { t.Col("zz"); }), "no column 'zz'");
  EXPECT_NE(InvalidArgument([&] { t.Add(""); }), "");
  EXPECT_EQ(t.rows(), 1u);
  EXPECT_EQ(Table().rows(), 0u);
}

TEST(TableTest, ValidateNamesTheShortColumn) {
  Table t;
  t.Add("a") = {1, 2, 3};
  t.Add("b") = {1, 2};
  const std::string msg = InvalidArgument([&] { t.Validate(); });
  EXPECT_NE(msg.find("'b'"), std::string::npos) << msg;
  const std::string enc = InvalidArgument([&] { EncodeTables({{"x", t}}); });
  EXPECT_NE(enc.find("table 'x'"), std::string::npos) << enc;
  EXPECT_NE(enc.find("'b'"), std::string::npos) << enc;
}

TEST(TableTest, RoundTripKeepsEveryValueIncludingNaN) {
  Tables in;
  Table& t = in["track"];
  t.Add("t") = {1.7e9 + 0.1, 1.7e9 + 0.2, -0.0, 1e-300};
  t.Add("x") = {kNaN, kInf, -kInf, 0.1};
  t.Add("y") = {0.5, 3.0, std::numeric_limits<double>::max(),
                std::numeric_limits<double>::denorm_min()};
  in["empty"];  // no columns
  Table& zero = in["zero_rows"];
  zero.Add("a");
  zero.Add("b");

  const Tables out = DecodeTables(EncodeTables(in));
  ASSERT_EQ(out.size(), 3u);
  const Table& b = out.at("track");
  ASSERT_EQ(b.columns(), t.columns());
  ASSERT_EQ(b.rows(), 4u);
  for (const auto& col : t.columns()) {
    for (std::size_t i = 0; i < 4; ++i) {
      const double want = t.Col(col)[i], got = b.Col(col)[i];
      if (std::isnan(want)) {
        EXPECT_TRUE(std::isnan(got)) << col << i;
      } else {
        EXPECT_EQ(got, want) << col << i;
        EXPECT_EQ(std::signbit(got), std::signbit(want)) << col << i;
      }
    }
  }
  EXPECT_TRUE(out.at("empty").columns().empty());
  EXPECT_EQ(out.at("zero_rows").columns(), (std::vector<std::string>{"a", "b"}));
  EXPECT_EQ(out.at("zero_rows").rows(), 0u);
  // Deterministic: the same tables give the same bytes.
  EXPECT_EQ(EncodeTables(in), EncodeTables(out));
}

TEST(TableTest, AcceptsHandWrittenDocument) {
  const Tables out = DecodeTables(json::to_cbor(GoodDoc()));
  EXPECT_EQ(out.at("t").Col("b"), (std::vector<double>{3.0, 4.0}));
}

TEST(TableTest, RejectsBytesThatAreNotCbor) {
  const std::vector<std::uint8_t> garbage = {0xff, 0x00, 0x13, 0x37};
  EXPECT_NE(InvalidArgument([&] { DecodeTables(garbage); }).find("CBOR"), std::string::npos);
  EXPECT_NE(InvalidArgument([&] { DecodeTables({}); }), "");
  // Truncated in the middle of a valid document.
  std::vector<std::uint8_t> bytes = json::to_cbor(GoodDoc());
  bytes.resize(bytes.size() / 2);
  EXPECT_NE(InvalidArgument([&] { DecodeTables(bytes); }).find("CBOR"), std::string::npos);
  // Trailing bytes after a valid document.
  bytes = json::to_cbor(GoodDoc());
  bytes.push_back(0x00);
  EXPECT_NE(InvalidArgument([&] { DecodeTables(bytes); }), "");
}

TEST(TableTest, RejectsDeepNestingWithoutRecursingAway) {
  // 200000 nested one-element arrays: a naive recursive parse would exhaust the stack.
  std::vector<std::uint8_t> deep(200000, 0x81);
  deep.push_back(0x00);
  EXPECT_NE(InvalidArgument([&] { DecodeTables(deep); }).find("nested"), std::string::npos);
}

TEST(TableTest, RejectsWrongShapesNamingTheProblem) {
  const auto has = [](const std::string& msg, const std::string& part) {
    return msg.find(part) != std::string::npos;
  };
  EXPECT_TRUE(has(DecodeError(json::array({1, 2})), "not a map"));
  json j = GoodDoc();
  j["format"] = "erz-tables/2";
  EXPECT_TRUE(has(DecodeError(j), "erz-tables/2"));
  j = GoodDoc();
  j.erase("format");
  EXPECT_TRUE(has(DecodeError(j), "format"));
  j = GoodDoc();
  j["tables"] = 3;
  EXPECT_TRUE(has(DecodeError(j), "'tables'"));
  j = GoodDoc();
  j["tables"]["t"]["data"][1] = {3.0};
  EXPECT_TRUE(has(DecodeError(j), "column 'b' has 1 values, expected 2"));
  j = GoodDoc();
  j["tables"]["t"]["data"][0][1] = "two";
  EXPECT_TRUE(has(DecodeError(j), "column 'a' holds a string"));
  j = GoodDoc();
  j["tables"]["t"]["data"][0][1] = nullptr;
  EXPECT_TRUE(has(DecodeError(j), "holds a null"));
  j = GoodDoc();
  j["tables"]["t"]["rows"] = -2;
  EXPECT_TRUE(has(DecodeError(j), "'rows'"));
  j = GoodDoc();
  j["tables"]["t"]["columns"] = {"a", "a"};
  EXPECT_TRUE(has(DecodeError(j), "duplicate column 'a'"));
  j = GoodDoc();
  j["tables"]["t"]["columns"] = {"a", 5};
  EXPECT_TRUE(has(DecodeError(j), "column name 1"));
  j = GoodDoc();
  j["tables"]["t"]["columns"] = {"a"};
  EXPECT_TRUE(has(DecodeError(j), "1 column names but 2 columns"));
  j = GoodDoc();
  j["tables"]["t"]["data"][0] = 7;
  EXPECT_TRUE(has(DecodeError(j), "not an array"));
  j = GoodDoc();
  j["tables"]["t"] = {{"columns", json::array()}, {"rows", 3}, {"data", json::array()}};
  EXPECT_TRUE(has(DecodeError(j), "no columns"));
  j = GoodDoc();
  j["tables"]["t"].erase("data");
  EXPECT_TRUE(has(DecodeError(j), "table 't': no 'data'"));
}

}  // namespace
}  // namespace erz::pipeline::table_test
