// Loss curves of a training run (internal to erz_nav): kept in the checkpoint's state, written
// as curves.json and drawn as curves.png (OpenCV) into the work dir and the published model.
#pragma once

#include <cstdint>
#include <filesystem>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

namespace erz::nav::internal {

struct CurvePoint {
  std::int64_t step = 0;
  double loss = 0;
};

struct LossCurves {
  std::vector<CurvePoint> train;       // mean training loss over each logging window
  std::vector<CurvePoint> validation;  // validation loss where evaluated (step 0 included)

  // {"train": {"step": [...], "loss": [...]}, "validation": {...}}.
  nlohmann::json ToJson() const;
  // Throws std::invalid_argument on a malformed object (columns of different lengths, ...).
  static LossCurves FromJson(const nlohmann::json& j);
};

// Draws the curves (axes, ticks, labels, legend; log-scaled y when the losses span more than a
// decade) to a PNG of width x height, written atomically. `title` goes on top. Non-finite or
// non-positive losses are left out under log-y. Throws std::runtime_error when the file cannot
// be written.
void DrawCurvesPng(const LossCurves& curves, const std::string& title,
                   const std::filesystem::path& path, int width = 800, int height = 500);

// curves.json (ToJson) and curves.png into `dir`.
void WriteCurves(const LossCurves& curves, const std::string& title,
                 const std::filesystem::path& dir);

}  // namespace erz::nav::internal
