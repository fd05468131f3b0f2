// The tests' private PostgreSQL server and per-test store locations (pg_test_server.h).
#include "pg_test_server.h"

#include <fcntl.h>
#include <libpq-fe.h>
#include <pwd.h>
#include <sqlite3.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cerrno>
#include <csignal>
#include <cstdlib>
#include <fstream>
#include <mutex>
#include <stdexcept>
#include <vector>

namespace erz::storage::testing {
namespace {

namespace fs = std::filesystem;

const fs::path kPgBin = "/usr/lib/postgresql/15/bin";

bool RunningAsRoot() { return ::geteuid() == 0; }

// Runs `argv` (as the postgres user when we are root), its output appended to `log`; returns
// its exit status (-1 when it could not be run or died of a signal).
int Run(std::vector<std::string> argv, const fs::path& log) {
  if (RunningAsRoot()) argv.insert(argv.begin(), {"/usr/sbin/runuser", "-u", "postgres", "--"});
  std::vector<char*> args;
  for (auto& a : argv) args.push_back(a.data());
  args.push_back(nullptr);
  const pid_t pid = ::fork();
  if (pid < 0) return -1;
  if (pid == 0) {
    const int fd = ::open(log.c_str(), O_WRONLY | O_CREAT | O_APPEND, 0644);
    if (fd >= 0) {
      ::dup2(fd, 1);
      ::dup2(fd, 2);
    }
    ::execv(args[0], args.data());
    ::_exit(127);
  }
  int status = 0;
  if (::waitpid(pid, &status, 0) != pid || !WIFEXITED(status)) return -1;
  return WEXITSTATUS(status);
}

std::string ReadFile(const fs::path& p) {
  std::ifstream in(p);
  return std::string(std::istreambuf_iterator<char>(in), {});
}

// Runs statements on `uri`; "" on success, else the error. `lines` gets the last result's first
// column, one value a line.
std::string PgExec(const std::string& uri, const std::string& sql, std::string* lines = nullptr) {
  PGconn* conn = PQconnectdb(uri.c_str());
  std::string error;
  if (PQstatus(conn) != CONNECTION_OK) {
    error = PQerrorMessage(conn);
  } else {
    PGresult* r = PQexec(conn, sql.c_str());
    const auto status = PQresultStatus(r);
    if (status != PGRES_COMMAND_OK && status != PGRES_TUPLES_OK) {
      error = PQresultErrorMessage(r);
      if (error.empty()) error = "failed";
    } else if (lines) {
      for (int i = 0; i < PQntuples(r); ++i) *lines += std::string(PQgetvalue(r, i, 0)) + "\n";
    }
    PQclear(r);
  }
  PQfinish(conn);
  return error;
}

std::mutex server_mu;
std::unique_ptr<PgTestServer> server;  // NOLINT: one per test binary, like the Environment
std::string server_error;

// Stops the server, if one was started, when the tests are done.
class PgServerEnvironment : public ::testing::Environment {
 public:
  void TearDown() override {
    std::lock_guard<std::mutex> lock(server_mu);
    if (server) server->Stop();
  }
};

[[maybe_unused]] ::testing::Environment* const kPgEnvironment =
    ::testing::AddGlobalTestEnvironment(new PgServerEnvironment);

}  // namespace

PgTestServer& PgTestServer::Get() {
  std::lock_guard<std::mutex> lock(server_mu);
  if (!server && server_error.empty()) {
    try {
      server.reset(new PgTestServer());
    } catch (const std::exception& e) {
      server_error = e.what();
    }
  }
  if (!server) throw std::runtime_error(server_error);
  return *server;
}

PgTestServer::PgTestServer() {
  for (const char* tool : {"initdb", "pg_ctl"}) {
    if (!fs::exists(kPgBin / tool)) {
      throw std::runtime_error("PostgreSQL tests need " + (kPgBin / tool).string() +
                               ", which is missing: install postgresql-15 (scripts/setup)");
    }
  }
  std::string tmpl = (fs::temp_directory_path() / "erz_pg_XXXXXX").string();
  if (!::mkdtemp(tmpl.data())) throw std::runtime_error("PgTestServer: mkdtemp failed");
  dir_ = tmpl;
  if (RunningAsRoot()) {
    const passwd* pw = ::getpwnam("postgres");
    if (!pw) {
      Stop();
      throw std::runtime_error(
          "PostgreSQL tests run as root need the 'postgres' user (installed with postgresql-15)");
    }
    if (::chown(dir_.c_str(), pw->pw_uid, pw->pw_gid) != 0) {
      Stop();
      throw std::runtime_error("PgTestServer: cannot chown " + dir_.string() + " to postgres");
    }
  }
  const fs::path log = dir_ / "setup.log";
  const fs::path data = dir_ / "data";
  if (Run({(kPgBin / "initdb").string(), "-D", data.string(), "-U", "erz", "-A", "trust", "-E",
           "UTF8", "--locale=C", "--no-sync"},
          log) != 0) {
    const std::string out = ReadFile(log);
    Stop();
    throw std::runtime_error("PgTestServer: initdb failed:\n" + out);
  }
  {
    // A Unix socket in our folder only; durability is not what these tests are about.
    std::ofstream conf(data / "postgresql.conf", std::ios::app);
    conf << "listen_addresses = ''\n"
         << "unix_socket_directories = '" << dir_.string() << "'\n"
         << "port = 5432\nfsync = off\nsynchronous_commit = off\nfull_page_writes = off\n"
         << "max_connections = 100\n";
  }
  if (Run({(kPgBin / "pg_ctl").string(), "-D", data.string(), "-l", (dir_ / "server.log").string(),
           "-w", "-t", "30", "start"},
          log) != 0) {
    const std::string out = ReadFile(log) + ReadFile(dir_ / "server.log");
    Stop();
    throw std::runtime_error("PgTestServer: pg_ctl start failed:\n" + out);
  }
  running_ = true;
  StartWatchdog();
}

void PgTestServer::StartWatchdog() {
  int fds[2];
  if (::pipe2(fds, O_CLOEXEC) != 0) return;  // then only Stop() cleans up
  const pid_t pid = ::fork();
  if (pid < 0) {
    ::close(fds[0]);
    ::close(fds[1]);
    return;
  }
  if (pid == 0) {
    // Outlive a Ctrl-C of the test run, wait for the pipe's EOF (every writer gone: the tests
    // ended, however), then stop the server and remove its folder.
    for (int sig : {SIGINT, SIGTERM, SIGHUP}) ::signal(sig, SIG_IGN);
    ::close(fds[1]);
    char byte = 0;
    for (;;) {
      const ssize_t n = ::read(fds[0], &byte, 1);
      if (n == 0 || (n < 0 && errno != EINTR)) break;
    }
    StopNow();
    ::_exit(0);
  }
  ::close(fds[0]);
  watchdog_fd_ = fds[1];
  watchdog_pid_ = pid;
}

void PgTestServer::StopNow() {
  if (running_) {
    Run({(kPgBin / "pg_ctl").string(), "-D", (dir_ / "data").string(), "-m", "immediate", "-w",
         "stop"},
        "/dev/null");
    running_ = false;
  }
  std::error_code ec;
  fs::remove_all(dir_, ec);
}

std::string PgTestServer::uri() const {
  return "postgresql:///postgres?host=" + dir_.string() + "&port=5432&user=erz";
}

std::string PgTestServer::NewSchemaUri() {
  const std::string schema = "t" + std::to_string(++schemas_);
  if (std::string error = PgExec(uri(), "CREATE SCHEMA " + schema); !error.empty()) {
    throw std::runtime_error("PgTestServer: CREATE SCHEMA " + schema + ": " + error);
  }
  return uri() + "&options=-csearch_path%3D" + schema;
}

void PgTestServer::Stop() {
  if (dir_.empty()) return;
  if (watchdog_pid_ > 0) {
    ::close(watchdog_fd_);  // the watchdog's cue
    ::waitpid(watchdog_pid_, nullptr, 0);
    watchdog_pid_ = -1;
  } else {
    StopNow();
  }
  dir_.clear();
}

StoreHarness::StoreHarness(Backend backend) : backend_(backend) {
  if (backend == Backend::kSqlite) {
    location_ = {.store = dir_.path().string(), .blobs = {}};
  } else {
    location_ = {.store = PgTestServer::Get().NewSchemaUri(), .blobs = dir_.path() / "blobs"};
  }
}

std::string StoreHarness::Exec(const std::string& sql) const {
  if (backend_ == Backend::kPostgres) return PgExec(location_.store, sql);
  sqlite3* db = nullptr;
  sqlite3_open_v2((dir_.path() / "fleet.db").c_str(), &db, SQLITE_OPEN_READWRITE, nullptr);
  sqlite3_busy_timeout(db, 5000);
  sqlite3_exec(db, "PRAGMA foreign_keys=ON", nullptr, nullptr, nullptr);
  char* err = nullptr;
  std::string error;
  if (sqlite3_exec(db, sql.c_str(), nullptr, nullptr, &err) != SQLITE_OK) {
    error = err ? err : "failed";
  }
  sqlite3_free(err);
  sqlite3_close(db);
  return error;
}

std::string StoreHarness::QueryLines(const std::string& sql) const {
  std::string out;
  if (backend_ == Backend::kPostgres) {
    if (std::string error = PgExec(location_.store, sql, &out); !error.empty()) {
      ADD_FAILURE() << sql << ": " << error;
    }
    return out;
  }
  sqlite3* db = nullptr;
  sqlite3_open_v2((dir_.path() / "fleet.db").c_str(), &db, SQLITE_OPEN_READWRITE, nullptr);
  sqlite3_busy_timeout(db, 5000);
  sqlite3_stmt* s = nullptr;
  if (sqlite3_prepare_v2(db, sql.c_str(), -1, &s, nullptr) != SQLITE_OK) {
    ADD_FAILURE() << sql << ": " << sqlite3_errmsg(db);
  } else {
    while (sqlite3_step(s) == SQLITE_ROW) {
      const unsigned char* text = sqlite3_column_text(s, 0);
      out += (text ? reinterpret_cast<const char*>(text) : "") + std::string("\n");
    }
  }
  sqlite3_finalize(s);
  sqlite3_close(db);
  return out;
}

std::string StoreHarness::Query(const std::string& sql) const {
  if (backend_ == Backend::kPostgres) {
    const std::string lines = QueryLines(sql);
    return lines.substr(0, lines.find('\n'));
  }
  std::string out;
  sqlite3* db = nullptr;
  sqlite3_open_v2((dir_.path() / "fleet.db").c_str(), &db, SQLITE_OPEN_READWRITE, nullptr);
  sqlite3_busy_timeout(db, 5000);
  sqlite3_stmt* s = nullptr;
  if (sqlite3_prepare_v2(db, sql.c_str(), -1, &s, nullptr) != SQLITE_OK) {
    ADD_FAILURE() << sql << ": " << sqlite3_errmsg(db);
  } else if (sqlite3_step(s) == SQLITE_ROW && sqlite3_column_text(s, 0)) {
    out = reinterpret_cast<const char*>(sqlite3_column_text(s, 0));
  }
  sqlite3_finalize(s);
  sqlite3_close(db);
  return out;
}

void PgTestServer::MakeDurable(const std::string& synchronous_commit) {
  const StoreHarness probe(Backend::kPostgres);
  for (const std::string& sql : {std::string("ALTER SYSTEM SET fsync = on"),
                                 std::string("ALTER SYSTEM SET full_page_writes = on"),
                                 "ALTER SYSTEM SET synchronous_commit = " + synchronous_commit,
                                 std::string("SELECT pg_reload_conf()")}) {
    if (std::string e = probe.Exec(sql); !e.empty()) throw std::runtime_error(sql + ": " + e);
  }
  if (probe.Query("SHOW fsync") != "on") throw std::runtime_error("fsync is still off");
}

}  // namespace erz::storage::testing
