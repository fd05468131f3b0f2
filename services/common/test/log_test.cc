// Tests for common/log.h: level and format names, the default logger, JSON lines.
#include "common/log.h"

#include <gmock/gmock.h>
#include <gtest/gtest.h>
#include <spdlog/sinks/ostream_sink.h>

#include <nlohmann/json.hpp>
#include <sstream>
#include <stdexcept>
#include <vector>

namespace erz::log {
namespace {

using ::testing::HasSubstr;
using ::testing::Not;

TEST(ParseLevel, KnownNames) {
  using L = spdlog::level::level_enum;
  EXPECT_EQ(ParseLevel("trace"), L::trace);
  EXPECT_EQ(ParseLevel("debug"), L::debug);
  EXPECT_EQ(ParseLevel("info"), L::info);
  EXPECT_EQ(ParseLevel("warn"), L::warn);
  EXPECT_EQ(ParseLevel("warning"), L::warn);
  EXPECT_EQ(ParseLevel("error"), L::err);
  EXPECT_EQ(ParseLevel("err"), L::err);
  EXPECT_EQ(ParseLevel("critical"), L::critical);
  EXPECT_EQ(ParseLevel("off"), L::off);
  EXPECT_EQ(ParseLevel("Info"), L::info);
}

TEST(ParseLevel, UnknownNameThrowsNamingIt) {
  try {
    ParseLevel("verbose");
    FAIL() << "expected std::invalid_argument";
  } catch (const std::invalid_argument& e) {
    EXPECT_THAT(e.what(), HasSubstr("'verbose'"));
  }
  EXPECT_THROW(ParseLevel(""), std::invalid_argument);
}

class SetupLoggingTest : public ::testing::Test {
 protected:
  void SetUp() override { previous_ = spdlog::default_logger(); }
  void TearDown() override { spdlog::set_default_logger(previous_); }
  std::shared_ptr<spdlog::logger> previous_;
};

TEST_F(SetupLoggingTest, InstallsNamedDefaultLogger) {
  testing::internal::CaptureStderr();
  auto logger = SetupLogging("erz-test", "info");
  spdlog::info("hello {}", 42);
  spdlog::debug("not shown at info");
  logger->flush();
  const std::string out = testing::internal::GetCapturedStderr();
  EXPECT_EQ(spdlog::default_logger(), logger);
  EXPECT_EQ(logger->name(), "erz-test");
  EXPECT_EQ(logger->level(), spdlog::level::info);
  EXPECT_THAT(out, HasSubstr("[erz-test] [info] hello 42"));
  EXPECT_THAT(out, Not(HasSubstr("not shown")));
}

TEST_F(SetupLoggingTest, CanBeCalledAgain) {
  SetupLogging("erz-test", "info");
  auto again = SetupLogging("erz-test", "debug");
  EXPECT_EQ(spdlog::default_logger(), again);
  EXPECT_EQ(again->level(), spdlog::level::debug);
}

TEST_F(SetupLoggingTest, UnknownLevelThrowsAndChangesNothing) {
  auto before = spdlog::default_logger();
  EXPECT_THROW(SetupLogging("erz-test", "chatty"), std::invalid_argument);
  EXPECT_EQ(spdlog::default_logger(), before);
}

TEST(ParseFormat, KnownAndUnknownNames) {
  EXPECT_EQ(ParseFormat("text"), Format::kText);
  EXPECT_EQ(ParseFormat("JSON"), Format::kJson);
  try {
    ParseFormat("yaml");
    FAIL() << "no throw";
  } catch (const std::invalid_argument& e) {
    EXPECT_THAT(e.what(), HasSubstr("'yaml'"));
  }
}

TEST(JsonFormatter, HostileMessagesStayOneValidJsonObjectPerLine) {
  std::ostringstream out;
  auto sink = std::make_shared<spdlog::sinks::ostream_sink_mt>(out);
  spdlog::logger logger("svc \"q\"", sink);
  logger.set_formatter(std::make_unique<JsonFormatter>());
  const std::vector<std::string> messages = {
      "plain",
      "quotes \" and \\ backslash",
      "two\nlines\r\n and a tab\t",
      std::string("control \x01\x1f and NUL ") + '\0' + " inside",
      "invalid UTF-8 \xff\xfe end",
      "{\"looks\": \"like json\"}",
  };
  for (const std::string& m : messages) logger.warn("{}", m);

  std::istringstream lines(out.str());
  std::size_t n = 0;
  for (std::string line; std::getline(lines, line); ++n) {
    ASSERT_LT(n, messages.size()) << "more lines than messages: " << out.str();
    const nlohmann::json j = nlohmann::json::parse(line);  // throws on invalid JSON
    ASSERT_TRUE(j.is_object()) << line;
    EXPECT_EQ(j.size(), 4u) << line;
    EXPECT_EQ(j.at("level"), "warning");
    EXPECT_EQ(j.at("logger"), "svc \"q\"");
    const std::string t = j.at("time");
    // RFC 3339 in UTC with milliseconds: 2026-12-24T21:00:00.123Z
    EXPECT_THAT(t, ::testing::MatchesRegex(
                       "[0-9]{4}-[0-9]{2}-[0-9]{2}T[0-9]{2}:[0-9]{2}:[0-9]{2}\\.[0-9]{3}Z"));
    if (n == 4) {
      EXPECT_EQ(j.at("message"), "invalid UTF-8 \xEF\xBF\xBD\xEF\xBF\xBD end");  // U+FFFD
    } else {
      EXPECT_EQ(j.at("message"), messages[n]);
    }
  }
  EXPECT_EQ(n, messages.size());
}

TEST(RepeatLimiter, WritesABurstPerWindowThenCountsWhatItLeftOut) {
  using std::chrono::seconds;
  RepeatLimiter limiter(2, seconds(10));
  const RepeatLimiter::Clock::time_point t0{};
  EXPECT_TRUE(limiter.Admit("a.c:1", t0).write);
  EXPECT_TRUE(limiter.Admit("a.c:1", t0 + seconds(1)).write);
  for (int i = 0; i < 3; ++i) EXPECT_FALSE(limiter.Admit("a.c:1", t0 + seconds(2)).write);
  // Another site has its own budget.
  EXPECT_TRUE(limiter.Admit("b.c:7", t0 + seconds(2)).write);
  // The window that began with the first line has passed: written again, with the count.
  const auto next = limiter.Admit("a.c:1", t0 + seconds(10));
  EXPECT_TRUE(next.write);
  EXPECT_EQ(next.suppressed_before, 3);
  EXPECT_EQ(limiter.Admit("a.c:1", t0 + seconds(11)).suppressed_before, 0);
}

TEST(RepeatLimiter, RefusesABadBurstOrWindow) {
  EXPECT_THROW(RepeatLimiter(0, std::chrono::seconds(1)), std::invalid_argument);
  EXPECT_THROW(RepeatLimiter(1, std::chrono::seconds(0)), std::invalid_argument);
}

}  // namespace
}  // namespace erz::log
