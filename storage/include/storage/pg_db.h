// A small RAII layer over libpq for the PostgreSQL store (pg_store.cc): one connection, queries
// with $n parameters (always sent as parameters, never spliced into SQL), results that free
// themselves, nesting transactions (savepoints), the ordered migration runner with its
// `schema_version` table, and errors of the StorageError family chosen by SQLSTATE.
//
// Errors: "<op>: <server message>" as AlreadyExistsError (23505 unique_violation), NotFoundError
// (23503 foreign_key_violation) or StorageError (anything else, the SQLSTATE in the message).
// A URI libpq cannot parse or a server it cannot reach is a StorageError that names the URI with
// its password masked.
//
// Not thread-safe: one Conn is used by one thread at a time; owners lock.
//
// Used by the PostgreSQL Store (pg_store.cc) and by services that keep tables of their own in
// the same database (the registry's aliases). No libpq header is needed to include this one.
#pragma once

#include <chrono>
#include <cstdint>
#include <functional>
#include <memory>
#include <optional>
#include <span>
#include <string>
#include <string_view>
#include <vector>

struct pg_conn;
struct pg_result;

namespace erz::storage::pg {

// The URI with any password replaced by "***", for messages.
std::string MaskPassword(std::string_view uri);

// Query parameters, $1 first. A NaN double and an empty optional are NULL; bytes go as binary.
// Text with a NUL byte is std::invalid_argument (it would be cut short).
class Params {
 public:
  Params& Add(std::string_view v);
  Params& Add(const char* v) { return Add(std::string_view(v)); }
  Params& Add(const std::string& v) { return Add(std::string_view(v)); }
  Params& Add(double v);
  Params& Add(std::int64_t v);
  Params& Add(int v) { return Add(static_cast<std::int64_t>(v)); }
  Params& Add(bool v);
  Params& AddBytes(std::span<const std::uint8_t> bytes);
  Params& AddNull();
  template <typename T>
  Params& Add(const std::optional<T>& v) {
    return v ? Add(*v) : AddNull();
  }

  int size() const { return static_cast<int>(values_.size()); }
  const char* const* values() const;
  const int* lengths() const { return lengths_.data(); }
  const int* formats() const { return formats_.data(); }

 private:
  std::vector<std::optional<std::string>> values_;
  std::vector<int> lengths_;
  std::vector<int> formats_;
  mutable std::vector<const char*> pointers_;
};

// A query's result (text format). Rows and columns are 0-based.
class Result {
 public:
  explicit Result(pg_result* r) : r_(r) {}
  ~Result();
  Result(Result&& other) noexcept : r_(other.r_) { other.r_ = nullptr; }
  Result& operator=(Result&&) = delete;
  Result(const Result&) = delete;
  Result& operator=(const Result&) = delete;

  int rows() const;
  // Rows an INSERT/UPDATE/DELETE changed.
  std::int64_t affected() const;
  // The command tag ("COMMIT", or "ROLLBACK" for a COMMIT of an aborted transaction).
  std::string command() const;
  bool IsNull(int row, int col) const;
  std::string Text(int row, int col) const;                 // NULL -> ""
  double Double(int row, int col) const;                    // NULL -> NaN
  std::int64_t Int64(int row, int col) const;               // NULL -> 0
  std::vector<std::uint8_t> Bytes(int row, int col) const;  // a bytea column

 private:
  pg_result* r_;
};

// One connection. Opening checks the server is reachable and speaks UTF-8.
class Conn {
 public:
  // Connects and runs `session_sql` (settings such as lock_timeout; again after a reconnect).
  // Throws StorageError naming the (masked) URI when it does not parse or cannot connect.
  Conn(const std::string& uri, std::string session_sql);
  ~Conn();
  Conn(const Conn&) = delete;
  Conn& operator=(const Conn&) = delete;

  // Runs one statement with parameters; throws on error (op names it in the message). A
  // connection found lost is a StorageError; the next call outside a transaction reconnects
  // (a lost transaction is never replayed: its outcome is the caller's to find out).
  Result Exec(std::string_view sql, const Params& params, std::string_view op);
  Result Exec(std::string_view sql, std::string_view op) { return Exec(sql, Params{}, op); }
  // Runs one or more statements without parameters (DDL, migrations).
  void ExecScript(std::string_view sql, std::string_view op);

  // Brings the schema to version steps.size() like sqlite::Db::Migrate: step i moves version
  // i to i + 1, each in one transaction recorded in `version_table` (a plain identifier; the
  // store's is `schema_version`, another schema living in the same database names its own);
  // concurrent openers take turns on an advisory lock. Throws SchemaTooNewError when the
  // database is newer than the steps, before changing anything. Returns the resulting version.
  int Migrate(std::span<const std::string_view> steps, std::string_view what, double now_unix_s,
              std::string_view version_table = "schema_version");

  // Nesting transaction depth (0: none open). Used by Transaction.
  int depth = 0;

  pg_conn* handle() { return conn_; }

 private:
  [[noreturn]] void Throw(pg_result* r, std::string_view op);
  // Reconnects a lost connection when no transaction is open; throws StorageError when it
  // cannot.
  void EnsureConnected(std::string_view op);
  pg_conn* conn_ = nullptr;
  std::string uri_;  // masked
  std::string session_sql_;
};

// A connection of its own that LISTENs on one channel, so waiting for NOTIFY holds neither the
// connection queries use nor its lock. Notifications sent while nobody waits are queued by the
// server on this connection and seen by the next Wait.
class Listener {
 public:
  // Connects and LISTENs on `channel` (a plain identifier). Throws StorageError like Conn.
  Listener(const std::string& uri, std::string_view channel);

  enum class Woken { kNotified, kTimedOut, kWakeFd };
  // Waits until a notification whose payload `accept` takes has arrived (kNotified; those it
  // refuses are dropped), `deadline` passes (kTimedOut) or `wake_fd` (-1: none) is readable
  // (kWakeFd; it is not read here). Throws StorageError when the connection is lost: this
  // Listener is then done with, and a new one listens again.
  Woken Wait(std::chrono::steady_clock::time_point deadline, int wake_fd,
             const std::function<bool(std::string_view payload)>& accept);

 private:
  Conn conn_;
};

// A transaction scope: the outermost one is BEGIN ... COMMIT, nested ones are savepoints.
// Rolls back on destruction unless Commit() was called.
class Transaction {
 public:
  Transaction(Conn& conn, std::string_view op);
  ~Transaction();
  Transaction(const Transaction&) = delete;
  Transaction& operator=(const Transaction&) = delete;
  void Commit();

 private:
  Conn& conn_;
  std::string op_;
  int level_;
  bool done_ = false;
};

}  // namespace erz::storage::pg
