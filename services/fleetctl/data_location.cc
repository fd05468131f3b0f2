// fleetctl's --data, --store and --blobs (data_location.h).
#include "data_location.h"

namespace erz::fleetctl {
namespace {

constexpr const char* kDefaultDataDir = "var";

}  // namespace

void AddStoreFlags(CLI::App& app, StoreFlags& flags) {
  app.add_option("--data", flags.data_dir,
                 "data directory: the store (unless --store names it) and the files beside it "
                 "(models/, eval/, eval_truth.db, plots/); default var when --store is not given");
  app.add_option("--store", flags.store,
                 "the store instead of --data's: a PostgreSQL URI (postgresql://...) or a "
                 "directory; --data still holds models/, eval/ and eval_truth.db");
  app.add_option("--blobs", flags.blobs, "blob directory (required with a PostgreSQL --store)");
}

DataLocation::DataLocation(const StoreFlags& flags) : data_dir_(flags.data_dir) {
  if (data_dir_.empty() && flags.store.empty()) data_dir_ = kDefaultDataDir;
  try {
    store_ = storage::StoreLocationFromFlags(data_dir_, flags.store, flags.blobs);
  } catch (const std::invalid_argument& e) {
    throw StoreFlagsError(e.what());
  }
}

std::filesystem::path DataLocation::DataDir(std::string_view command,
                                            std::string_view files) const {
  if (data_dir_.empty()) {
    throw StoreFlagsError(std::string(command) + " needs --data DIR for " + std::string(files) +
                          " (--store names the store alone)");
  }
  return data_dir_;
}

}  // namespace erz::fleetctl
