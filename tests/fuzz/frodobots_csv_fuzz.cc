// Fuzzes the FrodoBots-2K CSV cell and line parsing of the ride reader (frodobots/ride_reader.h's
// internal SplitCsvLine, ParseImuCell, TimestampToNs, and csv.h's Columns, ParseDouble): the
// first line is a header, every other line a data row, every cell tried as a number, a
// timestamp and an IMU cell. Invariants: re-quoting a line's cells splits back to the same
// cells; a timestamp is never negative and its unit is one of s, ms, us, ns.
#include <string>
#include <vector>

#include "csv.h"
#include "frodobots/ride_reader.h"
#include "fuzz_check.h"

namespace {

using namespace erz::frodobots::internal;

std::string Quoted(const std::vector<std::string>& cells) {
  std::string line;
  for (std::size_t i = 0; i < cells.size(); ++i) {
    if (i > 0) line += ',';
    line += '"';
    for (char c : cells[i]) line += c == '"' ? std::string("\"\"") : std::string(1, c);
    line += '"';
  }
  return line;
}

void Row(const std::string& line, const Columns& columns) {
  const std::vector<std::string> cells = SplitCsvLine(line);
  FUZZ_CHECK(!cells.empty());
  FUZZ_CHECK(SplitCsvLine(Quoted(cells)) == cells);
  (void)columns.Find({"timestamp", "time"});
  std::vector<std::array<double, 4>> imu;
  for (const std::string& cell : cells) {
    double v = 0;
    if (ParseDouble(cell, &v)) {
      double scale = 0;
      const std::optional<int64_t> ns = TimestampToNs(v, &scale);
      if (ns) {
        FUZZ_CHECK(*ns >= 0);
        FUZZ_CHECK(scale == 1 || scale == 1e-3 || scale == 1e-6 || scale == 1e-9);
      }
    }
    (void)ParseImuCell(cell, &imu);
  }
  // The whole line is also an IMU cell (the dataset quotes them, so commas stay inside).
  (void)ParseImuCell(line, &imu);
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  const std::string_view input = erz::fuzz::AsText(data, size);
  const std::size_t eol = input.find('\n');
  const Columns columns{std::string(input.substr(0, eol))};
  FUZZ_CHECK(columns.count() >= 1);
  std::string_view rest = eol == std::string_view::npos ? std::string_view() : input.substr(eol + 1);
  while (!rest.empty()) {
    const std::size_t cut = rest.find('\n');
    Row(std::string(rest.substr(0, cut)), columns);
    if (cut == std::string_view::npos) break;
    rest.remove_prefix(cut + 1);
  }
  return 0;
}
