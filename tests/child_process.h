// What the integration tests use to start the real binaries (erz-sim, edge-agent, ingest, worker,
// dds-probe): ChildProcess (common/child_process.h: its destructor kills and reaps a child that
// still runs, so a failed assertion never leaves a process behind), and shell helpers.
#pragma once

#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <chrono>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <map>
#include <sstream>
#include <string>
#include <thread>
#include <vector>

#include "common/child_process.h"

namespace erz::testing {

// The child processes of common/child_process.h, under the names the tests have always used.
using erz::ChildOptions;
using erz::ChildProcess;

// One shell word, whatever it holds (an embedded ' becomes '\'').
inline std::string ShellQuote(const std::filesystem::path& p) {
  std::string q = "'";  // built in place: GCC 12's -Wrestrict misfires on "'" + s + "'"
  for (const char c : p.string()) {
    if (c == '\'') {
      q.append("'\\''");
    } else {
      q.push_back(c);
    }
  }
  q.push_back('\'');
  return q;
}

struct ShellResult {
  int rc = -1;  // exit status; -1 when it did not exit normally
  std::string out;
};

// Runs a shell command line with stdout captured and stderr appended to `stderr_log` (discarded
// when empty).
inline ShellResult RunShell(const std::string& cmd, const std::filesystem::path& stderr_log = {}) {
  ShellResult r;
  const std::string redirect =
      stderr_log.empty() ? std::string(" 2>/dev/null") : " 2>>" + ShellQuote(stderr_log);
  FILE* p = ::popen((cmd + redirect).c_str(), "r");
  if (!p) return r;
  char buf[4096];
  for (std::size_t n; (n = std::fread(buf, 1, sizeof buf, p)) > 0;) r.out.append(buf, n);
  const int status = ::pclose(p);
  r.rc = WIFEXITED(status) ? WEXITSTATUS(status) : -1;
  return r;
}

inline std::string ReadFileText(const std::filesystem::path& p) {
  std::ifstream in(p, std::ios::binary);
  std::stringstream s;
  s << in.rdbuf();
  return s.str();
}

}  // namespace erz::testing
