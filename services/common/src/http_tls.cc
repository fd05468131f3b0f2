// The TLS contexts of http_tls.h. OpenSSL does the work; this file only chooses its settings and
// turns its failures into messages that name the file or the reason.
#include "http_tls.h"

#include <fcntl.h>
#include <openssl/err.h>
#include <openssl/evp.h>
#include <openssl/pem.h>
#include <openssl/x509v3.h>
#include <unistd.h>

#include <boost/asio/ip/address.hpp>
#include <cerrno>
#include <cstring>
#include <memory>
#include <stdexcept>

namespace erz::http::internal {

namespace ssl = boost::asio::ssl;

namespace {

// TLS 1.2 suites with ECDHE key exchange and an AEAD cipher, for ECDSA and RSA certificates.
// OpenSSL chooses TLS 1.3's suites separately; its defaults are all of that kind.
constexpr const char* kTls12Ciphers = "ECDHE+AESGCM:ECDHE+CHACHA20:!aNULL:!eNULL";

// Throws std::invalid_argument("<who>: cannot read <what> '<path>': <reason>") unless `path`
// can be opened for reading, so that a missing file is not reported as a PEM error.
void RequireReadable(const std::filesystem::path& path, const std::string& what,
                     const std::string& who) {
  const int fd = ::open(path.c_str(), O_RDONLY | O_CLOEXEC);
  if (fd < 0) {
    throw std::invalid_argument(who + ": cannot read " + what + " '" + path.string() +
                                "': " + std::strerror(errno));
  }
  ::close(fd);
}

// The reason of OpenSSL's latest error (and clears the queue), or "unknown reason".
std::string OpenSslReason() {
  const unsigned long code = ERR_peek_last_error();
  const char* reason = code != 0 ? ERR_reason_error_string(code) : nullptr;
  ERR_clear_error();
  return reason != nullptr ? reason : "unknown reason";
}

// The settings both sides share: no protocol older than TLS 1.2, no compression.
void SetProtocolFloor(ssl::context& ctx) {
  ctx.set_options(ssl::context::default_workarounds | ssl::context::no_sslv2 |
                  ssl::context::no_sslv3 | ssl::context::no_tlsv1 | ssl::context::no_tlsv1_1 |
                  ssl::context::no_compression);
  SSL_CTX_set_min_proto_version(ctx.native_handle(), TLS1_2_VERSION);
}

}  // namespace

ssl::context MakeServerTlsContext(const ServerOptions::Tls& tls) {
  const std::string who = "HTTP server TLS";
  RequireReadable(tls.cert_file, "certificate file", who);
  RequireReadable(tls.key_file, "private key file", who);
  ssl::context ctx(ssl::context::tls_server);
  SetProtocolFloor(ctx);
  ctx.set_options(ssl::context::single_dh_use);
  SSL_CTX_set_options(ctx.native_handle(),
                      SSL_OP_NO_RENEGOTIATION | SSL_OP_CIPHER_SERVER_PREFERENCE);
  if (SSL_CTX_set_cipher_list(ctx.native_handle(), kTls12Ciphers) != 1) {
    throw std::runtime_error(who + ": OpenSSL accepts none of the ciphers " + kTls12Ciphers);
  }
  boost::beast::error_code ec;
  ctx.use_certificate_chain_file(tls.cert_file.string(), ec);
  if (ec) {
    throw std::invalid_argument(who + ": certificate file '" + tls.cert_file.string() +
                                "' holds no usable PEM certificate chain: " + ec.message());
  }
  // The key is read here rather than by use_private_key_file, so that a file without a key
  // and a key of another certificate read differently.
  std::unique_ptr<BIO, decltype(&BIO_free)> key_in(BIO_new_file(tls.key_file.c_str(), "r"),
                                                   &BIO_free);
  std::unique_ptr<EVP_PKEY, decltype(&EVP_PKEY_free)> key(
      key_in ? PEM_read_bio_PrivateKey(key_in.get(), nullptr, nullptr, nullptr) : nullptr,
      &EVP_PKEY_free);
  if (!key) {
    const std::string why = OpenSslReason();
    throw std::invalid_argument(who + ": private key file '" + tls.key_file.string() +
                                "' holds no usable PEM private key: " + why);
  }
  // A key of another type than the certificate's lands in another slot without complaint, so
  // the pair is checked on its own after.
  if (SSL_CTX_use_PrivateKey(ctx.native_handle(), key.get()) != 1 ||
      SSL_CTX_check_private_key(ctx.native_handle()) != 1) {
    ERR_clear_error();
    throw std::invalid_argument(who + ": private key file '" + tls.key_file.string() +
                                "' does not match certificate file '" + tls.cert_file.string() +
                                "'");
  }
  return ctx;
}

ssl::context MakeClientTlsContext(const std::filesystem::path& ca_file, const std::string& who) {
  ssl::context ctx(ssl::context::tls_client);
  SetProtocolFloor(ctx);
  ctx.set_verify_mode(ssl::verify_peer);
  boost::beast::error_code ec;
  if (ca_file.empty()) {
    ctx.set_default_verify_paths(ec);
    if (ec)
      throw std::runtime_error(who + ": cannot load the system's trust store: " + ec.message());
    return ctx;
  }
  RequireReadable(ca_file, "CA file", who);
  ctx.load_verify_file(ca_file.string(), ec);
  if (ec) {
    throw std::invalid_argument(who + ": CA file '" + ca_file.string() +
                                "' holds no usable PEM certificate: " + ec.message());
  }
  return ctx;
}

std::string ExpectServerName(SSL* ssl, const std::string& host) {
  boost::beast::error_code ec;
  boost::asio::ip::make_address(host, ec);
  const bool is_ip = !ec;
  X509_VERIFY_PARAM* param = SSL_get0_param(ssl);
  X509_VERIFY_PARAM_set_hostflags(param, X509_CHECK_FLAG_NO_PARTIAL_WILDCARDS);
  if (is_ip) {
    if (X509_VERIFY_PARAM_set1_ip_asc(param, host.c_str()) != 1) {
      return "cannot check the certificate for IP address " + host;
    }
    return "";
  }
  if (X509_VERIFY_PARAM_set1_host(param, host.c_str(), host.size()) != 1) {
    return "cannot check the certificate for host name " + host;
  }
  if (SSL_set_tlsext_host_name(ssl, host.c_str()) != 1) {
    ERR_clear_error();
    return "cannot send host name " + host + " as SNI";
  }
  return "";
}

std::string DescribeTlsError(const boost::beast::error_code& ec, const SSL* ssl) {
  std::string why = ec.message();
  if (ssl != nullptr) {
    const long result = SSL_get_verify_result(ssl);
    if (result != X509_V_OK) why += std::string(" (") + X509_verify_cert_error_string(result) + ")";
  }
  return why;
}

}  // namespace erz::http::internal
