// The exceptions the storage library throws; every message names the operation and the problem.
//
// Bad arguments (an empty id, an unknown status string, a NaN time) are std::invalid_argument
// naming the field, thrown before anything is written. Everything that goes wrong in the
// database or on disk is a StorageError (or one of its subclasses below).
#pragma once

#include <stdexcept>
#include <string>

namespace erz::storage {

// A failure of the database or the file system, e.g.
// "AppendControl(ride_1): disk I/O error" or "BlobStore::Get(ab12...): no such blob".
class StorageError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

// A row or blob the operation needs does not exist: the robot of a new episode, the episode
// of a chunk or a sample, a blob asked for by hash.
class NotFoundError : public StorageError {
 public:
  using StorageError::StorageError;
};

// A row with the same key already exists (CreateEpisode with an id in use, a frame with a
// (camera, seq) already stored for the episode).
class AlreadyExistsError : public StorageError {
 public:
  using StorageError::StorageError;
};

// The database was written by a newer version of this code (its schema_version is higher than
// the latest migration this build knows). Nothing is changed; upgrade the binary.
class SchemaTooNewError : public StorageError {
 public:
  using StorageError::StorageError;
};

// A job's lease was lost (it expired, or another worker claimed the job since): the holder's
// result is refused. Carries nothing to retry; the job runs again under its new claim.
class LeaseLostError : public StorageError {
 public:
  using StorageError::StorageError;
};

}  // namespace erz::storage
