// The fleet's certificate authority: one CA per fleet, and a certificate per robot and per
// service signed by it, made with OpenSSL's X.509 API (no openssl command line). fleetctl's
// `pki init | issue | list` are this library's command line; the services only read the files
// (--tls-cert, --tls-key, --tls-ca).
//
// On disk, under the fleet's data directory DIR:
//   DIR/pki/             mode 0700 when this library creates it
//   DIR/pki/ca.pem       the CA certificate: what every client passes as --tls-ca (mode 0644)
//   DIR/pki/ca.key       the CA's private key, unencrypted PKCS#8 PEM (mode 0600)
//   DIR/pki/NAME.pem     a robot's or a service's certificate (mode 0644: it is public)
//   DIR/pki/NAME.key     its private key, unencrypted PKCS#8 PEM (mode 0600)
// Each file is written with WriteFileAtomic (common/files.h), the key before its certificate,
// so NAME.pem exists only once NAME.key is complete; a key left without its certificate by a
// crash is replaced by the next Issue of that name. Nothing is ever overwritten otherwise:
// Init and Issue refuse a CA or a name that exists (AlreadyExistsError).
//
// What the certificates hold (X.509 v3, SHA-256 ECDSA signatures, a 16-octet serial of 126 random
// bits, notBefore one minute before the issue so that a peer's slightly late clock accepts it):
//   keys       ECDSA on P-256: what TLS and Cyclone DDS Security's plugins both take.
//   CA         subject "O=ERZ fleet, CN=<CaOptions::common_name>"; basicConstraints critical
//              CA:TRUE, pathlen:0 (it signs leaves only); keyUsage critical keyCertSign, cRLSign,
//              digitalSignature (it signs the DDS Security documents, pki/dds_security.h).
//   a leaf     subject "O=ERZ fleet, OU=<role>, CN=<name>": the OU names the role ("robot",
//              "service") so that a service can check a peer's role (RoleOf); basicConstraints
//              critical CA:FALSE; keyUsage critical digitalSignature; extendedKeyUsage
//              clientAuth, and serverAuth when it has names (a server: clients match the host
//              they connect to against them); subjectAltName: each name as IP: when it is an
//              IPv4 or IPv6 address, else as DNS:.
// All of them carry subject and authority key identifiers.
//
// Thread safety: the functions share nothing; two processes issuing the same name at once may
// both pass the existence check (the last rename wins), so one operator runs fleetctl at a time.
#pragma once

#include <openssl/types.h>

#include <cstdint>
#include <filesystem>
#include <optional>
#include <stdexcept>
#include <string>
#include <string_view>
#include <vector>

namespace erz::pki {

// Bad input (a malformed name, role, host name or validity), an unreadable or corrupt file.
// Messages name the argument or the file and what was wrong with it.
class PkiError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};
// Init when the CA exists, Issue when the name has a certificate.
class AlreadyExistsError : public PkiError {
 public:
  using PkiError::PkiError;
};
// Issue or List before Init: DIR/pki/ca.pem is missing.
class NoCaError : public PkiError {
 public:
  using PkiError::PkiError;
};

enum class Role { kRobot, kService };

// "robot", "service".
std::string_view RoleName(Role role);
// The inverse of RoleName; throws PkiError "unknown role 'X' (robot or service)".
Role ParseRole(std::string_view name);

struct CaOptions {
  std::string common_name = "ERZ fleet CA";
  int days = 3650;  // validity, 1..36500
};

struct IssueOptions {
  // The certificate's CN and file name: 1 to 64 of [a-z0-9._-], starting with a letter or a
  // digit; not "ca".
  std::string name;
  Role role = Role::kRobot;
  // subjectAltNames: IPv4/IPv6 addresses or DNS names (no wildcards). A service needs at least
  // one (it is a server); a robot may have some (its own ops port over TLS).
  std::vector<std::string> names;
  int days = 365;  // validity, 1..36500
  // Valid from this time (Unix seconds) for `days`; 0: from now (less a few minutes, for clocks
  // a little behind). A later start issues a replacement ahead of an expiry; an earlier one
  // backdates (a test of expiry: --not-before three days ago with --days 1). Must be within
  // 36500 days of now.
  std::int64_t not_before_unix_s = 0;
};

// What a certificate file holds, as List and ReadCertificate report it.
struct CertificateInfo {
  std::string common_name;
  std::optional<Role> role;        // the subject's OU when it is a known role; none for the CA
  std::vector<std::string> names;  // subjectAltNames, as "127.0.0.1" or "fleet.example"
  std::string serial_hex;
  std::int64_t not_before_unix_s = 0;
  std::int64_t not_after_unix_s = 0;
  bool is_ca = false;
  std::filesystem::path cert_file;
  std::filesystem::path key_file;  // empty when no key file lies beside it
};

// DIR/pki/ca.pem etc. for the data directory DIR.
std::filesystem::path PkiDir(const std::filesystem::path& data_dir);
std::filesystem::path CaCertFile(const std::filesystem::path& data_dir);
std::filesystem::path CaKeyFile(const std::filesystem::path& data_dir);

// Makes the fleet's CA: a fresh key and a self-signed CA certificate in DIR/pki (created when
// missing). Returns what it wrote. Throws AlreadyExistsError when DIR/pki/ca.pem exists,
// PkiError for bad options, std::runtime_error naming the path when a file cannot be written.
CertificateInfo InitCa(const std::filesystem::path& data_dir, const CaOptions& options = {});

// Issues a certificate signed by the CA of DIR/pki to a fresh key, as NAME.pem and NAME.key.
// Returns what it wrote. Throws NoCaError without a CA, AlreadyExistsError when NAME.pem exists,
// PkiError for bad options or when the CA's key and certificate are unreadable or do not belong
// together, std::runtime_error naming the path when a file cannot be written.
CertificateInfo Issue(const std::filesystem::path& data_dir, const IssueOptions& options);

// One certificate of List, and whether the CA vouches for it now.
struct ListedCertificate {
  CertificateInfo info;
  std::string status;  // "ok", or why the CA's verification refuses it ("certificate has expired")
};
// Every certificate in DIR/pki, the CA first, then by name. Throws NoCaError without a CA, and
// PkiError naming the file for a *.pem that is not a certificate.
std::vector<ListedCertificate> List(const std::filesystem::path& data_dir);

// Reads one PEM certificate file (the first certificate in it). Throws PkiError naming the file
// when it cannot be read or holds no certificate.
CertificateInfo ReadCertificate(const std::filesystem::path& cert_file);

// The role `cert` names (its subject's OU), nullopt when it names none or an unknown one. For a
// service checking the peer of a verified connection (SSL_get0_peer_certificate).
std::optional<Role> RoleOf(const X509* cert);

}  // namespace erz::pki
