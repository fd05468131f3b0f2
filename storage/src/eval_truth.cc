// EvalTruthStore: simulator ground truth in its own SQLite file, DIR/eval_truth.db.
#include "storage/eval_truth.h"

#include <sqlite3.h>

#include <cmath>
#include <mutex>
#include <optional>
#include <stdexcept>
#include <string>

#include "storage/sqlite_db.h"

namespace erz::storage {
namespace {

// Ordered schema steps (sqlite::Db::Migrate): never edit a released step, append a new one.
constexpr std::string_view kTruthMigrations[] = {
    // 1: truth samples.
    R"sql(
CREATE TABLE truth_samples(
  episode_id TEXT NOT NULL,
  t_unix_s REAL NOT NULL,
  x_m REAL, y_m REAL, theta_rad REAL,
  lat_deg REAL, lon_deg REAL,
  v_mps REAL, w_rps REAL,
  in_collision INTEGER NOT NULL
);
CREATE INDEX truth_by_time ON truth_samples(episode_id, t_unix_s);
)sql",
    // 2: per-episode simulator metadata (the ride's world, start pose, rover and cameras).
    R"sql(
CREATE TABLE episode_info(
  episode_id TEXT PRIMARY KEY,
  info TEXT NOT NULL,
  updated_unix_s REAL NOT NULL
);
)sql",
};

}  // namespace

struct EvalTruthStore::Impl {
  explicit Impl(const std::filesystem::path& file) : db(file, 10000) {
    db.Migrate(kTruthMigrations, "open " + file.string());
  }
  std::mutex mu;
  sqlite::Db db;
};

EvalTruthStore::EvalTruthStore(const std::filesystem::path& data_dir) {
  std::error_code ec;
  std::filesystem::create_directories(data_dir, ec);
  if (ec) {
    throw StorageError("EvalTruthStore: cannot create data directory " + data_dir.string() + ": " +
                       ec.message());
  }
  impl_ = std::make_unique<Impl>(data_dir / "eval_truth.db");
}

EvalTruthStore::~EvalTruthStore() = default;

void EvalTruthStore::AppendTruth(const std::string& episode_id,
                                 std::span<const TruthSample> samples) {
  if (episode_id.empty()) {
    throw std::invalid_argument("AppendTruth: episode_id must not be empty");
  }
  for (std::size_t i = 0; i < samples.size(); ++i) {
    if (!std::isfinite(samples[i].t_unix_s)) {
      throw std::invalid_argument("AppendTruth: row " + std::to_string(i) +
                                  ": t_unix_s must be finite");
    }
  }
  const std::string what = "AppendTruth(" + episode_id + ")";
  std::lock_guard lock(impl_->mu);
  sqlite::WriteScope tx(impl_->db, what);
  auto s = impl_->db.Prepare(
      "INSERT INTO truth_samples(episode_id, t_unix_s, x_m, y_m, theta_rad, lat_deg, lon_deg, "
      "v_mps, w_rps, in_collision) VALUES(?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10)",
      what);
  for (const TruthSample& r : samples) {
    s->Bind(1, episode_id);
    s->Bind(2, r.t_unix_s);
    s->Bind(3, r.x_m);
    s->Bind(4, r.y_m);
    s->Bind(5, r.theta_rad);
    s->Bind(6, r.lat_deg);
    s->Bind(7, r.lon_deg);
    s->Bind(8, r.v_mps);
    s->Bind(9, r.w_rps);
    s->Bind(10, r.in_collision ? 1 : 0);
    s->Run(what);
    sqlite3_reset(s->raw());
  }
  tx.Commit();
}

std::vector<TruthSample> EvalTruthStore::ReadTruth(const std::string& episode_id) {
  std::lock_guard lock(impl_->mu);
  auto s = impl_->db.Prepare(
      "SELECT t_unix_s, x_m, y_m, theta_rad, lat_deg, lon_deg, v_mps, w_rps, in_collision "
      "FROM truth_samples WHERE episode_id = ?1 ORDER BY t_unix_s, rowid",
      "ReadTruth");
  s->Bind(1, episode_id);
  std::vector<TruthSample> out;
  while (s->Step("ReadTruth")) {
    out.push_back(TruthSample{s->Double(0), s->Double(1), s->Double(2), s->Double(3), s->Double(4),
                              s->Double(5), s->Double(6), s->Double(7), s->Int64(8) != 0});
  }
  return out;
}

std::int64_t EvalTruthStore::DeleteTruth(const std::string& episode_id) {
  const std::string what = "DeleteTruth(" + episode_id + ")";
  std::lock_guard lock(impl_->mu);
  sqlite::WriteScope tx(impl_->db, what);
  std::int64_t n = 0;
  {
    auto s = impl_->db.Prepare("DELETE FROM truth_samples WHERE episode_id = ?1", what);
    s->Bind(1, episode_id);
    s->Run(what);
    n = sqlite3_changes64(impl_->db.handle());
  }
  auto s = impl_->db.Prepare("DELETE FROM episode_info WHERE episode_id = ?1", what);
  s->Bind(1, episode_id);
  s->Run(what);
  tx.Commit();
  return n;
}

void EvalTruthStore::PutEpisodeInfo(const std::string& episode_id, const nlohmann::json& info) {
  if (episode_id.empty()) {
    throw std::invalid_argument("PutEpisodeInfo: episode_id must not be empty");
  }
  if (!info.is_object()) {
    throw std::invalid_argument("PutEpisodeInfo(" + episode_id +
                                "): info must be a JSON object, got " +
                                std::string(info.type_name()));
  }
  std::string text;
  try {
    text = info.dump();
  } catch (const nlohmann::json::exception& e) {
    throw std::invalid_argument("PutEpisodeInfo(" + episode_id +
                                "): info cannot be serialized: " + e.what());
  }
  const std::string what = "PutEpisodeInfo(" + episode_id + ")";
  std::lock_guard lock(impl_->mu);
  sqlite::WriteScope tx(impl_->db, what);
  auto s = impl_->db.Prepare(
      "INSERT INTO episode_info(episode_id, info, updated_unix_s) VALUES(?1, ?2, ?3) "
      "ON CONFLICT(episode_id) DO UPDATE SET info = excluded.info, "
      "updated_unix_s = excluded.updated_unix_s",
      what);
  s->Bind(1, episode_id);
  s->Bind(2, text);
  s->Bind(3, sqlite::NowUnixS());
  s->Run(what);
  tx.Commit();
}

std::optional<nlohmann::json> EvalTruthStore::GetEpisodeInfo(const std::string& episode_id) {
  const std::string what = "GetEpisodeInfo(" + episode_id + ")";
  std::string text;
  {
    std::lock_guard lock(impl_->mu);
    auto s = impl_->db.Prepare("SELECT info FROM episode_info WHERE episode_id = ?1", what);
    s->Bind(1, episode_id);
    if (!s->Step(what)) return std::nullopt;
    text = s->Text(0);
  }
  try {
    return nlohmann::json::parse(text);
  } catch (const nlohmann::json::exception& e) {
    throw StorageError(what + ": stored info is not JSON: " + e.what());
  }
}

std::vector<std::string> EvalTruthStore::ListTruthEpisodes() {
  std::lock_guard lock(impl_->mu);
  auto s = impl_->db.Prepare("SELECT DISTINCT episode_id FROM truth_samples ORDER BY episode_id",
                             "ListTruthEpisodes");
  std::vector<std::string> out;
  while (s->Step("ListTruthEpisodes")) out.push_back(s->Text(0));
  return out;
}

}  // namespace erz::storage
