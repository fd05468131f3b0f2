// Tests for stage outputs on both backends (SQLite, PostgreSQL), and the schema migration that
// added them (and the job queue) to a version 1 database.
#include <gtest/gtest.h>

#include <cstdint>
#include <string>
#include <vector>

#include "pg_test_server.h"
#include "storage/store.h"
#include "test_dir.h"

namespace erz::storage {
namespace {

namespace fs = std::filesystem;
using testing::Backend;
using testing::StoreHarness;

// A finished simulator episode.
Episode SimEpisode(const std::string& id) {
  Episode e;
  e.id = id;
  e.robot_id = "erz-1";
  e.source = "sim";
  e.status = "complete";
  e.started_unix_s = 1700000000.0;
  return e;
}

// Every byte value, plus NULs in the middle, so nothing treats the data as text.
std::vector<std::uint8_t> AllBytes(std::size_t n) {
  std::vector<std::uint8_t> v(n);
  for (std::size_t i = 0; i < n; ++i) v[i] = static_cast<std::uint8_t>((i * 7) % 256);
  return v;
}

class StageOutputTest : public ::testing::TestWithParam<Backend> {
 protected:
  void SetUp() override {
    store_ = db_.Open();
    store_->UpsertRobot({.id = "erz-1"});
    store_->CreateEpisode(SimEpisode("ride_1"));
  }
  StoreHarness db_{GetParam()};
  std::unique_ptr<Store> store_;
};

INSTANTIATE_TEST_SUITE_P(Backends, StageOutputTest,
                         ::testing::Values(Backend::kSqlite, Backend::kPostgres),
                         testing::BackendName);

TEST_P(StageOutputTest, RoundTripsEveryFieldAndTheBytes) {
  StageOutput o;
  o.episode_id = "ride_1";
  o.stage = "filter";
  o.version = 2;
  o.params = {{"max_speed_mps", 3.5}, {"window", 5}};
  o.summary = {{"rows_in", 1000}, {"rows_out", 990}};
  o.data = AllBytes(300000);
  o.created_unix_s = 1700000100.5;
  o.job_id = 17;
  store_->PutStageOutput(o);

  auto got = store_->GetStageOutput("ride_1", "filter", 2);
  ASSERT_TRUE(got);
  EXPECT_EQ(got->episode_id, "ride_1");
  EXPECT_EQ(got->stage, "filter");
  EXPECT_EQ(got->version, 2);
  EXPECT_EQ(got->params, o.params);
  EXPECT_EQ(got->summary, o.summary);
  EXPECT_EQ(got->data, o.data);
  EXPECT_EQ(got->created_unix_s, 1700000100.5);
  EXPECT_EQ(got->job_id, 17);

  // Empty data stays empty (not NULL, not an error); created 0 means now.
  store_->PutStageOutput({.episode_id = "ride_1", .stage = "labels"});
  auto empty = store_->GetStageOutput("ride_1", "labels");
  ASSERT_TRUE(empty);
  EXPECT_TRUE(empty->data.empty());
  EXPECT_GT(empty->created_unix_s, 1.6e9);
  EXPECT_EQ(empty->version, 1);
  EXPECT_EQ(empty->job_id, 0);
}

TEST_P(StageOutputTest, VersionsLiveSideBySideAndTheSameVersionIsReplaced) {
  store_->PutStageOutput({.episode_id = "ride_1", .stage = "filter", .version = 1, .data = {1}});
  store_->PutStageOutput({.episode_id = "ride_1", .stage = "filter", .version = 3, .data = {3}});
  store_->PutStageOutput({.episode_id = "ride_1", .stage = "filter", .version = 2, .data = {2}});
  store_->PutStageOutput({.episode_id = "ride_1", .stage = "smooth", .version = 1, .data = {9}});

  EXPECT_EQ(store_->GetStageOutput("ride_1", "filter")->version, 3);  // latest, not last put
  EXPECT_EQ(store_->GetStageOutput("ride_1", "filter")->data, std::vector<std::uint8_t>{3});
  EXPECT_EQ(store_->GetStageOutput("ride_1", "filter", 1)->data, std::vector<std::uint8_t>{1});
  EXPECT_FALSE(store_->GetStageOutput("ride_1", "filter", 4));
  EXPECT_FALSE(store_->GetStageOutput("ride_1", "labels"));

  // A rerun of version 2 replaces its own row only.
  store_->PutStageOutput({.episode_id = "ride_1",
                          .stage = "filter",
                          .version = 2,
                          .summary = {{"rerun", true}},
                          .data = {2, 2},
                          .job_id = 5});
  auto v2 = store_->GetStageOutput("ride_1", "filter", 2);
  EXPECT_EQ(v2->data, (std::vector<std::uint8_t>{2, 2}));
  EXPECT_EQ(v2->summary, (nlohmann::json{{"rerun", true}}));
  EXPECT_EQ(v2->job_id, 5);
  EXPECT_EQ(db_.Count("stage_outputs"), 4);

  auto list = store_->ListStageOutputs("ride_1");
  ASSERT_EQ(list.size(), 4u);
  std::vector<std::pair<std::string, int>> keys;
  for (const auto& o : list) {
    keys.emplace_back(o.stage, o.version);
    EXPECT_TRUE(o.data.empty()) << "list leaves the bytes out";
    EXPECT_EQ(o.episode_id, "ride_1");
  }
  EXPECT_EQ(keys, (std::vector<std::pair<std::string, int>>{
                      {"filter", 1}, {"filter", 2}, {"filter", 3}, {"smooth", 1}}));
  EXPECT_EQ(list[1].summary, (nlohmann::json{{"rerun", true}}));
}

TEST_P(StageOutputTest, UnknownEpisodeAndBadArguments) {
  EXPECT_THROW(store_->PutStageOutput({.episode_id = "ghost", .stage = "filter"}), NotFoundError);
  EXPECT_FALSE(store_->GetStageOutput("ghost", "filter"));
  EXPECT_TRUE(store_->ListStageOutputs("ghost").empty());

  auto expect_invalid = [&](const StageOutput& o, const std::string& field) {
    try {
      store_->PutStageOutput(o);
      ADD_FAILURE() << "expected std::invalid_argument naming " << field;
    } catch (const std::invalid_argument& e) {
      EXPECT_NE(std::string(e.what()).find(field), std::string::npos) << e.what();
    }
  };
  expect_invalid({.episode_id = "", .stage = "f"}, "episode_id");
  expect_invalid({.episode_id = "ride_1", .stage = ""}, "stage");
  expect_invalid({.episode_id = "ride_1", .stage = "f", .version = 0}, "version");
  expect_invalid({.episode_id = "ride_1", .stage = "f", .params = nlohmann::json::array()},
                 "params");
  expect_invalid({.episode_id = "ride_1", .stage = "f", .summary = "text"}, "summary");
  expect_invalid({.episode_id = "ride_1", .stage = "f", .created_unix_s = NAN}, "created_unix_s");
  expect_invalid({.episode_id = "ride_1", .stage = "f", .job_id = -1}, "job_id");
  EXPECT_THROW(store_->GetStageOutput("ride_1", "f", 0), std::invalid_argument);
  EXPECT_EQ(db_.Count("stage_outputs"), 0);
}

TEST_P(StageOutputTest, DeleteEpisodeRemovesItsOutputs) {
  store_->CreateEpisode(SimEpisode("ride_2"));
  for (std::string id : {"ride_1", "ride_2"}) {
    store_->PutStageOutput({.episode_id = id, .stage = "filter", .data = AllBytes(10)});
    store_->PutStageOutput({.episode_id = id, .stage = "filter", .version = 2});
    store_->PutStageOutput({.episode_id = id, .stage = "smooth"});
  }
  ASSERT_EQ(db_.Count("stage_outputs"), 6);
  EXPECT_TRUE(store_->DeleteEpisode("ride_1"));
  EXPECT_EQ(db_.Count("stage_outputs"), 3);
  EXPECT_TRUE(store_->ListStageOutputs("ride_1").empty());
  EXPECT_EQ(store_->ListStageOutputs("ride_2").size(), 3u);
  // A new episode with the same id starts with nothing.
  store_->CreateEpisode(SimEpisode("ride_1"));
  EXPECT_FALSE(store_->GetStageOutput("ride_1", "filter"));
}

TEST_P(StageOutputTest, WritesInsideATransactionRollBackTogether) {
  EXPECT_THROW(store_->WithTransaction([&] {
    store_->PutStageOutput({.episode_id = "ride_1", .stage = "filter"});
    store_->EnqueueJob({.kind = "smooth"});
    throw std::runtime_error("abort");
  }),
               std::runtime_error);
  EXPECT_FALSE(store_->GetStageOutput("ride_1", "filter"));
  EXPECT_TRUE(store_->ListJobs().empty());
}

// ---- Migration ----

// In StageOutputTest's suite (not a suite of its own) so the PostgreSQL server it needs is the
// one that suite's process starts anyway; it uses a location of its own, not the fixture's.
TEST_P(StageOutputTest, Version1DatabaseMigratesToLatestKeepingItsData) {
  StoreHarness old(GetParam());
  {
    auto store = old.Open();
    store->UpsertRobot({.id = "erz-1", .meta = {{"city", "x"}}});
    store->CreateEpisode(SimEpisode("old"));
    ControlSample c;
    c.t_unix_s = 1700000000.5;
    store->AppendControl("old", std::vector<ControlSample>{c});
    store->RecordPipelineWork({"old", "filter", "queued", 1.0});
    const std::string jpeg = store->blobs().Put(std::string_view("jpeg bytes"));
    store->AppendFrames("old", std::vector<Frame>{{"front", 3, 1700000000.6, jpeg, "jpeg", 0,
                                                   320, 180}});
  }
  // Turn it back into what a version 1 build wrote: no tables of migrations 2 to 8, version 1.
  const std::string job_tokens =
      GetParam() == Backend::kSqlite
          ? "DROP TABLE job_tokens; "
          : "DROP SEQUENCE job_tokens; DROP FUNCTION audit_is_append_only; ";
  ASSERT_EQ(old.Exec("DROP TABLE imu_blocks; "
                     "DROP TABLE jobs_archive_counts; DROP TABLE jobs_archive; "
                     "DROP TABLE games; DROP TABLE audit; DROP TABLE mission_events; "
                     "DROP TABLE missions; "
                     "DROP TABLE access_tokens; DROP TABLE users; "
                     "DROP TABLE stage_outputs; " +
                     job_tokens +
                     "DROP TABLE jobs; "
                     "DELETE FROM schema_version WHERE version >= 2"),
            "");
  ASSERT_NE(old.Exec("SELECT COUNT(*) FROM jobs"), "");  // really gone
  // An IMU sample as version 1 stored it, a row of its own.
  ASSERT_EQ(old.Exec("INSERT INTO imu_samples(episode, t_unix_s, kind, x, y, z) SELECT pk, "
                     "1700000000.5, 'accel', 1, 2, 3 FROM episodes WHERE id = 'old'"),
            "");

  auto store = old.Open();
  EXPECT_EQ(store->schema_version(), 8);
  EXPECT_EQ(old.Count("schema_version"), 8);
  auto robot = store->GetRobot("erz-1");
  ASSERT_TRUE(robot);
  EXPECT_EQ(robot->meta, (nlohmann::json{{"city", "x"}}));
  ASSERT_TRUE(store->GetEpisode("old"));
  EXPECT_EQ(store->ReadControl("old").size(), 1u);
  EXPECT_EQ(store->ListPipelineWork("old").size(), 1u);
  // Migration 7 rebuilt (SQLite) or re-constrained (PostgreSQL) frames: the old row is kept,
  // and a frame inside a chunk blob is accepted.
  std::vector<Frame> frames = store->ReadFrames("old");
  ASSERT_EQ(frames.size(), 1u);
  EXPECT_EQ(frames[0].seq, 3);
  EXPECT_EQ(frames[0].media, "jpeg");
  EXPECT_EQ(frames[0].width, 320);
  store->AppendFrames("old", std::vector<Frame>{{"front", 4, 1700000000.7, frames[0].blob_sha256,
                                                 "chunk", 1, 320, 180}});
  EXPECT_EQ(store->ReadFrames("old").size(), 2u);
  // Migration 8: the old IMU row is read beside the blocks stored since, by time.
  store->AppendImu("old", std::vector<ImuSample>{{1700000000.25, "gyro", 4, 5, 6},
                                                 {1700000000.75, "mag", 7, 8, 9}});
  const std::vector<ImuSample> imu = store->ReadImu("old");
  ASSERT_EQ(imu.size(), 3u);
  EXPECT_EQ(imu[0].kind, "gyro");
  EXPECT_EQ(imu[1].kind, "accel");
  EXPECT_EQ(imu[1].z, 3);
  EXPECT_EQ(imu[2].kind, "mag");
  // The new tables work on the old data.
  store->PutStageOutput({.episode_id = "old", .stage = "filter", .data = {7}});
  EXPECT_EQ(store->GetStageOutput("old", "filter")->data, std::vector<std::uint8_t>{7});
  store->CreateUser({.name = "olga", .role = "operator", .password_hash = "x"});
  EXPECT_TRUE(store->GetUser("olga"));
  auto r = store->EnqueueJob({.kind = "filter", .dedupe_key = "filter:old"});
  auto job = store->ClaimJob({.worker = "w"});
  ASSERT_TRUE(job);
  EXPECT_EQ(job->id, r.id);
  EXPECT_EQ(job->lease_token, 1);
}

}  // namespace
}  // namespace erz::storage
