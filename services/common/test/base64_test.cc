// Base64 encoding, strict and lenient decoding (common/base64.h).
#include "common/base64.h"

#include <gtest/gtest.h>

#include <stdexcept>
#include <string>

namespace erz {
namespace {

TEST(Base64, RoundTripsEveryLength) {
  std::string bytes;
  for (int n = 0; n < 70; ++n) {
    EXPECT_EQ(Base64Decode(Base64Encode(bytes)), bytes) << n;
    EXPECT_EQ(Base64DecodeLenient(Base64Encode(bytes)), bytes) << n;
    bytes.push_back(static_cast<char>(n * 37 + 11));
  }
}

TEST(Base64, EncodesRfc4648Vectors) {
  EXPECT_EQ(Base64Encode(""), "");
  EXPECT_EQ(Base64Encode("f"), "Zg==");
  EXPECT_EQ(Base64Encode("fo"), "Zm8=");
  EXPECT_EQ(Base64Encode("foo"), "Zm9v");
  EXPECT_EQ(Base64Encode("foob"), "Zm9vYg==");
  EXPECT_EQ(Base64Encode("fooba"), "Zm9vYmE=");
  EXPECT_EQ(Base64Encode("foobar"), "Zm9vYmFy");
  EXPECT_EQ(Base64Encode(std::string("\xff\xfe\x00", 3)), "//4A");
}

TEST(Base64, StrictDecodeRefusesMalformedText) {
  for (const char* bad : {"Zm9", "Zm9v!mFy", "Z===", "Zm=v", "Zh==", "Zm9=Zm9v", "Zm 9v"}) {
    EXPECT_THROW(Base64Decode(bad), std::invalid_argument) << bad;
  }
  try {
    Base64Decode("Zm9v!mFy");
    FAIL();
  } catch (const std::invalid_argument& e) {
    EXPECT_STREQ(e.what(), "base64: invalid character at offset 4");
  }
}

TEST(Base64, LenientDecodeSkipsWhatIsNotInTheAlphabet) {
  EXPECT_EQ(Base64DecodeLenient("Zm9v\nYmFy\r\n"), "foobar");
  EXPECT_EQ(Base64DecodeLenient("Zm 9v YmE="), "fooba");
  EXPECT_EQ(Base64DecodeLenient("Zg"), "f");  // unpadded
  EXPECT_EQ(Base64DecodeLenient("Z"), "");    // bits that make no whole byte are dropped
  EXPECT_EQ(Base64DecodeLenient(""), "");
}

}  // namespace
}  // namespace erz
