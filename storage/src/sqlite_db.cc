// The SQLite layer (storage/sqlite_db.h): connection, statement, transaction and migration helpers.
#include "storage/sqlite_db.h"

#include <sqlite3.h>

#include <chrono>
#include <cmath>
#include <string>

#include "storage/errors.h"

namespace erz::storage::sqlite {

void ThrowSqlite(sqlite3* db, int rc, std::string_view op) {
  std::string msg = std::string(op) + ": " + (db ? sqlite3_errmsg(db) : sqlite3_errstr(rc));
  switch (rc) {
    case SQLITE_CONSTRAINT_PRIMARYKEY:
    case SQLITE_CONSTRAINT_UNIQUE:
      throw AlreadyExistsError(msg);
    case SQLITE_CONSTRAINT_FOREIGNKEY:
      throw NotFoundError(msg);
    default:
      throw StorageError(msg);
  }
}

Stmt::~Stmt() { sqlite3_finalize(stmt_); }

void Stmt::Bind(int i, double v) {
  int rc = std::isnan(v) ? sqlite3_bind_null(stmt_, i) : sqlite3_bind_double(stmt_, i, v);
  if (rc != SQLITE_OK) ThrowSqlite(db_, rc, "bind");
}
void Stmt::Bind(int i, std::int64_t v) {
  int rc = sqlite3_bind_int64(stmt_, i, v);
  if (rc != SQLITE_OK) ThrowSqlite(db_, rc, "bind");
}
void Stmt::Bind(int i, std::string_view v) {
  int rc = sqlite3_bind_text64(stmt_, i, v.data(), v.size(), SQLITE_TRANSIENT, SQLITE_UTF8);
  if (rc != SQLITE_OK) ThrowSqlite(db_, rc, "bind");
}
void Stmt::BindNull(int i) {
  int rc = sqlite3_bind_null(stmt_, i);
  if (rc != SQLITE_OK) ThrowSqlite(db_, rc, "bind");
}

bool Stmt::Step(std::string_view op) {
  int rc = sqlite3_step(stmt_);
  if (rc == SQLITE_ROW) return true;
  if (rc == SQLITE_DONE) return false;
  ThrowSqlite(db_, sqlite3_extended_errcode(db_), op);
}

double Stmt::Double(int col) const {
  if (sqlite3_column_type(stmt_, col) == SQLITE_NULL) return std::nan("");
  return sqlite3_column_double(stmt_, col);
}
std::int64_t Stmt::Int64(int col) const { return sqlite3_column_int64(stmt_, col); }
std::string Stmt::Text(int col) const {
  const unsigned char* p = sqlite3_column_text(stmt_, col);
  if (!p) return {};
  return std::string(reinterpret_cast<const char*>(p),
                     static_cast<std::size_t>(sqlite3_column_bytes(stmt_, col)));
}
bool Stmt::IsNull(int col) const { return sqlite3_column_type(stmt_, col) == SQLITE_NULL; }

void Stmt::Reset() {
  sqlite3_reset(stmt_);
  sqlite3_clear_bindings(stmt_);
}

Db::Db(const std::filesystem::path& path, int busy_timeout_ms) {
  int rc =
      sqlite3_open_v2(path.c_str(), &db_,
                      SQLITE_OPEN_READWRITE | SQLITE_OPEN_CREATE | SQLITE_OPEN_NOMUTEX, nullptr);
  if (rc != SQLITE_OK) {
    std::string msg =
        "open " + path.string() + ": " + (db_ ? sqlite3_errmsg(db_) : sqlite3_errstr(rc));
    sqlite3_close_v2(db_);
    db_ = nullptr;
    throw StorageError(msg);
  }
  sqlite3_extended_result_codes(db_, 1);
  sqlite3_busy_timeout(db_, busy_timeout_ms);
  try {
    // journal_mode returns a row naming the mode it ended up in.
    auto use = Prepare("PRAGMA journal_mode=WAL", "open " + path.string());
    if (!use->Step("set WAL") || use->Text(0) != "wal") {
      throw StorageError("open " + path.string() + ": could not switch to WAL journal mode");
    }
  } catch (...) {
    cache_.clear();
    sqlite3_close_v2(db_);
    db_ = nullptr;
    throw;
  }
  // NORMAL is safe against process crashes in WAL mode; a power loss may drop the last
  // commits. Operations that must survive power loss (chunk acks) switch to FULL around
  // their commit.
  Exec("PRAGMA foreign_keys=ON; PRAGMA synchronous=NORMAL;", "open " + path.string());
}

Db::~Db() {
  cache_.clear();
  if (db_) sqlite3_close_v2(db_);
}

void Db::Exec(std::string_view sql, std::string_view op) {
  char* err = nullptr;
  std::string s(sql);
  int rc = sqlite3_exec(db_, s.c_str(), nullptr, nullptr, &err);
  if (rc != SQLITE_OK) {
    std::string msg = std::string(op) + ": " + (err ? err : sqlite3_errstr(rc));
    sqlite3_free(err);
    int ext = sqlite3_extended_errcode(db_);
    if (ext == SQLITE_CONSTRAINT_FOREIGNKEY) throw NotFoundError(msg);
    if (ext == SQLITE_CONSTRAINT_PRIMARYKEY || ext == SQLITE_CONSTRAINT_UNIQUE) {
      throw AlreadyExistsError(msg);
    }
    throw StorageError(msg);
  }
}

Db::Use Db::Prepare(const std::string& sql, std::string_view op) {
  auto it = cache_.find(sql);
  if (it == cache_.end()) {
    sqlite3_stmt* s = nullptr;
    int rc = sqlite3_prepare_v3(db_, sql.c_str(), static_cast<int>(sql.size()),
                                SQLITE_PREPARE_PERSISTENT, &s, nullptr);
    if (rc != SQLITE_OK) ThrowSqlite(db_, rc, op);
    it = cache_.emplace(sql, std::make_unique<Stmt>(db_, s)).first;
  }
  return Use(*it->second);
}

int Db::Migrate(std::span<const std::string_view> steps, std::string_view what) {
  const int latest = static_cast<int>(steps.size());
  auto read_version = [&]() -> int {
    auto exists =
        Prepare("SELECT 1 FROM sqlite_master WHERE type='table' AND name='schema_version'", what);
    if (!exists->Step(what)) return 0;
    auto v = Prepare("SELECT COALESCE(MAX(version), 0) FROM schema_version", what);
    v->Step(what);
    return static_cast<int>(v->Int64(0));
  };
  auto refuse_newer = [&](int v) {
    if (v > latest) {
      throw SchemaTooNewError(std::string(what) + ": database schema version " + std::to_string(v) +
                              " is newer than this build knows (" + std::to_string(latest) +
                              "); use a newer binary");
    }
  };
  int version = read_version();
  refuse_newer(version);
  while (version < latest) {
    WriteScope tx(*this, what);
    Exec(
        "CREATE TABLE IF NOT EXISTS schema_version("
        "version INTEGER PRIMARY KEY, applied_unix_s REAL NOT NULL)",
        what);
    version = read_version();  // another process may have migrated meanwhile
    refuse_newer(version);
    if (version < latest) {
      std::string op = std::string(what) + " migration " + std::to_string(version + 1);
      Exec(steps[static_cast<std::size_t>(version)], op);
      auto ins = Prepare("INSERT INTO schema_version(version, applied_unix_s) VALUES(?1, ?2)", op);
      ins->Bind(1, version + 1);
      ins->Bind(2, NowUnixS());
      ins->Run(op);
      ++version;
    }
    tx.Commit();
  }
  return version;
}

WriteScope::WriteScope(Db& db, std::string_view op) : db_(db), op_(op), level_(db.depth + 1) {
  if (level_ == 1) {
    db_.Exec("BEGIN IMMEDIATE", op_ + " (begin)");
  } else {
    db_.Exec("SAVEPOINT sp" + std::to_string(level_), op_ + " (savepoint)");
  }
  db_.depth = level_;
}

void WriteScope::Commit() {
  if (level_ == 1) {
    db_.Exec("COMMIT", op_ + " (commit)");
  } else {
    db_.Exec("RELEASE sp" + std::to_string(level_), op_ + " (release)");
  }
  done_ = true;
  db_.depth = level_ - 1;
}

WriteScope::~WriteScope() {
  if (done_) return;
  // Errors here cannot be reported (we may be unwinding); SQLite rolls back itself when a
  // statement failed badly enough to end the transaction, so a failed ROLLBACK is harmless.
  if (level_ == 1) {
    sqlite3_exec(db_.handle(), "ROLLBACK", nullptr, nullptr, nullptr);
  } else {
    std::string sp = "sp" + std::to_string(level_);
    sqlite3_exec(db_.handle(), ("ROLLBACK TO " + sp + "; RELEASE " + sp).c_str(), nullptr, nullptr,
                 nullptr);
  }
  db_.depth = level_ - 1;
}

}  // namespace erz::storage::sqlite
