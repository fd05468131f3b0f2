// HLS and MPEG-TS indexing for the ride reader (see frodobots/ride_reader.h): an HLS media
// playlist's segments, and the video frames of one MPEG-TS segment counted without decoding.
#include <algorithm>
#include <fstream>
#include <iterator>
#include <map>

#include "csv.h"
#include "frodobots/ride_reader.h"

namespace erz::frodobots::internal {

namespace fs = std::filesystem;

std::optional<int> CountTsFrames(const fs::path& ts_file) {
  // Only a regular file: a playlist may name anything, and reading a directory throws from the
  // stream buffer, a device such as /dev/zero never ends, a FIFO blocks.
  std::error_code ec;
  if (!fs::is_regular_file(ts_file, ec)) return std::nullopt;
  std::ifstream in(ts_file, std::ios::binary);
  if (!in) return std::nullopt;
  std::vector<unsigned char> data((std::istreambuf_iterator<char>(in)),
                                  std::istreambuf_iterator<char>());
  if (in.bad()) return std::nullopt;
  constexpr std::size_t kPacket = 188;
  const std::size_t n = data.size();
  int pmt_pid = -1, video_pid = -1;
  std::map<int, int> starts;  // PES starts per PID
  std::size_t pos = 0;
  auto synced = [&](std::size_t p) {
    return data[p] == 0x47 && (p + kPacket >= n || data[p + kPacket] == 0x47);
  };
  while (pos + kPacket <= n) {
    if (!synced(pos)) {
      ++pos;  // lost sync (garbage or a cut packet): look for the next packet start
      continue;
    }
    const unsigned char* p = &data[pos];
    pos += kPacket;
    const bool start = p[1] & 0x40;
    const int pid = ((p[1] & 0x1F) << 8) | p[2];
    const int afc = (p[3] >> 4) & 3;
    if (!(afc & 1)) continue;  // no payload
    std::size_t off = 4;
    if (afc & 2) off += 1 + p[4];
    if (off >= kPacket) continue;
    const unsigned char* pay = p + off;
    const std::size_t len = kPacket - off;
    if (pid == 0 && start) {  // PAT
      const std::size_t s = 1 + pay[0];
      if (s + 8 > len || pay[s] != 0x00) continue;
      const std::size_t sec = ((pay[s + 1] & 0x0F) << 8) | pay[s + 2];
      const std::size_t end = std::min(len, s + 3 + sec - 4);
      for (std::size_t i = s + 8; i + 4 <= end; i += 4) {
        const int prog = (pay[i] << 8) | pay[i + 1];
        if (prog != 0) {
          pmt_pid = ((pay[i + 2] & 0x1F) << 8) | pay[i + 3];
          break;
        }
      }
    } else if (pid == pmt_pid && start && video_pid < 0) {  // PMT
      const std::size_t s = 1 + pay[0];
      if (s + 12 > len || pay[s] != 0x02) continue;
      const std::size_t sec = ((pay[s + 1] & 0x0F) << 8) | pay[s + 2];
      const std::size_t end = std::min(len, s + 3 + sec - 4);
      std::size_t i = s + 12 + (((pay[s + 10] & 0x0F) << 8) | pay[s + 11]);
      while (i + 5 <= end) {
        const int type = pay[i];
        const int es_pid = ((pay[i + 1] & 0x1F) << 8) | pay[i + 2];
        const std::size_t es_len = ((pay[i + 3] & 0x0F) << 8) | pay[i + 4];
        if (type == 0x01 || type == 0x02 || type == 0x10 || type == 0x1B || type == 0x24) {
          video_pid = es_pid;
          break;
        }
        i += 5 + es_len;
      }
    } else if (start && len >= 3 && pay[0] == 0 && pay[1] == 0 && pay[2] == 1) {
      ++starts[pid];
    }
  }
  if (video_pid < 0) return std::nullopt;
  return starts[video_pid];
}

std::optional<std::vector<VideoSegment>> ReadPlaylist(const fs::path& m3u8) {
  std::ifstream in(m3u8);
  if (!in) return std::nullopt;
  std::vector<VideoSegment> segments;
  std::string line;
  bool first = true, discontinuity = false;
  double duration = 0;
  while (std::getline(in, line)) {
    if (!line.empty() && line.back() == '\r') line.pop_back();
    const std::string t = Trim(line);
    if (t.empty()) continue;
    if (first) {
      if (t.rfind("#EXTM3U", 0) != 0) return std::nullopt;
      first = false;
      continue;
    }
    if (t.rfind("#EXTINF:", 0) == 0) {
      double d = 0;
      if (ParseDouble(
              t.substr(8, t.find(',') == std::string::npos ? std::string::npos : t.find(',') - 8),
              &d) &&
          d >= 0 && d < 1e6) {
        duration = d;
      }
    } else if (t.rfind("#EXT-X-DISCONTINUITY", 0) == 0 &&
               t.rfind("#EXT-X-DISCONTINUITY-SEQUENCE", 0) != 0) {
      discontinuity = true;
    } else if (t[0] != '#') {
      VideoSegment seg;
      std::string uri = t.substr(0, t.find('?'));
      seg.file = fs::path(uri).is_absolute() ? fs::path(uri) : m3u8.parent_path() / uri;
      seg.duration_s = duration;
      seg.discontinuity_before = discontinuity;
      const auto frames = CountTsFrames(seg.file);
      if (frames) {
        seg.frames = *frames;
      } else {
        seg.missing = true;
      }
      segments.push_back(seg);
      discontinuity = false;
      duration = 0;
    }
  }
  if (first || in.bad()) return std::nullopt;
  return segments;
}

}  // namespace erz::frodobots::internal
