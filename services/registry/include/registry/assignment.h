// Signed, expiring assignments: what GET /v1/assignment answers, and how a robot decides whether
// to act on one (issue 17 item 3; the design follows TUF's and Mender's signed, expiring
// metadata with rollback protection).
//
// The statement. The registry serialises the assignment once, as compact JSON (nlohmann's
// dump(): keys sorted, no spaces), and signs with its Ed25519 key the bytes
//   kAssignmentSigningContext + statement
// The context prefix keeps an assignment signature and a manifest signature (same key, raw
// manifest bytes) from standing in for each other. The wire answer carries the statement as a
// string and the signature beside it; a robot verifies the signature over the exact bytes it
// received and parses those same bytes, so nobody ever re-serialises (no canonicalisation rule
// to agree on). Fields of the statement (all required, unknown ones ignored):
//   "robot", "channel"       whom and which alias it is for
//   "version"                the model id; "model_name", "sha256" (of the weights), "size_bytes"
//   "manifest_sha256"        sha256 of the exact signed manifest bytes of that version
//   "rollout_percent", "bucket", "canary"   as registry.h's staged rollout decided
//   "sequence"               the seq of the alias's latest alias-log entry (the log's seq only
//                            grows, over all aliases), so a newer decision has a larger number
//   "version_seq"            the seq at which `version` first appeared in the alias's log: the
//                            order of versions on this channel
//   "min_version", "min_version_seq"   the channel's minimum ("" and 0 when none) and the seq
//                            at which it first appeared in the log
//   "issued_at_unix_s", "expires_at_unix_s"   wall-clock validity (registry --assignment-ttl-s)
//
// A robot accepts a statement only when (VerifyAssignment): the signature verifies with the key
// it was given; robot and channel are its own; issued_at - skew <= now < expires_at + skew
// (skew = AssignmentExpectation::max_clock_skew_s, default 60 s: robots keep time by NTP/GPS,
// and a minute hides no replay that the TTL would not); sequence >= the highest it accepted
// before on this channel (equal: the same decision fetched again, with a fresh expiry); and
// version_seq >= min_version_seq (the version is not below the channel's minimum).
#pragma once

#include <cstdint>
#include <stdexcept>
#include <string>
#include <string_view>

#include "registry/client.h"  // Assignment

namespace erz::registry {

inline constexpr std::string_view kAssignmentSigningContext = "erz-assignment-v1\n";

// The statement and its signature, as the wire carries them.
struct SignedAssignment {
  std::string statement;  // the signed bytes, compact JSON
  std::string signature;  // base64 Ed25519 over kAssignmentSigningContext + statement
};

// The statement bytes for `a` (compact JSON of all the fields above).
std::string AssignmentStatement(const Assignment& a);
// Signs AssignmentStatement(a). Throws std::runtime_error for an unusable key.
SignedAssignment SignAssignment(const std::string& private_pem, const Assignment& a);

// Parses statement bytes into an Assignment (statement set, signature not). Throws
// std::invalid_argument naming the field that is missing or mistyped. Verifies nothing.
Assignment ParseAssignmentStatement(std::string_view statement);

// Why a robot refused an assignment; AssignmentRefusalName gives the metric label.
enum class AssignmentRefusal {
  kBadSignature,  // the signature does not verify (tampered, or another key)
  kMalformed,     // the signed statement is not an assignment (fields missing or mistyped)
  kWrongRobot,    // for another robot
  kWrongChannel,  // for another channel
  kExpired,       // now >= expires_at + skew
  kNotYetValid,   // now < issued_at - skew
  kReplay,        // sequence below the highest accepted (an old assignment replayed)
  kBelowMinimum,  // the version is below the channel's minimum version
};
inline constexpr AssignmentRefusal kAllAssignmentRefusals[] = {
    AssignmentRefusal::kBadSignature, AssignmentRefusal::kMalformed,
    AssignmentRefusal::kWrongRobot,   AssignmentRefusal::kWrongChannel,
    AssignmentRefusal::kExpired,      AssignmentRefusal::kNotYetValid,
    AssignmentRefusal::kReplay,       AssignmentRefusal::kBelowMinimum};
// "bad_signature", "malformed", "wrong_robot", "wrong_channel", "expired", "not_yet_valid",
// "replay", "below_minimum".
const char* AssignmentRefusalName(AssignmentRefusal r);

class AssignmentRefusedError : public VerificationError {
 public:
  AssignmentRefusedError(AssignmentRefusal reason, const std::string& message)
      : VerificationError(message), reason_(reason) {}
  AssignmentRefusal reason() const { return reason_; }

 private:
  AssignmentRefusal reason_;
};

// What the robot expects of an assignment.
struct AssignmentExpectation {
  std::string public_key_pem;     // the registry's Ed25519 public key; required
  std::string robot_id;           // required
  std::string channel;            // required
  double now_unix_s = 0;          // the robot's wall clock
  double max_clock_skew_s = 60;   // tolerated difference between robot and registry clocks (>= 0)
  std::int64_t min_sequence = 0;  // the highest sequence accepted before on this channel
};

// The assignment the statement carries, with `statement` and `signature` set, when every check
// above passes. Throws AssignmentRefusedError (a VerificationError) naming the reason and the
// values that failed, checked in this order: signature, malformed, robot, channel, expiry,
// replay, minimum. Throws std::invalid_argument for an unusable public key or an empty
// robot_id/channel in `expect`.
Assignment VerifyAssignment(const SignedAssignment& signed_assignment,
                            const AssignmentExpectation& expect);

}  // namespace erz::registry
