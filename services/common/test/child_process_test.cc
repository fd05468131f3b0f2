// Tests of ChildProcess: stdin pipe, captured output, log files, exit status, a missing program,
// SIGTERM with a deadline, and a child that stops reading its stdin.
#include "common/child_process.h"

#include <gtest/gtest.h>
#include <unistd.h>

#include <chrono>
#include <filesystem>
#include <fstream>
#include <stdexcept>
#include <string>

namespace erz {
namespace {

using namespace std::chrono_literals;

std::filesystem::path TempLog(const std::string& name) {
  const auto dir = std::filesystem::temp_directory_path() /
                   ("erz-child-" + std::to_string(::getpid()) + "-" + name);
  std::filesystem::create_directories(dir);
  return dir / "child.log";
}

TEST(ChildProcessTest, StdinPipeFeedsTheChildAndItsOutputIsCaptured) {
  ChildOptions o;
  o.pipe_stdin = true;
  o.capture_stdout = true;
  o.search_path = true;  // "sh" from PATH
  ChildProcess child({"sh", "-c", "echo ready; tr a-z A-Z; echo done"}, o);
  std::string out;
  ASSERT_TRUE(child.WaitForLine("ready", 10s, &out)) << out;
  const std::string text = "hello child\n";
  child.WriteStdin(text.data(), text.size());
  child.CloseStdin();
  EXPECT_EQ(child.WaitExit(10s), 0);
  EXPECT_EQ(child.Output(), "ready\nHELLO CHILD\ndone\n");
  EXPECT_FALSE(child.running());
}

TEST(ChildProcessTest, ExitStatusEnvironmentAndLogFile) {
  const auto log = TempLog("log");
  { std::ofstream(log) << "old content\n"; }
  ChildOptions o;
  o.env = {{"ERZ_CHILD_TEST", "42"}};
  o.log_file = log;
  o.truncate_log = true;
  ChildProcess child({"/bin/sh", "-c", "echo out $ERZ_CHILD_TEST; echo err >&2; exit 3"}, o);
  EXPECT_EQ(child.WaitExit(10s), 3);
  EXPECT_EQ(child.Log(), "out 42\nerr\n");
  std::filesystem::remove_all(log.parent_path());
}

TEST(ChildProcessTest, AMissingProgramIsNamedInTheError) {
  try {
    ChildProcess child({"/nonexistent/erz-program"});
    FAIL() << "started a program that does not exist";
  } catch (const std::runtime_error& e) {
    EXPECT_NE(std::string(e.what()).find("/nonexistent/erz-program"), std::string::npos)
        << e.what();
  }
  EXPECT_THROW(ChildProcess(std::vector<std::string>{}), std::invalid_argument);
}

TEST(ChildProcessTest, TerminateEndsAChildWithinItsDeadline) {
  ChildOptions o;
  o.capture_stdout = true;
  ChildProcess child(
      {"/bin/sh", "-c", "trap 'echo bye; exit 7' TERM; echo up; while :; do sleep 0.05; done"}, o);
  ASSERT_TRUE(child.WaitForLine("up", 10s));
  EXPECT_EQ(child.Terminate(10s), 7);
  EXPECT_NE(child.Output().find("bye"), std::string::npos) << child.Output();
  EXPECT_THROW(child.WriteStdin("x", 1), std::runtime_error) << "no stdin pipe";
}

TEST(ChildProcessTest, AChildThatStopsReadingIsAnErrorNotASignal) {
  ChildOptions o;
  o.pipe_stdin = true;
  ChildProcess child({"/bin/sh", "-c", "exit 0"}, o);
  EXPECT_EQ(child.WaitExit(10s), 0);
  const std::string block(1 << 16, 'x');
  EXPECT_THROW(
      {
        for (int i = 0; i < 64; ++i) child.WriteStdin(block.data(), block.size());
      },
      std::runtime_error);
}

}  // namespace
}  // namespace erz
