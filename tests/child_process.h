// A child process for integration tests that start the real binaries (erz-sim, edge-agent,
// ingest, worker, dds-probe): spawn with extra environment, capture stdout and/or stderr on a
// pipe (read without blocking) or append them to a log file, wait for a line or text, signal,
// terminate with a deadline, kill -9, wait for the exit. The destructor kills (SIGKILL) and reaps
// a child that still runs, so a failed assertion never leaves a process behind.
//
// Not thread-safe: one test thread owns a ChildProcess.
#pragma once

#include <fcntl.h>
#include <poll.h>
#include <signal.h>
#include <spawn.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <chrono>
#include <cstdint>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <functional>
#include <map>
#include <sstream>
#include <stdexcept>
#include <string>
#include <string_view>
#include <thread>
#include <vector>

extern char** environ;

namespace erz::testing {

struct ChildOptions {
  // The child's environment is the test's own, minus the variables named in `unset_env`, with
  // `env` added (an inherited variable of the same name is replaced).
  std::map<std::string, std::string> env;
  std::vector<std::string> unset_env;
  // Streams captured go to one pipe (both on the same one, interleaved), read by Output() and
  // the WaitFor*() methods. Streams not captured are appended to `log_file` when it is set
  // (created with mode 0644), and are otherwise inherited from the test (they show in its log).
  bool capture_stdout = false;
  bool capture_stderr = false;
  std::filesystem::path log_file;
};

class ChildProcess {
 public:
  using Timeout = std::chrono::duration<double>;

  ChildProcess() = default;
  // Start(argv, options).
  explicit ChildProcess(std::vector<std::string> argv, const ChildOptions& options = {}) {
    Start(std::move(argv), options);
  }
  ~ChildProcess() {
    Kill9();
    CloseOutput();
  }
  ChildProcess(const ChildProcess&) = delete;
  ChildProcess& operator=(const ChildProcess&) = delete;

  // Spawns argv[0] (a path; PATH is not searched) with arguments argv[1..]. Throws
  // std::invalid_argument for an empty argv, std::logic_error while a child started earlier
  // still runs, and std::runtime_error when the pipe or the spawn fails. A ChildProcess whose
  // child has exited may be started again; the output of the previous child is dropped.
  void Start(std::vector<std::string> argv, const ChildOptions& options = {}) {
    if (argv.empty()) throw std::invalid_argument("ChildProcess::Start: empty argv");
    if (running()) throw std::logic_error("ChildProcess::Start: " + argv[0] + " still runs");
    CloseOutput();
    output_.clear();
    eof_ = false;
    log_file_ = options.log_file;

    const bool pipe_out = options.capture_stdout || options.capture_stderr;
    int fds[2] = {-1, -1};
    if (pipe_out && ::pipe2(fds, O_CLOEXEC) != 0) {
      throw std::runtime_error(std::string("pipe2 failed: ") + std::strerror(errno));
    }
    posix_spawn_file_actions_t actions;
    posix_spawn_file_actions_init(&actions);
    const bool log = !options.log_file.empty();
    constexpr int kLogFlags = O_WRONLY | O_CREAT | O_APPEND;
    if (options.capture_stdout) {
      posix_spawn_file_actions_adddup2(&actions, fds[1], STDOUT_FILENO);
    } else if (log) {
      posix_spawn_file_actions_addopen(&actions, STDOUT_FILENO, options.log_file.c_str(), kLogFlags,
                                       0644);
    }
    if (options.capture_stderr) {
      posix_spawn_file_actions_adddup2(&actions, fds[1], STDERR_FILENO);
    } else if (log && !options.capture_stdout) {
      posix_spawn_file_actions_adddup2(&actions, STDOUT_FILENO, STDERR_FILENO);
    } else if (log) {
      posix_spawn_file_actions_addopen(&actions, STDERR_FILENO, options.log_file.c_str(), kLogFlags,
                                       0644);
    }

    std::vector<std::string> env_storage;
    for (char** e = environ; *e != nullptr; ++e) {
      const std::string kv = *e;
      const std::string key = kv.substr(0, kv.find('='));
      if (options.env.count(key) != 0) continue;
      if (std::find(options.unset_env.begin(), options.unset_env.end(), key) !=
          options.unset_env.end()) {
        continue;
      }
      env_storage.push_back(kv);
    }
    for (const auto& [k, v] : options.env) env_storage.push_back(k + "=" + v);
    std::vector<char*> args, envp;
    for (std::string& a : argv) args.push_back(a.data());
    args.push_back(nullptr);
    for (std::string& e : env_storage) envp.push_back(e.data());
    envp.push_back(nullptr);

    pid_t pid = -1;
    const int rc = posix_spawn(&pid, args[0], &actions, nullptr, args.data(), envp.data());
    posix_spawn_file_actions_destroy(&actions);
    if (pipe_out) ::close(fds[1]);
    if (rc != 0) {
      if (pipe_out) ::close(fds[0]);
      throw std::runtime_error("posix_spawn(" + argv[0] + "): " + std::strerror(rc));
    }
    pid_ = pid;
    if (pipe_out) {
      out_fd_ = fds[0];
      ::fcntl(out_fd_, F_SETFL, O_NONBLOCK);
    }
  }

  // The child's pid while it runs (not yet reaped), else -1.
  pid_t pid() const { return pid_; }
  bool running() const { return pid_ > 0; }

  // Reads what the captured streams hold now, without blocking, and returns all the child has
  // printed on them since Start() ("" when nothing is captured).
  const std::string& Output() {
    Drain();
    return output_;
  }

  // The content of options.log_file ("" when there is none or it cannot be read).
  std::string Log() const {
    if (log_file_.empty()) return "";
    std::ifstream in(log_file_, std::ios::binary);
    std::stringstream s;
    s << in.rdbuf();
    return s.str();
  }

  // Waits until the captured output holds a complete line (ended by '\n') that starts with
  // `prefix` / for which `pred` is true: true then; false when the streams end (the child
  // exited) or `timeout` passes first. Lines printed before this call count too. When `output`
  // is not null it is set to all the captured output read so far (for failure messages).
  bool WaitForLine(const std::string& prefix, Timeout timeout, std::string* output = nullptr) {
    return WaitForLine(
        [&prefix](std::string_view line) { return line.substr(0, prefix.size()) == prefix; },
        timeout, output);
  }
  bool WaitForLine(const std::function<bool(std::string_view line)>& pred, Timeout timeout,
                   std::string* output = nullptr) {
    const bool found = WaitForOutput(
        [&pred](const std::string& out) {
          std::size_t start = 0, end = 0;
          while ((end = out.find('\n', start)) != std::string::npos) {
            if (pred(std::string_view(out).substr(start, end - start))) return true;
            start = end + 1;
          }
          return false;
        },
        timeout);
    if (output != nullptr) *output = output_;
    return found;
  }

  // Waits until `text` appears anywhere in the captured output (a line need not be complete):
  // true then; false when the streams end or `timeout` passes first.
  bool WaitForText(const std::string& text, Timeout timeout) {
    return WaitForOutput(
        [&text](const std::string& out) { return out.find(text) != std::string::npos; }, timeout);
  }

  // Sends `sig` to the child if it runs.
  void Signal(int sig) {
    if (running()) ::kill(pid_, sig);
  }

  // Waits for the child to exit by itself, reading the captured streams meanwhile (so that a
  // full pipe cannot stall it). Returns its exit status; -1 when it died of a signal, when it
  // was not running, or when it did not exit within `timeout` (then it still runs).
  int WaitExit(Timeout timeout) {
    if (!running()) return -1;
    const auto deadline = Deadline(timeout);
    while (true) {
      int status = 0;
      if (TryReap(&status)) {
        Drain();  // what it printed last is still in the pipe
        return WIFEXITED(status) ? WEXITSTATUS(status) : -1;
      }
      if (std::chrono::steady_clock::now() >= deadline) return -1;
      Drain();
      std::this_thread::sleep_for(std::chrono::milliseconds(20));
    }
  }

  // Sends SIGTERM and waits for the exit; returns the exit status, or -1 when the child was not
  // running, died of a signal, or did not exit within `timeout` (then it is killed with
  // SIGKILL and reaped).
  int Terminate(Timeout timeout) {
    if (!running()) return -1;
    ::kill(pid_, SIGTERM);
    const int rc = WaitExit(timeout);
    Kill9();
    return rc;
  }

  // Sends SIGKILL if the child runs and reaps it (blocking until it is gone).
  void Kill9() {
    if (!running()) return;
    ::kill(pid_, SIGKILL);
    while (::waitpid(pid_, nullptr, 0) < 0 && errno == EINTR) {
    }
    pid_ = -1;
    Drain();
  }

 private:
  static std::chrono::steady_clock::time_point Deadline(Timeout timeout) {
    return std::chrono::steady_clock::now() +
           std::chrono::duration_cast<std::chrono::steady_clock::duration>(timeout);
  }

  // Reaps the child if it has exited: true (and *status) then.
  bool TryReap(int* status) {
    const pid_t r = ::waitpid(pid_, status, WNOHANG);
    if (r == pid_ || (r < 0 && errno == ECHILD)) {
      if (r < 0) *status = -1;  // reaped elsewhere: the status is lost
      pid_ = -1;
      return true;
    }
    return false;
  }

  // Appends what the pipe holds now to output_; sets eof_ at its end.
  void Drain() {
    if (out_fd_ < 0 || eof_) return;
    char buf[4096];
    while (true) {
      const ssize_t n = ::read(out_fd_, buf, sizeof buf);
      if (n > 0) {
        output_.append(buf, static_cast<std::size_t>(n));
      } else if (n < 0 && errno == EINTR) {
        continue;
      } else {
        if (n == 0 || (errno != EAGAIN && errno != EWOULDBLOCK)) eof_ = true;
        return;
      }
    }
  }

  // Reads the pipe until done(output_) holds (true), or it ends or `timeout` passes (false).
  bool WaitForOutput(const std::function<bool(const std::string&)>& done, Timeout timeout) {
    const auto deadline = Deadline(timeout);
    while (true) {
      Drain();
      if (done(output_)) return true;
      if (out_fd_ < 0 || eof_) return false;
      const auto left =
          std::chrono::ceil<std::chrono::milliseconds>(deadline - std::chrono::steady_clock::now());
      if (left.count() <= 0) return false;
      pollfd p{out_fd_, POLLIN, 0};
      ::poll(&p, 1, static_cast<int>(std::min<std::int64_t>(left.count(), 100)));
    }
  }

  void CloseOutput() {
    if (out_fd_ >= 0) ::close(out_fd_);
    out_fd_ = -1;
  }

  pid_t pid_ = -1;
  int out_fd_ = -1;
  bool eof_ = false;
  std::string output_;
  std::filesystem::path log_file_;
};

// A path as one single-quoted shell word.
inline std::string ShellQuote(const std::filesystem::path& p) {
  std::string q = p.string();  // built in place: GCC 12's -Wrestrict misfires on "'" + s + "'"
  q.insert(q.begin(), '\'');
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
