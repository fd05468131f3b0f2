// Fuzzes the FrodoBots-2K video indexing (frodobots/ride_reader.h's internal ReadPlaylist and
// CountTsFrames): the input is cut at each "|TS|"; the first piece is written as an HLS playlist
// (video.m3u8), piece i >= 1 as the MPEG-TS segment seg<i-1>.ts beside it, in a scratch folder
// holding nothing else. Invariants: frame counts are never negative; a segment the playlist
// names is missing exactly when CountTsFrames gives nothing for it.
#include <unistd.h>

#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <string>

#include "frodobots/ride_reader.h"
#include "fuzz_check.h"

namespace {

namespace fs = std::filesystem;
using namespace erz::frodobots;

// One scratch folder per process (in /dev/shm when it exists: no disk writes per input).
const fs::path& Scratch() {
  static const fs::path dir = [] {
    std::string tmpl = (fs::is_directory("/dev/shm") ? "/dev/shm" : fs::temp_directory_path().string());
    tmpl += "/erz-hls-fuzz-XXXXXX";
    if (mkdtemp(tmpl.data()) == nullptr) std::abort();
    std::atexit([] { std::error_code ec; fs::remove_all(Scratch(), ec); });
    return fs::path(tmpl);
  }();
  return dir;
}

void Write(const fs::path& path, std::string_view bytes) {
  std::ofstream out(path, std::ios::binary | std::ios::trunc);
  out.write(bytes.data(), static_cast<std::streamsize>(bytes.size()));
  FUZZ_CHECK(out.good());
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  const fs::path& dir = Scratch();
  // What the previous input wrote is removed (only those names: cheaper than listing the folder).
  static int written = 0;
  for (int i = 0; i < written; ++i) fs::remove(dir / ("seg" + std::to_string(i) + ".ts"));
  std::string_view input = erz::fuzz::AsText(data, size);
  int piece = 0;
  while (true) {
    const std::size_t cut = input.find("|TS|");
    const std::string_view bytes = input.substr(0, cut);
    if (piece == 0) {
      Write(dir / "video.m3u8", bytes);
    } else {
      const fs::path ts = dir / ("seg" + std::to_string(piece - 1) + ".ts");
      Write(ts, bytes);
      const std::optional<int> frames = internal::CountTsFrames(ts);
      FUZZ_CHECK(!frames || *frames >= 0);
    }
    ++piece;
    written = piece - 1;
    if (cut == std::string_view::npos) break;
    input.remove_prefix(cut + 4);
  }
  const auto segments = internal::ReadPlaylist(dir / "video.m3u8");
  if (segments) {
    for (const VideoSegment& s : *segments) {
      FUZZ_CHECK(s.frames >= 0);
      FUZZ_CHECK(s.duration_s >= 0);
      // Only the files written above are read: a playlist naming anything else (an absolute
      // path, another folder) is checked against what CountTsFrames says of that file too.
      FUZZ_CHECK(s.missing == !internal::CountTsFrames(s.file).has_value());
    }
  }
  return 0;
}
