// Integration test of the fleetctl binary: imports two generated FrodoBots-2K rides with
// `import frodobots --json`, lists and shows the episodes with --json, exports one, and checks
// the exit codes of a bad command line and of an unknown episode; runs the job commands on a
// PostgreSQL store (`--store URI --blobs DIR`, a private server: storage/test/pg_test_server.h)
// and checks the errors of --store/--blobs/--data given wrongly.
#include <gtest/gtest.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cstdint>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <map>
#include <nlohmann/json.hpp>
#include <optional>
#include <random>
#include <string>

#include "child_process.h"
#include "pg_test_server.h"
#include "sim/generate.h"
#include "storage/store.h"

namespace erz::it::fleetctl_test {
namespace {

namespace fs = std::filesystem;

struct Result {
  int rc = -1;
  std::string out;
};

// Runs fleetctl with `args` (already shell-quoted) in `cwd` (when not empty), stdout captured;
// stderr too when `keep_stderr`, else discarded.
Result RunFleetctl(const std::string& args, const fs::path& cwd, bool keep_stderr) {
  const std::string cd = cwd.empty() ? "" : "cd '" + cwd.string() + "' && ";
  const std::string cmd =
      cd + "'" + ERZ_BIN_DIR + "/fleetctl' " + args + (keep_stderr ? " 2>&1" : " 2>/dev/null");
  Result r;
  FILE* p = popen(cmd.c_str(), "r");
  if (!p) return r;
  char buf[4096];
  for (std::size_t n; (n = fread(buf, 1, sizeof buf, p)) > 0;) r.out.append(buf, n);
  const int status = pclose(p);
  r.rc = WIFEXITED(status) ? WEXITSTATUS(status) : -1;
  return r;
}

Result Fleetctl(const std::string& args) { return RunFleetctl(args, {}, false); }

class FleetctlTest : public ::testing::Test {
 protected:
  void SetUp() override {
    std::random_device rd;
    dir_ = fs::temp_directory_path() /
           ("fleetctl_test_" + std::to_string(getpid()) + "_" + std::to_string(rd()));
    fs::create_directories(dir_);
    erz::sim::GenerateOptions o;
    o.rides = 2;
    o.seconds = 15;
    o.seed = 5;
    o.out_dir = dir_ / "gen";
    o.front_width_px = o.rear_width_px = 160;
    o.front_height_px = o.rear_height_px = 120;
    o.progress = false;
    o.render_threads = 1;
    rides_ = erz::sim::GenerateRides(o).ride_dirs;
  }
  void TearDown() override {
    std::error_code ec;
    fs::remove_all(dir_, ec);
  }
  std::string Data() const { return "--data '" + (dir_ / "data").string() + "' "; }

  fs::path dir_;
  std::vector<fs::path> rides_;
};

TEST_F(FleetctlTest, ImportListShowExport) {
  const Result imp =
      Fleetctl(Data() + "import frodobots '" + rides_[0].string() + "' '" + rides_[1].string() +
               "' --json --ground-truth '" + (dir_ / "gen" / "ground_truth").string() + "'");
  ASSERT_EQ(imp.rc, 0) << imp.out;
  const auto j = nlohmann::json::parse(imp.out);
  ASSERT_EQ(j["episodes"].size(), 2u);
  EXPECT_EQ(j["episodes"][0], rides_[0].filename().string());
  EXPECT_GT(j["rows_read"].get<int64_t>(), 0);
  ASSERT_TRUE(j["rows_rejected"].is_object());
  for (const auto& [reason, n] : j["rows_rejected"].items())
    EXPECT_GT(n.get<int64_t>(), 0) << reason;
  EXPECT_GT(j["truth_samples"].get<int64_t>(), 0);

  const Result list = Fleetctl(Data() + "episodes list --json");
  ASSERT_EQ(list.rc, 0);
  const auto l = nlohmann::json::parse(list.out);
  ASSERT_EQ(l.size(), 2u);
  for (const char* key : {"id", "robot_id", "source", "status", "started_at", "duration_s",
                          "n_samples", "n_frames", "distance_m"}) {
    EXPECT_TRUE(l[0].contains(key)) << key;
  }

  const std::string id = rides_[1].filename().string();
  const Result show = Fleetctl(Data() + "episodes show " + id + " --json");
  ASSERT_EQ(show.rc, 0);
  const auto s = nlohmann::json::parse(show.out);
  EXPECT_EQ(s["id"], id);
  EXPECT_EQ(s["source"], "frodobots");
  EXPECT_EQ(s["status"], "complete");
  EXPECT_GT(s["n_samples"].get<int64_t>(), 100);
  EXPECT_GT(s["n_frames"].get<int64_t>(), 100);
  EXPECT_NEAR(s["duration_s"].get<double>(), 15.0, 1.0);

  // Human-readable forms work too.
  EXPECT_NE(Fleetctl(Data() + "episodes list").out.find(id), std::string::npos);

  // Export, then import the exported folder into another store: the same sample count.
  const Result exp = Fleetctl(Data() + "export " + id + " '" + (dir_ / "out").string() + "'");
  ASSERT_EQ(exp.rc, 0) << exp.out;
  const Result again = Fleetctl("--data '" + (dir_ / "data2").string() + "' import frodobots '" +
                                (dir_ / "out" / id).string() + "' --json");
  ASSERT_EQ(again.rc, 0);
  const Result show2 =
      Fleetctl("--data '" + (dir_ / "data2").string() + "' episodes show " + id + " --json");
  EXPECT_EQ(nlohmann::json::parse(show2.out)["n_samples"], s["n_samples"]);

  // Re-import: skipped, same episodes.
  const Result re = Fleetctl(Data() + "import frodobots '" + rides_[0].string() + "' --json");
  ASSERT_EQ(re.rc, 0);
  EXPECT_EQ(nlohmann::json::parse(re.out)["skipped"].size(), 1u);
}

TEST_F(FleetctlTest, ExitCodes) {
  EXPECT_EQ(Fleetctl(Data() + "episodes show no_such_episode --json").rc, 1);
  EXPECT_EQ(Fleetctl(Data() + "import frodobots '" + (dir_ / "missing").string() + "'").rc, 1);
  EXPECT_EQ(Fleetctl(Data() + "no-such-command").rc, 2);
  EXPECT_EQ(Fleetctl(Data() + "import frodobots").rc, 2);
}

// users add | list | remove and tokens create | list on a data dir of their own.
TEST(FleetctlUsersTest, UsersAndTokensAreStoredHashedAndBadInputIsRefused) {
  const fs::path dir =
      fs::temp_directory_path() / ("fleetctl_users_test_" + std::to_string(getpid()) + "_" +
                                   std::to_string(std::random_device{}()));
  fs::create_directories(dir);
  const std::string data = "--data '" + (dir / "data").string() + "' ";
  const fs::path pw = dir / "pw", short_pw = dir / "short";
  std::ofstream(pw) << "a long enough password\n";
  std::ofstream(short_pw) << "short\n";
  const std::string pw_arg = " --password-file '" + pw.string() + "'";

  EXPECT_EQ(Fleetctl(data + "users add olga --role operator" + pw_arg).rc, 0);
  EXPECT_EQ(Fleetctl(data + "users add ann --role admin" + pw_arg).rc, 0);
  EXPECT_NE(Fleetctl(data + "users add olga --role viewer" + pw_arg).rc, 0) << "taken";
  EXPECT_NE(Fleetctl(data + "users add eve --role root" + pw_arg).rc, 0) << "unknown role";
  EXPECT_NE(
      Fleetctl(data + "users add eve --role viewer --password-file '" + short_pw.string() + "'").rc,
      0)
      << "password too short";
  EXPECT_NE(Fleetctl(data + "users add eve --role viewer --password-file '" +
                     (dir / "missing").string() + "'")
                .rc,
            0);
  Result list = Fleetctl(data + "users list --json");
  ASSERT_EQ(list.rc, 0);
  const auto users = nlohmann::json::parse(list.out);
  ASSERT_EQ(users.size(), 2u) << list.out;
  EXPECT_EQ(users[0]["name"], "ann");
  EXPECT_EQ(users[1]["role"], "operator");
  EXPECT_EQ(list.out.find("scrypt"), std::string::npos) << "no hashes in listings";

  const Result token = Fleetctl(data + "tokens create nightly-eval --role viewer");
  ASSERT_EQ(token.rc, 0);
  const std::string t = token.out.substr(0, token.out.find('\n'));
  EXPECT_EQ(t.size(), 64u) << token.out;
  Result tokens = Fleetctl(data + "tokens list --json");
  ASSERT_EQ(tokens.rc, 0);
  const auto tl = nlohmann::json::parse(tokens.out);
  ASSERT_EQ(tl.size(), 1u);
  EXPECT_EQ(tl[0]["kind"], "api");
  EXPECT_EQ(tl[0]["subject"], "nightly-eval");
  EXPECT_TRUE(tl[0]["expires_unix_s"].is_null());
  EXPECT_EQ(tokens.out.find(t), std::string::npos) << "the token itself is not stored";
  // The database holds neither the password nor the token.
  const std::string db = erz::testing::ReadFileText(dir / "data" / "fleet.db") +
                         erz::testing::ReadFileText(dir / "data" / "fleet.db-wal");
  EXPECT_EQ(db.find("a long enough password"), std::string::npos);
  EXPECT_EQ(db.find(t), std::string::npos);

  EXPECT_EQ(Fleetctl(data + "users remove olga").rc, 0);
  EXPECT_NE(Fleetctl(data + "users remove olga").rc, 0) << "no such user";
  EXPECT_EQ(nlohmann::json::parse(Fleetctl(data + "users list --json").out).size(), 1u);
  std::error_code ec;
  fs::remove_all(dir, ec);
}

// The store in PostgreSQL, named by --store and --blobs alone: fleetctl reads the jobs the
// database has and writes its own there, and creates no data directory (no `var`).
TEST(FleetctlStoreTest, JobCommandsUseAPostgresStoreWithoutData) {
  const storage::testing::TempDir dir;
  const storage::StoreLocation location{
      .store = storage::testing::PgTestServer::Get().NewSchemaUri(), .blobs = dir.path() / "blobs"};
  const fs::path cwd = dir.path() / "cwd";
  fs::create_directories(cwd);
  const std::string store =
      "--store '" + location.store + "' --blobs '" + location.blobs.string() + "' ";
  const std::int64_t queued =
      storage::OpenStore(location)->EnqueueJob({.kind = "sleep", .payload = {{"seconds", 1}}}).id;

  const Result enqueue = RunFleetctl(
      store + "jobs enqueue filter --payload '{\"episode\": \"ride_1\"}' --json", cwd, false);
  ASSERT_EQ(enqueue.rc, 0) << enqueue.out;
  const std::int64_t added = nlohmann::json::parse(enqueue.out)["id"].get<std::int64_t>();
  const Result list = RunFleetctl(store + "jobs list --json", cwd, false);
  ASSERT_EQ(list.rc, 0) << list.out;
  const auto jobs = nlohmann::json::parse(list.out);
  ASSERT_EQ(jobs.size(), 2u) << list.out;
  std::map<std::int64_t, std::string> kinds;
  for (const auto& j : jobs) kinds[j["id"].get<std::int64_t>()] = j["kind"].get<std::string>();
  EXPECT_EQ(kinds[queued], "sleep") << list.out;
  EXPECT_EQ(kinds[added], "filter") << list.out;
  const std::optional<storage::Job> stored = storage::OpenStore(location)->GetJob(added);
  ASSERT_TRUE(stored.has_value()) << "fleetctl's job is in the database";
  EXPECT_EQ(stored->payload["episode"], "ride_1");
  EXPECT_TRUE(fs::is_empty(cwd)) << "no data directory when --store names the store";
}

// --store, --blobs and --data given wrongly: exit status 2 and a message naming the flag that is
// missing, before anything is opened or created.
TEST(FleetctlStoreTest, StoreFlagsGivenWronglyAreRefusedByName) {
  const storage::testing::TempDir cwd;
  const Result no_blobs =
      RunFleetctl("--store 'postgresql:///fleet?host=/nonexistent' jobs list", cwd.path(), true);
  EXPECT_EQ(no_blobs.rc, 2) << no_blobs.out;
  EXPECT_NE(no_blobs.out.find("is a PostgreSQL URI: --blobs DIR must say where the blobs are"),
            std::string::npos)
      << no_blobs.out;
  const Result blobs_alone = RunFleetctl("--blobs b jobs list", cwd.path(), true);
  EXPECT_EQ(blobs_alone.rc, 2) << blobs_alone.out;
  EXPECT_NE(blobs_alone.out.find("--blobs goes with --store"), std::string::npos)
      << blobs_alone.out;
  // models/ lives in the data directory, which --store does not name.
  const Result no_data = RunFleetctl(
      "--store 'postgresql:///fleet?host=/nonexistent' --blobs b models list", cwd.path(), true);
  EXPECT_EQ(no_data.rc, 2) << no_data.out;
  EXPECT_NE(no_data.out.find("models list needs --data DIR for models/"), std::string::npos)
      << no_data.out;
  EXPECT_TRUE(fs::is_empty(cwd.path())) << "nothing created";
}

}  // namespace
}  // namespace erz::it::fleetctl_test
