// Ed25519 signatures and key files (registry/signing.h).
#include "registry/signing.h"

#include <gtest/gtest.h>
#include <sys/stat.h>
#include <unistd.h>

#include <fstream>
#include <random>

#include "common/base64.h"

namespace erz::registry {
namespace {

namespace fs = std::filesystem;

TEST(Ed25519, SignsAndVerifiesAndDetectsTampering) {
  const Ed25519KeyPair keys = GenerateEd25519KeyPair();
  EXPECT_NE(keys.private_pem.find("BEGIN PRIVATE KEY"), std::string::npos);
  EXPECT_NE(keys.public_pem.find("BEGIN PUBLIC KEY"), std::string::npos);
  const std::string message = R"({"id":"logonav-small-0123456789ab","weights_sha256":"ab"})";
  const std::string sig = SignEd25519(keys.private_pem, message);
  EXPECT_EQ(Base64Decode(sig).size(), 64u);
  EXPECT_TRUE(VerifyEd25519(keys.public_pem, message, sig));

  std::string changed = message;
  changed[10] ^= 1;
  EXPECT_FALSE(VerifyEd25519(keys.public_pem, changed, sig));
  EXPECT_FALSE(VerifyEd25519(keys.public_pem, message + " ", sig));
  std::string raw = Base64Decode(sig);
  raw[5] ^= 0x40;
  EXPECT_FALSE(VerifyEd25519(keys.public_pem, message, Base64Encode(raw)));
  // Malformed signatures are false, not errors.
  EXPECT_FALSE(VerifyEd25519(keys.public_pem, message, ""));
  EXPECT_FALSE(VerifyEd25519(keys.public_pem, message, "not base64!"));
  EXPECT_FALSE(VerifyEd25519(keys.public_pem, message, Base64Encode("short")));
  // Another key does not verify it.
  const Ed25519KeyPair other = GenerateEd25519KeyPair();
  EXPECT_FALSE(VerifyEd25519(other.public_pem, message, sig));
  // Unusable keys are errors naming the problem.
  EXPECT_THROW(VerifyEd25519("garbage", message, sig), std::invalid_argument);
  EXPECT_THROW(VerifyEd25519(keys.private_pem, message, sig), std::invalid_argument);
  EXPECT_THROW(SignEd25519(keys.public_pem, message), std::runtime_error);
}

TEST(Ed25519, KeyFilesAreCreatedOnceAndReloaded) {
  const fs::path dir = fs::temp_directory_path() / ("erz_keys_" + std::to_string(::getpid()) + "_" +
                                                    std::to_string(std::random_device{}()));
  const Ed25519KeyPair first = LoadOrCreateKeyPair(dir / "keys");
  struct stat st {};
  ASSERT_EQ(::stat((dir / "keys" / "registry-ed25519.pem").c_str(), &st), 0);
  EXPECT_EQ(st.st_mode & 0777, 0600u);
  const Ed25519KeyPair again = LoadOrCreateKeyPair(dir / "keys");
  EXPECT_EQ(again.private_pem, first.private_pem);
  EXPECT_EQ(again.public_pem, first.public_pem);
  EXPECT_TRUE(VerifyEd25519(again.public_pem, "m", SignEd25519(first.private_pem, "m")));
  // A public key file that belongs to another key is refused, naming it.
  std::ofstream(dir / "keys" / "registry-ed25519.pub.pem") << GenerateEd25519KeyPair().public_pem;
  try {
    LoadOrCreateKeyPair(dir / "keys");
    ADD_FAILURE() << "accepted a mismatched public key";
  } catch (const std::runtime_error& e) {
    EXPECT_NE(std::string(e.what()).find("registry-ed25519.pub.pem"), std::string::npos);
  }
  std::ofstream(dir / "keys" / "registry-ed25519.pem") << "junk";
  EXPECT_THROW(LoadOrCreateKeyPair(dir / "keys"), std::runtime_error);
  fs::remove_all(dir);
}

}  // namespace
}  // namespace erz::registry
