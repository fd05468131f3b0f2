// Episode export as a FrodoBots-2K ride folder (see frodobots/ride_writer.h).
#include "frodobots/ride_writer.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <map>
#include <stdexcept>

#include "frodobots/ride_csv.h"
#include "frodobots/ride_reader.h"  // internal::CountTsFrames

namespace erz::frodobots {
namespace {

namespace fs = std::filesystem;

// Values keep 10 significant digits and times microseconds, so an export imports again to the
// same samples.
const RideCsvPrecision kPrecision = RideCsvPrecision::Export();

std::string Fmt(const char* fmt, double v) {
  if (std::isnan(v)) return "nan";
  char buf[64];
  std::snprintf(buf, sizeof buf, fmt, v);
  return buf;
}

std::vector<ImuCsvRecord> Records(const std::vector<const storage::ImuSample*>& samples) {
  std::vector<ImuCsvRecord> records;
  records.reserve(samples.size());
  for (const auto* s : samples) records.push_back({s->x, s->y, s->z, s->t_unix_s});
  return records;
}

void WriteImu(const fs::path& dir, const std::string& ride_id,
              const std::vector<storage::ImuSample>& imu, ExportResult* r) {
  ImuCsv out(dir, ride_id, kPrecision);
  // 1 s rows from the first record; each record goes to the row whose window holds it.
  std::map<int64_t, std::array<std::vector<const storage::ImuSample*>, 3>> rows;
  double t0 = INFINITY;
  for (const auto& s : imu) t0 = std::min(t0, s.t_unix_s);
  for (const auto& s : imu) {
    const int k = s.kind == "mag" ? 0 : s.kind == "accel" ? 1 : s.kind == "gyro" ? 2 : -1;
    if (k < 0) continue;
    rows[static_cast<int64_t>(std::floor(s.t_unix_s - t0))][k].push_back(&s);
  }
  for (const auto& [w, cells] : rows) {
    out.Row(Records(cells[0]), Records(cells[1]), Records(cells[2]),
            t0 + static_cast<double>(w) + 1.0);
    ++r->imu_rows;
  }
  out.Close();
}

void WriteCamera(const fs::path& dir, const std::string& ride_id, const std::string& camera,
                 const std::vector<const storage::Frame*>& frames, storage::BlobStore& blobs,
                 ExportResult* r) {
  const std::string uid = camera == "front" ? "1000" : "1001";
  // Segments in the order of their frames; each segment's frame count from the blob itself.
  std::vector<std::string> order;
  std::map<std::string, int> seg_frames;
  std::vector<const storage::Frame*> sorted = frames;
  std::sort(sorted.begin(), sorted.end(), [](auto* a, auto* b) { return a->seq < b->seq; });
  std::vector<const storage::Frame*> kept;
  for (const auto* f : sorted) {
    if (f->media != "hls-segment" || !blobs.Has(f->blob_sha256)) {
      ++r->frames_not_exported;
      continue;
    }
    if (!seg_frames.count(f->blob_sha256)) {
      const auto n = internal::CountTsFrames(blobs.Path(f->blob_sha256));
      seg_frames[f->blob_sha256] = n ? *n : -1;
      if (n) order.push_back(f->blob_sha256);
    }
    if (seg_frames[f->blob_sha256] < 0) {
      ++r->frames_not_exported;  // not MPEG-TS (e.g. the old layout's .mp4)
      continue;
    }
    kept.push_back(f);
  }
  if (kept.empty()) return;
  double fps = 20;
  if (kept.size() > 1) {
    double lo = INFINITY, hi = -INFINITY;
    for (const auto* f : kept) lo = std::min(lo, f->t_unix_s), hi = std::max(hi, f->t_unix_s);
    if (hi > lo) fps = static_cast<double>(kept.size() - 1) / (hi - lo);
  }
  fs::create_directories(dir / "recordings");
  const std::string stem = ride_id + "_uid_s_" + uid + "__uid_e_video";
  std::map<std::string, int64_t> offset;
  std::string playlist_body;
  int64_t total = 0;
  double max_dur = 1;
  for (std::size_t i = 0; i < order.size(); ++i) {
    const std::string name = stem + "_" + std::to_string(i) + ".ts";
    fs::copy_file(blobs.Path(order[i]), dir / "recordings" / name);
    offset[order[i]] = total;
    total += seg_frames[order[i]];
    const double dur = seg_frames[order[i]] / fps;
    max_dur = std::max(max_dur, dur);
    playlist_body += Fmt("#EXTINF:%.6f,\n", dur) + name + "\n";
    ++r->segments;
  }
  LineFile pl(dir / "recordings" / (stem + ".m3u8"), "#EXTM3U");
  pl.Line("#EXT-X-VERSION:3");
  pl.Line("#EXT-X-TARGETDURATION:" + std::to_string(static_cast<int>(std::ceil(max_dur))));
  pl.Line("#EXT-X-MEDIA-SEQUENCE:0");
  playlist_body.pop_back();
  pl.Line(playlist_body);
  pl.Line("#EXT-X-ENDLIST");
  pl.Close();

  std::vector<std::pair<int64_t, double>> rows;
  for (const auto* f : kept)
    rows.emplace_back(offset[f->blob_sha256] + f->index_in_blob, f->t_unix_s);
  std::sort(rows.begin(), rows.end());
  CameraTimestampsCsv ts(dir, ride_id, camera, kPrecision);
  for (const auto& [id, t] : rows) {
    ts.Row(id, t);
    ++r->frames;
  }
  ts.Close();
}

}  // namespace

ExportResult ExportEpisode(storage::Store& store, storage::BlobStore& blobs,
                           const std::string& episode_id, const fs::path& out_dir) {
  const auto ep = store.GetEpisode(episode_id);
  if (!ep) throw std::invalid_argument("export: no episode '" + episode_id + "'");
  std::string ride_id = episode_id;
  if (ep->meta.is_object() && ep->meta.contains("ride_id") && ep->meta["ride_id"].is_string() &&
      !ep->meta["ride_id"].get<std::string>().empty()) {
    ride_id = ep->meta["ride_id"].get<std::string>();
  }
  for (char& c : ride_id) {
    if (!std::isalnum(static_cast<unsigned char>(c)) && c != '-' && c != '_') c = '_';
  }
  ExportResult r;
  r.ride_dir = out_dir / episode_id;
  std::error_code ec;
  if (fs::exists(r.ride_dir, ec) && !fs::is_empty(r.ride_dir, ec)) {
    throw std::runtime_error("export: " + r.ride_dir.string() + " exists and is not empty");
  }
  fs::create_directories(r.ride_dir);
  try {
    {
      ControlCsv out(r.ride_dir, ride_id, kPrecision);
      for (const auto& c : store.ReadControl(episode_id)) {
        out.Row(c.linear, c.angular, c.rpm, c.t_unix_s);
        ++r.control_rows;
      }
      out.Close();
    }
    {
      GpsCsv out(r.ride_dir, ride_id, kPrecision);
      for (const auto& g : store.ReadGps(episode_id)) {
        out.Row(g.lat_deg, g.lon_deg, g.t_unix_s);
        ++r.gps_rows;
      }
      out.Close();
    }
    WriteImu(r.ride_dir, ride_id, store.ReadImu(episode_id), &r);
    const std::vector<storage::Frame> frames = store.ReadFrames(episode_id);
    for (const std::string camera : {"front", "rear"}) {
      std::vector<const storage::Frame*> mine;
      for (const auto& f : frames) {
        if (f.camera == camera) mine.push_back(&f);
      }
      WriteCamera(r.ride_dir, ride_id, camera, mine, blobs, &r);
    }
  } catch (...) {
    fs::remove_all(r.ride_dir, ec);
    throw;
  }
  return r;
}

}  // namespace erz::frodobots
