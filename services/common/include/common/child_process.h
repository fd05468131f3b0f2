// A child process: spawn a program with extra environment, feed its stdin through a pipe, capture
// stdout and/or stderr on a pipe (read without blocking) or append them to a log file, wait for a
// line or text, signal, terminate with a deadline, kill -9, wait for the exit. The destructor
// kills (SIGKILL) and reaps a child that still runs, so no error path leaves a process behind.
// Used by erz-sim's HLS writer (ffmpeg) and by the integration tests (the real binaries).
//
// Not thread-safe: one thread owns a ChildProcess.
#pragma once

#include <sys/types.h>

#include <chrono>
#include <cstddef>
#include <filesystem>
#include <functional>
#include <map>
#include <string>
#include <string_view>
#include <vector>

namespace erz {

struct ChildOptions {
  // The child's environment is this process's own, minus the variables named in `unset_env`,
  // with `env` added (an inherited variable of the same name is replaced).
  std::map<std::string, std::string> env;
  std::vector<std::string> unset_env;
  // Streams captured go to one pipe (both on the same one, interleaved), read by Output() and
  // the WaitFor*() methods. Streams not captured are written to `log_file` when it is set
  // (created with mode 0644; appended to, or emptied first with truncate_log), and are otherwise
  // inherited from this process.
  bool capture_stdout = false;
  bool capture_stderr = false;
  std::filesystem::path log_file;
  bool truncate_log = false;
  // The child's stdin is a pipe this process writes with WriteStdin() and closes with
  // CloseStdin(); otherwise it is inherited.
  bool pipe_stdin = false;
  // argv[0] is looked up in PATH when it has no '/' (posix_spawnp); otherwise it is a path.
  bool search_path = false;
};

class ChildProcess {
 public:
  using Timeout = std::chrono::duration<double>;

  ChildProcess() = default;
  // Start(argv, options).
  explicit ChildProcess(std::vector<std::string> argv, const ChildOptions& options = {});
  ~ChildProcess();  // Kill9(), then closes the pipes
  ChildProcess(const ChildProcess&) = delete;
  ChildProcess& operator=(const ChildProcess&) = delete;

  // Spawns argv[0] with arguments argv[1..]. Throws std::invalid_argument for an empty argv,
  // std::logic_error while a child started earlier still runs, and std::runtime_error when a
  // pipe or the spawn fails (the message names the program and the reason). A ChildProcess whose
  // child has exited may be started again; the output of the previous child is dropped.
  void Start(std::vector<std::string> argv, const ChildOptions& options = {});

  // The child's pid while it runs (not yet reaped), else -1.
  pid_t pid() const { return pid_; }
  bool running() const { return pid_ > 0; }

  // Writes all of `data` to the child's stdin (options.pipe_stdin). A child that has closed its
  // stdin or exited shows up as std::runtime_error (EPIPE; SIGPIPE is blocked meanwhile), as
  // does a write without a stdin pipe.
  void WriteStdin(const void* data, std::size_t size);
  // Closes the stdin pipe (the child reads end-of-file). Idempotent.
  void CloseStdin();

  // Reads what the captured streams hold now, without blocking, and returns all the child has
  // printed on them since Start() ("" when nothing is captured).
  const std::string& Output();

  // The content of options.log_file ("" when there is none or it cannot be read).
  std::string Log() const;

  // Waits until the captured output holds a complete line (ended by '\n') that starts with
  // `prefix` / for which `pred` is true: true then; false when the streams end (the child
  // exited) or `timeout` passes first. Lines printed before this call count too. When `output`
  // is not null it is set to all the captured output read so far (for failure messages).
  bool WaitForLine(const std::string& prefix, Timeout timeout, std::string* output = nullptr);
  bool WaitForLine(const std::function<bool(std::string_view line)>& pred, Timeout timeout,
                   std::string* output = nullptr);

  // Waits until `text` appears anywhere in the captured output (a line need not be complete):
  // true then; false when the streams end or `timeout` passes first.
  bool WaitForText(const std::string& text, Timeout timeout);

  // Sends `sig` to the child if it runs.
  void Signal(int sig);

  // Waits for the child to exit by itself, reading the captured streams meanwhile (so that a
  // full pipe cannot stall it). Returns its exit status; -1 when it died of a signal, when it
  // was not running, or when it did not exit within `timeout` (then it still runs).
  int WaitExit(Timeout timeout);

  // Sends SIGTERM and waits for the exit; returns the exit status, or -1 when the child was not
  // running, died of a signal, or did not exit within `timeout` (then it is killed with
  // SIGKILL and reaped).
  int Terminate(Timeout timeout);

  // Sends SIGKILL if the child runs and reaps it (blocking until it is gone).
  void Kill9();

 private:
  bool TryReap(int* status);
  void Drain();
  bool WaitForOutput(const std::function<bool(const std::string&)>& done, Timeout timeout);
  void CloseOutput();

  pid_t pid_ = -1;
  int out_fd_ = -1;
  int in_fd_ = -1;
  bool eof_ = false;
  std::string program_;
  std::string output_;
  std::filesystem::path log_file_;
};

}  // namespace erz
