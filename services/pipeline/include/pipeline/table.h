// A columnar table of doubles: how the pipeline stores its tracks and labels
// (storage::StageOutput::data).
//
//   Table t;
//   t.Add("t") = {0.0, 0.1};
//   t.Add("x_m") = {1.0, 1.5};
//   Tables all = {{"track", t}};
//   std::vector<std::uint8_t> bytes = EncodeTables(all);   // CBOR, self-describing
//   Tables back = DecodeTables(bytes);                      // throws on anything malformed
//
// Encoding: CBOR (nlohmann::json::to_cbor) of
//   {"format": "erz-tables/1", "tables": {NAME: {"columns": [...], "rows": N, "data": [[...]...]}}}
// Every column has exactly `rows` values. NaN is kept (CBOR has a NaN double).
#pragma once

#include <cstdint>
#include <deque>
#include <map>
#include <span>
#include <string>
#include <vector>

namespace erz::pipeline {

class Table {
 public:
  // Adds a column (or returns the existing one) and returns its values for filling. The
  // reference stays valid while further columns are added. Throws std::invalid_argument for an
  // empty name.
  std::vector<double>& Add(const std::string& name);
  // The column named `name`; throws std::invalid_argument "no column 'name'" when missing.
  const std::vector<double>& Col(const std::string& name) const;
  bool Has(const std::string& name) const;
  const std::vector<std::string>& columns() const { return names_; }
  // Rows (the length of the first column; 0 with no columns).
  std::size_t rows() const;
  // Throws std::invalid_argument when the columns' lengths differ (naming the column).
  void Validate() const;

 private:
  std::vector<std::string> names_;
  std::deque<std::vector<double>> values_;  // a deque: Add's references survive later Adds
};

using Tables = std::map<std::string, Table>;

// Validates and encodes. Throws std::invalid_argument when a table's columns differ in length.
std::vector<std::uint8_t> EncodeTables(const Tables& tables);
// Decodes; throws std::invalid_argument naming the problem (not CBOR, wrong format tag, a column
// of the wrong length or type, a duplicate or empty column name, nesting deeper than the format).
Tables DecodeTables(std::span<const std::uint8_t> bytes);

}  // namespace erz::pipeline
