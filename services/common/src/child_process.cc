// A child process on posix_spawn (see common/child_process.h).
#include "common/child_process.h"

#include <fcntl.h>
#include <poll.h>
#include <pthread.h>
#include <signal.h>
#include <spawn.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <cstdint>
#include <cstring>
#include <ctime>
#include <fstream>
#include <sstream>
#include <stdexcept>
#include <thread>

extern char** environ;

namespace erz {
namespace {

std::chrono::steady_clock::time_point Deadline(ChildProcess::Timeout timeout) {
  return std::chrono::steady_clock::now() +
         std::chrono::duration_cast<std::chrono::steady_clock::duration>(timeout);
}

// Blocks SIGPIPE on this thread while writing to a pipe, so that a dead reader shows up as EPIPE
// instead of killing the process; a SIGPIPE raised meanwhile is consumed.
class ScopedSigpipeBlock {
 public:
  ScopedSigpipeBlock() {
    sigemptyset(&pipe_);
    sigaddset(&pipe_, SIGPIPE);
    pthread_sigmask(SIG_BLOCK, &pipe_, &old_);
  }
  ~ScopedSigpipeBlock() {
    const timespec zero{0, 0};
    while (sigtimedwait(&pipe_, nullptr, &zero) > 0) {
    }
    pthread_sigmask(SIG_SETMASK, &old_, nullptr);
  }
  ScopedSigpipeBlock(const ScopedSigpipeBlock&) = delete;
  ScopedSigpipeBlock& operator=(const ScopedSigpipeBlock&) = delete;

 private:
  sigset_t pipe_, old_;
};

// posix_spawn_file_actions_t, destroyed on every path.
class FileActions {
 public:
  FileActions() { posix_spawn_file_actions_init(&a_); }
  ~FileActions() { posix_spawn_file_actions_destroy(&a_); }
  FileActions(const FileActions&) = delete;
  FileActions& operator=(const FileActions&) = delete;
  posix_spawn_file_actions_t* get() { return &a_; }

 private:
  posix_spawn_file_actions_t a_;
};

void ClosePipe(int fds[2]) {
  for (int i = 0; i < 2; ++i) {
    if (fds[i] >= 0) ::close(fds[i]);
    fds[i] = -1;
  }
}

}  // namespace

ChildProcess::ChildProcess(std::vector<std::string> argv, const ChildOptions& options) {
  Start(std::move(argv), options);
}

ChildProcess::~ChildProcess() {
  Kill9();
  CloseOutput();
  CloseStdin();
}

void ChildProcess::Start(std::vector<std::string> argv, const ChildOptions& options) {
  if (argv.empty()) throw std::invalid_argument("ChildProcess::Start: empty argv");
  if (running()) throw std::logic_error("ChildProcess::Start: " + argv[0] + " still runs");
  CloseOutput();
  CloseStdin();
  output_.clear();
  eof_ = false;
  log_file_ = options.log_file;
  program_ = argv[0];

  const bool pipe_out = options.capture_stdout || options.capture_stderr;
  int out[2] = {-1, -1}, in[2] = {-1, -1};
  if (pipe_out && ::pipe2(out, O_CLOEXEC) != 0) {
    throw std::runtime_error("ChildProcess: pipe for " + program_ + ": " + std::strerror(errno));
  }
  if (options.pipe_stdin && ::pipe2(in, O_CLOEXEC) != 0) {
    const std::string why = std::strerror(errno);
    ClosePipe(out);
    throw std::runtime_error("ChildProcess: stdin pipe for " + program_ + ": " + why);
  }
  FileActions actions;
  if (options.pipe_stdin) posix_spawn_file_actions_adddup2(actions.get(), in[0], STDIN_FILENO);
  const bool log = !options.log_file.empty();
  const int log_flags = O_WRONLY | O_CREAT | (options.truncate_log ? O_TRUNC : O_APPEND);
  if (options.capture_stdout) {
    posix_spawn_file_actions_adddup2(actions.get(), out[1], STDOUT_FILENO);
  } else if (log) {
    posix_spawn_file_actions_addopen(actions.get(), STDOUT_FILENO, options.log_file.c_str(),
                                     log_flags, 0644);
  }
  if (options.capture_stderr) {
    posix_spawn_file_actions_adddup2(actions.get(), out[1], STDERR_FILENO);
  } else if (log && !options.capture_stdout) {
    posix_spawn_file_actions_adddup2(actions.get(), STDOUT_FILENO, STDERR_FILENO);
  } else if (log) {
    // stdout is captured: stderr alone goes to the log (appended: stdout did not open it).
    posix_spawn_file_actions_addopen(actions.get(), STDERR_FILENO, options.log_file.c_str(),
                                     O_WRONLY | O_CREAT | O_APPEND, 0644);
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
  const int rc = options.search_path
                     ? posix_spawnp(&pid, args[0], actions.get(), nullptr, args.data(), envp.data())
                     : posix_spawn(&pid, args[0], actions.get(), nullptr, args.data(), envp.data());
  // The child's ends.
  if (out[1] >= 0) ::close(out[1]);
  if (in[0] >= 0) ::close(in[0]);
  out[1] = in[0] = -1;
  if (rc != 0) {
    ClosePipe(out);
    ClosePipe(in);
    throw std::runtime_error("ChildProcess: cannot start '" + program_ + "': " + std::strerror(rc));
  }
  pid_ = pid;
  if (pipe_out) {
    out_fd_ = out[0];
    ::fcntl(out_fd_, F_SETFL, O_NONBLOCK);
  }
  in_fd_ = in[1];
}

void ChildProcess::WriteStdin(const void* data, std::size_t size) {
  if (in_fd_ < 0) {
    throw std::runtime_error("ChildProcess: " + program_ + " has no stdin pipe (closed or not " +
                             "asked for)");
  }
  const char* p = static_cast<const char*>(data);
  ScopedSigpipeBlock block;
  while (size > 0) {
    const ssize_t n = ::write(in_fd_, p, size);
    if (n < 0) {
      if (errno == EINTR) continue;
      throw std::runtime_error("ChildProcess: " + program_ + " stopped reading its stdin (" +
                               std::strerror(errno) + ")");
    }
    p += n;
    size -= static_cast<std::size_t>(n);
  }
}

void ChildProcess::CloseStdin() {
  if (in_fd_ >= 0) ::close(in_fd_);
  in_fd_ = -1;
}

const std::string& ChildProcess::Output() {
  Drain();
  return output_;
}

std::string ChildProcess::Log() const {
  if (log_file_.empty()) return "";
  std::ifstream in(log_file_, std::ios::binary);
  std::stringstream s;
  s << in.rdbuf();
  return s.str();
}

bool ChildProcess::WaitForLine(const std::string& prefix, Timeout timeout, std::string* output) {
  return WaitForLine(
      [&prefix](std::string_view line) { return line.substr(0, prefix.size()) == prefix; }, timeout,
      output);
}

bool ChildProcess::WaitForLine(const std::function<bool(std::string_view line)>& pred,
                               Timeout timeout, std::string* output) {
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

bool ChildProcess::WaitForText(const std::string& text, Timeout timeout) {
  return WaitForOutput(
      [&text](const std::string& out) { return out.find(text) != std::string::npos; }, timeout);
}

void ChildProcess::Signal(int sig) {
  if (running()) ::kill(pid_, sig);
}

int ChildProcess::WaitExit(Timeout timeout) {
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
    // Polling waitpid: there is no portable way to wait for a child with a deadline.
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
  }
}

int ChildProcess::Terminate(Timeout timeout) {
  if (!running()) return -1;
  ::kill(pid_, SIGTERM);
  const int rc = WaitExit(timeout);
  Kill9();
  return rc;
}

void ChildProcess::Kill9() {
  if (!running()) return;
  ::kill(pid_, SIGKILL);
  while (::waitpid(pid_, nullptr, 0) < 0 && errno == EINTR) {
  }
  pid_ = -1;
  Drain();
}

// Reaps the child if it has exited: true (and *status) then.
bool ChildProcess::TryReap(int* status) {
  const pid_t r = ::waitpid(pid_, status, WNOHANG);
  if (r == pid_ || (r < 0 && errno == ECHILD)) {
    if (r < 0) *status = -1;  // reaped elsewhere: the status is lost
    pid_ = -1;
    return true;
  }
  return false;
}

// Appends what the pipe holds now to output_; sets eof_ at its end.
void ChildProcess::Drain() {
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
bool ChildProcess::WaitForOutput(const std::function<bool(const std::string&)>& done,
                                 Timeout timeout) {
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

void ChildProcess::CloseOutput() {
  if (out_fd_ >= 0) ::close(out_fd_);
  out_fd_ = -1;
}

}  // namespace erz
