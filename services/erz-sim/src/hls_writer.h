// Writes raw BGR frames to an HLS H.264 stream by piping them into the `ffmpeg` command-line
// tool (the recordings/ folder of a FrodoBots-2K ride). Internal to erz-sim's generator.
#pragma once

#include <filesystem>
#include <opencv2/core.hpp>
#include <string>

#include "common/child_process.h"

namespace erz::sim::internal {

class HlsWriter {
 public:
  // Starts `ffmpeg` writing `playlist` (.m3u8) with segments "<playlist stem>_<n>.ts" beside it,
  // about 10 s each, from width x height frames at `fps`. ffmpeg's messages go to `log_file`.
  // Throws std::invalid_argument for odd or non-positive sizes (H.264 4:2:0 needs even ones) and
  // std::runtime_error when ffmpeg cannot be started.
  HlsWriter(const std::filesystem::path& playlist, int width_px, int height_px, double fps,
            const std::string& ffmpeg, const std::filesystem::path& log_file);
  ~HlsWriter();  // closes without checking; call Close() to see errors
  HlsWriter(const HlsWriter&) = delete;
  HlsWriter& operator=(const HlsWriter&) = delete;

  // Writes one CV_8UC3 frame of the configured size. Throws std::runtime_error (with ffmpeg's log
  // tail) when ffmpeg has gone away, std::invalid_argument for a wrong frame size or type.
  void Write(const cv::Mat& bgr);
  // Ends the stream and waits for ffmpeg. Throws std::runtime_error with ffmpeg's log tail when
  // it failed. Idempotent.
  void Close();
  int frames() const { return frames_; }

 private:
  std::string LogTail() const;
  std::filesystem::path playlist_, log_file_;
  int width_px_, height_px_;
  ChildProcess child_;  // ffmpeg, reading the frames on its stdin
  bool closed_ = false;
  int frames_ = 0;
};

}  // namespace erz::sim::internal
