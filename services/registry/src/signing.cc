// Ed25519 over OpenSSL 3's EVP interface (no digest: Ed25519 hashes the message itself) and PEM
// key files.
#include "registry/signing.h"

#include <openssl/bio.h>
#include <openssl/err.h>
#include <openssl/evp.h>
#include <openssl/pem.h>
#include <sys/stat.h>

#include <array>
#include <memory>
#include <stdexcept>

#include "common/base64.h"
#include "common/files.h"

namespace erz::registry {
namespace {

namespace fs = std::filesystem;

struct PkeyFree {
  void operator()(EVP_PKEY* p) const { EVP_PKEY_free(p); }
};
struct PkeyCtxFree {
  void operator()(EVP_PKEY_CTX* p) const { EVP_PKEY_CTX_free(p); }
};
struct MdCtxFree {
  void operator()(EVP_MD_CTX* p) const { EVP_MD_CTX_free(p); }
};
struct BioFree {
  void operator()(BIO* p) const { BIO_free(p); }
};
using Pkey = std::unique_ptr<EVP_PKEY, PkeyFree>;
using PkeyCtx = std::unique_ptr<EVP_PKEY_CTX, PkeyCtxFree>;
using MdCtx = std::unique_ptr<EVP_MD_CTX, MdCtxFree>;
using Bio = std::unique_ptr<BIO, BioFree>;

constexpr std::size_t kSignatureBytes = 64;

// The newest OpenSSL error as text (and the queue cleared), for messages.
std::string OpenSslError() {
  const unsigned long code = ERR_get_error();
  ERR_clear_error();
  if (code == 0) return "unknown OpenSSL error";
  char buf[256];
  ERR_error_string_n(code, buf, sizeof buf);
  return buf;
}

std::string BioText(BIO* bio) {
  char* data = nullptr;
  const long n = BIO_get_mem_data(bio, &data);
  return std::string(data, static_cast<std::size_t>(n));
}

Bio MemBio(std::string_view text) {
  Bio bio(BIO_new_mem_buf(text.data(), static_cast<int>(text.size())));
  if (!bio) throw std::bad_alloc();
  return bio;
}

// nullptr when `pem` holds no Ed25519 private key.
Pkey ReadPrivate(const std::string& pem) {
  Bio bio = MemBio(pem);
  Pkey key(PEM_read_bio_PrivateKey(bio.get(), nullptr, nullptr, nullptr));
  ERR_clear_error();
  if (key && EVP_PKEY_get_id(key.get()) != EVP_PKEY_ED25519) key.reset();
  return key;
}

Pkey ReadPublic(const std::string& pem) {
  Bio bio = MemBio(pem);
  Pkey key(PEM_read_bio_PUBKEY(bio.get(), nullptr, nullptr, nullptr));
  ERR_clear_error();
  if (key && EVP_PKEY_get_id(key.get()) != EVP_PKEY_ED25519) key.reset();
  return key;
}

std::string PublicPem(EVP_PKEY* key) {
  Bio bio(BIO_new(BIO_s_mem()));
  if (!bio || PEM_write_bio_PUBKEY(bio.get(), key) != 1) {
    throw std::runtime_error("Ed25519: cannot write the public key: " + OpenSslError());
  }
  return BioText(bio.get());
}

std::string PrivatePem(EVP_PKEY* key) {
  Bio bio(BIO_new(BIO_s_mem()));
  // PEM_write_bio_PrivateKey writes PKCS#8 ("BEGIN PRIVATE KEY").
  if (!bio ||
      PEM_write_bio_PrivateKey(bio.get(), key, nullptr, nullptr, 0, nullptr, nullptr) != 1) {
    throw std::runtime_error("Ed25519: cannot write the private key: " + OpenSslError());
  }
  return BioText(bio.get());
}

}  // namespace

Ed25519KeyPair GenerateEd25519KeyPair() {
  PkeyCtx ctx(EVP_PKEY_CTX_new_id(EVP_PKEY_ED25519, nullptr));
  EVP_PKEY* raw = nullptr;
  if (!ctx || EVP_PKEY_keygen_init(ctx.get()) != 1 || EVP_PKEY_keygen(ctx.get(), &raw) != 1) {
    throw std::runtime_error("Ed25519: key generation failed: " + OpenSslError());
  }
  Pkey key(raw);
  return {PrivatePem(key.get()), PublicPem(key.get())};
}

Ed25519KeyPair LoadOrCreateKeyPair(const fs::path& dir) {
  const fs::path private_path = dir / "registry-ed25519.pem";
  const fs::path public_path = dir / "registry-ed25519.pub.pem";
  std::error_code ec;
  fs::create_directories(dir, ec);
  if (ec)
    throw std::runtime_error("cannot create key directory " + dir.string() + ": " + ec.message());
  ::chmod(dir.c_str(), 0700);

  Ed25519KeyPair pair;
  if (fs::exists(private_path, ec)) {
    pair.private_pem = ReadFile(private_path);
    Pkey key = ReadPrivate(pair.private_pem);
    if (!key) throw std::runtime_error(private_path.string() + " holds no Ed25519 private key");
    pair.public_pem = PublicPem(key.get());
  } else {
    pair = GenerateEd25519KeyPair();
    WriteFileAtomic(private_path, pair.private_pem, 0600);
  }
  // The public file is derived from the private key; one that disagrees is refused rather than
  // silently replaced (someone may have handed it to the robots already).
  if (fs::exists(public_path, ec)) {
    const std::string on_disk = ReadFile(public_path);
    Pkey pub = ReadPublic(on_disk);
    if (!pub) throw std::runtime_error(public_path.string() + " holds no Ed25519 public key");
    if (EVP_PKEY_eq(pub.get(), ReadPrivate(pair.private_pem).get()) != 1) {
      ERR_clear_error();
      throw std::runtime_error(public_path.string() + " does not belong to " +
                               private_path.string());
    }
  } else {
    WriteFileAtomic(public_path, pair.public_pem, 0644);
  }
  return pair;
}

std::string SignEd25519(const std::string& private_pem, std::string_view message) {
  Pkey key = ReadPrivate(private_pem);
  if (!key) throw std::runtime_error("SignEd25519: not an Ed25519 private key (PEM)");
  MdCtx ctx(EVP_MD_CTX_new());
  std::array<unsigned char, kSignatureBytes> sig{};
  std::size_t sig_len = sig.size();
  if (!ctx || EVP_DigestSignInit(ctx.get(), nullptr, nullptr, nullptr, key.get()) != 1 ||
      EVP_DigestSign(ctx.get(), sig.data(), &sig_len,
                     reinterpret_cast<const unsigned char*>(message.data()), message.size()) != 1 ||
      sig_len != kSignatureBytes) {
    throw std::runtime_error("SignEd25519: signing failed: " + OpenSslError());
  }
  return Base64Encode(std::string_view(reinterpret_cast<const char*>(sig.data()), sig_len));
}

bool VerifyEd25519(const std::string& public_pem, std::string_view message,
                   std::string_view signature_base64) {
  Pkey key = ReadPublic(public_pem);
  if (!key) throw std::invalid_argument("VerifyEd25519: not an Ed25519 public key (PEM)");
  std::string sig;
  try {
    sig = Base64Decode(signature_base64);
  } catch (const std::invalid_argument&) {
    return false;
  }
  if (sig.size() != kSignatureBytes) return false;
  MdCtx ctx(EVP_MD_CTX_new());
  if (!ctx || EVP_DigestVerifyInit(ctx.get(), nullptr, nullptr, nullptr, key.get()) != 1) {
    throw std::runtime_error("VerifyEd25519: " + OpenSslError());
  }
  const int rc =
      EVP_DigestVerify(ctx.get(), reinterpret_cast<const unsigned char*>(sig.data()), sig.size(),
                       reinterpret_cast<const unsigned char*>(message.data()), message.size());
  ERR_clear_error();
  return rc == 1;
}

}  // namespace erz::registry
