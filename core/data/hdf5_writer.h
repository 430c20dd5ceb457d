// robomimic / MimicGen HDF5 datasets: a writer that produces them atomically and a validating reader.
//
// Layout written (see "Dataset layout" in shared/design/TASKS.md):
//   data                      attrs: total (int64, sum of num_samples), env_args (JSON string),
//                                    task_id (FLARE's task id string)
//   data/demo_<i>             attrs: num_samples (int64), model_file (MJCF string), success (int64)
//     actions (N, 7) f64, states (N, D) f64, rewards (N) f64, dones (N) i64
//     obs/<key>, next_obs/<key>   low-dim (N, dim) f64; images (N, H, W, 3) u8, gzip, chunked by frames
//     datagen_info/{eef_pose (N,4,4), target_pose (N,4,4), gripper_action (N,1),
//                   object_poses/<obj> (N,4,4), subtask_term_signals/<sig> (N) i64}   (when present)
//     segment_kind (N) i64, train_mask (N) i64       FLARE's labels
//     src_demo_inds (K) i64, src_demo_labels (L) strings   (when non-empty)
//   mask/train, mask/valid    fixed-length byte strings of demo names (numpy dtype 'S', as robomimic)
//
// Pose matrices are homogeneous 4x4 X_WF (rotation | translation; last row 0 0 0 1), row-major.
// Thread safety: one object must not be used from two threads at once; distinct objects may be
// (Debian's hdf5-serial is built thread-safe). Heavy headers (hdf5.h) stay in the .cc.
#pragma once

#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "core/data/episode.h"

namespace flare::data {

struct DatasetWriterOptions {
  std::string env_name;               // env_args.env_name, e.g. "Coffee_D0"
  std::string task_id;                // FLARE's task id, stored as data attribute task_id
  std::string env_kwargs_json = "{}"; // env_args.env_kwargs; must parse as a JSON object
  bool overwrite = false;             // replace an existing file at `path` (atomically, on Finalize)
  bool store_images = true;           // false: Observation::images are neither validated nor written
  // Image datasets are chunked by this many frames (clamped to [1, N]) and gzip-compressed. One frame
  // per chunk keeps random frame access cheap for training loaders.
  int image_chunk_frames = 1;
  int image_gzip_level = 4;           // 0..9
  // Every tenth demo (index % 10 == 9) goes to mask/valid, the rest to mask/train: a deterministic
  // 90/10 split that does not depend on the order of generation seeds.
};

// Writes demos one by one into `<path>.tmp-<pid>` and renames it to `path` on Finalize(), so that a
// file at `path` is always complete. Destroying the writer without Finalize() removes the temp file.
class DatasetWriter {
 public:
  // Requires the parent directory of `path` to exist. Errors: ALREADY_EXISTS (path exists and
  // !opts.overwrite; message names the path), NOT_FOUND (parent directory missing),
  // PERMISSION_DENIED (directory not writable), INVALID_ARGUMENT (empty path, path is a directory,
  // env_kwargs_json not a JSON object, gzip level outside 0..9, image_chunk_frames < 1),
  // INTERNAL (HDF5 could not create the temp file; message carries HDF5's error stack).
  static absl::StatusOr<std::unique_ptr<DatasetWriter>> Create(const std::string& path,
                                                                const DatasetWriterOptions& opts);
  ~DatasetWriter();
  DatasetWriter(const DatasetWriter&) = delete;
  DatasetWriter& operator=(const DatasetWriter&) = delete;

  // Validates `record` and writes it as data/demo_<NumDemos()>. Requirements: N = actions.size() >= 1;
  // states, rewards, dones of length N, all states of one width D >= 1; N + 1 observations with the
  // same low-dim keys and dims (and, if store_images, the same image keys and sizes, rgb of
  // width*height*3 bytes); datagen_info either entirely empty or eef_pose_W, target_pose_W,
  // gripper_action of length N plus object poses / signals of length N; segment_kind (values 0..2)
  // and train_mask (0/1) of length N or empty (empty is written as all kTask / all 1); finite
  // actions and states; key names non-empty without '/'.
  // Errors: INVALID_ARGUMENT naming the field and the offending sizes (nothing is written; the writer
  // stays usable); FAILED_PRECONDITION after Finalize() or after an earlier write failure;
  // INTERNAL when HDF5 fails mid-write (the writer is then unusable and Finalize() refuses).
  absl::Status AppendDemo(const EpisodeRecord& record);

  // Writes data attributes and the masks, closes the file and renames it to `path`.
  // Errors: FAILED_PRECONDITION (called twice or after a write failure), INTERNAL (HDF5 or rename).
  absl::Status Finalize();

  int NumDemos() const;
  int64_t TotalSamples() const;
  const std::string& path() const;
  const std::string& temp_path() const;

 private:
  struct Impl;
  explicit DatasetWriter(std::unique_ptr<Impl> impl);
  std::unique_ptr<Impl> impl_;
};

// The parsed `data.attrs["env_args"]`.
struct DatasetEnvArgs {
  std::string env_name;
  int type = 0;                  // robomimic EnvType; 1 = robosuite
  std::string env_kwargs_json;   // env_kwargs re-serialised as compact JSON
};

// Opens a dataset read-only and validates its structure once, so ReadDemo() only fails on a demo's
// contents. Reads files written by DatasetWriter and robomimic/MimicGen files with the same layout
// (float32 obs, rank-1 low-dim obs, missing FLARE labels and integer src_demo_labels are accepted).
class DatasetReader {
 public:
  // Errors: NOT_FOUND (no file at path), INVALID_ARGUMENT (not an HDF5 file; no `data` group;
  // missing or unparsable env_args; a demo lacking actions/states/rewards/dones/obs/next_obs or
  // num_samples, or whose lengths disagree with num_samples; total != sum of num_samples),
  // DATA_LOSS (HDF5 signature present but the file cannot be opened: truncated or corrupt).
  // Messages name the path and the missing or inconsistent object.
  static absl::StatusOr<std::unique_ptr<DatasetReader>> Open(const std::string& path);
  ~DatasetReader();
  DatasetReader(const DatasetReader&) = delete;
  DatasetReader& operator=(const DatasetReader&) = delete;

  int NumDemos() const;
  // Names demo_<i> sorted by i (not lexicographically: demo_10 follows demo_9).
  const std::vector<std::string>& DemoNames() const;
  // Reads everything the writer stores. Observations are rebuilt from obs[0..N) plus next_obs[N-1];
  // Observation::step = t and time_s = states[t][0] (the recorded [time, qpos, qvel] layout), with
  // obs[N] at states[N-1][0] + kControlPeriod_s. Quaternions read from 4x4 matrices are normalised
  // with w >= 0. Errors: NOT_FOUND (no such demo), INVALID_ARGUMENT / DATA_LOSS (bad contents).
  absl::StatusOr<EpisodeRecord> ReadDemo(const std::string& name) const;
  const DatasetEnvArgs& EnvArgs() const;
  const std::string& TaskId() const;  // empty for non-FLARE files
  int64_t TotalSamples() const;
  // NOT_FOUND for an unknown demo.
  absl::StatusOr<bool> HasDatagenInfo(const std::string& name) const;
  // Demo names in mask/<split>; NOT_FOUND when the split is absent.
  absl::StatusOr<std::vector<std::string>> Mask(const std::string& split) const;

 private:
  struct Impl;
  explicit DatasetReader(std::unique_ptr<Impl> impl);
  std::unique_ptr<Impl> impl_;
};

}  // namespace flare::data
