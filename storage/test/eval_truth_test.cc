// Tests for the evaluation-only ground truth store.
#include "storage/eval_truth.h"

#include <gtest/gtest.h>
#include <sqlite3.h>

#include <algorithm>
#include <cmath>

#include "storage/store.h"
#include "test_dir.h"

namespace erz::storage {
namespace {

TEST(EvalTruthStoreTest, RoundTripOrderedByTime) {
  testing::TempDir dir;
  std::vector<TruthSample> in = {
      {1002.5, 3.0, 4.0, 0.5, 45.1, 7.2, 0.8, -0.1, false},
      {1001.0, 1.0, 2.0, -0.25, 45.0, 7.1, 0.4, 0.2, true},
  };
  {
    EvalTruthStore truth(dir.path());
    truth.AppendTruth("ep1", in);
    truth.AppendTruth("ep2", std::span(in).first(1));
  }
  EvalTruthStore truth(dir.path());  // reopen
  auto out = truth.ReadTruth("ep1");
  ASSERT_EQ(out.size(), 2u);
  EXPECT_EQ(out[0].t_unix_s, 1001.0);
  EXPECT_EQ(out[0].x_m, 1.0);
  EXPECT_EQ(out[0].y_m, 2.0);
  EXPECT_EQ(out[0].theta_rad, -0.25);
  EXPECT_EQ(out[0].lat_deg, 45.0);
  EXPECT_EQ(out[0].lon_deg, 7.1);
  EXPECT_EQ(out[0].v_mps, 0.4);
  EXPECT_EQ(out[0].w_rps, 0.2);
  EXPECT_TRUE(out[0].in_collision);
  EXPECT_FALSE(out[1].in_collision);
  EXPECT_EQ(truth.ListTruthEpisodes(), (std::vector<std::string>{"ep1", "ep2"}));
  EXPECT_EQ(truth.DeleteTruth("ep1"), 2);
  EXPECT_TRUE(truth.ReadTruth("ep1").empty());
}

TEST(EvalTruthStoreTest, BadInputRejectedAndNothingStored) {
  testing::TempDir dir;
  EvalTruthStore truth(dir.path());
  std::vector<TruthSample> in(3);
  in[2].t_unix_s = std::nan("");
  EXPECT_THROW(truth.AppendTruth("ep", in), std::invalid_argument);
  EXPECT_THROW(truth.AppendTruth("", std::span(in).first(1)), std::invalid_argument);
  EXPECT_TRUE(truth.ReadTruth("ep").empty());
}

TEST(EvalTruthStoreTest, SeparateFileFromFleetDb) {
  testing::TempDir dir;
  auto store = OpenStore(dir.path());
  EvalTruthStore truth(dir.path());
  truth.AppendTruth("ep", std::vector<TruthSample>(5));
  EXPECT_TRUE(std::filesystem::exists(dir.path() / "eval_truth.db"));
  EXPECT_TRUE(std::filesystem::exists(dir.path() / "fleet.db"));
  // The fleet database has no truth table, and the truth file no fleet tables.
  auto tables = [](const std::filesystem::path& file) {
    sqlite3* db = nullptr;
    EXPECT_EQ(sqlite3_open_v2(file.c_str(), &db, SQLITE_OPEN_READONLY, nullptr), SQLITE_OK);
    sqlite3_stmt* s = nullptr;
    sqlite3_prepare_v2(db, "SELECT name FROM sqlite_master WHERE type='table'", -1, &s, nullptr);
    std::vector<std::string> names;
    while (sqlite3_step(s) == SQLITE_ROW) {
      names.emplace_back(reinterpret_cast<const char*>(sqlite3_column_text(s, 0)));
    }
    sqlite3_finalize(s);
    sqlite3_close(db);
    return names;
  };
  auto fleet = tables(dir.path() / "fleet.db");
  auto eval = tables(dir.path() / "eval_truth.db");
  EXPECT_NE(std::find(fleet.begin(), fleet.end(), "episodes"), fleet.end());
  EXPECT_EQ(std::find(fleet.begin(), fleet.end(), "truth_samples"), fleet.end());
  EXPECT_NE(std::find(eval.begin(), eval.end(), "truth_samples"), eval.end());
  EXPECT_EQ(std::find(eval.begin(), eval.end(), "episodes"), eval.end());
}

TEST(EvalTruthStoreTest, EpisodeInfoRoundTripReplaceAndDelete) {
  testing::TempDir dir;
  const nlohmann::json info = {{"world_seed", 12},
                               {"start", {{"x_m", 1.5}, {"theta_rad", -0.25}}},
                               {"cameras", {{"front", {{"width_px", 1024}}}}}};
  {
    EvalTruthStore truth(dir.path());
    EXPECT_FALSE(truth.GetEpisodeInfo("ep1"));
    truth.PutEpisodeInfo("ep1", info);
    truth.PutEpisodeInfo("ep2", {{"world_seed", 99}});
    truth.AppendTruth("ep1", std::vector<TruthSample>(3));
  }
  EvalTruthStore truth(dir.path());  // reopen
  ASSERT_TRUE(truth.GetEpisodeInfo("ep1"));
  EXPECT_EQ(*truth.GetEpisodeInfo("ep1"), info);
  // Put replaces the whole object (no merge).
  truth.PutEpisodeInfo("ep1", {{"world_seed", 13}});
  EXPECT_EQ(*truth.GetEpisodeInfo("ep1"), (nlohmann::json{{"world_seed", 13}}));
  // Info alone does not make an episode one with truth samples.
  EXPECT_EQ(truth.ListTruthEpisodes(), std::vector<std::string>{"ep1"});
  // DeleteTruth takes the info with the samples, and only that episode's.
  EXPECT_EQ(truth.DeleteTruth("ep1"), 3);
  EXPECT_FALSE(truth.GetEpisodeInfo("ep1"));
  EXPECT_EQ(*truth.GetEpisodeInfo("ep2"), (nlohmann::json{{"world_seed", 99}}));
  EXPECT_EQ(truth.DeleteTruth("ep2"), 0);  // no samples, but the info goes
  EXPECT_FALSE(truth.GetEpisodeInfo("ep2"));
}

TEST(EvalTruthStoreTest, EpisodeInfoBadInputRejected) {
  testing::TempDir dir;
  EvalTruthStore truth(dir.path());
  EXPECT_THROW(truth.PutEpisodeInfo("", nlohmann::json::object()), std::invalid_argument);
  EXPECT_THROW(truth.PutEpisodeInfo("ep", nlohmann::json::array()), std::invalid_argument);
  EXPECT_THROW(truth.PutEpisodeInfo("ep", 3), std::invalid_argument);
  EXPECT_THROW(truth.PutEpisodeInfo("ep", {{"bad", std::string("\xff")}}), std::invalid_argument);
  EXPECT_FALSE(truth.GetEpisodeInfo("ep"));
  // Stored text that is not JSON (written behind the store's back) is a storage error.
  ASSERT_EQ(testing::ExecDirect(dir.path() / "eval_truth.db",
                                "INSERT INTO episode_info VALUES('ep', 'not json', 0)"),
            SQLITE_OK);
  EXPECT_THROW(truth.GetEpisodeInfo("ep"), StorageError);
}

TEST(EvalTruthStoreTest, Version1FileMigratesKeepingItsSamples) {
  testing::TempDir dir;
  const std::filesystem::path db = dir.path() / "eval_truth.db";
  {
    EvalTruthStore truth(dir.path());
    truth.AppendTruth("old", std::vector<TruthSample>(4));
  }
  // Turn it back into what a version 1 build wrote: no episode_info table, version 1.
  ASSERT_EQ(testing::ExecDirect(db,
                                "DROP TABLE episode_info; "
                                "DELETE FROM schema_version WHERE version >= 2"),
            SQLITE_OK);
  EvalTruthStore truth(dir.path());
  EXPECT_EQ(truth.ReadTruth("old").size(), 4u);
  EXPECT_FALSE(truth.GetEpisodeInfo("old"));
  truth.PutEpisodeInfo("old", {{"world_seed", 5}});
  EXPECT_EQ(*truth.GetEpisodeInfo("old"), (nlohmann::json{{"world_seed", 5}}));
  sqlite3* h = nullptr;
  ASSERT_EQ(sqlite3_open_v2(db.c_str(), &h, SQLITE_OPEN_READONLY, nullptr), SQLITE_OK);
  sqlite3_stmt* s = nullptr;
  sqlite3_prepare_v2(h, "SELECT MAX(version), COUNT(*) FROM schema_version", -1, &s, nullptr);
  ASSERT_EQ(sqlite3_step(s), SQLITE_ROW);
  EXPECT_EQ(sqlite3_column_int(s, 0), 2);
  EXPECT_EQ(sqlite3_column_int(s, 1), 2);
  sqlite3_finalize(s);
  sqlite3_close(h);
}

TEST(EvalTruthStoreTest, NewerSchemaIsRefused) {
  testing::TempDir dir;
  { EvalTruthStore truth(dir.path()); }
  ASSERT_EQ(testing::ExecDirect(dir.path() / "eval_truth.db",
                                "INSERT INTO schema_version(version, applied_unix_s) VALUES(9, 0)"),
            SQLITE_OK);
  EXPECT_THROW(EvalTruthStore truth(dir.path()), SchemaTooNewError);
}

}  // namespace
}  // namespace erz::storage
