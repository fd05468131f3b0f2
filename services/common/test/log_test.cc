// Tests for common/log.h: level names and the default logger.
#include "common/log.h"

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <stdexcept>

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

}  // namespace
}  // namespace erz::log
