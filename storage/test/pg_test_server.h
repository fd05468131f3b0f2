// A private PostgreSQL server for one test binary, and the per-test store locations the
// conformance suites run against (SQLite or PostgreSQL, chosen by a test parameter).
//
// The server is started on first use (initdb + pg_ctl from /usr/lib/postgresql/15/bin, as the
// `postgres` user through runuser when the tests run as root) in a fresh temporary folder,
// listening on a Unix socket in that folder only (listen_addresses=''), with fsync off. It is
// stopped (pg_ctl stop -m immediate) and its folder removed when the test program ends (a gtest
// Environment), or, when it crashes or is killed, by a watchdog process waiting for that. Each test
// gets a schema of its own (search_path in the URI), so tests stay independent and cost a CREATE
// SCHEMA and the migrations, not a CREATE DATABASE. A missing PostgreSQL binary or a server that
// does not start throws std::runtime_error saying so: the test fails, it is never skipped
// (scripts/setup installs postgresql-15).
#pragma once

#include <gtest/gtest.h>
#include <sys/types.h>

#include <filesystem>
#include <memory>
#include <string>

#include "storage/store.h"
#include "test_dir.h"

namespace erz::storage::testing {

class PgTestServer {
 public:
  // The binary's server, started on the first call. Throws std::runtime_error when it cannot
  // be started (the message says why and where the log is).
  static PgTestServer& Get();

  // A libpq URI for a new, empty schema of its own in the server's database.
  std::string NewSchemaUri();
  // The URI of the server's database itself (search_path public).
  std::string uri() const;
  // Stops the server and removes its folder (idempotent).
  void Stop();
  // Turns fsync and full_page_writes back on (tests run without them) and sets
  // synchronous_commit ("on", PostgreSQL's default, or "off"): what a benchmark of a deployment
  // measures. Throws std::runtime_error naming the setting that could not be made.
  void MakeDurable(const std::string& synchronous_commit = "on");

  ~PgTestServer() { Stop(); }

 private:
  PgTestServer();
  // Forks the process that stops the server once this one is gone (EOF on watchdog_fd_).
  void StartWatchdog();
  // Stops the server and removes the folder, from here or the watchdog.
  void StopNow();
  std::filesystem::path dir_;
  int watchdog_fd_ = -1;
  pid_t watchdog_pid_ = -1;
  bool running_ = false;
  int schemas_ = 0;
};

enum class Backend { kSqlite, kPostgres };

inline std::string BackendName(const ::testing::TestParamInfo<Backend>& info) {
  return info.param == Backend::kSqlite ? "Sqlite" : "Postgres";
}

// Where one test's store lives, and direct access to its database behind the Store's back (to
// set up states the API cannot reach).
class StoreHarness {
 public:
  explicit StoreHarness(Backend backend);

  Backend backend() const { return backend_; }
  // The data directory (SQLite) or the blob directory (PostgreSQL).
  const std::filesystem::path& dir() const { return dir_.path(); }
  StoreLocation location() const { return location_; }
  // A new Store on this location (another connection to the same database).
  std::unique_ptr<Store> Open(const StoreOptions& options = {}) const {
    return OpenStore(location_, options);
  }

  // Runs SQL on the database directly; "" on success, else the database's error message.
  std::string Exec(const std::string& sql) const;
  // The first column of the first row as text ("" when no row).
  std::string Query(const std::string& sql) const;
  // Every row's first column, one a line.
  std::string QueryLines(const std::string& sql) const;
  std::int64_t Count(const std::string& table) const {
    return std::stoll(Query("SELECT COUNT(*) FROM " + table));
  }

 private:
  Backend backend_;
  TempDir dir_;
  StoreLocation location_;
};

}  // namespace erz::storage::testing
