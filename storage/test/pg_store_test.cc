// Tests of what is PostgreSQL's own in the Store: opening by URI (migrations, a newer schema,
// bad URIs, an unreachable server) and several processes sharing one job queue with leases
// that expire under them. The shared contract runs on both backends in sqlite_store_test.cc,
// job_queue_test.cc and stage_output_test.cc.
#include <gtest/gtest.h>
#include <sys/mman.h>
#include <sys/wait.h>
#include <unistd.h>

#include <atomic>
#include <map>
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
using testing::TempDir;

TEST(PgStoreTest, MigratesAndReopenIsIdempotent) {
  StoreHarness db(Backend::kPostgres);
  ASSERT_FALSE(fs::exists(db.location().blobs));
  {
    auto store = db.Open();
    EXPECT_EQ(store->schema_version(), 8);
    store->UpsertRobot({.id = "r"});
    store->blobs().Put("bytes");
  }
  EXPECT_TRUE(fs::is_directory(db.location().blobs));
  EXPECT_EQ(db.Count("schema_version"), 8);
  for (int i = 0; i < 2; ++i) {
    auto store = db.Open();
    EXPECT_EQ(store->schema_version(), 8);
    EXPECT_TRUE(store->GetRobot("r").has_value());
  }
  EXPECT_EQ(db.Count("schema_version"), 8);
}

TEST(PgStoreTest, RefusesNewerSchemaWithoutChangingIt) {
  StoreHarness db(Backend::kPostgres);
  db.Open();
  ASSERT_EQ(db.Exec("INSERT INTO schema_version(version, applied_unix_s) VALUES(9, 0)"), "");
  try {
    db.Open();
    FAIL() << "expected SchemaTooNewError";
  } catch (const SchemaTooNewError& e) {
    EXPECT_NE(std::string(e.what()).find("version 9"), std::string::npos) << e.what();
  }
  EXPECT_EQ(db.Query("SELECT MAX(version) FROM schema_version"), "9");
}

// The message of what `open` throws as E (or a failure naming what was thrown instead).
template <typename E, typename Open>
std::string ErrorOf(Open open) {
  try {
    open();
  } catch (const E& e) {
    return e.what();
  } catch (const std::exception& e) {
    ADD_FAILURE() << "threw something else: " << e.what();
    return {};
  }
  ADD_FAILURE() << "did not throw";
  return {};
}

TEST(PgStoreTest, BadLocationsFailClearly) {
  TempDir dir;
  const fs::path blobs = dir.path() / "blobs";
  // Not a URI libpq can parse.
  std::string msg = ErrorOf<StorageError>([&] {
    OpenStore(StoreLocation{"postgresql:///fleet?nosuchoption=1", blobs});
  });
  EXPECT_NE(msg.find("not a PostgreSQL connection URI"), std::string::npos) << msg;
  // Nothing listens on this socket folder; the password does not show in the message.
  msg = ErrorOf<StorageError>([&] {
    OpenStore(StoreLocation{
        "postgresql://fleet:s3cret@/fleet?host=" + dir.path().string() + "&connect_timeout=2",
        blobs});
  });
  EXPECT_NE(msg.find("cannot connect"), std::string::npos) << msg;
  EXPECT_EQ(msg.find("s3cret"), std::string::npos) << msg;
  // A URI needs its blob directory; neither may be empty.
  msg = ErrorOf<std::invalid_argument>([&] { OpenStore(StoreLocation{"postgres:///fleet", {}}); });
  EXPECT_NE(msg.find("--blobs"), std::string::npos) << msg;
  ErrorOf<std::invalid_argument>([&] { OpenStore(StoreLocation{"", blobs}); });
  EXPECT_TRUE(IsPostgresUri("postgres://h/db"));
  EXPECT_TRUE(IsPostgresUri("postgresql:///db"));
  EXPECT_FALSE(IsPostgresUri("/var/lib/erz"));
}

TEST(PgStoreTest, ALostConnectionFailsClearlyAndTheNextCallReconnects) {
  StoreHarness db(Backend::kPostgres);
  auto store = db.Open();
  store->UpsertRobot({.id = "r"});
  // End the store's server process from outside, as a server restart would.
  ASSERT_GE(
      std::stoi(db.Query("SELECT count(pg_terminate_backend(pid)) FROM pg_stat_activity "
                         "WHERE pid != pg_backend_pid() AND backend_type = 'client backend'")),
      1);
  const std::string msg = ErrorOf<StorageError>([&] { store->GetRobot("r"); });
  EXPECT_NE(msg.find("lost"), std::string::npos) << msg;
  EXPECT_TRUE(store->GetRobot("r"));
  store->UpsertRobot({.id = "s"});
  EXPECT_EQ(store->ListRobots().size(), 2u);
}

TEST(PgStoreTest, TextThatPostgresCannotHoldIsRefusedNotCut) {
  StoreHarness db(Backend::kPostgres);
  auto store = db.Open();
  // A NUL would end the text early: "erz\0evil" must not become robot "erz".
  EXPECT_THROW(store->UpsertRobot({.id = std::string("erz\0evil", 8)}), std::invalid_argument);
  EXPECT_TRUE(store->ListRobots().empty());
  // Not UTF-8: the server refuses it; nothing is stored.
  EXPECT_THROW(store->UpsertRobot({.id = "erz\xff"}), StorageError);
  EXPECT_TRUE(store->ListRobots().empty());
  store->UpsertRobot({.id = "erz-\u00e9"});
  EXPECT_EQ(store->ListRobots().at(0).id, "erz-\u00e9");
}

TEST(PgStoreTest, ADataDirectoryWithItsOwnBlobDirectoryIsSqlite) {
  TempDir dir;
  auto store = OpenStore(StoreLocation{(dir.path() / "data").string(), dir.path() / "elsewhere"});
  const std::string sha = store->blobs().Put("x");
  EXPECT_TRUE(fs::is_regular_file(dir.path() / "data" / "fleet.db"));
  EXPECT_TRUE(fs::is_directory(dir.path() / "elsewhere"));
  EXPECT_FALSE(fs::exists(dir.path() / "data" / "blobs"));
  EXPECT_TRUE(store->blobs().Has(sha));
}

TEST(StoreLocationTest, FlagsNameExactlyOneStore) {
  auto loc = StoreLocationFromFlags("var", "", "");
  EXPECT_EQ(loc.store, "var");
  EXPECT_TRUE(loc.blobs.empty());
  loc = StoreLocationFromFlags("", "postgresql:///fleet", "/srv/blobs");
  EXPECT_EQ(loc.store, "postgresql:///fleet");
  EXPECT_EQ(loc.blobs, "/srv/blobs");
  loc = StoreLocationFromFlags("", "var", "/srv/blobs");  // a directory with its blobs elsewhere
  EXPECT_EQ(loc.blobs, "/srv/blobs");
  auto error = [](const std::string& data, const std::string& store, const std::string& blobs) {
    return ErrorOf<std::invalid_argument>([&] { StoreLocationFromFlags(data, store, blobs); });
  };
  loc = StoreLocationFromFlags("var", "postgresql:///fleet", "b");  // --store wins
  EXPECT_EQ(loc.store, "postgresql:///fleet");
  EXPECT_NE(error("", "", "").find("--data DIR or --store URI"), std::string::npos);
  EXPECT_NE(error("var", "", "b").find("--blobs goes with --store"), std::string::npos);
  const std::string no_blobs = error("", "postgresql://u:pw@h/fleet", "");
  EXPECT_NE(no_blobs.find("--blobs DIR"), std::string::npos) << no_blobs;
  EXPECT_EQ(no_blobs.find("pw@"), std::string::npos) << no_blobs;
}

// What a child reports for a job through the pipe.
struct Report {
  std::int64_t job_id;
  std::int32_t completed;  // 1: its result was stored; 0: the lease was lost (fenced)
  std::int32_t pad;
};

// Several processes claim from one queue while their leases expire under them: each child
// lets its first jobs' leases pass (it moves the shared clock beyond them, as a worker that
// hangs would) before it tries to complete them. Those completions must be refused and the
// jobs rerun by someone; every job ends done exactly once, with exactly one committed side
// effect (an audit entry written in CompleteJob's commit).
TEST(PgStoreTest, ProcessesWithExpiringLeasesDoEachJobExactlyOnce) {
  constexpr int kJobs = 60;
  constexpr int kChildren = 4;
  constexpr int kStallsPerChild = 2;
  constexpr double kLeaseS = 10;
  // One clock for every process: an atomic double in shared memory, which works across
  // processes only when it is lock-free (checked when compiling: asking at run time needs
  // libatomic under Clang).
  static_assert(std::atomic<double>::is_always_lock_free);
  void* shared = ::mmap(nullptr, sizeof(std::atomic<double>), PROT_READ | PROT_WRITE,
                        MAP_SHARED | MAP_ANONYMOUS, -1, 0);
  ASSERT_NE(shared, MAP_FAILED);
  auto* clock = new (shared) std::atomic<double>(1.75e9);
  const StoreOptions options{.clock = [clock] { return clock->load(); }};

  StoreHarness db(Backend::kPostgres);
  {
    auto store = db.Open(options);
    store->WithTransaction([&] {
      for (int i = 0; i < kJobs; ++i) {
        store->EnqueueJob({.kind = "work", .priority = i % 3, .max_attempts = 100});
      }
    });
  }  // no connection crosses the fork

  int fds[2];
  int go[2];  // a start line: children begin together once all are forked
  ASSERT_EQ(pipe(fds), 0);
  ASSERT_EQ(pipe(go), 0);
  std::vector<pid_t> pids;
  for (int c = 0; c < kChildren; ++c) {
    const pid_t pid = fork();
    ASSERT_GE(pid, 0);
    if (pid == 0) {
      ::close(fds[0]);
      ::close(go[1]);
      int code = 0;
      try {
        auto store = db.Open(options);
        char byte = 0;
        if (::read(go[0], &byte, 1) != 0) code = 5;  // EOF once the parent closes its end
        const std::string name = "p" + std::to_string(c);
        int stalls = 0;
        while (auto job =
                   store->ClaimJob({.worker = name, .kinds = {"work"}, .lease_s = kLeaseS})) {
          const JobLease lease{job->id, job->lease_token};
          const bool stall = stalls < kStallsPerChild;
          if (stall) {
            ++stalls;
            clock->fetch_add(kLeaseS + 1);
          }
          Report report{job->id, 1, 0};
          try {
            store->HeartbeatJob(lease, kLeaseS);  // false when another child's stall expired it
            store->CompleteJob(lease, {{"by", name}}, [&] {
              store->AppendAudit(
                  {.actor = name, .action = "job.done", .target = std::to_string(job->id)});
            });
            if (stall) code = 6;  // a lease that had passed must not complete
          } catch (const LeaseLostError&) {
            report.completed = 0;
          }
          if (::write(fds[1], &report, sizeof report) != sizeof report) code = 2;
        }
      } catch (...) {
        code = 3;
      }
      ::_exit(code);
    }
    pids.push_back(pid);
  }
  ::close(fds[1]);
  ::close(go[0]);
  ::close(go[1]);
  std::map<std::int64_t, int> completed;
  int fenced = 0;
  Report report{};
  while (::read(fds[0], &report, sizeof report) == sizeof report) {
    if (report.completed) {
      ++completed[report.job_id];
    } else {
      ++fenced;
    }
  }
  ::close(fds[0]);
  for (pid_t pid : pids) {
    int status = 0;
    ASSERT_EQ(waitpid(pid, &status, 0), pid);
    ASSERT_TRUE(WIFEXITED(status));
    EXPECT_EQ(WEXITSTATUS(status), 0) << "6: a stalled lease completed; 3: an exception";
  }
  ::munmap(shared, sizeof(std::atomic<double>));

  auto store = db.Open();
  EXPECT_GE(fenced, kChildren * kStallsPerChild);
  EXPECT_EQ(completed.size(), static_cast<std::size_t>(kJobs));
  for (auto [job_id, n] : completed) EXPECT_EQ(n, 1) << "job " << job_id;
  const auto jobs = store->ListJobs({.kind = "work"});
  ASSERT_EQ(jobs.size(), static_cast<std::size_t>(kJobs));
  int claims = 0;
  for (const Job& job : jobs) {
    EXPECT_EQ(job.state, "done") << job.id;
    EXPECT_EQ(completed.count(job.id), 1u) << job.id;
    claims += job.attempts;
  }
  // Every claim was counted, and each ended in exactly one report: stored or fenced.
  EXPECT_EQ(claims, kJobs + fenced);
  // Exactly one committed side effect per job: fenced holders' commits never landed.
  std::map<std::string, int> effects;
  for (const AuditEntry& a : store->ListAudit(0, 0)) ++effects[a.target];
  EXPECT_EQ(effects.size(), static_cast<std::size_t>(kJobs));
  for (const auto& [target, n] : effects) EXPECT_EQ(n, 1) << "job " << target;
}

}  // namespace
}  // namespace erz::storage
