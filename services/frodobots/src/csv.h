// CSV reading helpers of the ride reader (internal to erz_frodobots): cells, numbers, lines and
// columns by name. SplitCsvLine, ParseImuCell and TimestampToNs, declared in
// frodobots/ride_reader.h (its tests call them), are defined in csv.cc with these.
#pragma once

#include <filesystem>
#include <initializer_list>
#include <map>
#include <string>
#include <vector>

#include "common/text.h"
#include "frodobots/ride_reader.h"

namespace erz::frodobots::internal {

// `s` without surrounding white space and quotes (double or single).
std::string Trim(const std::string& s);

// Parses a whole cell as a double ("nan" and "inf" included). False for anything else.
bool ParseDouble(const std::string& cell, double* out);

// The data lines of a text file (the first non-empty line is returned as the header). Returns
// false when the file cannot be read.
bool ReadLines(const std::filesystem::path& path, std::string* header,
               std::vector<std::string>* lines);

// Column positions by name (lower-case, trimmed), with aliases.
class Columns {
 public:
  explicit Columns(const std::string& header) {
    const auto cells = SplitCsvLine(header);
    for (std::size_t i = 0; i < cells.size(); ++i)
      index_[AsciiLower(Trim(cells[i]))] = static_cast<int>(i);
    count_ = static_cast<int>(cells.size());
  }
  int Find(std::initializer_list<const char*> names) const {
    for (const char* n : names) {
      const auto it = index_.find(n);
      if (it != index_.end()) return it->second;
    }
    return -1;
  }
  int count() const { return count_; }

 private:
  std::map<std::string, int> index_;
  int count_ = 0;
};

}  // namespace erz::frodobots::internal
