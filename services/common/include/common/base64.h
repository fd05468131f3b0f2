// Base64 (RFC 4648, standard alphabet "A-Za-z0-9+/", padded with '='), for JPEG frames in the
// SDK's JSON and the registry's signatures.
#pragma once

#include <string>
#include <string_view>

namespace erz {

// The padded base64 text of `bytes` (4 characters for every 3 bytes, rounded up). Never throws
// (except std::bad_alloc).
std::string Base64Encode(std::string_view bytes);

// The bytes of strict, canonical base64 `text`: its length is a multiple of 4, '=' appears only
// as the last one or two characters, and the bits the padding drops are zero.
// Throws std::invalid_argument naming the problem ("base64: invalid character at offset 7",
// "base64: length 5 is not a multiple of 4", "base64: data after padding",
// "base64: non-canonical padding").
std::string Base64Decode(std::string_view text);

// The bytes of base64 `text` read leniently, for input from peers that may wrap lines: every
// character outside the alphabet (padding, whitespace, line breaks, anything else) is skipped,
// and trailing bits that make no whole byte are dropped. Never throws (except std::bad_alloc).
std::string Base64DecodeLenient(std::string_view text);

}  // namespace erz
