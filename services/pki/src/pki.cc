// The fleet CA of pki/pki.h on OpenSSL 3's X.509 API: key generation, certificate building and
// signing, and the checks of List. This file chooses the contents; OpenSSL does the cryptography.
#include "pki/pki.h"

#include <arpa/inet.h>
#include <openssl/bn.h>
#include <openssl/err.h>
#include <openssl/evp.h>
#include <openssl/pem.h>
#include <openssl/pkcs7.h>
#include <openssl/rand.h>
#include <openssl/x509.h>
#include <openssl/x509v3.h>
#include <sys/stat.h>

#include <algorithm>
#include <cctype>
#include <cstdlib>
#include <ctime>
#include <memory>
#include <system_error>
#include <utility>

#include "common/files.h"
#include "pki/dds_security.h"

namespace erz::pki {

namespace fs = std::filesystem;

namespace {

constexpr const char* kOrganization = "ERZ fleet";
constexpr int kMaxDays = 36500;
constexpr long kBackdateS = 60;  // notBefore lies this far before the issue (clock skew)

template <typename T, void (*Free)(T*)>
struct Deleter {
  void operator()(T* p) const { Free(p); }
};
using KeyPtr = std::unique_ptr<EVP_PKEY, Deleter<EVP_PKEY, EVP_PKEY_free>>;
using CertPtr = std::unique_ptr<X509, Deleter<X509, X509_free>>;
using BioPtr = std::unique_ptr<BIO, Deleter<BIO, BIO_free_all>>;
using BnPtr = std::unique_ptr<BIGNUM, Deleter<BIGNUM, BN_free>>;

// The reason of OpenSSL's latest error (and clears the queue), or "unknown reason".
std::string OpenSslReason() {
  const unsigned long code = ERR_peek_last_error();
  const char* reason = code != 0 ? ERR_reason_error_string(code) : nullptr;
  ERR_clear_error();
  return reason != nullptr ? reason : "unknown reason";
}

// Throws std::runtime_error "pki: <what> failed: <OpenSSL's reason>" unless `ok`: these steps
// fail only when OpenSSL itself cannot work (out of memory, no randomness).
void Check(bool ok, const std::string& what) {
  if (!ok) throw std::runtime_error("pki: " + what + " failed: " + OpenSslReason());
}

void CheckDays(int days) {
  if (days < 1 || days > kMaxDays) {
    throw PkiError("validity of " + std::to_string(days) + " days: must be 1.." +
                   std::to_string(kMaxDays));
  }
}

void CheckName(const std::string& name) {
  const auto ok_char = [](char c) {
    return (c >= 'a' && c <= 'z') || (c >= '0' && c <= '9') || c == '.' || c == '_' || c == '-';
  };
  const bool ok = !name.empty() && name.size() <= 64 &&
                  std::isalnum(static_cast<unsigned char>(name.front())) &&
                  std::all_of(name.begin(), name.end(), ok_char);
  if (!ok) {
    throw PkiError("certificate name '" + name +
                   "': use 1 to 64 of a-z 0-9 . _ -, starting with a letter or a digit");
  }
  if (name == "ca") throw PkiError("certificate name 'ca' is the CA's own");
}

bool IsIpAddress(const std::string& s) {
  unsigned char buf[16];
  return inet_pton(AF_INET, s.c_str(), buf) == 1 || inet_pton(AF_INET6, s.c_str(), buf) == 1;
}

// A DNS name as RFC 1123 allows it: dot-separated labels of 1..63 letters, digits and hyphens,
// not starting or ending with a hyphen, at most 253 characters. No wildcards.
bool IsDnsName(const std::string& s) {
  if (s.empty() || s.size() > 253) return false;
  std::size_t start = 0;
  while (start <= s.size()) {
    const std::size_t dot = std::min(s.find('.', start), s.size());
    const std::string_view label(s.data() + start, dot - start);
    if (label.empty() || label.size() > 63 || label.front() == '-' || label.back() == '-')
      return false;
    for (char c : label) {
      if (!std::isalnum(static_cast<unsigned char>(c)) && c != '-') return false;
    }
    start = dot + 1;
  }
  return true;
}

KeyPtr NewKey() {
  KeyPtr key(EVP_PKEY_Q_keygen(nullptr, nullptr, "EC", "P-256"));
  Check(key != nullptr, "P-256 key generation");
  return key;
}

// A positive 16-octet serial with 126 random bits (RFC 5280 4.1.2.2: at most 20 octets,
// positive; CA/Browser Forum practice: at least 64 random bits).
void SetRandomSerial(X509* cert) {
  unsigned char bytes[16];
  Check(RAND_bytes(bytes, sizeof bytes) == 1, "random serial");
  bytes[0] &= 0x7f;
  bytes[0] |= 0x40;  // never shorter than 16 octets, never negative
  BnPtr bn(BN_bin2bn(bytes, sizeof bytes, nullptr));
  Check(bn != nullptr, "serial number");
  Check(BN_to_ASN1_INTEGER(bn.get(), X509_get_serialNumber(cert)) != nullptr, "serial number");
}

void AddNameEntry(X509_NAME* name, const char* field, const std::string& value) {
  Check(X509_NAME_add_entry_by_txt(name, field, MBSTRING_UTF8,
                                   reinterpret_cast<const unsigned char*>(value.c_str()), -1, -1,
                                   0) == 1,
        std::string("subject ") + field);
}

// Adds `value` (OpenSSL's extension syntax) as extension `nid`, with `issuer` as the signer for
// the authority key identifier.
void AddExtension(X509* cert, X509* issuer, int nid, const std::string& value) {
  X509V3_CTX ctx;
  X509V3_set_ctx_nodb(&ctx);
  X509V3_set_ctx(&ctx, issuer, cert, nullptr, nullptr, 0);
  X509_EXTENSION* ext = X509V3_EXT_conf_nid(nullptr, &ctx, nid, value.c_str());
  Check(ext != nullptr, "extension " + value);
  const int added = X509_add_ext(cert, ext, -1);
  X509_EXTENSION_free(ext);
  Check(added == 1, "adding extension " + value);
}

// A certificate for `key` with the fields every one of ours has: version 3, a random serial,
// the validity, the subject.
CertPtr NewCertificate(EVP_PKEY* key, int days, const std::optional<Role>& role,
                       const std::string& common_name, std::int64_t not_before_unix_s = 0) {
  CertPtr cert(X509_new());
  Check(cert != nullptr, "X509_new");
  Check(X509_set_version(cert.get(), X509_VERSION_3) == 1, "X509_set_version");
  SetRandomSerial(cert.get());
  if (not_before_unix_s == 0) {
    Check(X509_gmtime_adj(X509_getm_notBefore(cert.get()), -kBackdateS) != nullptr, "notBefore");
    Check(X509_time_adj_ex(X509_getm_notAfter(cert.get()), days, 0, nullptr) != nullptr,
          "notAfter");
  } else {
    const auto from = static_cast<std::time_t>(not_before_unix_s);
    Check(ASN1_TIME_set(X509_getm_notBefore(cert.get()), from) != nullptr, "notBefore");
    Check(ASN1_TIME_adj(X509_getm_notAfter(cert.get()), from, days, 0) != nullptr, "notAfter");
  }
  Check(X509_set_pubkey(cert.get(), key) == 1, "X509_set_pubkey");
  X509_NAME* subject = X509_get_subject_name(cert.get());
  AddNameEntry(subject, "O", kOrganization);
  if (role) AddNameEntry(subject, "OU", std::string(RoleName(*role)));
  AddNameEntry(subject, "CN", common_name);
  return cert;
}

std::string PemOf(X509* cert) {
  BioPtr out(BIO_new(BIO_s_mem()));
  Check(out != nullptr && PEM_write_bio_X509(out.get(), cert) == 1, "writing the certificate");
  char* data = nullptr;
  const long n = BIO_get_mem_data(out.get(), &data);
  return std::string(data, static_cast<std::size_t>(n));
}

std::string PemOf(EVP_PKEY* key) {
  BioPtr out(BIO_new(BIO_s_mem()));
  Check(out != nullptr &&
            PEM_write_bio_PrivateKey(out.get(), key, nullptr, nullptr, 0, nullptr, nullptr) == 1,
        "writing the private key");
  char* data = nullptr;
  const long n = BIO_get_mem_data(out.get(), &data);
  return std::string(data, static_cast<std::size_t>(n));
}

CertPtr LoadCertificate(const fs::path& path) {
  const std::string pem = ReadFile(path);  // throws "cannot read PATH: REASON"
  BioPtr in(BIO_new_mem_buf(pem.data(), static_cast<int>(pem.size())));
  Check(in != nullptr, "BIO_new_mem_buf");
  CertPtr cert(PEM_read_bio_X509(in.get(), nullptr, nullptr, nullptr));
  if (!cert) {
    throw PkiError("'" + path.string() + "' holds no PEM certificate: " + OpenSslReason());
  }
  return cert;
}

KeyPtr LoadKey(const fs::path& path) {
  const std::string pem = ReadFile(path);
  BioPtr in(BIO_new_mem_buf(pem.data(), static_cast<int>(pem.size())));
  Check(in != nullptr, "BIO_new_mem_buf");
  KeyPtr key(PEM_read_bio_PrivateKey(in.get(), nullptr, nullptr, nullptr));
  if (!key) throw PkiError("'" + path.string() + "' holds no PEM private key: " + OpenSslReason());
  return key;
}

std::int64_t UnixTime(const ASN1_TIME* t) {
  std::tm tm{};
  Check(ASN1_TIME_to_tm(t, &tm) == 1, "reading a certificate's time");
  return static_cast<std::int64_t>(timegm(&tm));
}

std::string SerialHex(const X509* cert) {
  BnPtr bn(ASN1_INTEGER_to_BN(X509_get0_serialNumber(cert), nullptr));
  Check(bn != nullptr, "reading the serial number");
  char* hex = BN_bn2hex(bn.get());
  Check(hex != nullptr, "BN_bn2hex");
  std::string out(hex);
  OPENSSL_free(hex);
  return out;
}

// The UTF-8 text of the subject's entry `nid`, "" when absent.
std::string SubjectEntry(const X509* cert, int nid) {
  const X509_NAME* subject = X509_get_subject_name(cert);
  const int index = X509_NAME_get_index_by_NID(subject, nid, -1);
  if (index < 0) return "";
  const ASN1_STRING* data = X509_NAME_ENTRY_get_data(X509_NAME_get_entry(subject, index));
  unsigned char* utf8 = nullptr;
  const int n = ASN1_STRING_to_UTF8(&utf8, data);
  if (n < 0) return "";
  std::string out(reinterpret_cast<const char*>(utf8), static_cast<std::size_t>(n));
  OPENSSL_free(utf8);
  return out;
}

std::vector<std::string> AltNames(const X509* cert) {
  std::vector<std::string> out;
  auto* names =
      static_cast<GENERAL_NAMES*>(X509_get_ext_d2i(cert, NID_subject_alt_name, nullptr, nullptr));
  if (names == nullptr) return out;
  for (int i = 0; i < sk_GENERAL_NAME_num(names); ++i) {
    const GENERAL_NAME* name = sk_GENERAL_NAME_value(names, i);
    if (name->type == GEN_DNS) {
      const ASN1_IA5STRING* s = name->d.dNSName;
      out.emplace_back(reinterpret_cast<const char*>(ASN1_STRING_get0_data(s)),
                       static_cast<std::size_t>(ASN1_STRING_length(s)));
    } else if (name->type == GEN_IPADD) {
      const ASN1_OCTET_STRING* ip = name->d.iPAddress;
      const int family = ASN1_STRING_length(ip) == 4 ? AF_INET : AF_INET6;
      char text[INET6_ADDRSTRLEN] = {};
      if (inet_ntop(family, ASN1_STRING_get0_data(ip), text, sizeof text) != nullptr) {
        out.emplace_back(text);
      }
    }
  }
  GENERAL_NAMES_free(names);
  return out;
}

CertificateInfo Describe(const X509* cert, const fs::path& cert_file, const fs::path& key_file) {
  CertificateInfo info;
  info.common_name = SubjectEntry(cert, NID_commonName);
  info.role = RoleOf(cert);
  info.names = AltNames(cert);
  info.serial_hex = SerialHex(cert);
  info.not_before_unix_s = UnixTime(X509_get0_notBefore(cert));
  info.not_after_unix_s = UnixTime(X509_get0_notAfter(cert));
  info.is_ca = X509_check_ca(const_cast<X509*>(cert)) == 1;
  info.cert_file = cert_file;
  std::error_code ec;
  if (!key_file.empty() && fs::exists(key_file, ec)) info.key_file = key_file;
  return info;
}

// The CA's certificate and key, checked to belong together. Throws NoCaError when ca.pem is
// missing, PkiError when the files are unusable.
std::pair<CertPtr, KeyPtr> LoadCa(const fs::path& data_dir) {
  const fs::path ca_cert_file = CaCertFile(data_dir);
  std::error_code ec;
  if (!fs::exists(ca_cert_file, ec)) {
    throw NoCaError("no fleet CA: " + ca_cert_file.string() +
                    " is missing (make one with `fleetctl --data DIR pki init`)");
  }
  CertPtr ca = LoadCertificate(ca_cert_file);
  KeyPtr ca_key = LoadKey(CaKeyFile(data_dir));
  if (X509_check_private_key(ca.get(), ca_key.get()) != 1) {
    ERR_clear_error();
    throw PkiError(CaKeyFile(data_dir).string() + " is not the key of " + ca_cert_file.string());
  }
  if (X509_check_ca(ca.get()) != 1) {
    throw PkiError(ca_cert_file.string() + " is not a CA certificate");
  }
  return {std::move(ca), std::move(ca_key)};
}

// Creates DIR/pki with mode 0700 when missing.
fs::path EnsurePkiDir(const fs::path& data_dir) {
  const fs::path dir = PkiDir(data_dir);
  std::error_code ec;
  if (fs::is_directory(dir, ec)) return dir;
  fs::create_directories(dir, ec);
  if (ec) throw std::runtime_error("cannot create " + dir.string() + ": " + ec.message());
  if (::chmod(dir.c_str(), 0700) != 0) {
    throw std::runtime_error("cannot restrict " + dir.string() + " to mode 0700");
  }
  return dir;
}

// Writes the key (0600), then the certificate (0644): see the file comment of pki.h.
void WritePair(EVP_PKEY* key, X509* cert, const fs::path& key_file, const fs::path& cert_file) {
  WriteFileAtomic(key_file, PemOf(key), 0600);
  WriteFileAtomic(cert_file, PemOf(cert), 0644);
}

}  // namespace

std::string_view RoleName(Role role) {
  switch (role) {
    case Role::kRobot:
      return "robot";
    case Role::kService:
      return "service";
  }
  return "unknown";
}

Role ParseRole(std::string_view name) {
  if (name == "robot") return Role::kRobot;
  if (name == "service") return Role::kService;
  throw PkiError("unknown role '" + std::string(name) + "' (robot or service)");
}

fs::path PkiDir(const fs::path& data_dir) { return data_dir / "pki"; }
fs::path CaCertFile(const fs::path& data_dir) { return PkiDir(data_dir) / "ca.pem"; }
fs::path CaKeyFile(const fs::path& data_dir) { return PkiDir(data_dir) / "ca.key"; }

CertificateInfo InitCa(const fs::path& data_dir, const CaOptions& options) {
  CheckDays(options.days);
  if (options.common_name.empty() || options.common_name.size() > 64) {
    throw PkiError("CA name '" + options.common_name + "': must be 1 to 64 characters");
  }
  std::error_code ec;
  if (fs::exists(CaCertFile(data_dir), ec)) {
    throw AlreadyExistsError("a CA exists already: " + CaCertFile(data_dir).string() + " (remove " +
                             PkiDir(data_dir).string() + " to start a new fleet CA)");
  }
  EnsurePkiDir(data_dir);
  KeyPtr key = NewKey();
  CertPtr cert = NewCertificate(key.get(), options.days, std::nullopt, options.common_name);
  Check(X509_set_issuer_name(cert.get(), X509_get_subject_name(cert.get())) == 1, "issuer");
  AddExtension(cert.get(), cert.get(), NID_basic_constraints, "critical,CA:TRUE,pathlen:0");
  // digitalSignature: it also signs the DDS Security documents (S/MIME, pki/dds_security.h).
  AddExtension(cert.get(), cert.get(), NID_key_usage,
               "critical,digitalSignature,keyCertSign,cRLSign");
  AddExtension(cert.get(), cert.get(), NID_subject_key_identifier, "hash");
  AddExtension(cert.get(), cert.get(), NID_authority_key_identifier, "keyid:always");
  Check(X509_sign(cert.get(), key.get(), EVP_sha256()) > 0, "signing the CA certificate");
  WritePair(key.get(), cert.get(), CaKeyFile(data_dir), CaCertFile(data_dir));
  return Describe(cert.get(), CaCertFile(data_dir), CaKeyFile(data_dir));
}

CertificateInfo Issue(const fs::path& data_dir, const IssueOptions& options) {
  CheckName(options.name);
  CheckDays(options.days);
  const std::int64_t now = static_cast<std::int64_t>(std::time(nullptr));
  if (options.not_before_unix_s != 0 &&
      std::abs(options.not_before_unix_s - now) > std::int64_t{kMaxDays} * 86400) {
    throw PkiError("a validity starting at " + std::to_string(options.not_before_unix_s) +
                   " (Unix seconds) is more than " + std::to_string(kMaxDays) +
                   " days from now");
  }
  std::string alt_names;
  for (const std::string& n : options.names) {
    std::string entry;
    if (IsIpAddress(n)) {
      entry = "IP:" + n;
    } else if (IsDnsName(n)) {
      entry = "DNS:" + n;
    } else {
      throw PkiError("'" + n + "' is neither an IP address nor a DNS name");
    }
    alt_names += (alt_names.empty() ? "" : ",") + entry;
  }
  if (options.role == Role::kService && options.names.empty()) {
    throw PkiError(
        "a service certificate needs a host name or address (--dns): clients check "
        "the host they connect to against it");
  }
  const fs::path ca_cert_file = CaCertFile(data_dir);
  std::error_code ec;
  if (!fs::exists(ca_cert_file, ec)) {
    throw NoCaError("no fleet CA: " + ca_cert_file.string() +
                    " is missing (make one with `fleetctl --data DIR pki init`)");
  }
  const fs::path cert_file = PkiDir(data_dir) / (options.name + ".pem");
  const fs::path key_file = PkiDir(data_dir) / (options.name + ".key");
  if (fs::exists(cert_file, ec)) {
    throw AlreadyExistsError("'" + options.name +
                             "' has a certificate already: " + cert_file.string());
  }
  auto [ca, ca_key] = LoadCa(data_dir);

  KeyPtr key = NewKey();
  CertPtr cert =
      NewCertificate(key.get(), options.days, options.role, options.name, options.not_before_unix_s);
  Check(X509_set_issuer_name(cert.get(), X509_get_subject_name(ca.get())) == 1, "issuer");
  AddExtension(cert.get(), ca.get(), NID_basic_constraints, "critical,CA:FALSE");
  AddExtension(cert.get(), ca.get(), NID_key_usage, "critical,digitalSignature");
  AddExtension(cert.get(), ca.get(), NID_ext_key_usage,
               alt_names.empty() ? "clientAuth" : "serverAuth,clientAuth");
  if (!alt_names.empty()) AddExtension(cert.get(), ca.get(), NID_subject_alt_name, alt_names);
  AddExtension(cert.get(), ca.get(), NID_subject_key_identifier, "hash");
  AddExtension(cert.get(), ca.get(), NID_authority_key_identifier, "keyid:always");
  // A leaf that outlives its CA would be refused from that day on: say so rather than issue it.
  if (ASN1_TIME_compare(X509_get0_notAfter(ca.get()), X509_get0_notAfter(cert.get())) < 0) {
    const std::int64_t left_days =
        (UnixTime(X509_get0_notAfter(ca.get())) - static_cast<std::int64_t>(std::time(nullptr))) /
        86400;
    throw PkiError("a validity of " + std::to_string(options.days) +
                   " days reaches beyond the CA's own (" + ca_cert_file.string() + " has " +
                   std::to_string(left_days) + " days left: give --days " +
                   std::to_string(left_days) + " or fewer)");
  }
  Check(X509_sign(cert.get(), ca_key.get(), EVP_sha256()) > 0, "signing the certificate");
  WritePair(key.get(), cert.get(), key_file, cert_file);
  return Describe(cert.get(), cert_file, key_file);
}

std::vector<ListedCertificate> List(const fs::path& data_dir) {
  const fs::path ca_cert_file = CaCertFile(data_dir);
  std::error_code ec;
  if (!fs::exists(ca_cert_file, ec)) {
    throw NoCaError("no fleet CA: " + ca_cert_file.string() + " is missing");
  }
  CertPtr ca = LoadCertificate(ca_cert_file);
  std::unique_ptr<X509_STORE, Deleter<X509_STORE, X509_STORE_free>> store(X509_STORE_new());
  Check(store != nullptr && X509_STORE_add_cert(store.get(), ca.get()) == 1, "X509_STORE");

  std::vector<fs::path> files;
  for (fs::directory_iterator it(PkiDir(data_dir), ec), end; !ec && it != end; it.increment(ec)) {
    const fs::path& p = it->path();
    if (p.extension() == ".pem" && p != ca_cert_file && !IsAtomicWriteTemp(p)) files.push_back(p);
  }
  if (ec)
    throw std::runtime_error("cannot list " + PkiDir(data_dir).string() + ": " + ec.message());
  std::sort(files.begin(), files.end());

  std::vector<ListedCertificate> out;
  const auto verify = [&](X509* cert) -> std::string {
    std::unique_ptr<X509_STORE_CTX, Deleter<X509_STORE_CTX, X509_STORE_CTX_free>> ctx(
        X509_STORE_CTX_new());
    Check(ctx != nullptr && X509_STORE_CTX_init(ctx.get(), store.get(), cert, nullptr) == 1,
          "X509_STORE_CTX");
    if (X509_verify_cert(ctx.get()) == 1) return "ok";
    ERR_clear_error();
    return X509_verify_cert_error_string(X509_STORE_CTX_get_error(ctx.get()));
  };
  out.push_back({Describe(ca.get(), ca_cert_file, CaKeyFile(data_dir)), verify(ca.get())});
  for (const fs::path& file : files) {
    CertPtr cert = LoadCertificate(file);
    fs::path key_file = file;
    key_file.replace_extension(".key");
    out.push_back({Describe(cert.get(), file, key_file), verify(cert.get())});
  }
  return out;
}

CertificateInfo ReadCertificate(const fs::path& cert_file) {
  try {
    CertPtr cert = LoadCertificate(cert_file);
    return Describe(cert.get(), cert_file, {});
  } catch (const PkiError&) {
    throw;
  } catch (const std::runtime_error& e) {
    throw PkiError(e.what());
  }
}

std::optional<Role> RoleOf(const X509* cert) {
  if (cert == nullptr) return std::nullopt;
  const std::string ou = SubjectEntry(cert, NID_organizationalUnitName);
  if (ou == "robot") return Role::kRobot;
  if (ou == "service") return Role::kService;
  return std::nullopt;
}

// ---- DDS Security documents (pki/dds_security.h) ----

namespace {

constexpr const char* kDomainRange =
    "<domains><id_range><min>0</min><max>230</max></id_range></domains>";

// The topics of pki/dds_security.h's robot role, by direction.
constexpr const char* kRobotPublishes[] = {"robot_state", "camera_frame", "episode_chunk",
                                           "mission_status", "game_status"};
constexpr const char* kRobotSubscribes[] = {"teleop_command", "mission_command", "game_command",
                                            "chunk_ack"};
// ... and, in the default partition, model_release.

std::string GovernanceXml() {
  return std::string(R"(<?xml version="1.0" encoding="UTF-8"?>
<dds xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance"
     xsi:noNamespaceSchemaLocation="http://www.omg.org/spec/DDS-SECURITY/20170901/omg_shared_ca_governance.xsd">
  <domain_access_rules>
    <domain_rule>
      )") +
         kDomainRange + R"(
      <allow_unauthenticated_participants>false</allow_unauthenticated_participants>
      <enable_join_access_control>true</enable_join_access_control>
      <discovery_protection_kind>ENCRYPT</discovery_protection_kind>
      <liveliness_protection_kind>ENCRYPT</liveliness_protection_kind>
      <rtps_protection_kind>NONE</rtps_protection_kind>
      <topic_access_rules>
        <topic_rule>
          <topic_expression>*</topic_expression>
          <enable_discovery_protection>true</enable_discovery_protection>
          <enable_liveliness_protection>true</enable_liveliness_protection>
          <enable_read_access_control>true</enable_read_access_control>
          <enable_write_access_control>true</enable_write_access_control>
          <metadata_protection_kind>ENCRYPT</metadata_protection_kind>
          <data_protection_kind>ENCRYPT</data_protection_kind>
        </topic_rule>
      </topic_access_rules>
    </domain_rule>
  </domain_access_rules>
</dds>
)";
}

std::string Rfc2253Subject(const X509* cert) {
  BioPtr out(BIO_new(BIO_s_mem()));
  Check(out != nullptr &&
            X509_NAME_print_ex(out.get(), X509_get_subject_name(cert), 0, XN_FLAG_RFC2253) >= 0,
        "printing the subject");
  char* data = nullptr;
  const long n = BIO_get_mem_data(out.get(), &data);
  return std::string(data, static_cast<std::size_t>(n));
}

// `text` with XML's five special characters escaped (a subject may hold any of them).
std::string XmlEscape(const std::string& text) {
  std::string out;
  for (const char c : text) {
    switch (c) {
      case '&':
        out += "&amp;";
        break;
      case '<':
        out += "&lt;";
        break;
      case '>':
        out += "&gt;";
        break;
      case '"':
        out += "&quot;";
        break;
      case '\'':
        out += "&apos;";
        break;
      default:
        out += c;
    }
  }
  return out;
}

// "2026-12-25T01:02:03" (UTC), as the permissions document's validity takes it.
std::string XmlTime(std::int64_t unix_s) {
  const std::time_t t = static_cast<std::time_t>(unix_s);
  std::tm tm{};
  gmtime_r(&t, &tm);
  char buf[32];
  std::strftime(buf, sizeof buf, "%Y-%m-%dT%H:%M:%S", &tm);
  return buf;
}

std::string TopicList(const char* const* names, std::size_t n) {
  std::string out = "<topics>";
  for (std::size_t i = 0; i < n; ++i)
    out += std::string("<topic>erz/fleet/") + names[i] + "</topic>";
  return out + "</topics>";
}

// <partitions> naming one partition; DDS Security reads a rule without one as the default
// partition's only.
std::string Partitions(const std::string& partition) {
  return "<partitions><partition>" + partition + "</partition></partitions>";
}

std::string PermissionsXml(const std::string& name, const std::string& subject, Role role,
                           std::int64_t not_before, std::int64_t not_after) {
  // The rules of an allow_rule, between its domains and its end.
  std::string rules;
  if (role == Role::kRobot) {
    // Only in its own partition "robot/NAME" (common/dds.h's RobotPartition): a robot writes
    // only its own samples and reads only its own commands.
    const std::string own = Partitions("robot/" + XmlEscape(name));
    rules = "<publish>" + TopicList(kRobotPublishes, std::size(kRobotPublishes)) + own +
            "</publish>\n        <subscribe>" +
            TopicList(kRobotSubscribes, std::size(kRobotSubscribes)) + own +
            "</subscribe>\n        <subscribe><topics><topic>erz/fleet/model_release</topic>"
            "</topics></subscribe>";
  } else {
    const std::string all = "<topics><topic>*</topic></topics>";
    rules = "<publish>" + all + Partitions("*") + "</publish>\n        <publish>" + all +
            "</publish>\n        <subscribe>" + all + Partitions("*") +
            "</subscribe>\n        <subscribe>" + all + "</subscribe>";
  }
  return std::string(R"(<?xml version="1.0" encoding="UTF-8"?>
<dds xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance"
     xsi:noNamespaceSchemaLocation="http://www.omg.org/spec/DDS-SECURITY/20170901/omg_shared_ca_permissions.xsd">
  <permissions>
    <grant name=")") +
         name + R"(">
      <subject_name>)" +
         subject + R"(</subject_name>
      <validity><not_before>)" +
         XmlTime(not_before) + "</not_before><not_after>" + XmlTime(not_after) +
         R"(</not_after></validity>
      <allow_rule>
        )" +
         kDomainRange + R"(
        )" +
         rules + R"(
      </allow_rule>
      <default>DENY</default>
    </grant>
  </permissions>
</dds>
)";
}

// S/MIME over `text` signed by the CA: PKCS#7, detached, text/plain (openssl smime -sign -text).
std::string SignSmime(const std::string& text, X509* ca, EVP_PKEY* ca_key) {
  constexpr int kFlags = PKCS7_DETACHED | PKCS7_TEXT | PKCS7_STREAM;
  BioPtr in(BIO_new_mem_buf(text.data(), static_cast<int>(text.size())));
  Check(in != nullptr, "BIO_new_mem_buf");
  std::unique_ptr<PKCS7, Deleter<PKCS7, PKCS7_free>> p7(
      PKCS7_sign(ca, ca_key, nullptr, in.get(), kFlags));
  Check(p7 != nullptr, "PKCS7_sign");
  BioPtr out(BIO_new(BIO_s_mem()));
  Check(out != nullptr && SMIME_write_PKCS7(out.get(), p7.get(), in.get(), kFlags) == 1,
        "SMIME_write_PKCS7");
  char* data = nullptr;
  const long n = BIO_get_mem_data(out.get(), &data);
  return std::string(data, static_cast<std::size_t>(n));
}

fs::path DdsDir(const fs::path& data_dir) {
  const fs::path dir = EnsurePkiDir(data_dir) / "dds";
  std::error_code ec;
  fs::create_directories(dir, ec);
  if (ec) throw std::runtime_error("cannot create " + dir.string() + ": " + ec.message());
  return dir;
}

}  // namespace

fs::path WriteDdsGovernance(const fs::path& data_dir) {
  auto [ca, ca_key] = LoadCa(data_dir);
  const std::string xml = GovernanceXml();
  const fs::path dir = DdsDir(data_dir);
  WriteFileAtomic(dir / "governance.xml", xml, 0644);
  WriteFileAtomic(dir / "governance.p7s", SignSmime(xml, ca.get(), ca_key.get()), 0644);
  return dir / "governance.p7s";
}

fs::path WriteDdsPermissions(const fs::path& data_dir, const std::string& name) {
  CheckName(name);
  auto [ca, ca_key] = LoadCa(data_dir);
  const fs::path cert_file = PkiDir(data_dir) / (name + ".pem");
  std::error_code ec;
  if (!fs::exists(cert_file, ec)) {
    throw PkiError("'" + name + "' has no certificate (" + cert_file.string() +
                   "): issue one first with `fleetctl pki issue`");
  }
  CertPtr cert = LoadCertificate(cert_file);
  const std::optional<Role> role = RoleOf(cert.get());
  if (!role) throw PkiError(cert_file.string() + " names no role (OU robot or service)");
  const std::string xml = PermissionsXml(name, XmlEscape(Rfc2253Subject(cert.get())), *role,
                                         UnixTime(X509_get0_notBefore(cert.get())),
                                         UnixTime(X509_get0_notAfter(cert.get())));
  const fs::path dir = DdsDir(data_dir);
  WriteFileAtomic(dir / (name + ".permissions.xml"), xml, 0644);
  WriteFileAtomic(dir / (name + ".permissions.p7s"), SignSmime(xml, ca.get(), ca_key.get()), 0644);
  return dir / (name + ".permissions.p7s");
}

}  // namespace erz::pki
