// HLS H.264 output through an ffmpeg child process (see hls_writer.h).
#include "hls_writer.h"

#include <fcntl.h>
#include <pthread.h>
#include <spawn.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <cmath>
#include <csignal>
#include <cstdio>
#include <cstring>
#include <ctime>
#include <fstream>
#include <sstream>
#include <stdexcept>
#include <vector>

extern char** environ;

namespace erz::sim::internal {
namespace {

// Blocks SIGPIPE on this thread while writing to the pipe, so that a dead ffmpeg shows up as
// EPIPE (an exception) instead of killing the process; a SIGPIPE raised meanwhile is consumed.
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

 private:
  sigset_t pipe_, old_;
};

}  // namespace

HlsWriter::HlsWriter(const std::filesystem::path& playlist, int width_px, int height_px, double fps,
                     const std::string& ffmpeg, const std::filesystem::path& log_file)
    : playlist_(playlist), log_file_(log_file), width_px_(width_px), height_px_(height_px) {
  if (width_px <= 0 || height_px <= 0 || width_px % 2 || height_px % 2) {
    throw std::invalid_argument("HlsWriter: frame size " + std::to_string(width_px) + "x" +
                                std::to_string(height_px) + " must be positive and even");
  }
  if (!(fps > 0)) throw std::invalid_argument("HlsWriter: fps must be > 0");
  char fps_text[32];
  std::snprintf(fps_text, sizeof fps_text, "%.6g", fps);
  const int gop = std::max(1, static_cast<int>(std::lround(2 * fps)));
  const std::string segments =
      (playlist.parent_path() / (playlist.stem().string() + "_%d.ts")).string();
  std::vector<std::string> args = {ffmpeg,
                                   "-hide_banner",
                                   "-loglevel",
                                   "error",
                                   "-nostdin",
                                   "-y",
                                   "-f",
                                   "rawvideo",
                                   "-pix_fmt",
                                   "bgr24",
                                   "-s",
                                   std::to_string(width_px) + "x" + std::to_string(height_px),
                                   "-r",
                                   fps_text,
                                   "-i",
                                   "-",
                                   "-c:v",
                                   "libx264",
                                   "-preset",
                                   "ultrafast",
                                   "-pix_fmt",
                                   "yuv420p",
                                   "-g",
                                   std::to_string(gop),
                                   "-f",
                                   "hls",
                                   "-hls_time",
                                   "10",
                                   "-hls_list_size",
                                   "0",
                                   "-hls_segment_filename",
                                   segments,
                                   playlist.string()};
  std::vector<char*> argv;
  for (auto& a : args) argv.push_back(a.data());
  argv.push_back(nullptr);

  int pipe_fds[2];
  if (pipe2(pipe_fds, O_CLOEXEC) != 0) {
    throw std::runtime_error(std::string("HlsWriter: pipe failed: ") + std::strerror(errno));
  }
  posix_spawn_file_actions_t actions;
  posix_spawn_file_actions_init(&actions);
  posix_spawn_file_actions_adddup2(&actions, pipe_fds[0], STDIN_FILENO);
  posix_spawn_file_actions_addopen(&actions, STDOUT_FILENO, log_file.c_str(),
                                   O_WRONLY | O_CREAT | O_TRUNC, 0644);
  posix_spawn_file_actions_adddup2(&actions, STDOUT_FILENO, STDERR_FILENO);
  const int rc = posix_spawnp(&pid_, ffmpeg.c_str(), &actions, nullptr, argv.data(), environ);
  posix_spawn_file_actions_destroy(&actions);
  close(pipe_fds[0]);
  if (rc != 0) {
    close(pipe_fds[1]);
    pid_ = -1;
    throw std::runtime_error("HlsWriter: cannot start '" + ffmpeg + "': " + std::strerror(rc));
  }
  fd_ = pipe_fds[1];
}

HlsWriter::~HlsWriter() {
  try {
    Close();
  } catch (const std::exception&) {
    // Destructors must not throw; Close() is the place to see errors.
  }
}

std::string HlsWriter::LogTail() const {
  std::ifstream in(log_file_);
  std::stringstream ss;
  ss << in.rdbuf();
  std::string text = ss.str();
  if (text.size() > 600) text = "..." + text.substr(text.size() - 600);
  return text.empty() ? "(no output)" : text;
}

void HlsWriter::Write(const cv::Mat& bgr) {
  if (bgr.type() != CV_8UC3 || bgr.cols != width_px_ || bgr.rows != height_px_) {
    throw std::invalid_argument("HlsWriter: frame must be CV_8UC3 " + std::to_string(width_px_) +
                                "x" + std::to_string(height_px_) + ", got " +
                                std::to_string(bgr.cols) + "x" + std::to_string(bgr.rows));
  }
  if (fd_ < 0) throw std::runtime_error("HlsWriter: write after Close on " + playlist_.string());
  const cv::Mat frame = bgr.isContinuous() ? bgr : bgr.clone();
  const char* data = reinterpret_cast<const char*>(frame.data);
  std::size_t left = frame.total() * frame.elemSize();
  ScopedSigpipeBlock block;
  while (left > 0) {
    const ssize_t n = ::write(fd_, data, left);
    if (n < 0) {
      if (errno == EINTR) continue;
      const std::string why = std::strerror(errno);
      throw std::runtime_error("HlsWriter: ffmpeg stopped taking frames for " + playlist_.string() +
                               " (" + why + "): " + LogTail());
    }
    data += n;
    left -= static_cast<std::size_t>(n);
  }
  ++frames_;
}

void HlsWriter::Close() {
  if (fd_ >= 0) {
    close(fd_);
    fd_ = -1;
  }
  if (pid_ > 0) {
    int status = 0;
    pid_t r;
    do {
      r = waitpid(pid_, &status, 0);
    } while (r < 0 && errno == EINTR);
    pid_ = -1;
    if (r < 0 || !WIFEXITED(status) || WEXITSTATUS(status) != 0) {
      throw std::runtime_error("HlsWriter: ffmpeg failed writing " + playlist_.string() + ": " +
                               LogTail());
    }
  }
}

}  // namespace erz::sim::internal
