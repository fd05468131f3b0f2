// Signed, expiring assignments (registry/assignment.h): the statement's bytes, its signature,
// and the checks a robot makes before it acts on one.
#include "registry/assignment.h"

#include <cmath>
#include <nlohmann/json.hpp>
#include <string>

#include "registry/signing.h"

namespace erz::registry {
namespace {

using nlohmann::json;

std::string SigningInput(std::string_view statement) {
  std::string input(kAssignmentSigningContext);
  input += statement;
  return input;
}

const json& StatementField(const json& j, const char* name) {
  if (!j.contains(name)) {
    throw std::invalid_argument(std::string("assignment statement: field '") + name +
                                "' is missing");
  }
  return j[name];
}

std::string StatementString(const json& j, const char* name) {
  const json& v = StatementField(j, name);
  if (!v.is_string()) {
    throw std::invalid_argument(std::string("assignment statement: field '") + name +
                                "' must be a string");
  }
  return v.get<std::string>();
}

double StatementNumber(const json& j, const char* name) {
  const json& v = StatementField(j, name);
  if (!v.is_number() || !std::isfinite(v.get<double>())) {
    throw std::invalid_argument(std::string("assignment statement: field '") + name +
                                "' must be a finite number");
  }
  return v.get<double>();
}

std::int64_t StatementInteger(const json& j, const char* name) {
  const json& v = StatementField(j, name);
  if (!v.is_number_integer()) {
    throw std::invalid_argument(std::string("assignment statement: field '") + name +
                                "' must be an integer");
  }
  return v.get<std::int64_t>();
}

[[noreturn]] void RefuseAssignment(AssignmentRefusal reason, const std::string& what) {
  throw AssignmentRefusedError(
      reason, std::string("assignment refused (") + AssignmentRefusalName(reason) + "): " + what);
}

std::string WholeSeconds(double v) { return std::to_string(static_cast<long long>(std::floor(v))); }

}  // namespace

std::string AssignmentStatement(const Assignment& a) {
  const json j = {{"robot", a.robot},
                  {"channel", a.channel},
                  {"version", a.version},
                  {"model_name", a.model_name},
                  {"sha256", a.sha256},
                  {"size_bytes", a.size_bytes},
                  {"manifest_sha256", a.manifest_sha256},
                  {"rollout_percent", a.rollout_percent},
                  {"bucket", a.bucket},
                  {"canary", a.canary},
                  {"sequence", a.sequence},
                  {"version_seq", a.version_seq},
                  {"min_version", a.min_version},
                  {"min_version_seq", a.min_version_seq},
                  {"issued_at_unix_s", a.issued_at_unix_s},
                  {"expires_at_unix_s", a.expires_at_unix_s}};
  return j.dump();
}

SignedAssignment SignAssignment(const std::string& private_pem, const Assignment& a) {
  SignedAssignment s;
  s.statement = AssignmentStatement(a);
  s.signature = SignEd25519(private_pem, SigningInput(s.statement));
  return s;
}

Assignment ParseAssignmentStatement(std::string_view statement) {
  json j;
  try {
    j = json::parse(statement);
  } catch (const json::exception& e) {
    throw std::invalid_argument(std::string("assignment statement is not JSON: ") + e.what());
  }
  if (!j.is_object()) throw std::invalid_argument("assignment statement is not a JSON object");
  Assignment a;
  a.robot = StatementString(j, "robot");
  a.channel = StatementString(j, "channel");
  a.version = StatementString(j, "version");
  a.model_name = StatementString(j, "model_name");
  a.sha256 = StatementString(j, "sha256");
  const std::int64_t size = StatementInteger(j, "size_bytes");
  if (size < 0) throw std::invalid_argument("assignment statement: 'size_bytes' is negative");
  a.size_bytes = static_cast<std::uint64_t>(size);
  a.manifest_sha256 = StatementString(j, "manifest_sha256");
  a.rollout_percent = StatementNumber(j, "rollout_percent");
  a.bucket = StatementNumber(j, "bucket");
  const json& canary = StatementField(j, "canary");
  if (!canary.is_boolean()) {
    throw std::invalid_argument("assignment statement: field 'canary' must be a boolean");
  }
  a.canary = canary.get<bool>();
  a.sequence = StatementInteger(j, "sequence");
  a.version_seq = StatementInteger(j, "version_seq");
  a.min_version = StatementString(j, "min_version");
  a.min_version_seq = StatementInteger(j, "min_version_seq");
  a.issued_at_unix_s = StatementNumber(j, "issued_at_unix_s");
  a.expires_at_unix_s = StatementNumber(j, "expires_at_unix_s");
  a.statement = std::string(statement);
  return a;
}

const char* AssignmentRefusalName(AssignmentRefusal r) {
  switch (r) {
    case AssignmentRefusal::kBadSignature:
      return "bad_signature";
    case AssignmentRefusal::kMalformed:
      return "malformed";
    case AssignmentRefusal::kWrongRobot:
      return "wrong_robot";
    case AssignmentRefusal::kWrongChannel:
      return "wrong_channel";
    case AssignmentRefusal::kExpired:
      return "expired";
    case AssignmentRefusal::kNotYetValid:
      return "not_yet_valid";
    case AssignmentRefusal::kReplay:
      return "replay";
    case AssignmentRefusal::kBelowMinimum:
      return "below_minimum";
  }
  return "unknown";
}

Assignment VerifyAssignment(const SignedAssignment& signed_assignment,
                            const AssignmentExpectation& expect) {
  if (expect.robot_id.empty() || expect.channel.empty()) {
    throw std::invalid_argument("VerifyAssignment: robot_id and channel are required");
  }
  if (!(expect.max_clock_skew_s >= 0) || !std::isfinite(expect.max_clock_skew_s)) {
    throw std::invalid_argument("VerifyAssignment: max_clock_skew_s must be >= 0");
  }
  if (!VerifyEd25519(expect.public_key_pem, SigningInput(signed_assignment.statement),
                     signed_assignment.signature)) {
    RefuseAssignment(AssignmentRefusal::kBadSignature,
                     "the signature does not verify with the registry's public key");
  }
  Assignment a;
  try {
    a = ParseAssignmentStatement(signed_assignment.statement);
  } catch (const std::invalid_argument& e) {
    RefuseAssignment(AssignmentRefusal::kMalformed, e.what());
  }
  a.signature = signed_assignment.signature;
  if (a.robot != expect.robot_id) {
    RefuseAssignment(AssignmentRefusal::kWrongRobot,
                     "it is for robot '" + a.robot + "', this is '" + expect.robot_id + "'");
  }
  if (a.channel != expect.channel) {
    RefuseAssignment(
        AssignmentRefusal::kWrongChannel,
        "it is for channel '" + a.channel + "', this robot follows '" + expect.channel + "'");
  }
  const double now = expect.now_unix_s;
  if (now >= a.expires_at_unix_s + expect.max_clock_skew_s) {
    RefuseAssignment(AssignmentRefusal::kExpired,
                     "it expired at " + WholeSeconds(a.expires_at_unix_s) + " (Unix s), now is " +
                         WholeSeconds(now) + " (clock skew tolerance " +
                         WholeSeconds(expect.max_clock_skew_s) + " s)");
  }
  if (now < a.issued_at_unix_s - expect.max_clock_skew_s) {
    RefuseAssignment(AssignmentRefusal::kNotYetValid,
                     "it is issued at " + WholeSeconds(a.issued_at_unix_s) +
                         " (Unix s), in the future of now " + WholeSeconds(now) +
                         " beyond the clock skew tolerance of " +
                         WholeSeconds(expect.max_clock_skew_s) + " s");
  }
  if (a.sequence < expect.min_sequence) {
    RefuseAssignment(AssignmentRefusal::kReplay,
                     "its sequence " + std::to_string(a.sequence) + " is below " +
                         std::to_string(expect.min_sequence) +
                         ", the highest accepted on channel " + a.channel);
  }
  if (a.version_seq < a.min_version_seq) {
    RefuseAssignment(AssignmentRefusal::kBelowMinimum,
                     "version " + a.version + " (first on the channel at seq " +
                         std::to_string(a.version_seq) + ") is below the channel's minimum " +
                         a.min_version + " (seq " + std::to_string(a.min_version_seq) + ")");
  }
  return a;
}

}  // namespace erz::registry
