// fleetctl's command groups, one file each: jobs.cc (the job queue), pipeline_commands.cc
// (stage status, tracks, quality), learning_commands.cc (training, relabeling, models). main.cc
// wires them into the command line. Every group opens the store through the DataLocation it is
// given (data_location.h: --data, --store, --blobs) and asks it for the data directory where it
// needs files beside the store.
//
// Each group adds its subcommands to the app and returns a runner that, after parsing, runs the
// subcommand that was given (returning its exit status: 0 ok, 1 an error) or returns nullopt
// when none of the group's subcommands was given. Results go to stdout, progress and errors to
// stderr.
#pragma once

#include <CLI/CLI.hpp>
#include <filesystem>
#include <functional>
#include <nlohmann/json.hpp>
#include <optional>
#include <string>

#include "data_location.h"
#include "storage/records_json.h"
#include "storage/store.h"

namespace erz::fleetctl {

// `data` names the store and the data directory (data_location.h).
using Runner = std::function<std::optional<int>(const DataLocation& data)>;

// jobs list | show | retry | wait | enqueue
Runner AddJobsCommands(CLI::App& app);
// track, quality
Runner AddPipelineCommands(CLI::App& app);
// train, relabel, models list | show
Runner AddLearningCommands(CLI::App& app);
// registry push | alias set | alias list | versions (registry_commands.cc; talks HTTP to
// --registry URL)
Runner AddRegistryCommands(CLI::App& app);
// mission start | abort | status, estop (mission_commands.cc; talks DDS)
Runner AddMissionCommands(CLI::App& app);
// eval (eval_commands.cc): closed-loop missions in held-out simulated worlds
Runner AddEvalCommands(CLI::App& app);
// users add | list | remove, tokens create | list (users_commands.cc): fleetd's sign-in
Runner AddUsersCommands(CLI::App& app);
// pki init | issue | list (pki_commands.cc): the fleet CA and its certificates in DATA/pki
Runner AddPkiCommands(CLI::App& app);
// diagnose goal-fit (diagnose_commands.cc): labels fitted to J_mbl's EKF goals, scored vs truth
Runner AddDiagnoseCommands(CLI::App& app);

using storage::IsoTime;  // "2024-01-15T09:30:00.000Z" (storage/records_json.h)

// `v` with `digits` decimals for tables; "-" for a non-finite value.
std::string Fixed(double v, int digits);

// The episode's pipeline stages as `episodes show` prints them: for each stage (filter, smooth,
// labels, then any other stored), {"stage", "state" (pipeline work, or null), "version" (of the
// output at the current version, else the newest; null when none), "summary", "created_at",
// "job"}.
nlohmann::json StagesJson(storage::Store& store, const std::string& episode_id);

// Schedules the pipeline of freshly imported episodes (pipeline::ScheduleEpisode); an episode
// whose first job exists already and has finished (a re-import) has it run again. Returns the ids
// whose first stage is now queued.
std::vector<std::string> SchedulePipeline(storage::Store& store,
                                          const std::vector<std::string>& episode_ids);

}  // namespace erz::fleetctl
