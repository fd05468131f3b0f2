// Tests for common/config.h: config file + flags, precedence and error messages.
#include "common/config.h"

#include <gmock/gmock.h>
#include <gtest/gtest.h>
#include <unistd.h>

#include <atomic>
#include <filesystem>
#include <fstream>
#include <sstream>
#include <string>
#include <vector>

namespace erz::config {
namespace {

using ::testing::AllOf;
using ::testing::HasSubstr;
namespace fs = std::filesystem;

// A fresh temporary directory per test, removed afterwards.
class ConfigTest : public ::testing::Test {
 protected:
  void SetUp() override {
    static std::atomic<int> counter{0};
    dir_ = fs::temp_directory_path() /
           ("erz_config_test_" + std::to_string(::getpid()) + "_" + std::to_string(counter++));
    fs::create_directories(dir_);
    app_.add_option("--port", port_, "HTTP port");
    app_.add_option("--name", name_, "robot name");
    app_.add_flag("--dry-run", dry_run_, "do nothing");
    AddCommonOptions(app_, common_);
  }
  void TearDown() override { fs::remove_all(dir_); }

  std::string WriteFile(const std::string& name, const std::string& text) {
    const fs::path p = dir_ / name;
    std::ofstream(p) << text;
    return p.string();
  }

  // Parses the given arguments (program name added); returns ParseCommandLine's result.
  bool Parse(std::vector<std::string> args) {
    args.insert(args.begin(), "erz-test");
    std::vector<const char*> argv;
    for (const auto& a : args) argv.push_back(a.c_str());
    return ParseCommandLine(app_, static_cast<int>(argv.size()), argv.data(), help_);
  }

  // The ConfigError message for a parse that must fail.
  std::string ParseError(std::vector<std::string> args) {
    try {
      Parse(std::move(args));
    } catch (const ConfigError& e) {
      return e.what();
    }
    ADD_FAILURE() << "expected a ConfigError";
    return {};
  }

  fs::path dir_;
  CLI::App app_{"test service"};
  CommonOptions common_;
  int port_ = 8000;
  std::string name_ = "default";
  bool dry_run_ = false;
  std::ostringstream help_;
};

TEST_F(ConfigTest, DefaultsWithoutFileOrFlags) {
  EXPECT_TRUE(Parse({}));
  EXPECT_EQ(port_, 8000);
  EXPECT_EQ(name_, "default");
  EXPECT_EQ(common_.log_level, "info");
  EXPECT_EQ(common_.config_file, "");
}

TEST_F(ConfigTest, TomlFileSetsOptions) {
  const std::string file = WriteFile("svc.toml",
                                     "# a comment\n"
                                     "port = 8001\n"
                                     "name = \"rover-7\"\n"
                                     "dry-run = true\n"
                                     "log-level = \"debug\"\n");
  EXPECT_TRUE(Parse({"--config", file}));
  EXPECT_EQ(port_, 8001);
  EXPECT_EQ(name_, "rover-7");
  EXPECT_TRUE(dry_run_);
  EXPECT_EQ(common_.log_level, "debug");
  EXPECT_EQ(common_.config_file, file);
}

TEST_F(ConfigTest, FlagsOverrideFileWhateverTheOrder) {
  const std::string file =
      WriteFile("svc.toml", "port = 8001\nname = \"from-file\"\nlog-level = \"debug\"\n");
  EXPECT_TRUE(Parse({"--port", "9000", "--config", file, "--log-level", "warn"}));
  EXPECT_EQ(port_, 9000);                // flag
  EXPECT_EQ(common_.log_level, "warn");  // flag
  EXPECT_EQ(name_, "from-file");         // file, no flag given
}

TEST_F(ConfigTest, EqualsFormAndIniFiles) {
  const std::string file = WriteFile("svc.ini",
                                     "; INI comments start with a semicolon\n"
                                     "port=7000\n"
                                     "name=ini-rover\n");
  EXPECT_TRUE(Parse({"--config=" + file}));
  EXPECT_EQ(port_, 7000);
  EXPECT_EQ(name_, "ini-rover");
  EXPECT_EQ(common_.config_file, file);
}

TEST_F(ConfigTest, MissingFileIsNamed) {
  const std::string missing = (dir_ / "nope.toml").string();
  EXPECT_THAT(ParseError({"--config", missing}), HasSubstr(missing));
}

TEST_F(ConfigTest, BadValueInFileNamesOptionAndValue) {
  const std::string file = WriteFile("svc.toml", "port = \"abc\"\n");
  EXPECT_THAT(ParseError({"--config", file}),
              AllOf(HasSubstr("port"), HasSubstr("abc"), HasSubstr(file)));
}

TEST_F(ConfigTest, UnknownKeyInFileIsAnError) {
  const std::string file = WriteFile("svc.toml", "prot = 8001\n");
  EXPECT_THAT(ParseError({"--config", file}),
              AllOf(HasSubstr("unknown option 'prot'"), HasSubstr(file)));
}

TEST_F(ConfigTest, UnknownFlagIsNamed) {
  EXPECT_THAT(ParseError({"--bogus", "1"}), HasSubstr("--bogus"));
}

TEST_F(ConfigTest, BadFlagValueIsNamed) {
  EXPECT_THAT(ParseError({"--port", "eighty"}), AllOf(HasSubstr("--port"), HasSubstr("eighty")));
}

TEST_F(ConfigTest, UnknownLogLevelIsRejected) {
  EXPECT_THAT(ParseError({"--log-level", "loud"}),
              AllOf(HasSubstr("--log-level"), HasSubstr("loud")));
  const std::string file = WriteFile("svc.toml", "log-level = \"verbose\"\n");
  EXPECT_THAT(ParseError({"--config", file}), HasSubstr("verbose"));
}

TEST_F(ConfigTest, LogLevelIsCaseInsensitive) {
  EXPECT_TRUE(Parse({"--log-level", "DEBUG"}));
  EXPECT_EQ(common_.log_level, "DEBUG");  // stored as given; ParseLevel accepts it
}

TEST_F(ConfigTest, HelpReturnsFalseAndPrintsOptions) {
  EXPECT_FALSE(Parse({"--help"}));
  EXPECT_THAT(help_.str(), AllOf(HasSubstr("--config"), HasSubstr("--log-level"),
                                 HasSubstr("--port"), HasSubstr("test service")));
}

}  // namespace
}  // namespace erz::config
