// HLS H.264 output through an ffmpeg child process (see hls_writer.h).
#include "hls_writer.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <sstream>
#include <stdexcept>
#include <vector>

namespace erz::sim::internal {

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
  ChildOptions options;
  options.pipe_stdin = true;
  options.search_path = true;
  options.log_file = log_file;
  options.truncate_log = true;
  try {
    child_.Start(std::move(args), options);
  } catch (const std::runtime_error& e) {
    throw std::runtime_error("HlsWriter: " + std::string(e.what()));
  }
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
  if (closed_) throw std::runtime_error("HlsWriter: write after Close on " + playlist_.string());
  const cv::Mat frame = bgr.isContinuous() ? bgr : bgr.clone();
  try {
    child_.WriteStdin(frame.data, frame.total() * frame.elemSize());
  } catch (const std::runtime_error& e) {
    throw std::runtime_error("HlsWriter: ffmpeg stopped taking frames for " + playlist_.string() +
                             " (" + e.what() + "): " + LogTail());
  }
  ++frames_;
}

void HlsWriter::Close() {
  if (closed_) return;
  closed_ = true;
  child_.CloseStdin();
  // ffmpeg finishes the last segment and the playlist within seconds of its input's end.
  const int rc = child_.WaitExit(std::chrono::minutes(5));
  const bool hung = child_.running();
  child_.Kill9();
  if (rc != 0) {
    throw std::runtime_error("HlsWriter: ffmpeg " +
                             std::string(hung ? "did not finish within 5 min" : "failed") +
                             " writing " + playlist_.string() + ": " + LogTail());
  }
}

}  // namespace erz::sim::internal
