// Rows of the benchmark report (scripts/bench-report, issue 18 item 6) added by a benchmark
// program: one JSON object per line appended to the file named by $ERZ_BENCH_REPORT, which
// scripts/bench sets and `scripts/bench-report render` turns into bench/report.md and .json.
// Without the variable, AddReportRow does nothing (a program run by hand just prints).
#pragma once

#include <cstdlib>
#include <fstream>
#include <optional>
#include <string>

#include <nlohmann/json.hpp>

namespace erz::bench {

struct ReportRow {
  std::string path;                     // what was measured, e.g. "ingest, 32 robots: MB/s"
  double value = 0;
  std::string unit;
  std::string anchor;                   // what it is compared with, e.g. "dd oflag=dsync"
  std::optional<double> anchor_value;   // ratio = value / anchor_value
  std::string target;                   // the target, as text, e.g. ">= 50 % of dsync"
  std::string command;                  // the command that produced it
};

inline void AddReportRow(const ReportRow& row) {
  const char* file = std::getenv("ERZ_BENCH_REPORT");
  if (file == nullptr || *file == '\0') return;
  nlohmann::json j = {{"path", row.path},     {"value", row.value},   {"unit", row.unit},
                      {"anchor", row.anchor}, {"target", row.target}, {"command", row.command}};
  j["anchor_value"] = row.anchor_value ? nlohmann::json(*row.anchor_value) : nlohmann::json();
  std::ofstream(file, std::ios::app) << j.dump() << '\n';
}

}  // namespace erz::bench
