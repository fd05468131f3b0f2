// Where fleetctl's commands find the fleet's data: the Store (--data DIR, or --store DIR|URI with
// --blobs DIR, as ingest, worker and fleetd take them) and the data directory's other files
// (models/, eval/, eval_truth.db, plots/, cache/), which only --data names.
//
//   fleetctl [--data DIR] [--store DIR|postgresql://... [--blobs DIR]] COMMAND ...
//
// Neither --data nor --store: the data directory `var` (the store in it). --store without
// --data: the store alone; a command that needs the other files then refuses with a
// MissingDataDir error that says it needs --data.
#pragma once

#include <CLI/CLI.hpp>
#include <filesystem>
#include <memory>
#include <stdexcept>
#include <string>
#include <string_view>

#include "storage/store.h"

namespace erz::fleetctl {

// A command line that names the data wrongly or not at all (exit status 2).
class StoreFlagsError : public std::invalid_argument {
 public:
  using std::invalid_argument::invalid_argument;
};

// The flags as given; AddStoreFlags declares them on the app.
struct StoreFlags {
  std::string data_dir;  // --data ("" when not given)
  std::string store;     // --store
  std::string blobs;     // --blobs
};

// Declares --data, --store and --blobs on `app` (global options); `flags` must outlive the parse.
void AddStoreFlags(CLI::App& app, StoreFlags& flags);

class DataLocation {
 public:
  // Checks the flags (storage::StoreLocationFromFlags, `var` for --data when neither --data nor
  // --store is given). Throws StoreFlagsError naming the flags: --blobs without --store, a
  // PostgreSQL --store without --blobs.
  explicit DataLocation(const StoreFlags& flags);

  // Opens the store (storage::OpenStore; it throws what that throws: a directory that cannot be
  // created, a server that cannot be reached, a schema newer than this build).
  std::unique_ptr<storage::Store> OpenStore() const { return storage::OpenStore(store_); }

  // The data directory, for the files besides the store that `command` uses (`files`, e.g.
  // "models/"). Throws StoreFlagsError saying that `command` needs --data for `files` when only
  // --store was given.
  std::filesystem::path DataDir(std::string_view command, std::string_view files) const;

  const storage::StoreLocation& store() const { return store_; }

 private:
  std::string data_dir_;  // "" when only --store was given
  storage::StoreLocation store_;
};

}  // namespace erz::fleetctl
