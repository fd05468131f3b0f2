// The registry's client, as edge agents and fleetctl use it: the robot's assignment, signed
// manifests, and resumable downloads verified end to end.
//
// Trust: a client holds the registry's Ed25519 public key (a file given to it; never fetched
// from the registry it verifies). A version is accepted only when the signature over the exact
// manifest bytes verifies and the downloaded weights' sha256 equals the manifest's
// weights_sha256; anything else is refused with VerificationError and nothing is published.
//
// Errors, so that a caller can tell "the registry is away" from "the registry said no"
// (common/http.h; all are std::runtime_error, messages name the registry URL and the target):
//   http::TransportError  the registry cannot be reached, or hung up (retry later);
//   http::TimeoutError    a TransportError: it did not answer within timeout_s;
//   http::TlsError        a TransportError: over https://, the TLS handshake failed (the
//                         registry's certificate does not chain to ca_file or does not name
//                         the host: the message says "certificate verify failed (...)");
//   http::StatusError     it answered with a status the call does not expect: status() is
//                         it (401 bad token, 404 unknown version, 409 conflict, 5xx), the
//                         message carries the registry's {"detail"}, body() the whole body;
//   http::BadBodyError    it answered the expected status with a body that is not what the API
//                         promises (not JSON, fields missing, a Range answer that does not fit);
//   VerificationError     the answer is complete but not trustworthy (signature, sha256, size).
// Local failures (disk, a bad argument) are std::runtime_error / std::invalid_argument.
#pragma once

#include <cstdint>
#include <filesystem>
#include <functional>
#include <memory>
#include <nlohmann/json.hpp>
#include <optional>
#include <stdexcept>
#include <string>

#include "common/http.h"  // the errors the calls throw

namespace erz::registry {

class VerificationError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

// What GET /v1/assignment answers: the version of `channel` this robot should run, as a signed,
// expiring statement (registry/assignment.h says what is signed and how a robot checks it).
struct Assignment {
  std::string robot;
  std::string channel;
  std::string version;     // model id, e.g. "logonav-small-0123456789ab"
  std::string model_name;  // the manifest's kind, e.g. "logonav"
  std::string sha256;      // of the weights
  std::uint64_t size_bytes = 0;
  std::string manifest_sha256;  // of the exact signed manifest bytes
  double rollout_percent = 100;
  double bucket = 0;                 // this robot's bucket in [0, 100)
  bool canary = false;               // true when the robot is inside a partial rollout
  std::int64_t sequence = 0;         // the alias's latest alias-log seq (only grows)
  std::int64_t version_seq = 0;      // seq at which `version` first appeared on the channel
  std::string min_version;           // the channel's minimum version, "" when none
  std::int64_t min_version_seq = 0;  // seq at which min_version first appeared (0: none)
  double issued_at_unix_s = 0;
  double expires_at_unix_s = 0;
  std::string statement;  // the signed bytes the fields above were parsed from
  std::string signature;  // base64 Ed25519 (registry/assignment.h)
};

// Deterministic bucket of a robot within an alias, in [0, 100): the first 8 bytes of
// sha256(alias + "/" + robot_id), big-endian, modulo 10000, divided by 100. A robot is inside a
// rollout of p percent when its bucket is below p (see registry.h); an agent can compute it
// from a ModelRelease announcement without asking the registry.
double RolloutBucket(const std::string& alias, const std::string& robot_id);

// The bearer token for uploads and alias changes, as the registry and fleetctl take it: the
// content of `token_file` when that is not "", else the environment variable
// ERZ_REGISTRY_TOKEN, else ""; trailing whitespace (the file's newline) is removed. Throws
// std::runtime_error "cannot read the token file FILE: REASON" when the file cannot be read.
std::string ReadRegistryToken(const std::string& token_file);

struct ClientOptions {
  std::string base_url;  // "http://127.0.0.1:8600" or https://
  // For an https:// base_url, required: the PEM CA certificate (the fleet's DIR/pki/ca.pem) the
  // registry's certificate must chain to; its host name is checked too. The system's trust
  // store is never used: an https:// URL without it is refused (std::invalid_argument).
  std::filesystem::path ca_file;
  std::string token;                              // for uploads and alias changes
  std::uint64_t download_chunk_bytes = 8u << 20;  // one Range request per chunk (>= 1)
  double timeout_s = 30;  // per request; an upload gets an extra second per MB of weights
  // A version whose weights are larger is refused before anything is downloaded (the size comes
  // from the registry's unsigned listing, so this bounds what a hostile server or a
  // man-in-the-middle can write to the disk before the sha256 check). >= 1.
  std::uint64_t max_download_bytes = std::uint64_t{2} << 30;
};

class RegistryClient {
 public:
  explicit RegistryClient(ClientOptions options);
  ~RegistryClient();
  RegistryClient(RegistryClient&&) noexcept;
  RegistryClient& operator=(RegistryClient&&) noexcept;

  // nullopt when the channel has no version for this robot (404). The fields are parsed from
  // the answer's statement but NOT verified: a robot passes {statement, signature} to
  // VerifyAssignment (registry/assignment.h) before acting on it. Throws TransportError /
  // TimeoutError when the registry is away, StatusError for another status than 200 or 404,
  // BadBodyError when the answer is not an assignment (no statement or signature, or a
  // statement that does not parse).
  std::optional<Assignment> GetAssignment(const std::string& robot_id, const std::string& channel);

  // Downloads version `version` into the model store under `data_dir` (nav/model_store.h:
  // data_dir/models/<version>/{weights.pt, manifest.json, signature}), unless it is there and
  // verifies already. The weights are fetched in Range requests into
  // data_dir/models/.partial/<sha256>.part, so an interrupted download resumes where it stopped
  // (If-Range with the ETag: a changed artifact restarts it). Verifies the signature with
  // `public_key_pem` and the sha256, then publishes by rename. `progress(bytes, total)` is called
  // after each chunk. Returns the model directory. Throws VerificationError (bad signature,
  // sha256 mismatch: the partial file is deleted), TransportError / TimeoutError (the registry
  // is away; the partial file is kept, so the next call resumes), StatusError (e.g. 404: the
  // registry has no such version), BadBodyError (an answer that does not fit the API),
  // std::runtime_error (disk), and whatever `progress` throws (the partial file is kept). A local
  // copy that does not verify is replaced; a partial file that leads to a wrong sha256 is
  // dropped and the download retried once from the start. A version larger than
  // ClientOptions::max_download_bytes is refused (std::runtime_error naming both sizes) before
  // any download, and a server that sends more than the size it announced is refused
  // (VerificationError). A server that ignores Range and answers 200 with the whole file is
  // accepted only while that body fits the in-memory limit (32 MiB, or the chunk size + 1 MiB);
  // beyond it a BadBodyError says so. Safe against other processes only in that publishing is
  // atomic: do not run two fetches of one version at once.
  std::filesystem::path FetchVersion(
      const std::string& version, const std::filesystem::path& data_dir,
      const std::string& public_key_pem,
      const std::function<void(std::uint64_t, std::uint64_t)>& progress = {});

  // Uploads a model directory (weights.pt + manifest.json, nav/model_store.h) and returns the
  // version id. The weights are streamed from disk, and skipped when the registry has the
  // version already. Idempotent for the same content; throws StatusError with the registry's
  // detail otherwise (401 bad token, 409 same id with another manifest, 400 invalid),
  // TransportError / TimeoutError / BadBodyError as above, std::invalid_argument when the
  // directory is not a model whose weights match its manifest.
  std::string Upload(const std::filesystem::path& model_dir);
  // Points `alias` at `version` for `rollout_percent` of the robots (see registry.h) and returns
  // the registry's answer. Throws StatusError for a non-2xx answer (401, 400 unknown version),
  // TransportError / TimeoutError / BadBodyError as above.
  nlohmann::json SetAlias(const std::string& alias, const std::string& version,
                          double rollout_percent, const std::string& note = "");
  // Sets the channel's minimum version (PUT /v1/aliases/<alias>/min-version, see registry.h)
  // and returns the registry's answer. Throws StatusError for a non-2xx answer (401; 400 when
  // the version never was on the channel or is above what it assigns now; 404 unknown alias),
  // TransportError / TimeoutError / BadBodyError as above.
  nlohmann::json SetMinVersion(const std::string& alias, const std::string& version,
                               const std::string& note = "");
  // Any GET with a JSON answer. Throws StatusError for a non-2xx answer (404 for an unknown
  // alias or version), TransportError / TimeoutError, BadBodyError when the body is not JSON.
  nlohmann::json Get(const std::string& target);

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace erz::registry
