// Tests for the Store on both backends (SQLite, PostgreSQL): migrations, CRUD, chunks, streams,
// transactions, threads; crashes and the WAL on SQLite only.
#include <gtest/gtest.h>
#include <signal.h>
#include <sqlite3.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cmath>
#include <string>
#include <thread>
#include <vector>

#include "pg_test_server.h"
#include "storage/store.h"
#include "test_dir.h"

namespace erz::storage {
namespace {

namespace fs = std::filesystem;
using testing::Backend;
using testing::ExecDirect;
using testing::StoreHarness;
using testing::TempDir;

// Runs one query on the database file directly (not through the Store) and returns the first
// column of the first row as text ("" when no row).
std::string QueryText(const fs::path& db_file, const std::string& sql) {
  sqlite3* db = nullptr;
  EXPECT_EQ(sqlite3_open_v2(db_file.c_str(), &db, SQLITE_OPEN_READWRITE, nullptr), SQLITE_OK);
  sqlite3_busy_timeout(db, 5000);
  sqlite3_stmt* s = nullptr;
  EXPECT_EQ(sqlite3_prepare_v2(db, sql.c_str(), -1, &s, nullptr), SQLITE_OK) << sqlite3_errmsg(db);
  std::string out;
  if (sqlite3_step(s) == SQLITE_ROW && sqlite3_column_text(s, 0)) {
    out = reinterpret_cast<const char*>(sqlite3_column_text(s, 0));
  }
  sqlite3_finalize(s);
  sqlite3_close(db);
  return out;
}

std::int64_t Count(const fs::path& db_file, const std::string& table) {
  return std::stoll(QueryText(db_file, "SELECT COUNT(*) FROM " + table));
}

Episode MakeEpisode(const std::string& id, const std::string& robot = "erz-1",
                    double started = 1700000000.0) {
  Episode e;
  e.id = id;
  e.robot_id = robot;
  e.source = "frodobots";
  e.status = "receiving";
  e.started_unix_s = started;
  return e;
}

std::vector<ControlSample> MakeControl(std::size_t n, double t0 = 1700000000.0) {
  std::vector<ControlSample> v(n);
  for (std::size_t i = 0; i < n; ++i) {
    v[i].t_unix_s = t0 + 0.1 * static_cast<double>(i);
    v[i].linear = 0.5;
    v[i].angular = -0.1;
    v[i].rpm = {10, 11, 12, 13};
  }
  return v;
}

// The store's contract, run against each backend (SQLite in a temporary data directory,
// PostgreSQL in a schema of its own on the test binary's server).
class StoreTest : public ::testing::TestWithParam<Backend> {
 protected:
  void SetUp() override {
    store_ = db_.Open();
    store_->UpsertRobot({.id = "erz-1", .created_unix_s = 1690000000.0, .meta = {{"city", "x"}}});
  }
  bool sqlite() const { return GetParam() == Backend::kSqlite; }

  StoreHarness db_{GetParam()};
  std::unique_ptr<Store> store_;
};

INSTANTIATE_TEST_SUITE_P(Backends, StoreTest,
                         ::testing::Values(Backend::kSqlite, Backend::kPostgres),
                         testing::BackendName);

// ---- Migrations ----

TEST(StoreOpenTest, MigratesEmptyDirAndReopenIsIdempotent) {
  TempDir dir;
  fs::path data = dir.path() / "new" / "data";  // created with parents
  {
    auto store = OpenStore(data);
    EXPECT_EQ(store->schema_version(), 8);
    store->UpsertRobot({.id = "r"});
  }
  EXPECT_TRUE(fs::is_directory(data / "blobs"));
  EXPECT_TRUE(fs::is_regular_file(data / "fleet.db"));
  EXPECT_EQ(QueryText(data / "fleet.db", "PRAGMA journal_mode"), "wal");
  EXPECT_EQ(Count(data / "fleet.db", "schema_version"), 8);
  for (int i = 0; i < 2; ++i) {
    auto store = OpenStore(data);
    EXPECT_EQ(store->schema_version(), 8);
    EXPECT_TRUE(store->GetRobot("r").has_value());
  }
  EXPECT_EQ(Count(data / "fleet.db", "schema_version"), 8);
}

TEST(StoreOpenTest, RefusesNewerSchemaWithoutChangingIt) {
  TempDir dir;
  OpenStore(dir.path());
  ASSERT_EQ(ExecDirect(dir.path() / "fleet.db",
                       "INSERT INTO schema_version(version, applied_unix_s) VALUES(9, 0)"),
            SQLITE_OK);
  try {
    OpenStore(dir.path());
    FAIL() << "expected SchemaTooNewError";
  } catch (const SchemaTooNewError& e) {
    EXPECT_NE(std::string(e.what()).find("version 9"), std::string::npos) << e.what();
  }
  EXPECT_EQ(QueryText(dir.path() / "fleet.db", "SELECT MAX(version) FROM schema_version"), "9");
}

TEST(StoreOpenTest, NotADatabaseIsAStorageError) {
  TempDir dir;
  {
    std::FILE* f = std::fopen((dir.path() / "fleet.db").c_str(), "wb");
    std::fputs("this is not a database file, it is just some text that is long enough", f);
    std::fclose(f);
  }
  EXPECT_THROW(OpenStore(dir.path()), StorageError);
}

// ---- Robots and episodes ----

TEST_P(StoreTest, RobotUpsertKeepsCreatedTimeAndReplacesMeta) {
  store_->UpsertRobot({.id = "erz-1", .created_unix_s = 5.0, .meta = {{"city", "y"}}});
  auto r = store_->GetRobot("erz-1");
  ASSERT_TRUE(r);
  EXPECT_EQ(r->created_unix_s, 1690000000.0);
  EXPECT_EQ(r->meta["city"], "y");
  store_->UpsertRobot({.id = "erz-0"});
  auto all = store_->ListRobots();
  ASSERT_EQ(all.size(), 2u);
  EXPECT_EQ(all[0].id, "erz-0");
  EXPECT_GT(all[0].created_unix_s, 1.6e9);  // 0 means now
  EXPECT_FALSE(store_->GetRobot("nobody"));
  EXPECT_THROW(store_->UpsertRobot({.id = ""}), std::invalid_argument);
  EXPECT_THROW(store_->UpsertRobot({.id = "x", .created_unix_s = std::nan("")}),
               std::invalid_argument);
}

TEST_P(StoreTest, EpisodeCreateGetRoundTripsEveryField) {
  Episode e = MakeEpisode("ride_1");
  e.source = "sim";
  e.status = "complete";
  e.ended_unix_s = 1700000100.5;
  e.duration_s = 100.5;
  e.n_samples = 1005;
  e.n_frames = 2010;
  e.distance_m = 42.25;
  e.meta = {{"faults", {{"gps_jumps", 3}}}};
  store_->CreateEpisode(e);
  auto got = store_->GetEpisode("ride_1");
  ASSERT_TRUE(got);
  EXPECT_EQ(got->id, e.id);
  EXPECT_EQ(got->robot_id, e.robot_id);
  EXPECT_EQ(got->source, "sim");
  EXPECT_EQ(got->status, "complete");
  EXPECT_EQ(got->started_unix_s, e.started_unix_s);
  EXPECT_EQ(got->ended_unix_s, e.ended_unix_s);
  EXPECT_EQ(got->duration_s, e.duration_s);
  EXPECT_EQ(got->n_samples, e.n_samples);
  EXPECT_EQ(got->n_frames, e.n_frames);
  EXPECT_EQ(got->distance_m, e.distance_m);
  EXPECT_EQ(got->meta, e.meta);
  EXPECT_FALSE(store_->GetEpisode("ride_2"));
  // Unknown end time round-trips as NaN.
  store_->CreateEpisode(MakeEpisode("ride_open"));
  EXPECT_TRUE(std::isnan(store_->GetEpisode("ride_open")->ended_unix_s));
}

TEST_P(StoreTest, CreateEpisodeFailsClearly) {
  store_->CreateEpisode(MakeEpisode("dup"));
  try {
    store_->CreateEpisode(MakeEpisode("dup"));
    FAIL() << "expected AlreadyExistsError";
  } catch (const AlreadyExistsError& e) {
    EXPECT_NE(std::string(e.what()).find("dup"), std::string::npos) << e.what();
  }
  EXPECT_THROW(store_->CreateEpisode(MakeEpisode("orphan", "no-such-robot")), NotFoundError);

  auto expect_bad = [&](Episode e, const std::string& field) {
    try {
      store_->CreateEpisode(e);
      FAIL() << "expected invalid_argument for " << field;
    } catch (const std::invalid_argument& ex) {
      EXPECT_NE(std::string(ex.what()).find(field), std::string::npos) << ex.what();
    }
  };
  Episode e = MakeEpisode("bad");
  e.source = "youtube";
  expect_bad(e, "source");
  e = MakeEpisode("bad");
  e.status = "done";
  expect_bad(e, "status");
  e = MakeEpisode("bad");
  e.started_unix_s = std::nan("");
  expect_bad(e, "started_unix_s");
  e = MakeEpisode("");
  expect_bad(e, "id");
  e = MakeEpisode("bad", "");
  expect_bad(e, "robot_id");
  e = MakeEpisode("bad");
  e.n_frames = -1;
  expect_bad(e, "n_frames");
  EXPECT_FALSE(store_->GetEpisode("bad"));
  EXPECT_EQ(store_->ListEpisodes().size(), 1u);
}

TEST_P(StoreTest, ListEpisodesFiltersNewestFirstWithLimit) {
  store_->UpsertRobot({.id = "erz-2"});
  for (int i = 0; i < 6; ++i) {
    Episode e = MakeEpisode("ep" + std::to_string(i), i % 2 ? "erz-2" : "erz-1", 1000.0 + i);
    e.source = i < 3 ? "teleop" : "frodobots";
    e.status = i == 5 ? "complete" : "receiving";
    store_->CreateEpisode(e);
  }
  auto all = store_->ListEpisodes();
  ASSERT_EQ(all.size(), 6u);
  EXPECT_EQ(all.front().id, "ep5");
  EXPECT_EQ(all.back().id, "ep0");
  auto r2 = store_->ListEpisodes({.robot_id = "erz-2"});
  ASSERT_EQ(r2.size(), 3u);
  for (auto& e : r2) EXPECT_EQ(e.robot_id, "erz-2");
  EXPECT_EQ(store_->ListEpisodes({.source = "teleop"}).size(), 3u);
  auto done = store_->ListEpisodes({.status = "complete"});
  ASSERT_EQ(done.size(), 1u);
  EXPECT_EQ(done[0].id, "ep5");
  EXPECT_EQ(store_->ListEpisodes({.robot_id = "erz-1", .source = "frodobots"}).size(), 1u);
  auto two = store_->ListEpisodes({.limit = 2});
  ASSERT_EQ(two.size(), 2u);
  EXPECT_EQ(two[1].id, "ep4");
  EXPECT_THROW(store_->ListEpisodes({.status = "nope"}), std::invalid_argument);
}

TEST_P(StoreTest, UpdateEpisodeChangesOnlyGivenFields) {
  Episode e = MakeEpisode("ep");
  e.meta = {{"a", 1}};
  store_->CreateEpisode(e);
  EXPECT_TRUE(store_->UpdateEpisode(
      "ep", {.status = "complete", .ended_unix_s = 1700000060.0, .n_samples = 600}));
  auto got = *store_->GetEpisode("ep");
  EXPECT_EQ(got.status, "complete");
  EXPECT_EQ(got.ended_unix_s, 1700000060.0);
  EXPECT_EQ(got.n_samples, 600);
  EXPECT_EQ(got.n_frames, 0);
  EXPECT_EQ(got.meta, e.meta);
  EXPECT_TRUE(store_->UpdateEpisode(
      "ep", {.duration_s = 60.0, .distance_m = 12.5, .meta = nlohmann::json{{"b", 2}}}));
  got = *store_->GetEpisode("ep");
  EXPECT_EQ(got.status, "complete");
  EXPECT_EQ(got.ended_unix_s, 1700000060.0);
  EXPECT_EQ(got.duration_s, 60.0);
  EXPECT_EQ(got.distance_m, 12.5);
  EXPECT_EQ(got.meta, (nlohmann::json{{"b", 2}}));
  EXPECT_TRUE(store_->UpdateEpisode("ep", {.ended_unix_s = std::nan("")}));
  EXPECT_TRUE(std::isnan(store_->GetEpisode("ep")->ended_unix_s));
  EXPECT_FALSE(store_->UpdateEpisode("missing", {.status = "failed"}));
  EXPECT_THROW(store_->UpdateEpisode("ep", {.status = "bogus"}), std::invalid_argument);
  EXPECT_THROW(store_->UpdateEpisode("ep", {.n_frames = -3}), std::invalid_argument);
  EXPECT_EQ(store_->GetEpisode("ep")->status, "complete");
}

// ---- Chunks ----

TEST_P(StoreTest, PutChunkIsIdempotentAndDetectsConflicts) {
  store_->CreateEpisode(MakeEpisode("ep"));
  std::string a = store_->blobs().Put(std::string_view("chunk 0"));
  std::string b = store_->blobs().Put(std::string_view("chunk 0, resent differently"));
  Chunk c{"ep", 0, a, 7, 1700000001.0};
  EXPECT_EQ(store_->PutChunk(c), PutChunkResult::kStored);
  EXPECT_EQ(store_->PutChunk(c), PutChunkResult::kDuplicate);
  Chunk other = c;
  other.sha256_hex = b;
  EXPECT_EQ(store_->PutChunk(other), PutChunkResult::kConflict);
  auto chunks = store_->ListChunks("ep");
  ASSERT_EQ(chunks.size(), 1u);
  EXPECT_EQ(chunks[0].sha256_hex, a);  // the first one stays
  EXPECT_EQ(chunks[0].size_bytes, 7);
  EXPECT_EQ(chunks[0].received_unix_s, 1700000001.0);

  EXPECT_EQ(store_->PutChunk({"ep", 2, b, 27, 1700000003.0}), PutChunkResult::kStored);
  EXPECT_EQ(store_->PutChunk({"ep", 1, a, 7, 1700000002.0}), PutChunkResult::kStored);
  chunks = store_->ListChunks("ep");
  ASSERT_EQ(chunks.size(), 3u);
  for (std::int64_t i = 0; i < 3; ++i) EXPECT_EQ(chunks[static_cast<std::size_t>(i)].seq, i);

  std::string absent = Sha256Hex(std::string_view("not stored"));
  EXPECT_THROW(store_->PutChunk({"ep", 3, absent, 1, 1.0}), NotFoundError);
  EXPECT_THROW(store_->PutChunk({"nope", 0, a, 7, 1.0}), NotFoundError);
  EXPECT_THROW(store_->PutChunk({"ep", -1, a, 7, 1.0}), std::invalid_argument);
  EXPECT_THROW(store_->PutChunk({"ep", 4, "abc", 7, 1.0}), std::invalid_argument);
  EXPECT_THROW(store_->PutChunk({"ep", 4, a, 7, std::nan("")}), std::invalid_argument);
  EXPECT_EQ(store_->ListChunks("ep").size(), 3u);
  EXPECT_TRUE(store_->ListChunks("nope").empty());
  // The connection is back to synchronous=NORMAL (1) after the FULL chunk commit: checked by
  // a later write working normally.
  store_->CreateEpisode(MakeEpisode("ep2"));
}

// ---- Streams ----

TEST_P(StoreTest, StreamsRoundTripEveryFieldSortedByTime) {
  store_->CreateEpisode(MakeEpisode("ep"));
  std::vector<ControlSample> control(3);
  control[0] = {1700000000.2, 0.5, -0.25, {1, 2, 3, 4}, 1700000000.15, 1700000000.25};
  control[1] = {1700000000.1, -1.0, 1.0, {-5, -6, -7, -8}, kUnknownTime, kUnknownTime};
  control[2] = {1700000000.2, 0.0, 0.0, {0, 0, 0, 0}, kUnknownTime, 1700000000.3};  // tie
  store_->AppendControl("ep", control);
  auto c = store_->ReadControl("ep");
  ASSERT_EQ(c.size(), 3u);
  EXPECT_EQ(c[0].t_unix_s, 1700000000.1);
  EXPECT_EQ(c[0].linear, -1.0);
  EXPECT_EQ(c[0].angular, 1.0);
  EXPECT_EQ(c[0].rpm, (std::array<double, 4>{-5, -6, -7, -8}));
  EXPECT_TRUE(std::isnan(c[0].sent_unix_s));
  EXPECT_TRUE(std::isnan(c[0].applied_unix_s));
  EXPECT_EQ(c[1].t_unix_s, 1700000000.2);  // ties keep append order
  EXPECT_EQ(c[1].linear, 0.5);
  EXPECT_EQ(c[1].angular, -0.25);
  EXPECT_EQ(c[1].rpm, (std::array<double, 4>{1, 2, 3, 4}));
  EXPECT_EQ(c[1].sent_unix_s, 1700000000.15);
  EXPECT_EQ(c[1].applied_unix_s, 1700000000.25);
  EXPECT_EQ(c[2].linear, 0.0);
  EXPECT_TRUE(std::isnan(c[2].sent_unix_s));
  EXPECT_EQ(c[2].applied_unix_s, 1700000000.3);

  std::vector<GpsSample> gps = {{1700000002.0, 1000.0, 1000.0, kUnknownTime},
                                {1700000001.0, 48.8566, 2.3522, 3.0},
                                {1700000003.0, std::nan(""), std::nan(""), 0.0}};
  store_->AppendGps("ep", gps);
  auto g = store_->ReadGps("ep");
  ASSERT_EQ(g.size(), 3u);
  EXPECT_EQ(g[0].t_unix_s, 1700000001.0);
  EXPECT_EQ(g[0].lat_deg, 48.8566);
  EXPECT_EQ(g[0].lon_deg, 2.3522);
  EXPECT_EQ(g[0].signal, 3.0);
  EXPECT_EQ(g[1].lat_deg, 1000.0);  // no-fix rows kept raw
  EXPECT_TRUE(std::isnan(g[1].signal));
  EXPECT_TRUE(std::isnan(g[2].lat_deg));
  EXPECT_TRUE(std::isnan(g[2].lon_deg));
  EXPECT_EQ(g[2].signal, 0.0);

  std::vector<ImuSample> imu = {{1700000000.02, "accel", 0.98, 0.01, -0.02},
                                {1700000000.01, "gyro", 1.5, -2.5, 0.25},
                                {1700000000.03, "mag", 300, -120, 45},
                                {1700000000.00, "compass", 271.5, kUnknownTime, kUnknownTime}};
  store_->AppendImu("ep", imu);
  auto m = store_->ReadImu("ep");
  ASSERT_EQ(m.size(), 4u);
  EXPECT_EQ(m[0].kind, "compass");
  EXPECT_EQ(m[0].x, 271.5);
  EXPECT_TRUE(std::isnan(m[0].y));
  EXPECT_EQ(m[1].kind, "gyro");
  EXPECT_EQ(m[1].x, 1.5);
  EXPECT_EQ(m[1].y, -2.5);
  EXPECT_EQ(m[1].z, 0.25);
  EXPECT_EQ(m[2].kind, "accel");
  EXPECT_EQ(m[3].kind, "mag");
  EXPECT_EQ(m[3].z, 45);
  // More than a block (4096 samples) in one call and ties in time across calls: by time, ties
  // in the order stored.
  std::vector<ImuSample> many;
  for (int i = 0; i < 5000; ++i) {
    many.push_back({1700000010.0 + 0.01 * (i / 2), i % 2 ? "gyro" : "accel", double(i), 0, 0});
  }
  store_->AppendImu("ep", many);
  store_->AppendImu("ep", std::vector<ImuSample>{{1700000010.0, "mag", -1, 0, 0}});
  m = store_->ReadImu("ep");
  ASSERT_EQ(m.size(), 4u + 5000u + 1u);
  EXPECT_EQ(m[4].x, 0);
  EXPECT_EQ(m[5].x, 1);
  EXPECT_EQ(m[6].kind, "mag") << "a tie with the first two, stored after them";
  for (int i : {2, 1000, 4095, 4096, 4999}) {
    EXPECT_EQ(m[5 + static_cast<std::size_t>(i)].x, i) << i;
  }

  std::string jpeg = store_->blobs().Put(std::string_view("jpeg bytes"));
  std::string seg = store_->blobs().Put(std::string_view("ts segment bytes"));
  std::vector<Frame> frames = {
      {"rear", 0, 1700000000.5, seg, "hls-segment", 3, 540, 360},
      {"front", 7, 1700000000.05, jpeg, "jpeg", 0, 1024, 576},
      {"front", 6, 1700000000.5, seg, "hls-segment", 2, 1024, 576},
  };
  store_->AppendFrames("ep", frames);
  auto f = store_->ReadFrames("ep");
  ASSERT_EQ(f.size(), 3u);
  EXPECT_EQ(f[0].camera, "front");
  EXPECT_EQ(f[0].seq, 7);
  EXPECT_EQ(f[0].t_unix_s, 1700000000.05);
  EXPECT_EQ(f[0].blob_sha256, jpeg);
  EXPECT_EQ(f[0].media, "jpeg");
  EXPECT_EQ(f[0].index_in_blob, 0);
  EXPECT_EQ(f[0].width, 1024);
  EXPECT_EQ(f[0].height, 576);
  EXPECT_EQ(f[1].camera, "front");  // tie on time: by camera, then seq
  EXPECT_EQ(f[1].seq, 6);
  EXPECT_EQ(f[1].index_in_blob, 2);
  EXPECT_EQ(f[2].camera, "rear");
  EXPECT_EQ(f[2].media, "hls-segment");
  EXPECT_EQ(f[2].width, 540);
  EXPECT_EQ(f[2].height, 360);
  EXPECT_TRUE(store_->ReadFrames("other").empty());
  // A frame inside an episode chunk blob (what ingest stores).
  std::string chunk = store_->blobs().Put(std::string_view("chunk bytes"));
  store_->AppendFrames("ep", std::vector<Frame>{{"front", 8, 1700000001.0, chunk, "chunk", 5,
                                                 320, 180}});
  f = store_->ReadFrames("ep");
  ASSERT_EQ(f.size(), 4u);
  EXPECT_EQ(f[3].media, "chunk");
  EXPECT_EQ(f[3].blob_sha256, chunk);
  EXPECT_EQ(f[3].index_in_blob, 5);
}

TEST_P(StoreTest, BadRowRejectsWholeBatch) {
  store_->CreateEpisode(MakeEpisode("ep"));
  auto control = MakeControl(10);
  control[5].t_unix_s = std::nan("");
  try {
    store_->AppendControl("ep", control);
    FAIL();
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("row 5"), std::string::npos) << e.what();
    EXPECT_NE(std::string(e.what()).find("t_unix_s"), std::string::npos) << e.what();
  }
  control[5].t_unix_s = INFINITY;
  EXPECT_THROW(store_->AppendControl("ep", control), std::invalid_argument);
  EXPECT_TRUE(store_->ReadControl("ep").empty());

  EXPECT_THROW(store_->AppendImu("ep", std::vector<ImuSample>{{1.0, "baro", 0, 0, 0}}),
               std::invalid_argument);
  std::string jpeg = store_->blobs().Put(std::string_view("x"));
  std::vector<Frame> frames = {{"front", 1, 1.0, jpeg, "jpeg", 0, 0, 0},
                               {"side", 2, 2.0, jpeg, "jpeg", 0, 0, 0}};
  EXPECT_THROW(store_->AppendFrames("ep", frames), std::invalid_argument);
  frames[1] = {"front", 2, 2.0, jpeg, "png", 0, 0, 0};
  EXPECT_THROW(store_->AppendFrames("ep", frames), std::invalid_argument);
  frames[1] = {"front", 2, 2.0, "zz", "jpeg", 0, 0, 0};
  EXPECT_THROW(store_->AppendFrames("ep", frames), std::invalid_argument);
  frames[1] = {"front", 2, 2.0, Sha256Hex(std::string_view("absent")), "jpeg", 0, 0, 0};
  EXPECT_THROW(store_->AppendFrames("ep", frames), NotFoundError);
  // A (camera, seq) repeated inside one batch: the database constraint refuses the batch.
  frames[1] = {"front", 1, 2.0, jpeg, "jpeg", 0, 0, 0};
  EXPECT_THROW(store_->AppendFrames("ep", frames), AlreadyExistsError);
  EXPECT_TRUE(store_->ReadImu("ep").empty());
  EXPECT_TRUE(store_->ReadFrames("ep").empty());
  EXPECT_THROW(store_->AppendGps("missing", std::vector<GpsSample>(1)), NotFoundError);
}

// ---- Transactions ----

TEST_P(StoreTest, TransactionRollbackLeavesNothing) {
  EXPECT_THROW(store_->WithTransaction([&] {
    store_->CreateEpisode(MakeEpisode("half"));
    store_->AppendControl("half", MakeControl(1000));
    store_->AppendGps("half", std::vector<GpsSample>(10, {1.0, 2.0, 3.0, 4.0}));
    throw std::runtime_error("importer failed mid-way");
  }),
               std::runtime_error);
  EXPECT_FALSE(store_->GetEpisode("half"));
  EXPECT_EQ(db_.Count("control_samples"), 0);
  EXPECT_EQ(db_.Count("gps_samples"), 0);

  store_->WithTransaction([&] {
    store_->CreateEpisode(MakeEpisode("whole"));
    store_->AppendControl("whole", MakeControl(100));
  });
  EXPECT_EQ(store_->ReadControl("whole").size(), 100u);
}

TEST_P(StoreTest, NestedTransactionRollsBackAlone) {
  store_->WithTransaction([&] {
    store_->CreateEpisode(MakeEpisode("outer"));
    EXPECT_THROW(store_->WithTransaction([&] {
      store_->AppendControl("outer", MakeControl(5));
      throw std::runtime_error("inner");
    }),
                 std::runtime_error);
    // A failing call inside a transaction also rolls back only itself.
    EXPECT_THROW(store_->CreateEpisode(MakeEpisode("outer")), AlreadyExistsError);
    store_->AppendGps("outer", std::vector<GpsSample>(3, {1.0, 2.0, 3.0, 4.0}));
  });
  EXPECT_TRUE(store_->GetEpisode("outer"));
  EXPECT_TRUE(store_->ReadControl("outer").empty());
  EXPECT_EQ(store_->ReadGps("outer").size(), 3u);
}

// ---- Foreign keys and cascades ----

TEST_P(StoreTest, ForeignKeysEnforcedInSchema) {
  store_->CreateEpisode(MakeEpisode("ep"));
  EXPECT_THROW(store_->AppendControl("ghost", MakeControl(1)), NotFoundError);
  EXPECT_THROW(store_->RecordPipelineWork({"ghost", "filter", "queued", 1.0}), NotFoundError);
  // Even writers that bypass the Store cannot orphan rows or delete a robot with episodes.
  EXPECT_NE(db_.Exec("INSERT INTO control_samples(episode, t_unix_s) VALUES(999, 1)"), "");
  EXPECT_NE(db_.Exec("DELETE FROM robots WHERE id = 'erz-1'"), "");
  if (sqlite()) {
    EXPECT_EQ(db_.Query("PRAGMA foreign_key_check"), "");
  }
  EXPECT_TRUE(store_->GetRobot("erz-1"));
}

TEST_P(StoreTest, DeleteEpisodeCascades) {
  for (std::string id : {"gone", "kept"}) {
    store_->CreateEpisode(MakeEpisode(id));
    std::string sha = store_->blobs().Put("payload of " + id);
    store_->PutChunk({id, 0, sha, 10, 1.0});
    store_->AppendControl(id, MakeControl(20));
    store_->AppendGps(id, std::vector<GpsSample>(4, {1.0, 2.0, 3.0, 4.0}));
    store_->AppendImu(id, std::vector<ImuSample>(6, {1.0, "accel", 0, 0, 1}));
    store_->AppendFrames(id, std::vector<Frame>{{"front", 0, 1.0, sha, "jpeg", 0, 8, 8}});
    store_->RecordPipelineWork({id, "filter", "queued", 2.0});
  }
  EXPECT_TRUE(store_->DeleteEpisode("gone"));
  EXPECT_FALSE(store_->DeleteEpisode("gone"));
  EXPECT_FALSE(store_->GetEpisode("gone"));
  EXPECT_EQ(db_.Count("chunks"), 1);
  EXPECT_EQ(db_.Count("control_samples"), 20);
  EXPECT_EQ(db_.Count("gps_samples"), 4);
  EXPECT_EQ(db_.Count("imu_blocks"), 1);
  EXPECT_EQ(store_->ReadImu("kept").size(), 6u);
  EXPECT_EQ(db_.Count("frames"), 1);
  EXPECT_EQ(db_.Count("pipeline_work"), 1);
  EXPECT_EQ(store_->ReadControl("kept").size(), 20u);
  // Blobs are content-addressed and may be shared: they stay.
  EXPECT_TRUE(store_->blobs().Has(Sha256Hex(std::string_view("payload of gone"))));
  // The id can be reused after a delete.
  store_->CreateEpisode(MakeEpisode("gone"));
  EXPECT_TRUE(store_->ReadControl("gone").empty());
}

// ---- Pipeline work ----

TEST_P(StoreTest, PipelineWorkRecordUpdateList) {
  store_->CreateEpisode(MakeEpisode("a"));
  store_->CreateEpisode(MakeEpisode("b"));
  store_->RecordPipelineWork({"b", "filter", "queued", 20.0});
  store_->RecordPipelineWork({"a", "filter", "queued", 10.0});
  store_->RecordPipelineWork({"a", "smooth", "queued", 10.0});
  store_->RecordPipelineWork({"a", "filter", "completed", 99.0});  // update keeps created time
  auto all = store_->ListPipelineWork();
  ASSERT_EQ(all.size(), 3u);
  EXPECT_EQ(all[0].episode_id, "a");
  EXPECT_EQ(all[0].stage, "filter");
  EXPECT_EQ(all[0].state, "completed");
  EXPECT_EQ(all[0].created_unix_s, 10.0);
  EXPECT_EQ(all[1].stage, "smooth");
  EXPECT_EQ(all[2].episode_id, "b");
  EXPECT_EQ(store_->ListPipelineWork("a").size(), 2u);
  auto queued = store_->ListPipelineWork("", "queued");
  ASSERT_EQ(queued.size(), 2u);
  EXPECT_EQ(store_->ListPipelineWork("b", "completed").size(), 0u);
  EXPECT_THROW(store_->RecordPipelineWork({"a", "", "queued", 1.0}), std::invalid_argument);
  EXPECT_THROW(store_->RecordPipelineWork({"a", "x", "sleeping", 1.0}), std::invalid_argument);
  EXPECT_THROW(store_->ListPipelineWork("", "sleeping"), std::invalid_argument);
}

// ---- Concurrency ----

TEST_P(StoreTest, ConcurrentWritersOnOneStoreAndOnTwoStores) {
  auto second = db_.Open();  // another connection to the same database
  constexpr int kBatches = 50;
  constexpr std::size_t kRows = 40;
  auto writer = [&](Store* s, const std::string& id) {
    s->CreateEpisode(MakeEpisode(id));
    for (int b = 0; b < kBatches; ++b) {
      s->AppendControl(id, MakeControl(kRows, 1700000000.0 + 10.0 * b));
      std::string sha = s->blobs().Put(id + std::to_string(b));
      EXPECT_EQ(s->PutChunk({id, b, sha, 3, 1.0}), PutChunkResult::kStored);
    }
  };
  std::vector<std::thread> threads;
  threads.emplace_back(writer, store_.get(), "t0");
  threads.emplace_back(writer, store_.get(), "t1");
  threads.emplace_back(writer, second.get(), "t2");
  threads.emplace_back([&] {  // a transaction holding the lock while others wait
    store_->WithTransaction([&] {
      store_->CreateEpisode(MakeEpisode("tx"));
      for (int b = 0; b < kBatches; ++b) store_->AppendControl("tx", MakeControl(kRows));
    });
  });
  for (auto& t : threads) t.join();
  for (std::string id : {"t0", "t1", "t2", "tx"}) {
    EXPECT_EQ(store_->ReadControl(id).size(), kBatches * kRows) << id;
    EXPECT_EQ(second->ReadControl(id).size(), kBatches * kRows) << id;
  }
  EXPECT_EQ(store_->ListChunks("t2").size(), static_cast<std::size_t>(kBatches));
  if (sqlite()) {
    EXPECT_EQ(db_.Query("PRAGMA integrity_check"), "ok");
  }
}

// ---- Crashes ----

// Forks a child that opens the store, writes a big transaction, and dies in its middle by
// `how` (SIGKILL or _exit). The parent then checks nothing of it is visible.
void KillMidTransaction(const fs::path& data, bool sigkill) {
  pid_t pid = fork();
  ASSERT_GE(pid, 0);
  if (pid == 0) {
    try {
      auto store = OpenStore(data);
      store->WithTransaction([&] {
        store->CreateEpisode(MakeEpisode("half"));
        // Large enough to spill pages into the WAL before the end.
        for (int b = 0; b < 20; ++b) {
          store->AppendControl("half", MakeControl(10000, 1700000000.0 + 1000.0 * b));
        }
        if (sigkill) ::kill(::getpid(), SIGKILL);
        ::_exit(0);
      });
    } catch (...) {
      ::_exit(3);
    }
    ::_exit(4);
  }
  int status = 0;
  ASSERT_EQ(waitpid(pid, &status, 0), pid);
  if (sigkill) {
    ASSERT_TRUE(WIFSIGNALED(status));
    EXPECT_EQ(WTERMSIG(status), SIGKILL);
  } else {
    ASSERT_TRUE(WIFEXITED(status));
    EXPECT_EQ(WEXITSTATUS(status), 0);
  }
}

TEST(StoreCrashTest, ProcessKilledMidTransactionLeavesDbConsistent) {
  TempDir dir;
  {
    auto store = OpenStore(dir.path());
    store->UpsertRobot({.id = "erz-1"});
    store->CreateEpisode(MakeEpisode("before"));
    store->AppendControl("before", MakeControl(100));
  }
  const auto wal = dir.path() / "fleet.db-wal";
  const auto wal_before = fs::exists(wal) ? fs::file_size(wal) : 0;
  KillMidTransaction(dir.path(), /*sigkill=*/true);
  // The child really wrote: its uncommitted pages spilled into the WAL before it died.
  ASSERT_TRUE(fs::exists(wal));
  EXPECT_GT(fs::file_size(wal), wal_before + (1u << 20));
  KillMidTransaction(dir.path(), /*sigkill=*/false);
  // The WAL may hold uncommitted frames; SQLite ignores them on open.
  auto store = OpenStore(dir.path());
  EXPECT_FALSE(store->GetEpisode("half"));
  EXPECT_EQ(store->ListEpisodes().size(), 1u);
  EXPECT_EQ(store->ReadControl("before").size(), 100u);
  EXPECT_EQ(Count(dir.path() / "fleet.db", "control_samples"), 100);
  EXPECT_EQ(QueryText(dir.path() / "fleet.db", "PRAGMA integrity_check"), "ok");
  EXPECT_EQ(QueryText(dir.path() / "fleet.db", "PRAGMA foreign_key_check"), "");
  // And it is writable again (no stale lock).
  store->CreateEpisode(MakeEpisode("half"));
  store->AppendControl("half", MakeControl(10));
  EXPECT_EQ(store->ReadControl("half").size(), 10u);
}

// ---- Users and access tokens ----

TEST_P(StoreTest, UsersRoundTripAndRefuseDuplicatesAndBadFields) {
  store_->CreateUser({.name = "olga",
                      .role = "operator",
                      .password_hash = "scrypt$h1",
                      .created_unix_s = 1700000000.0});
  store_->CreateUser({.name = "ann", .role = "admin", .password_hash = "scrypt$h2"});
  const auto olga = store_->GetUser("olga");
  ASSERT_TRUE(olga);
  EXPECT_EQ(olga->role, "operator");
  EXPECT_EQ(olga->password_hash, "scrypt$h1");
  EXPECT_DOUBLE_EQ(olga->created_unix_s, 1700000000.0);
  EXPECT_GT(store_->GetUser("ann")->created_unix_s, 0) << "0 means now";
  ASSERT_EQ(store_->ListUsers().size(), 2u);
  EXPECT_EQ(store_->ListUsers()[0].name, "ann");
  EXPECT_THROW(store_->CreateUser({.name = "olga", .role = "viewer", .password_hash = "x"}),
               AlreadyExistsError);
  EXPECT_THROW(store_->CreateUser({.name = "", .role = "viewer", .password_hash = "x"}),
               std::invalid_argument);
  EXPECT_THROW(store_->CreateUser({.name = "eve", .role = "root", .password_hash = "x"}),
               std::invalid_argument);
  EXPECT_THROW(store_->CreateUser({.name = "eve", .role = "viewer", .password_hash = ""}),
               std::invalid_argument);
  EXPECT_EQ(store_->GetUser("olga")->role, "operator") << "a refused write changed nothing";
  EXPECT_FALSE(store_->GetUser("eve"));
}

TEST_P(StoreTest, AccessTokensByHashExpiryAndTheUsersSessions) {
  const std::string h1(64, 'a'), h2(64, 'b'), h3(64, 'c');
  store_->CreateUser({.name = "olga", .role = "operator", .password_hash = "x"});
  store_->CreateAccessToken({.hash = h1,
                             .kind = "session",
                             .subject = "olga",
                             .role = "operator",
                             .created_unix_s = 100,
                             .expires_unix_s = 200});
  store_->CreateAccessToken(
      {.hash = h2, .kind = "api", .subject = "nightly", .role = "viewer", .created_unix_s = 110});
  store_->CreateAccessToken({.hash = h3,
                             .kind = "api",
                             .subject = "olga",
                             .role = "gamer",
                             .created_unix_s = 120,
                             .expires_unix_s = 150});
  const auto t1 = store_->GetAccessToken(h1);
  ASSERT_TRUE(t1);
  EXPECT_EQ(t1->kind, "session");
  EXPECT_EQ(t1->subject, "olga");
  EXPECT_DOUBLE_EQ(t1->expires_unix_s, 200);
  EXPECT_TRUE(std::isnan(store_->GetAccessToken(h2)->expires_unix_s)) << "never expires";
  ASSERT_EQ(store_->ListAccessTokens().size(), 3u);
  EXPECT_EQ(store_->ListAccessTokens()[0].hash, h1);
  EXPECT_THROW(
      store_->CreateAccessToken({.hash = h1, .kind = "api", .subject = "x", .role = "viewer"}),
      AlreadyExistsError);
  for (const std::string& bad : {std::string("abc"), std::string(64, 'A'), std::string(64, 'g')}) {
    EXPECT_THROW(
        store_->CreateAccessToken({.hash = bad, .kind = "api", .subject = "x", .role = "viewer"}),
        std::invalid_argument)
        << bad;
  }
  EXPECT_THROW(
      store_->CreateAccessToken(
          {.hash = std::string(64, 'd'), .kind = "cookie", .subject = "x", .role = "viewer"}),
      std::invalid_argument);
  EXPECT_EQ(store_->DeleteExpiredAccessTokens(160), 1) << "h3 expired at 150";
  EXPECT_FALSE(store_->GetAccessToken(h3));
  // Removing a user ends its sessions, not the API tokens made under that name.
  store_->CreateAccessToken({.hash = h3, .kind = "api", .subject = "olga", .role = "gamer"});
  EXPECT_TRUE(store_->DeleteUser("olga"));
  EXPECT_FALSE(store_->GetAccessToken(h1));
  EXPECT_TRUE(store_->GetAccessToken(h3));
  EXPECT_FALSE(store_->DeleteUser("olga"));
  EXPECT_TRUE(store_->DeleteAccessToken(h2));
  EXPECT_FALSE(store_->DeleteAccessToken(h2));
}

// ---- Missions and the audit log ----

TEST_P(StoreTest, MissionsKeepTheirHistoryAndOnlyMoveForward) {
  const nlohmann::json wps = nlohmann::json::array({{{"lat", 37.1}, {"lon", -122.2}}});
  store_->CreateMission({.id = "m-1",
                         .robot_id = "rover-0",
                         .waypoints = wps,
                         .dispatched_by = "olga",
                         .created_unix_s = 100});
  store_->CreateMission({.id = "m-2",
                         .robot_id = "rover-1",
                         .waypoints = wps,
                         .dispatched_by = "olga",
                         .created_unix_s = 200});
  EXPECT_THROW(
      store_->CreateMission({.id = "m-1", .robot_id = "r", .waypoints = wps, .dispatched_by = "o"}),
      AlreadyExistsError);
  EXPECT_THROW(store_->CreateMission({.id = "m-3",
                                      .robot_id = "r",
                                      .waypoints = nlohmann::json::array(),
                                      .dispatched_by = "o"}),
               std::invalid_argument);
  EXPECT_THROW(
      store_->CreateMission({.id = "m-3", .robot_id = "r", .waypoints = wps, .dispatched_by = ""}),
      std::invalid_argument);

  ASSERT_EQ(store_->ListMissions(std::nullopt, 0).size(), 2u);
  EXPECT_EQ(store_->ListMissions(std::nullopt, 0)[0].id, "m-2") << "newest first";
  EXPECT_EQ(store_->ListMissions(std::nullopt, 1).size(), 1u);
  ASSERT_EQ(store_->ListMissions("rover-0", 0).size(), 1u);
  EXPECT_EQ(store_->ListMissions("rover-0", 0)[0].id, "m-1");

  EXPECT_TRUE(store_->UpdateMission("m-1", {.state = "underway",
                                            .message = "driving",
                                            .policy = "gps-fallback",
                                            .waypoint_index = 0,
                                            .progress = 0.25,
                                            .distance_left_m = 30,
                                            .t_unix_s = 110}));
  EXPECT_TRUE(store_->UpdateMission(
      "m-1", {.state = "underway", .progress = 0.5, .distance_left_m = 20, .t_unix_s = 111}));
  // A late "queued" (history replayed) does not move the state back.
  EXPECT_TRUE(store_->UpdateMission("m-1", {.state = "queued", .t_unix_s = 112}));
  EXPECT_TRUE(store_->AppendMissionEvent(
      {.mission_id = "m-1", .t_unix_s = 113, .event = "abort requested", .actor = "olga"}));
  EXPECT_TRUE(store_->UpdateMission(
      "m-1", {.state = "canceled", .message = "aborted", .progress = 0.6, .t_unix_s = 114}));
  EXPECT_TRUE(store_->UpdateMission("m-1", {.state = "underway", .progress = 0.9, .t_unix_s = 115}))
      << "known mission, report ignored";
  EXPECT_FALSE(store_->UpdateMission("nope", {.state = "underway"}));
  EXPECT_FALSE(store_->AppendMissionEvent({.mission_id = "nope", .event = "x", .actor = "y"}));
  EXPECT_THROW(store_->UpdateMission("m-1", {.state = "flying"}), std::invalid_argument);
  EXPECT_THROW(store_->UpdateMission("m-1", {.state = "dispatched"}), std::invalid_argument);

  const auto m = store_->GetMission("m-1");
  ASSERT_TRUE(m);
  EXPECT_EQ(m->state, "canceled");
  EXPECT_EQ(m->message, "aborted");
  EXPECT_DOUBLE_EQ(m->progress, 0.6);
  EXPECT_DOUBLE_EQ(m->updated_unix_s, 114);
  EXPECT_EQ(m->waypoints, wps);
  EXPECT_EQ(m->dispatched_by, "olga");
  EXPECT_FALSE(store_->GetMission("nope"));

  const auto events = store_->ListMissionEvents("m-1");
  std::vector<std::string> names;
  for (const auto& e : events) names.push_back(e.event);
  EXPECT_EQ(names,
            (std::vector<std::string>{"dispatched", "underway", "abort requested", "canceled"}));
  EXPECT_EQ(events[0].actor, "olga");
  EXPECT_EQ(events[1].actor, "rover-0") << "the robot reported it";
  EXPECT_DOUBLE_EQ(events[3].t_unix_s, 114);
}

TEST_P(StoreTest, TheAuditLogIsAppendOnly) {
  const auto a = store_->AppendAudit({.actor = "olga",
                                      .action = "mission.dispatch",
                                      .target = "m-1",
                                      .detail = {{"robot", "rover-0"}}});
  const auto b = store_->AppendAudit({.actor = "ann", .action = "user.add", .target = "gus"});
  EXPECT_GT(b, a);
  EXPECT_THROW(store_->AppendAudit({.actor = "", .action = "x"}), std::invalid_argument);
  EXPECT_THROW(store_->AppendAudit({.actor = "x", .action = ""}), std::invalid_argument);
  EXPECT_THROW(store_->AppendAudit({.actor = "x", .action = "y", .detail = 3}),
               std::invalid_argument);
  const auto all = store_->ListAudit(0, 0);
  ASSERT_EQ(all.size(), 2u);
  EXPECT_EQ(all[0].action, "mission.dispatch");
  EXPECT_EQ(all[0].detail["robot"], "rover-0");
  EXPECT_GT(all[0].t_unix_s, 0) << "0 means now";
  EXPECT_EQ(store_->ListAudit(a, 0).size(), 1u);
  EXPECT_EQ(store_->ListAudit(0, 1).size(), 1u);
  // Not even SQL can change it.
  EXPECT_NE(db_.Exec("UPDATE audit SET actor = 'mallory'"), "");
  EXPECT_NE(db_.Exec("DELETE FROM audit"), "");
  EXPECT_EQ(store_->ListAudit(0, 0)[0].actor, "olga");
  EXPECT_EQ(store_->ListAudit(0, 0).size(), 2u);
}

TEST_P(StoreTest, GamesKeepTheirScoreAndTheLeaderboardRanksThem) {
  store_->CreateGame({.id = "g-1", .robot_id = "rover-0", .player = "gus", .created_unix_s = 10});
  store_->CreateGame({.id = "g-2", .robot_id = "rover-1", .player = "ida", .created_unix_s = 20});
  store_->CreateGame({.id = "g-3", .robot_id = "rover-0", .player = "joe", .created_unix_s = 30});
  EXPECT_THROW(store_->CreateGame({.id = "g-1", .robot_id = "r", .player = "p"}),
               AlreadyExistsError);
  EXPECT_THROW(store_->CreateGame({.id = "g-9", .robot_id = "r", .player = ""}),
               std::invalid_argument);
  const nlohmann::json cps = nlohmann::json::array({{{"seq", 1}, {"reached", true}}});
  EXPECT_TRUE(store_->UpdateGame("g-1", {.state = "playing",
                                         .checkpoints = cps,
                                         .total = 3,
                                         .reached = 1,
                                         .duration_s = 40,
                                         .score = 100}));
  EXPECT_TRUE(store_->UpdateGame(
      "g-1", {.state = "starting", .total = 3, .reached = 1, .duration_s = 41, .score = 100}));
  EXPECT_EQ(store_->GetGame("g-1")->state, "playing") << "never back to starting";
  EXPECT_TRUE(store_->UpdateGame(
      "g-2", {.state = "won", .total = 2, .reached = 2, .duration_s = 100, .score = 700}));
  EXPECT_TRUE(store_->UpdateGame(
      "g-2", {.state = "playing", .total = 2, .reached = 0, .duration_s = 200, .score = 0}));
  EXPECT_EQ(store_->GetGame("g-2")->score, 700) << "final";
  EXPECT_TRUE(store_->UpdateGame(
      "g-3", {.state = "ended", .total = 3, .reached = 1, .duration_s = 20, .score = 100}));
  EXPECT_FALSE(store_->UpdateGame("nope", {.state = "playing"}));
  EXPECT_THROW(store_->UpdateGame("g-1", {.state = "paused"}), std::invalid_argument);
  const auto g1 = store_->GetGame("g-1");
  ASSERT_TRUE(g1);
  EXPECT_EQ(g1->checkpoints, cps);
  EXPECT_EQ(g1->player, "gus");
  EXPECT_EQ(store_->ListGames(0)[0].id, "g-3") << "newest first";
  const auto board = store_->Leaderboard(10);
  ASSERT_EQ(board.size(), 3u);
  EXPECT_EQ(board[0].id, "g-2");
  EXPECT_EQ(board[1].id, "g-3") << "ties: the shorter first";
  EXPECT_EQ(store_->Leaderboard(1).size(), 1u);
}

}  // namespace
}  // namespace erz::storage
