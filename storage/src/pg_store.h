// The PostgreSQL Store (pg_store.cc), opened through OpenStore(StoreLocation).
#pragma once

#include <filesystem>
#include <memory>
#include <string>

#include "storage/store.h"

namespace erz::storage::pg {

// Connects to `uri`, migrates its schema and keeps blobs under `blob_dir` (created when
// missing). Throws as OpenStore(StoreLocation) documents.
std::unique_ptr<Store> OpenPgStore(const std::string& uri, const std::filesystem::path& blob_dir,
                                   const StoreOptions& options);

}  // namespace erz::storage::pg
