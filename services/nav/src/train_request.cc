// TrainRequest's JSON and checks and MbraStage (nav/train_request.h): erz_nav_core, built with
// or without libtorch, so the worker and fleetctl can parse and refuse requests everywhere.
#include "nav/train_request.h"

#include <cmath>
#include <stdexcept>
#include <string>

#include "nav/model_store.h"

namespace erz::nav {

using nlohmann::json;


std::string MbraStage(const std::string& model_id) {
  if (!IsValidModelId(model_id)) {
    throw std::invalid_argument("MbraStage: malformed model id '" + model_id +
                                "' (expected 1-128 of [a-z0-9-])");
  }
  return "mbra/" + model_id;
}

json TrainRequest::ToJson() const {
  return {{"kind", kind},
          {"size", size},
          {"labels", labels},
          {"mbra_model", mbra_model},
          {"episodes", episodes},
          {"max_minutes", max_minutes},
          {"max_steps", max_steps},
          {"batch_size", batch_size},
          {"lr", lr},
          {"seed", seed},
          {"validation_fraction", validation_fraction},
          {"checkpoint_every", checkpoint_every},
          {"device", device},
          {"depth", depth},
          {"threads", threads},
          {"max_linear_mps", max_linear_mps},
          {"max_angular_rps", max_angular_rps},
          {"ema", ema},
          {"turn_oversample", turn_oversample},
          {"mirror", mirror},
          {"relabel_context", relabel_context}};
}

TrainRequest TrainRequest::FromJson(const json& j) {
  if (!j.is_object()) throw std::invalid_argument("train request: not a JSON object");
  TrainRequest r;
  const auto bad = [](const std::string& key, const char* want) {
    return std::invalid_argument("train request: field '" + key + "' must be " + want);
  };
  for (const auto& [key, v] : j.items()) {
    if (key == "kind" || key == "size" || key == "labels" || key == "mbra_model" ||
        key == "device" || key == "depth") {
      if (!v.is_string()) throw bad(key, "a string");
      std::string& dst = key == "kind"     ? r.kind
                         : key == "size"   ? r.size
                         : key == "labels" ? r.labels
                         : key == "device" ? r.device
                         : key == "depth"  ? r.depth
                                           : r.mbra_model;
      dst = v.get<std::string>();
    } else if (key == "episodes") {
      if (!v.is_array()) throw bad(key, "an array of episode ids");
      r.episodes.clear();
      for (const json& e : v) {
        if (!e.is_string() || e.get<std::string>().empty()) {
          throw bad(key, "an array of non-empty episode ids");
        }
        r.episodes.push_back(e.get<std::string>());
      }
    } else if (key == "max_minutes" || key == "lr" || key == "validation_fraction" ||
               key == "max_linear_mps" || key == "max_angular_rps" || key == "ema" ||
               key == "turn_oversample" || key == "mirror" || key == "relabel_context") {
      if (!v.is_number()) throw bad(key, "a number");
      (key == "max_minutes"       ? r.max_minutes
       : key == "lr"              ? r.lr
       : key == "max_linear_mps"  ? r.max_linear_mps
       : key == "max_angular_rps" ? r.max_angular_rps
       : key == "ema"             ? r.ema
       : key == "turn_oversample" ? r.turn_oversample
       : key == "mirror"          ? r.mirror
       : key == "relabel_context" ? r.relabel_context
                                  : r.validation_fraction) = v.get<double>();
    } else if (key == "max_steps") {
      if (!v.is_number_integer()) throw bad(key, "an integer");
      r.max_steps = v.get<std::int64_t>();
    } else if (key == "seed") {
      // A signed JSON integer (from an int) counts too, when it is not negative.
      if (!v.is_number_integer() || (!v.is_number_unsigned() && v.get<std::int64_t>() < 0)) {
        throw bad(key, "a non-negative integer");
      }
      r.seed = v.get<std::uint64_t>();
    } else if (key == "batch_size" || key == "checkpoint_every" || key == "threads") {
      if (!v.is_number_integer()) throw bad(key, "an integer");
      const std::int64_t x = v.get<std::int64_t>();
      if (x < -1000000000 || x > 1000000000) throw bad(key, "a reasonable integer");
      (key == "batch_size" ? r.batch_size
       : key == "threads"  ? r.threads
                           : r.checkpoint_every) = static_cast<int>(x);
    } else {
      throw std::invalid_argument("train request: unknown field '" + key + "'");
    }
  }
  r.Validate();
  return r;
}

void TrainRequest::Validate() const {
  const auto bad = [](const std::string& field, const std::string& why) {
    return std::invalid_argument("train request: " + field + " " + why);
  };
  if (kind != "mbra" && kind != "logonav")
    throw bad("kind", "must be mbra or logonav: '" + kind + "'");
  if (size != "small" && size != "paper")
    throw bad("size", "must be small or paper: '" + size + "'");
  if (kind == "logonav" && labels != "raw" && labels != "ekf" && labels != "ekf_paper" &&
      labels != "mbra") {
    throw bad("labels", "must be raw, ekf, ekf_paper or mbra: '" + labels + "'");
  }
  if (!mbra_model.empty() && !IsValidModelId(mbra_model)) {
    throw bad("mbra_model", "is not a model id: '" + mbra_model + "'");
  }
  for (const std::string& e : episodes) {
    if (e.empty()) throw bad("episodes", "must not contain an empty id");
  }
  if (!std::isfinite(max_minutes) || max_minutes < 0) throw bad("max_minutes", "must be >= 0");
  if (max_steps < 0) throw bad("max_steps", "must be >= 0");
  if (batch_size < 0 || batch_size > 4096) throw bad("batch_size", "must be in [0, 4096]");
  if (!std::isfinite(lr) || lr < 0) throw bad("lr", "must be >= 0");
  if (!std::isfinite(validation_fraction) || validation_fraction < 0 || validation_fraction >= 1) {
    throw bad("validation_fraction", "must be in [0, 1)");
  }
  if (checkpoint_every < 1) throw bad("checkpoint_every", "must be >= 1");
  if (device != "auto" && device != "cpu" && device != "cuda") {
    throw bad("device", "must be auto, cpu or cuda: '" + device + "'");
  }
  if (threads < 0 || threads > 256) throw bad("threads", "must be in [0, 256]");
  if (!std::isfinite(max_linear_mps) || max_linear_mps < 0 || max_linear_mps > 5) {
    throw bad("max_linear_mps", "must be in [0, 5] (0: the embodiment's)");
  }
  if (!std::isfinite(max_angular_rps) || max_angular_rps < 0 || max_angular_rps > 10) {
    throw bad("max_angular_rps", "must be in [0, 10] (0: the embodiment's)");
  }
  if (!(ema >= 0 && ema < 1)) throw bad("ema", "must be in [0, 1) (0: off)");
  for (const auto& [name, p] : {std::pair<const char*, double>{"turn_oversample", turn_oversample},
                                {"mirror", mirror},
                                {"relabel_context", relabel_context}}) {
    if (!(p >= 0 && p <= 1)) throw bad(name, "must be a probability in [0, 1]");
  }
  if (size == "paper" && kind == "mbra" && (max_linear_mps > 0 || max_angular_rps > 0) &&
      (max_linear_mps != 0.5 || max_angular_rps != 1.0)) {
    throw bad("max_linear_mps", "is the release's 0.5 / 1.0 for paper (its weights mean that range)");
  }
  if (depth != "none" && depth != "sim") throw bad("depth", "must be none or sim: '" + depth + "'");
}

}  // namespace erz::nav
