// Exporting a stored episode as a FrodoBots-2K ride folder (new layout), the inverse of import.
//
// Written under out_dir/<episode id>/ (the id of an imported ride is its folder name):
//   control_data_<id>.csv             linear,angular,rpm_1..4,timestamp (unix s, 6 decimals)
//   gps_data_<id>.csv                 latitude,longitude,timestamp (unix ms)
//   imu_data_<id>.csv                 compass,accelerometer,gyroscope,timestamp (outer ms): the
//                                     records grouped into 1 s rows, compass values as strings,
//                                     inner t in unix s, as the dataset has them
//   front/rear_camera_timestamps_<id>.csv  frame_id,timestamp (unix s)
//   recordings/<id>_uid_s_1000__uid_e_video.m3u8 (front; 1001 rear) with the stored segment
//                                     blobs copied as <playlist stem>_<n>.ts
// <id> is the episode's meta "ride_id" when it has one, else the episode id. Frame ids are the
// frames' indices in the exported video (each frame's segment offset + index in the segment),
// so an exported ride imports again to the same samples and frames. Frames stored as JPEG
// blobs are not exported (the format has no place for them); their count is returned.
#pragma once

#include <filesystem>
#include <string>

#include "storage/blob_store.h"
#include "storage/store.h"

namespace erz::frodobots {

struct ExportResult {
  std::filesystem::path ride_dir;  // the folder written
  int64_t control_rows = 0, gps_rows = 0, imu_rows = 0, frames = 0, segments = 0;
  int64_t frames_not_exported = 0;  // JPEG frames or frames whose blob is missing
};

// Writes the episode `episode_id` into out_dir/<episode_id>/ (creating out_dir). Throws
// std::invalid_argument when there is no such episode, std::runtime_error naming the path when
// the folder exists and is not empty or a file cannot be written (a partial folder is removed).
ExportResult ExportEpisode(storage::Store& store, storage::BlobStore& blobs,
                           const std::string& episode_id, const std::filesystem::path& out_dir);

}  // namespace erz::frodobots
