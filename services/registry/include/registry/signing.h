// Ed25519 signatures (OpenSSL EVP) and base64, for the registry's signed manifests.
#pragma once

#include <filesystem>
#include <string>
#include <string_view>

namespace erz::registry {

struct Ed25519KeyPair {
  std::string private_pem;  // PKCS#8 PEM
  std::string public_pem;   // SubjectPublicKeyInfo PEM
};

Ed25519KeyPair GenerateEd25519KeyPair();
// Loads DIR/registry-ed25519.pem and .pub.pem, creating them (private key mode 0600) when
// missing. Throws std::runtime_error naming the file when a key is unreadable.
Ed25519KeyPair LoadOrCreateKeyPair(const std::filesystem::path& dir);

// Base64 (RFC 4648, padded) of the 64-byte signature of `message`. Throws std::runtime_error
// for an unusable key.
std::string SignEd25519(const std::string& private_pem, std::string_view message);
// True only for a valid signature by that key over exactly `message`; false for a malformed
// signature. Throws std::invalid_argument for an unusable public key (naming it).
bool VerifyEd25519(const std::string& public_pem, std::string_view message,
                   std::string_view signature_base64);

}  // namespace erz::registry
