// CSV reading helpers of the ride reader (see csv.h and frodobots/ride_reader.h).
#include "csv.h"

#include <algorithm>
#include <cctype>
#include <charconv>
#include <cmath>
#include <fstream>
#include <system_error>

namespace erz::frodobots::internal {

std::string Trim(const std::string& s) {
  std::size_t b = 0, e = s.size();
  while (b < e && (std::isspace(static_cast<unsigned char>(s[b])) || s[b] == '"' || s[b] == '\''))
    ++b;
  while (e > b && (std::isspace(static_cast<unsigned char>(s[e - 1])) || s[e - 1] == '"' ||
                   s[e - 1] == '\''))
    --e;
  return s.substr(b, e - b);
}

bool ParseDouble(const std::string& cell, double* out) {
  const std::string t = Trim(cell);
  if (t.empty()) return false;
  const char* b = t.data();
  const char* e = t.data() + t.size();
  if (*b == '+') ++b;
  const auto [p, ec] = std::from_chars(b, e, *out);
  return ec == std::errc() && p == e;
}

bool ReadLines(const std::filesystem::path& path, std::string* header,
               std::vector<std::string>* lines) {
  std::ifstream in(path, std::ios::binary);
  if (!in) return false;
  std::string line;
  bool have_header = false;
  while (std::getline(in, line)) {
    if (!line.empty() && line.back() == '\r') line.pop_back();
    if (Trim(line).empty()) continue;
    if (!have_header) {
      *header = line;
      have_header = true;
    } else {
      lines->push_back(std::move(line));
    }
  }
  return !in.bad();
}

std::optional<int64_t> TimestampToNs(double v, double* unit_scale) {
  if (!std::isfinite(v) || v <= 0) return std::nullopt;
  double scale = 1;
  if (v >= 1e17) {
    scale = 1e-9;
  } else if (v >= 1e14) {
    scale = 1e-6;
  } else if (v >= 1e11) {
    scale = 1e-3;
  }
  if (unit_scale) *unit_scale = scale;
  const double ns = v * (scale * 1e9);
  if (ns > 9e18) return std::nullopt;
  return static_cast<int64_t>(std::llround(ns));
}

std::vector<std::string> SplitCsvLine(const std::string& line) {
  std::vector<std::string> cells(1);
  bool quoted = false;
  for (std::size_t i = 0; i < line.size(); ++i) {
    const char c = line[i];
    if (quoted) {
      if (c == '"') {
        if (i + 1 < line.size() && line[i + 1] == '"') {
          cells.back() += '"';
          ++i;
        } else {
          quoted = false;
        }
      } else {
        cells.back() += c;
      }
    } else if (c == '"') {
      quoted = true;
    } else if (c == ',') {
      cells.emplace_back();
    } else {
      cells.back() += c;
    }
  }
  return cells;
}

bool ParseImuCell(const std::string& cell, std::vector<std::array<double, 4>>* records) {
  records->clear();
  const std::string t = Trim(cell);
  if (t.empty() || t.front() != '[' || t.back() != ']') return false;
  int depth = 0, max_depth = 0;
  std::vector<std::vector<std::string>> lists;  // innermost lists' tokens
  std::string token;
  std::vector<std::string> current;
  for (char c : t) {
    if (c == '[') {
      ++depth;
      max_depth = std::max(max_depth, depth);
      if (depth > 2) return false;
      current.clear();
      token.clear();
    } else if (c == ']') {
      if (depth <= 0) return false;
      if (!Trim(token).empty()) current.push_back(token);
      token.clear();
      if (!current.empty()) lists.push_back(current);
      current.clear();
      --depth;
    } else if (c == ',') {
      if (depth == 0) return false;
      if (!Trim(token).empty()) current.push_back(token);
      token.clear();
    } else {
      token += c;
    }
  }
  if (depth != 0) return false;
  for (const auto& list : lists) {
    if (list.size() != 4) return false;
    std::array<double, 4> r;
    for (int k = 0; k < 4; ++k) {
      if (!ParseDouble(list[k], &r[k])) return false;
    }
    records->push_back(r);
  }
  return true;
}

}  // namespace erz::frodobots::internal
