// Internal to the HTTP server and clients: the OpenSSL contexts behind http.h's TLS support
// (Boost.Asio's ssl::context, OpenSSL 3), the client's checks of the server's name, and the
// words for a TLS failure.
#pragma once

#include <openssl/ssl.h>

#include <boost/asio/ssl/context.hpp>
#include <boost/beast/core/error.hpp>
#include <filesystem>
#include <string>

#include "common/http.h"

namespace erz::http::internal {

// A server context holding `tls`'s certificate chain and private key. TLS 1.2 and 1.3 only, no
// compression, no renegotiation, forward-secret AEAD ciphers for TLS 1.2 (TLS 1.3's are all of
// that kind). Throws std::invalid_argument naming the file when a file cannot be read or holds
// no usable PEM certificate or key, or when the key does not belong to the certificate.
boost::asio::ssl::context MakeServerTlsContext(const ServerOptions::Tls& tls);

// A client context that verifies every server: its certificate must chain to one in `ca_file`
// (PEM, one or more certificates) or, when `ca_file` is empty, to the system's default trust
// store. TLS 1.2 at least. Throws std::invalid_argument("<who>: ...") naming `ca_file` when it
// cannot be loaded.
boost::asio::ssl::context MakeClientTlsContext(const std::filesystem::path& ca_file,
                                               const std::string& who);

// Makes the client connection `ssl` (before its handshake) send `host` as SNI, unless it is an
// IP address (RFC 6066 3 allows names only), and accept only a certificate that names `host`:
// a DNS name (subjectAltName, no partial wildcards) or an IP address. Returns "" on success,
// otherwise what went wrong.
std::string ExpectServerName(SSL* ssl, const std::string& host);

// Why a TLS operation on `ssl` failed with `ec`: the error's message (for OpenSSL errors its
// reason string) and, when the server's certificate was refused, the verification result, e.g.
// "certificate verify failed (SSL routines) (self-signed certificate)". `ssl` may be null.
std::string DescribeTlsError(const boost::beast::error_code& ec, const SSL* ssl);

}  // namespace erz::http::internal
