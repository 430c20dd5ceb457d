#include "core/data/hdf5_writer.h"

#include <fcntl.h>
#include <hdf5.h>
#include <sys/stat.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <map>
#include <set>
#include <utility>

#include <nlohmann/json.hpp>

#include "absl/strings/match.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"
#include "core/common/status_macros.h"

namespace flare::data {
namespace {

// ---- HDF5 plumbing ----------------------------------------------------------------------------

// Owns one hid_t and closes it with the matching H5*close function.
class Hid {
 public:
  using Closer = herr_t (*)(hid_t);
  Hid() = default;
  Hid(hid_t id, Closer close) : id_(id), close_(close) {}
  ~Hid() { Close(); }
  Hid(Hid&& other) noexcept : id_(other.id_), close_(other.close_) { other.id_ = H5I_INVALID_HID; }
  Hid& operator=(Hid&& other) noexcept {
    if (this != &other) {
      Close();
      id_ = other.id_;
      close_ = other.close_;
      other.id_ = H5I_INVALID_HID;
    }
    return *this;
  }
  Hid(const Hid&) = delete;
  Hid& operator=(const Hid&) = delete;

  hid_t get() const { return id_; }
  bool valid() const { return id_ >= 0; }
  // Closes now and returns HDF5's result; the destructor has to ignore it.
  herr_t Close() {
    herr_t result = 0;
    if (id_ >= 0 && close_ != nullptr) result = close_(id_);
    id_ = H5I_INVALID_HID;
    return result;
  }

 private:
  hid_t id_ = H5I_INVALID_HID;
  Closer close_ = nullptr;
};

// HDF5 prints its error stack to stderr by default; we fold it into Status messages instead. The
// setting is per thread in a thread-safe build, so every public entry point calls this.
void QuietHdf5() {
  thread_local bool quiet = false;
  if (!quiet) {
    H5Eset_auto2(H5E_DEFAULT, nullptr, nullptr);
    quiet = true;
  }
}

herr_t CollectError(unsigned /*n*/, const H5E_error2_t* err, void* client_data) {
  auto* messages = static_cast<std::vector<std::string>*>(client_data);
  std::string line = absl::StrCat(err->func_name ? err->func_name : "?", ": ",
                                  err->desc ? err->desc : "");
  if (std::find(messages->begin(), messages->end(), line) == messages->end()) {
    messages->push_back(std::move(line));
  }
  return 0;
}

// The current thread's HDF5 error stack as one line (innermost cause last), then cleared. Must be
// called right after the failing call: every HDF5 API call clears the stack on entry.
std::string TakeHdf5Errors() {
  std::vector<std::string> messages;
  H5Ewalk2(H5E_DEFAULT, H5E_WALK_DOWNWARD, CollectError, &messages);
  H5Eclear2(H5E_DEFAULT);
  if (messages.empty()) return "no HDF5 error details";
  return absl::StrJoin(messages, "; ");
}

absl::Status H5Error(absl::StatusCode code, const std::string& what) {
  return absl::Status(code, absl::StrCat(what, " [HDF5: ", TakeHdf5Errors(), "]"));
}

absl::Status H5Internal(const std::string& what) { return H5Error(absl::StatusCode::kInternal, what); }

Hid MakeSpace(const std::vector<hsize_t>& dims) {
  if (dims.empty()) return Hid(H5Screate(H5S_SCALAR), H5Sclose);
  return Hid(H5Screate_simple(static_cast<int>(dims.size()), dims.data(), nullptr), H5Sclose);
}

Hid VlenStringType() {
  Hid type(H5Tcopy(H5T_C_S1), H5Tclose);
  H5Tset_size(type.get(), H5T_VARIABLE);
  H5Tset_cset(type.get(), H5T_CSET_UTF8);
  return type;
}

absl::StatusOr<Hid> CreateGroup(hid_t loc, const std::string& name, const std::string& where) {
  Hid group(H5Gcreate2(loc, name.c_str(), H5P_DEFAULT, H5P_DEFAULT, H5P_DEFAULT), H5Gclose);
  if (!group.valid()) return H5Internal(absl::StrCat("cannot create group ", where, "/", name));
  return group;
}

bool LinkExists(hid_t loc, const std::string& name) {
  return H5Lexists(loc, name.c_str(), H5P_DEFAULT) > 0;
}

absl::StatusOr<std::vector<std::string>> ChildNames(hid_t group, const std::string& where) {
  H5G_info_t info;
  if (H5Gget_info(group, &info) < 0) return H5Internal(absl::StrCat("cannot list ", where));
  std::vector<std::string> names;
  names.reserve(info.nlinks);
  for (hsize_t i = 0; i < info.nlinks; ++i) {
    ssize_t len = H5Lget_name_by_idx(group, ".", H5_INDEX_NAME, H5_ITER_INC, i, nullptr, 0, H5P_DEFAULT);
    if (len < 0) return H5Internal(absl::StrCat("cannot read link ", i, " of ", where));
    std::string name(static_cast<size_t>(len) + 1, '\0');
    H5Lget_name_by_idx(group, ".", H5_INDEX_NAME, H5_ITER_INC, i, name.data(), name.size(), H5P_DEFAULT);
    name.resize(static_cast<size_t>(len));
    names.push_back(std::move(name));
  }
  return names;
}

// ---- writing ----------------------------------------------------------------------------------

// Creates dataset `name` of shape `dims` and file type `file_type` under `loc` and writes `data`
// (in `mem_type`) when it holds any elements.
absl::Status WriteArray(hid_t loc, const std::string& name, hid_t file_type, hid_t mem_type,
                        const std::vector<hsize_t>& dims, const void* data, const std::string& where,
                        hid_t dcpl = H5P_DEFAULT) {
  Hid space = MakeSpace(dims);
  if (!space.valid()) return H5Internal(absl::StrCat("cannot make dataspace for ", where, "/", name));
  Hid dset(H5Dcreate2(loc, name.c_str(), file_type, space.get(), H5P_DEFAULT, dcpl, H5P_DEFAULT),
           H5Dclose);
  if (!dset.valid()) return H5Internal(absl::StrCat("cannot create dataset ", where, "/", name));
  hsize_t count = 1;
  for (hsize_t d : dims) count *= d;
  if (count > 0 && H5Dwrite(dset.get(), mem_type, H5S_ALL, H5S_ALL, H5P_DEFAULT, data) < 0) {
    return H5Internal(absl::StrCat("cannot write dataset ", where, "/", name));
  }
  return absl::OkStatus();
}

absl::Status WriteDoubles(hid_t loc, const std::string& name, const std::vector<hsize_t>& dims,
                          const std::vector<double>& data, const std::string& where) {
  return WriteArray(loc, name, H5T_IEEE_F64LE, H5T_NATIVE_DOUBLE, dims, data.data(), where);
}

absl::Status WriteInt64s(hid_t loc, const std::string& name, const std::vector<int64_t>& data,
                         const std::string& where) {
  return WriteArray(loc, name, H5T_STD_I64LE, H5T_NATIVE_INT64, {data.size()}, data.data(), where);
}

absl::Status WriteInt64Attr(hid_t obj, const char* name, int64_t value, const std::string& where) {
  Hid space = MakeSpace({});
  Hid attr(H5Acreate2(obj, name, H5T_STD_I64LE, space.get(), H5P_DEFAULT, H5P_DEFAULT), H5Aclose);
  if (!attr.valid() || H5Awrite(attr.get(), H5T_NATIVE_INT64, &value) < 0) {
    return H5Internal(absl::StrCat("cannot write attribute ", where, ".", name));
  }
  return absl::OkStatus();
}

// Variable-length UTF-8, as h5py writes a Python str attribute.
absl::Status WriteStringAttr(hid_t obj, const char* name, const std::string& value,
                             const std::string& where) {
  Hid type = VlenStringType();
  Hid space = MakeSpace({});
  Hid attr(H5Acreate2(obj, name, type.get(), space.get(), H5P_DEFAULT, H5P_DEFAULT), H5Aclose);
  const char* c_str = value.c_str();
  if (!attr.valid() || H5Awrite(attr.get(), type.get(), &c_str) < 0) {
    return H5Internal(absl::StrCat("cannot write attribute ", where, ".", name));
  }
  return absl::OkStatus();
}

// Fixed-length, null-padded ASCII: what numpy's dtype 'S' gives, which robomimic uses for masks.
absl::Status WriteFixedStrings(hid_t loc, const std::string& name, const std::vector<std::string>& values,
                               const std::string& where) {
  size_t width = 1;  // HDF5 string types cannot have size 0
  for (const std::string& v : values) width = std::max(width, v.size());
  Hid type(H5Tcopy(H5T_C_S1), H5Tclose);
  H5Tset_size(type.get(), width);
  H5Tset_strpad(type.get(), H5T_STR_NULLPAD);
  std::vector<char> buffer(values.size() * width, '\0');
  for (size_t i = 0; i < values.size(); ++i) {
    std::memcpy(buffer.data() + i * width, values[i].data(), values[i].size());
  }
  return WriteArray(loc, name, type.get(), type.get(), {values.size()}, buffer.data(), where);
}

absl::Status WriteVlenStrings(hid_t loc, const std::string& name, const std::vector<std::string>& values,
                              const std::string& where) {
  Hid type = VlenStringType();
  std::vector<const char*> pointers;
  pointers.reserve(values.size());
  for (const std::string& v : values) pointers.push_back(v.c_str());
  return WriteArray(loc, name, type.get(), type.get(), {values.size()}, pointers.data(), where);
}

// Homogeneous 4x4 X_WF, row-major, as MimicGen stores poses.
void AppendPoseMatrix(const Pose& X, std::vector<double>* out) {
  const Eigen::Matrix3d R = X.q.normalized().toRotationMatrix();
  for (int r = 0; r < 3; ++r) {
    for (int c = 0; c < 3; ++c) out->push_back(R(r, c));
    out->push_back(X.p[r]);
  }
  out->insert(out->end(), {0.0, 0.0, 0.0, 1.0});
}

absl::Status WritePoses(hid_t loc, const std::string& name, const std::vector<Pose>& poses,
                        const std::string& where) {
  std::vector<double> data;
  data.reserve(poses.size() * 16);
  for (const Pose& X : poses) AppendPoseMatrix(X, &data);
  return WriteDoubles(loc, name, {poses.size(), 4, 4}, data, where);
}

std::string KeysString(const std::vector<std::string>& keys) {
  return absl::StrCat("{", absl::StrJoin(keys, ", "), "}");
}

template <typename Map>
std::vector<std::string> KeysOf(const Map& m) {
  std::vector<std::string> keys;
  for (const auto& [k, v] : m) keys.push_back(k);
  return keys;
}

absl::Status ValidateName(const std::string& field, const std::string& name) {
  if (name.empty() || name == "." || name.find('/') != std::string::npos) {
    return absl::InvalidArgumentError(
        absl::StrCat(field, " has key '", name, "', which is not a valid HDF5 name (empty, '.' or has '/')"));
  }
  return absl::OkStatus();
}

absl::Status ValidateRecord(const EpisodeRecord& r, bool store_images) {
  const size_t N = r.actions.size();
  if (N == 0) return absl::InvalidArgumentError("actions is empty: a demo needs at least one step");
  auto check_length = [N](const std::string& field, size_t n) -> absl::Status {
    if (n == N) return absl::OkStatus();
    return absl::InvalidArgumentError(
        absl::StrCat(field, " has ", n, " entries, expected ", N, " (= actions.size())"));
  };
  // Per-step arrays and their widths.
  RETURN_IF_ERROR(check_length("states", r.states.size()));
  RETURN_IF_ERROR(check_length("rewards", r.rewards.size()));
  RETURN_IF_ERROR(check_length("dones", r.dones.size()));
  const size_t D = r.states[0].size();
  if (D == 0) return absl::InvalidArgumentError("states[0] is empty, expected [time, qpos, qvel]");
  for (size_t t = 0; t < N; ++t) {
    if (r.states[t].size() != D) {
      return absl::InvalidArgumentError(absl::StrCat("states[", t, "] has ", r.states[t].size(),
                                                     " values, expected ", D, " (as states[0])"));
    }
    for (size_t j = 0; j < D; ++j) {
      if (!std::isfinite(r.states[t][j])) {
        return absl::InvalidArgumentError(absl::StrCat("states[", t, "][", j, "] = ", r.states[t][j], " is not finite"));
      }
    }
    for (size_t j = 0; j < r.actions[t].size(); ++j) {
      if (!std::isfinite(r.actions[t][j])) {
        return absl::InvalidArgumentError(absl::StrCat("actions[", t, "][", j, "] = ", r.actions[t][j], " is not finite"));
      }
    }
  }

  // Observations: N + 1 with the keys and dims of observations[0].
  if (r.observations.size() != N + 1) {
    return absl::InvalidArgumentError(absl::StrCat("observations has ", r.observations.size(),
                                                   " entries, expected N + 1 = ", N + 1));
  }
  const sim::Observation& obs0 = r.observations[0];
  for (const auto& [key, values] : obs0.low_dim) {
    RETURN_IF_ERROR(ValidateName("observations[0].low_dim", key));
    if (values.empty()) {
      return absl::InvalidArgumentError(absl::StrCat("observations[0].low_dim['", key, "'] is empty"));
    }
  }
  if (store_images) {
    for (const auto& [key, image] : obs0.images) {
      RETURN_IF_ERROR(ValidateName("observations[0].images", key));
      if (obs0.low_dim.count(key) > 0) {
        return absl::InvalidArgumentError(
            absl::StrCat("observations[0] has '", key, "' both in low_dim and images; obs/", key, " would clash"));
      }
      if (image.width_px <= 0 || image.height_px <= 0) {
        return absl::InvalidArgumentError(absl::StrCat("observations[0].images['", key, "'] is ",
                                                       image.width_px, "x", image.height_px, " px"));
      }
    }
  }
  for (size_t t = 0; t <= N; ++t) {
    const sim::Observation& obs = r.observations[t];
    if (KeysOf(obs.low_dim) != KeysOf(obs0.low_dim)) {
      return absl::InvalidArgumentError(absl::StrCat("observations[", t, "].low_dim keys ", KeysString(KeysOf(obs.low_dim)),
                                                     " differ from observations[0]'s ", KeysString(KeysOf(obs0.low_dim))));
    }
    for (const auto& [key, values] : obs.low_dim) {
      const size_t dim = obs0.low_dim.at(key).size();
      if (values.size() != dim) {
        return absl::InvalidArgumentError(absl::StrCat("observations[", t, "].low_dim['", key, "'] has ", values.size(),
                                                       " values, expected ", dim, " (as observations[0])"));
      }
    }
    if (!store_images) continue;
    if (KeysOf(obs.images) != KeysOf(obs0.images)) {
      return absl::InvalidArgumentError(absl::StrCat("observations[", t, "].images keys ", KeysString(KeysOf(obs.images)),
                                                     " differ from observations[0]'s ", KeysString(KeysOf(obs0.images))));
    }
    for (const auto& [key, image] : obs.images) {
      const sim::Image& image0 = obs0.images.at(key);
      if (image.width_px != image0.width_px || image.height_px != image0.height_px) {
        return absl::InvalidArgumentError(absl::StrCat("observations[", t, "].images['", key, "'] is ", image.width_px, "x",
                                                       image.height_px, " px, expected ", image0.width_px, "x",
                                                       image0.height_px, " (as observations[0])"));
      }
      const size_t bytes = static_cast<size_t>(image.width_px) * image.height_px * 3;
      if (image.rgb.size() != bytes) {
        return absl::InvalidArgumentError(absl::StrCat("observations[", t, "].images['", key, "'].rgb has ",
                                                       image.rgb.size(), " bytes, expected ", bytes, " (", image.width_px,
                                                       "x", image.height_px, "x3)"));
      }
    }
  }

  // datagen_info: all or nothing.
  const bool has_datagen = !r.eef_pose_W.empty() || !r.target_pose_W.empty() || !r.gripper_action.empty() ||
                           !r.object_poses_W.empty() || !r.subtask_term_signals.empty();
  if (has_datagen) {
    RETURN_IF_ERROR(check_length("eef_pose_W", r.eef_pose_W.size()));
    RETURN_IF_ERROR(check_length("target_pose_W", r.target_pose_W.size()));
    RETURN_IF_ERROR(check_length("gripper_action", r.gripper_action.size()));
    for (const auto& [obj, poses] : r.object_poses_W) {
      RETURN_IF_ERROR(ValidateName("object_poses_W", obj));
      RETURN_IF_ERROR(check_length(absl::StrCat("object_poses_W['", obj, "']"), poses.size()));
    }
    for (const auto& [signal, values] : r.subtask_term_signals) {
      RETURN_IF_ERROR(ValidateName("subtask_term_signals", signal));
      RETURN_IF_ERROR(check_length(absl::StrCat("subtask_term_signals['", signal, "']"), values.size()));
    }
  }

  // FLARE labels: empty means defaults.
  if (!r.segment_kind.empty()) {
    RETURN_IF_ERROR(check_length("segment_kind", r.segment_kind.size()));
    for (size_t t = 0; t < N; ++t) {
      if (r.segment_kind[t] < 0 || r.segment_kind[t] > static_cast<int>(SegmentKind::kBridging)) {
        return absl::InvalidArgumentError(
            absl::StrCat("segment_kind[", t, "] = ", r.segment_kind[t], " is not a SegmentKind (0..2)"));
      }
    }
  }
  if (!r.train_mask.empty()) {
    RETURN_IF_ERROR(check_length("train_mask", r.train_mask.size()));
    for (size_t t = 0; t < N; ++t) {
      if (r.train_mask[t] != 0 && r.train_mask[t] != 1) {
        return absl::InvalidArgumentError(absl::StrCat("train_mask[", t, "] = ", r.train_mask[t], " is not 0 or 1"));
      }
    }
  }
  return absl::OkStatus();
}

// Writes obs/<key> (offset 0) or next_obs/<key> (offset 1) for every key.
absl::Status WriteObsGroup(hid_t demo, const std::string& group_name, size_t offset, const EpisodeRecord& r,
                           const DatasetWriterOptions& opts, const std::string& where) {
  const size_t N = r.actions.size();
  const std::string group_where = absl::StrCat(where, "/", group_name);
  ASSIGN_OR_RETURN(Hid group, CreateGroup(demo, group_name, where));
  const sim::Observation& obs0 = r.observations[0];
  for (const auto& [key, values0] : obs0.low_dim) {
    const size_t dim = values0.size();
    std::vector<double> data;
    data.reserve(N * dim);
    for (size_t t = 0; t < N; ++t) {
      const std::vector<double>& v = r.observations[t + offset].low_dim.at(key);
      data.insert(data.end(), v.begin(), v.end());
    }
    RETURN_IF_ERROR(WriteDoubles(group.get(), key, {N, dim}, data, group_where));
  }
  if (!opts.store_images) return absl::OkStatus();
  for (const auto& [key, image0] : obs0.images) {
    const hsize_t H = image0.height_px, W = image0.width_px;
    const hsize_t chunk_frames = std::clamp<hsize_t>(opts.image_chunk_frames, 1, N);
    const std::vector<hsize_t> dims = {N, H, W, 3};
    const std::vector<hsize_t> chunk = {chunk_frames, H, W, 3};
    Hid dcpl(H5Pcreate(H5P_DATASET_CREATE), H5Pclose);
    if (!dcpl.valid() || H5Pset_chunk(dcpl.get(), 4, chunk.data()) < 0 ||
        (opts.image_gzip_level > 0 && H5Pset_deflate(dcpl.get(), opts.image_gzip_level) < 0)) {
      return H5Internal(absl::StrCat("cannot set chunking/gzip for ", group_where, "/", key));
    }
    Hid space = MakeSpace(dims);
    Hid dset(H5Dcreate2(group.get(), key.c_str(), H5T_STD_U8LE, space.get(), H5P_DEFAULT, dcpl.get(), H5P_DEFAULT),
             H5Dclose);
    if (!dset.valid()) return H5Internal(absl::StrCat("cannot create dataset ", group_where, "/", key));
    // Write whole chunks so gzip compresses each chunk once.
    const size_t frame_bytes = H * W * 3;
    std::vector<uint8_t> slab;
    for (hsize_t first = 0; first < N; first += chunk_frames) {
      const hsize_t count = std::min<hsize_t>(chunk_frames, N - first);
      slab.resize(count * frame_bytes);
      for (hsize_t i = 0; i < count; ++i) {
        const std::vector<uint8_t>& rgb = r.observations[first + i + offset].images.at(key).rgb;
        std::memcpy(slab.data() + i * frame_bytes, rgb.data(), frame_bytes);
      }
      const hsize_t start[4] = {first, 0, 0, 0};
      const hsize_t counts[4] = {count, H, W, 3};
      Hid mem_space(H5Screate_simple(4, counts, nullptr), H5Sclose);
      if (H5Sselect_hyperslab(space.get(), H5S_SELECT_SET, start, nullptr, counts, nullptr) < 0 ||
          H5Dwrite(dset.get(), H5T_NATIVE_UINT8, mem_space.get(), space.get(), H5P_DEFAULT, slab.data()) < 0) {
        return H5Internal(absl::StrCat("cannot write frames ", first, "..", first + count - 1, " of ", group_where, "/", key));
      }
    }
  }
  return absl::OkStatus();
}

absl::Status WriteDemo(hid_t data_group, const std::string& name, const EpisodeRecord& r,
                       const DatasetWriterOptions& opts) {
  const size_t N = r.actions.size();
  const std::string where = absl::StrCat("data/", name);
  ASSIGN_OR_RETURN(Hid demo, CreateGroup(data_group, name, "data"));
  const hid_t g = demo.get();
  RETURN_IF_ERROR(WriteInt64Attr(g, "num_samples", static_cast<int64_t>(N), where));
  RETURN_IF_ERROR(WriteStringAttr(g, "model_file", r.model_xml, where));
  RETURN_IF_ERROR(WriteInt64Attr(g, "success", r.success ? 1 : 0, where));

  // Transitions.
  std::vector<double> actions;
  actions.reserve(N * 7);
  for (const sim::Action& a : r.actions) actions.insert(actions.end(), a.begin(), a.end());
  RETURN_IF_ERROR(WriteDoubles(g, "actions", {N, 7}, actions, where));
  const size_t D = r.states[0].size();
  std::vector<double> states;
  states.reserve(N * D);
  for (const auto& s : r.states) states.insert(states.end(), s.begin(), s.end());
  RETURN_IF_ERROR(WriteDoubles(g, "states", {N, D}, states, where));
  RETURN_IF_ERROR(WriteDoubles(g, "rewards", {N}, r.rewards, where));
  RETURN_IF_ERROR(WriteInt64s(g, "dones", std::vector<int64_t>(r.dones.begin(), r.dones.end()), where));

  // Observations: obs[t] and next_obs[t] = obs[t + 1].
  RETURN_IF_ERROR(WriteObsGroup(g, "obs", 0, r, opts, where));
  RETURN_IF_ERROR(WriteObsGroup(g, "next_obs", 1, r, opts, where));

  // MimicGen's datagen_info.
  if (!r.eef_pose_W.empty()) {
    const std::string dg_where = where + "/datagen_info";
    ASSIGN_OR_RETURN(Hid dg, CreateGroup(g, "datagen_info", where));
    RETURN_IF_ERROR(WritePoses(dg.get(), "eef_pose", r.eef_pose_W, dg_where));
    RETURN_IF_ERROR(WritePoses(dg.get(), "target_pose", r.target_pose_W, dg_where));
    RETURN_IF_ERROR(WriteDoubles(dg.get(), "gripper_action", {N, 1}, r.gripper_action, dg_where));
    ASSIGN_OR_RETURN(Hid objects, CreateGroup(dg.get(), "object_poses", dg_where));
    for (const auto& [obj, poses] : r.object_poses_W) {
      RETURN_IF_ERROR(WritePoses(objects.get(), obj, poses, dg_where + "/object_poses"));
    }
    ASSIGN_OR_RETURN(Hid signals, CreateGroup(dg.get(), "subtask_term_signals", dg_where));
    for (const auto& [signal, values] : r.subtask_term_signals) {
      RETURN_IF_ERROR(WriteInt64s(signals.get(), signal, std::vector<int64_t>(values.begin(), values.end()),
                                  dg_where + "/subtask_term_signals"));
    }
  }

  // FLARE labels; empty = a plain task demo that is all training target.
  std::vector<int64_t> segment_kind(N, static_cast<int64_t>(SegmentKind::kTask));
  if (!r.segment_kind.empty()) segment_kind.assign(r.segment_kind.begin(), r.segment_kind.end());
  RETURN_IF_ERROR(WriteInt64s(g, "segment_kind", segment_kind, where));
  std::vector<int64_t> train_mask(N, 1);
  if (!r.train_mask.empty()) train_mask.assign(r.train_mask.begin(), r.train_mask.end());
  RETURN_IF_ERROR(WriteInt64s(g, "train_mask", train_mask, where));

  // Provenance.
  if (!r.src_demo_inds.empty()) {
    RETURN_IF_ERROR(WriteInt64s(g, "src_demo_inds", std::vector<int64_t>(r.src_demo_inds.begin(), r.src_demo_inds.end()),
                                where));
  }
  if (!r.src_demo_labels.empty()) RETURN_IF_ERROR(WriteVlenStrings(g, "src_demo_labels", r.src_demo_labels, where));

  if (demo.Close() < 0) return H5Internal(absl::StrCat("cannot close ", where));
  return absl::OkStatus();
}

bool IsDirectory(const std::string& path) {
  struct stat st;
  return ::stat(path.c_str(), &st) == 0 && S_ISDIR(st.st_mode);
}

std::string ParentDirectory(const std::string& path) {
  const size_t slash = path.find_last_of('/');
  if (slash == std::string::npos) return ".";
  if (slash == 0) return "/";
  return path.substr(0, slash);
}

// The file's bytes must be on disk before the rename publishes it, or a crash could leave a
// complete-looking name over an empty file.
absl::Status SyncFile(const std::string& path) {
  const int fd = ::open(path.c_str(), O_RDONLY);
  if (fd < 0) return absl::InternalError(absl::StrCat("cannot open ", path, " to sync: ", std::strerror(errno)));
  const int rc = ::fsync(fd);
  const int saved_errno = errno;
  ::close(fd);
  if (rc != 0) return absl::InternalError(absl::StrCat("fsync of ", path, " failed: ", std::strerror(saved_errno)));
  return absl::OkStatus();
}

}  // namespace

// ---- DatasetWriter ----------------------------------------------------------------------------

struct DatasetWriter::Impl {
  std::string path;
  std::string temp_path;
  DatasetWriterOptions opts;
  nlohmann::json env_kwargs;
  Hid file;
  Hid data_group;
  std::vector<std::string> demo_names;
  int64_t total_samples = 0;
  bool finalized = false;
  bool failed = false;  // an HDF5 write failed; the temp file's contents are not trustworthy

  ~Impl() {
    QuietHdf5();
    data_group.Close();
    file.Close();
    if (!finalized) std::remove(temp_path.c_str());
  }
};

DatasetWriter::DatasetWriter(std::unique_ptr<Impl> impl) : impl_(std::move(impl)) {}
DatasetWriter::~DatasetWriter() = default;

absl::StatusOr<std::unique_ptr<DatasetWriter>> DatasetWriter::Create(const std::string& path,
                                                                     const DatasetWriterOptions& opts) {
  QuietHdf5();
  // Options.
  if (path.empty()) return absl::InvalidArgumentError("dataset path is empty");
  if (opts.image_gzip_level < 0 || opts.image_gzip_level > 9) {
    return absl::InvalidArgumentError(absl::StrCat("image_gzip_level = ", opts.image_gzip_level, " is not in 0..9"));
  }
  if (opts.image_chunk_frames < 1) {
    return absl::InvalidArgumentError(absl::StrCat("image_chunk_frames = ", opts.image_chunk_frames, " is not >= 1"));
  }
  auto impl = std::make_unique<Impl>();
  impl->env_kwargs = nlohmann::json::parse(opts.env_kwargs_json, nullptr, /*allow_exceptions=*/false);
  if (impl->env_kwargs.is_discarded() || !impl->env_kwargs.is_object()) {
    return absl::InvalidArgumentError(
        absl::StrCat("env_kwargs_json is not a JSON object: '", opts.env_kwargs_json.substr(0, 200), "'"));
  }

  // The output path and its directory.
  if (IsDirectory(path)) return absl::InvalidArgumentError(absl::StrCat("dataset path ", path, " is a directory"));
  if (::access(path.c_str(), F_OK) == 0 && !opts.overwrite) {
    return absl::AlreadyExistsError(
        absl::StrCat("dataset ", path, " already exists; set overwrite to replace it"));
  }
  const std::string dir = ParentDirectory(path);
  if (!IsDirectory(dir)) {
    return absl::NotFoundError(absl::StrCat("directory ", dir, " for dataset ", path, " does not exist"));
  }
  if (::access(dir.c_str(), W_OK) != 0) {
    return absl::PermissionDeniedError(absl::StrCat("directory ", dir, " for dataset ", path, " is not writable"));
  }

  // The temp file; the Impl destructor removes it on any later failure.
  impl->path = path;
  impl->temp_path = absl::StrCat(path, ".tmp-", ::getpid());
  impl->opts = opts;
  Hid fapl(H5Pcreate(H5P_FILE_ACCESS), H5Pclose);
  // Strong close: closing the file also closes anything a failed write left open.
  if (!fapl.valid() || H5Pset_fclose_degree(fapl.get(), H5F_CLOSE_STRONG) < 0) {
    return H5Internal("cannot make file access properties");
  }
  impl->file = Hid(H5Fcreate(impl->temp_path.c_str(), H5F_ACC_TRUNC, H5P_DEFAULT, fapl.get()), H5Fclose);
  if (!impl->file.valid()) return H5Internal(absl::StrCat("cannot create ", impl->temp_path));
  ASSIGN_OR_RETURN(impl->data_group, CreateGroup(impl->file.get(), "data", impl->temp_path));
  return std::unique_ptr<DatasetWriter>(new DatasetWriter(std::move(impl)));
}

absl::Status DatasetWriter::AppendDemo(const EpisodeRecord& record) {
  QuietHdf5();
  Impl& s = *impl_;
  if (s.finalized) return absl::FailedPreconditionError(absl::StrCat("dataset ", s.path, " is already finalized"));
  if (s.failed) {
    return absl::FailedPreconditionError(absl::StrCat("an earlier write to ", s.temp_path, " failed; start a new writer"));
  }
  RETURN_IF_ERROR(ValidateRecord(record, s.opts.store_images));
  const std::string name = absl::StrCat("demo_", s.demo_names.size());
  absl::Status status = WriteDemo(s.data_group.get(), name, record, s.opts);
  if (!status.ok()) {
    s.failed = true;
    return status;
  }
  s.demo_names.push_back(name);
  s.total_samples += static_cast<int64_t>(record.actions.size());
  return absl::OkStatus();
}

absl::Status DatasetWriter::Finalize() {
  QuietHdf5();
  Impl& s = *impl_;
  if (s.finalized) return absl::FailedPreconditionError(absl::StrCat("dataset ", s.path, " is already finalized"));
  if (s.failed) {
    return absl::FailedPreconditionError(absl::StrCat("an earlier write to ", s.temp_path, " failed; ", s.path,
                                                      " was not written"));
  }
  // Any failure from here on leaves the temp file for the destructor to remove.
  s.failed = true;
  const hid_t data = s.data_group.get();
  RETURN_IF_ERROR(WriteInt64Attr(data, "total", s.total_samples, "data"));
  const nlohmann::json env_args = {{"env_name", s.opts.env_name}, {"type", 1}, {"env_kwargs", s.env_kwargs}};
  RETURN_IF_ERROR(WriteStringAttr(data, "env_args", env_args.dump(4), "data"));
  RETURN_IF_ERROR(WriteStringAttr(data, "task_id", s.opts.task_id, "data"));

  // Deterministic 90/10 split: every tenth demo validates.
  std::vector<std::string> train, valid;
  for (size_t i = 0; i < s.demo_names.size(); ++i) (i % 10 == 9 ? valid : train).push_back(s.demo_names[i]);
  ASSIGN_OR_RETURN(Hid mask, CreateGroup(s.file.get(), "mask", ""));
  RETURN_IF_ERROR(WriteFixedStrings(mask.get(), "train", train, "mask"));
  RETURN_IF_ERROR(WriteFixedStrings(mask.get(), "valid", valid, "mask"));
  mask.Close();

  // Flush, close, sync, publish.
  if (H5Fflush(s.file.get(), H5F_SCOPE_GLOBAL) < 0) return H5Internal(absl::StrCat("cannot flush ", s.temp_path));
  s.data_group.Close();
  if (s.file.Close() < 0) return H5Internal(absl::StrCat("cannot close ", s.temp_path));
  RETURN_IF_ERROR(SyncFile(s.temp_path));
  if (std::rename(s.temp_path.c_str(), s.path.c_str()) != 0) {
    return absl::InternalError(
        absl::StrCat("cannot rename ", s.temp_path, " to ", s.path, ": ", std::strerror(errno)));
  }
  s.failed = false;
  s.finalized = true;
  return absl::OkStatus();
}

int DatasetWriter::NumDemos() const { return static_cast<int>(impl_->demo_names.size()); }
int64_t DatasetWriter::TotalSamples() const { return impl_->total_samples; }
const std::string& DatasetWriter::path() const { return impl_->path; }
const std::string& DatasetWriter::temp_path() const { return impl_->temp_path; }

// ---- reading ----------------------------------------------------------------------------------

namespace {

absl::Status BadFile(const std::string& path, const std::string& what) {
  return absl::InvalidArgumentError(absl::StrCat("dataset ", path, ": ", what));
}

struct ArrayShape {
  std::vector<hsize_t> dims;
  H5T_class_t type_class = H5T_NO_CLASS;
  size_t type_size = 0;
  hsize_t Elements() const {
    hsize_t n = 1;
    for (hsize_t d : dims) n *= d;
    return n;
  }
};

std::string DimsString(const std::vector<hsize_t>& dims) { return absl::StrCat("(", absl::StrJoin(dims, ", "), ")"); }

// Opens dataset `name` under `loc`; INVALID_ARGUMENT naming `where/name` when it is absent.
absl::StatusOr<Hid> OpenDataset(hid_t loc, const std::string& name, const std::string& path, const std::string& where) {
  if (!LinkExists(loc, name)) return BadFile(path, absl::StrCat(where, "/", name, " is missing"));
  Hid dset(H5Dopen2(loc, name.c_str(), H5P_DEFAULT), H5Dclose);
  if (!dset.valid()) {
    return H5Error(absl::StatusCode::kInvalidArgument,
                   absl::StrCat("dataset ", path, ": ", where, "/", name, " is not a readable dataset"));
  }
  return dset;
}

absl::StatusOr<Hid> OpenGroup(hid_t loc, const std::string& name, const std::string& path, const std::string& where) {
  if (!LinkExists(loc, name)) return BadFile(path, absl::StrCat(where, "/", name, " is missing"));
  Hid group(H5Gopen2(loc, name.c_str(), H5P_DEFAULT), H5Gclose);
  if (!group.valid()) {
    return H5Error(absl::StatusCode::kInvalidArgument,
                   absl::StrCat("dataset ", path, ": ", where, "/", name, " is not a group"));
  }
  return group;
}

absl::StatusOr<ArrayShape> ShapeOf(hid_t dset, const std::string& what) {
  ArrayShape shape;
  Hid space(H5Dget_space(dset), H5Sclose);
  Hid type(H5Dget_type(dset), H5Tclose);
  if (!space.valid() || !type.valid()) return H5Error(absl::StatusCode::kDataLoss, absl::StrCat("cannot read shape of ", what));
  const int rank = H5Sget_simple_extent_ndims(space.get());
  if (rank < 0) return H5Error(absl::StatusCode::kDataLoss, absl::StrCat("cannot read rank of ", what));
  shape.dims.resize(rank);
  H5Sget_simple_extent_dims(space.get(), shape.dims.data(), nullptr);
  shape.type_class = H5Tget_class(type.get());
  shape.type_size = H5Tget_size(type.get());
  return shape;
}

// Reads the whole dataset converted to `mem_type` (HDF5 converts float32 -> double, int32 -> int64).
template <typename T>
absl::Status ReadAll(hid_t dset, hid_t mem_type, hsize_t elements, std::vector<T>* out, const std::string& what) {
  out->resize(elements);
  if (elements == 0) return absl::OkStatus();
  if (H5Dread(dset, mem_type, H5S_ALL, H5S_ALL, H5P_DEFAULT, out->data()) < 0) {
    return H5Error(absl::StatusCode::kDataLoss, absl::StrCat("cannot read ", what));
  }
  return absl::OkStatus();
}

// Reads rows [first, first + count) along dimension 0 into `out` (sized by the caller).
absl::Status ReadRows(hid_t dset, const std::vector<hsize_t>& dims, hsize_t first, hsize_t count, hid_t mem_type,
                      void* out, const std::string& what) {
  Hid file_space(H5Dget_space(dset), H5Sclose);
  std::vector<hsize_t> start(dims.size(), 0), counts = dims;
  start[0] = first;
  counts[0] = count;
  Hid mem_space(H5Screate_simple(static_cast<int>(counts.size()), counts.data(), nullptr), H5Sclose);
  if (!file_space.valid() || !mem_space.valid() ||
      H5Sselect_hyperslab(file_space.get(), H5S_SELECT_SET, start.data(), nullptr, counts.data(), nullptr) < 0 ||
      H5Dread(dset, mem_type, mem_space.get(), file_space.get(), H5P_DEFAULT, out) < 0) {
    return H5Error(absl::StatusCode::kDataLoss, absl::StrCat("cannot read rows ", first, "..", first + count - 1, " of ", what));
  }
  return absl::OkStatus();
}

absl::StatusOr<std::vector<std::string>> ReadStrings(hid_t obj, bool is_attr, const std::string& what) {
  Hid file_type(is_attr ? H5Aget_type(obj) : H5Dget_type(obj), H5Tclose);
  Hid space(is_attr ? H5Aget_space(obj) : H5Dget_space(obj), H5Sclose);
  if (!file_type.valid() || !space.valid()) return H5Error(absl::StatusCode::kDataLoss, absl::StrCat("cannot read ", what));
  if (H5Tget_class(file_type.get()) != H5T_STRING) {
    return absl::InvalidArgumentError(absl::StrCat(what, " is not a string"));
  }
  const hssize_t n = H5Sget_simple_extent_npoints(space.get());
  std::vector<std::string> out;
  if (n <= 0) return out;
  if (H5Tis_variable_str(file_type.get()) > 0) {
    Hid mem_type(H5Tcopy(H5T_C_S1), H5Tclose);
    H5Tset_size(mem_type.get(), H5T_VARIABLE);
    H5Tset_cset(mem_type.get(), H5Tget_cset(file_type.get()));
    std::vector<char*> pointers(n, nullptr);
    const herr_t rc = is_attr ? H5Aread(obj, mem_type.get(), pointers.data())
                              : H5Dread(obj, mem_type.get(), H5S_ALL, H5S_ALL, H5P_DEFAULT, pointers.data());
    if (rc < 0) return H5Error(absl::StatusCode::kDataLoss, absl::StrCat("cannot read ", what));
    for (char* p : pointers) out.emplace_back(p ? p : "");
    H5Dvlen_reclaim(mem_type.get(), space.get(), H5P_DEFAULT, pointers.data());
    return out;
  }
  const size_t width = H5Tget_size(file_type.get());
  Hid mem_type(H5Tcopy(file_type.get()), H5Tclose);
  std::vector<char> buffer(static_cast<size_t>(n) * width);
  const herr_t rc = is_attr ? H5Aread(obj, mem_type.get(), buffer.data())
                            : H5Dread(obj, mem_type.get(), H5S_ALL, H5S_ALL, H5P_DEFAULT, buffer.data());
  if (rc < 0) return H5Error(absl::StatusCode::kDataLoss, absl::StrCat("cannot read ", what));
  for (hssize_t i = 0; i < n; ++i) {
    const char* begin = buffer.data() + i * width;
    out.emplace_back(begin, strnlen(begin, width));
  }
  return out;
}

// A scalar string attribute; NOT_FOUND when absent so callers can treat it as optional.
absl::StatusOr<std::string> ReadStringAttr(hid_t obj, const char* name, const std::string& what) {
  if (H5Aexists(obj, name) <= 0) return absl::NotFoundError(absl::StrCat(what, " has no attribute ", name));
  Hid attr(H5Aopen(obj, name, H5P_DEFAULT), H5Aclose);
  if (!attr.valid()) return H5Error(absl::StatusCode::kDataLoss, absl::StrCat("cannot open ", what, ".", name));
  ASSIGN_OR_RETURN(std::vector<std::string> values, ReadStrings(attr.get(), true, absl::StrCat(what, ".", name)));
  if (values.size() != 1) return absl::InvalidArgumentError(absl::StrCat(what, ".", name, " is not a single string"));
  return values[0];
}

absl::StatusOr<int64_t> ReadInt64Attr(hid_t obj, const char* name, const std::string& what) {
  if (H5Aexists(obj, name) <= 0) return absl::NotFoundError(absl::StrCat(what, " has no attribute ", name));
  Hid attr(H5Aopen(obj, name, H5P_DEFAULT), H5Aclose);
  Hid space(H5Aget_space(attr.get()), H5Sclose);
  Hid type(H5Aget_type(attr.get()), H5Tclose);
  if (!attr.valid() || !space.valid() || !type.valid()) {
    return H5Error(absl::StatusCode::kDataLoss, absl::StrCat("cannot open ", what, ".", name));
  }
  if (H5Tget_class(type.get()) != H5T_INTEGER || H5Sget_simple_extent_npoints(space.get()) != 1) {
    return absl::InvalidArgumentError(absl::StrCat(what, ".", name, " is not a single integer"));
  }
  int64_t value = 0;
  if (H5Aread(attr.get(), H5T_NATIVE_INT64, &value) < 0) {
    return H5Error(absl::StatusCode::kDataLoss, absl::StrCat("cannot read ", what, ".", name));
  }
  return value;
}

Pose PoseFromMatrix(const double* m) {
  Eigen::Matrix3d R;
  for (int r = 0; r < 3; ++r) {
    for (int c = 0; c < 3; ++c) R(r, c) = m[4 * r + c];
  }
  Pose X;
  X.p = Eigen::Vector3d(m[3], m[7], m[11]);
  X.q = Eigen::Quaterniond(R).normalized();
  if (X.q.w() < 0) X.q.coeffs() *= -1.0;  // canonical sign, so equal rotations compare equal
  return X;
}

// Reads an (N, 4, 4) pose dataset.
absl::StatusOr<std::vector<Pose>> ReadPoses(hid_t loc, const std::string& name, hsize_t N, const std::string& path,
                                            const std::string& where) {
  const std::string what = absl::StrCat(where, "/", name);
  ASSIGN_OR_RETURN(Hid dset, OpenDataset(loc, name, path, where));
  ASSIGN_OR_RETURN(ArrayShape shape, ShapeOf(dset.get(), what));
  if (shape.dims != std::vector<hsize_t>{N, 4, 4}) {
    return BadFile(path, absl::StrCat(what, " has shape ", DimsString(shape.dims), ", expected (", N, ", 4, 4)"));
  }
  std::vector<double> data;
  RETURN_IF_ERROR(ReadAll(dset.get(), H5T_NATIVE_DOUBLE, shape.Elements(), &data, what));
  std::vector<Pose> poses(N);
  for (hsize_t t = 0; t < N; ++t) poses[t] = PoseFromMatrix(data.data() + 16 * t);
  return poses;
}

// Reads a per-step integer dataset of N elements ((N) or (N, 1)).
absl::StatusOr<std::vector<int>> ReadPerStepInts(hid_t loc, const std::string& name, hsize_t N, const std::string& path,
                                                 const std::string& where) {
  const std::string what = absl::StrCat(where, "/", name);
  ASSIGN_OR_RETURN(Hid dset, OpenDataset(loc, name, path, where));
  ASSIGN_OR_RETURN(ArrayShape shape, ShapeOf(dset.get(), what));
  if (shape.dims.empty() || shape.dims[0] != N || shape.Elements() != N) {
    return BadFile(path, absl::StrCat(what, " has shape ", DimsString(shape.dims), ", expected (", N, ")"));
  }
  std::vector<int64_t> data;
  RETURN_IF_ERROR(ReadAll(dset.get(), H5T_NATIVE_INT64, N, &data, what));
  return std::vector<int>(data.begin(), data.end());
}

absl::StatusOr<std::vector<double>> ReadPerStepDoubles(hid_t loc, const std::string& name, hsize_t N,
                                                       const std::string& path, const std::string& where) {
  const std::string what = absl::StrCat(where, "/", name);
  ASSIGN_OR_RETURN(Hid dset, OpenDataset(loc, name, path, where));
  ASSIGN_OR_RETURN(ArrayShape shape, ShapeOf(dset.get(), what));
  if (shape.dims.empty() || shape.dims[0] != N || shape.Elements() != N) {
    return BadFile(path, absl::StrCat(what, " has shape ", DimsString(shape.dims), ", expected (", N, ")"));
  }
  std::vector<double> data;
  RETURN_IF_ERROR(ReadAll(dset.get(), H5T_NATIVE_DOUBLE, N, &data, what));
  return data;
}

bool IsImageShape(const ArrayShape& shape) {
  return shape.dims.size() == 4 && shape.dims[3] == 3 && shape.type_class == H5T_INTEGER && shape.type_size == 1;
}

// Checks that every dataset in an obs group has N rows and a supported shape.
absl::Status ValidateObsGroup(hid_t demo, const std::string& group_name, hsize_t N, const std::string& path,
                              const std::string& where, std::vector<std::string>* keys) {
  const std::string group_where = absl::StrCat(where, "/", group_name);
  ASSIGN_OR_RETURN(Hid group, OpenGroup(demo, group_name, path, where));
  ASSIGN_OR_RETURN(*keys, ChildNames(group.get(), group_where));
  for (const std::string& key : *keys) {
    const std::string what = absl::StrCat(group_where, "/", key);
    ASSIGN_OR_RETURN(Hid dset, OpenDataset(group.get(), key, path, group_where));
    ASSIGN_OR_RETURN(ArrayShape shape, ShapeOf(dset.get(), what));
    const bool low_dim = (shape.dims.size() == 1 || shape.dims.size() == 2) &&
                         (shape.type_class == H5T_FLOAT || shape.type_class == H5T_INTEGER);
    if (!low_dim && !IsImageShape(shape)) {
      return BadFile(path, absl::StrCat(what, " has unsupported shape ", DimsString(shape.dims),
                                        " (expected (N, dim) numbers or (N, H, W, 3) uint8)"));
    }
    if (shape.dims[0] != N) {
      return BadFile(path, absl::StrCat(what, " has ", shape.dims[0], " rows, expected num_samples = ", N));
    }
  }
  return absl::OkStatus();
}

struct DemoInfo {
  int64_t num_samples = 0;
  bool has_datagen_info = false;
};

}  // namespace

// ---- DatasetReader ----------------------------------------------------------------------------

struct DatasetReader::Impl {
  std::string path;
  Hid file;
  Hid data_group;
  std::vector<std::string> names;  // sorted by demo index
  std::map<std::string, DemoInfo> demos;
  DatasetEnvArgs env_args;
  std::string task_id;
  int64_t total_samples = 0;

  ~Impl() {
    QuietHdf5();
    data_group.Close();
    file.Close();
  }

  absl::Status ValidateDemo(const std::string& name, DemoInfo* info) const;
  absl::Status ReadObs(hid_t demo, hsize_t N, const std::string& where, EpisodeRecord* r) const;
};

DatasetReader::DatasetReader(std::unique_ptr<Impl> impl) : impl_(std::move(impl)) {}
DatasetReader::~DatasetReader() = default;

absl::Status DatasetReader::Impl::ValidateDemo(const std::string& name, DemoInfo* info) const {
  const std::string where = absl::StrCat("data/", name);
  ASSIGN_OR_RETURN(Hid demo, OpenGroup(data_group.get(), name, path, "data"));
  absl::StatusOr<int64_t> num_samples = ReadInt64Attr(demo.get(), "num_samples", where);
  if (!num_samples.ok()) return BadFile(path, std::string(num_samples.status().message()));
  if (*num_samples < 1) return BadFile(path, absl::StrCat(where, ".num_samples = ", *num_samples, " is not >= 1"));
  const hsize_t N = static_cast<hsize_t>(*num_samples);
  // Transitions: N rows each; actions 7 wide.
  for (const char* key : {"actions", "states", "rewards", "dones"}) {
    const std::string what = absl::StrCat(where, "/", key);
    ASSIGN_OR_RETURN(Hid dset, OpenDataset(demo.get(), key, path, where));
    ASSIGN_OR_RETURN(ArrayShape shape, ShapeOf(dset.get(), what));
    if (shape.dims.empty() || shape.dims[0] != N) {
      return BadFile(path, absl::StrCat(what, " has shape ", DimsString(shape.dims), ", expected ", N,
                                        " rows (num_samples)"));
    }
    const bool per_step = std::strcmp(key, "rewards") == 0 || std::strcmp(key, "dones") == 0;
    if (per_step && shape.Elements() != N) {
      return BadFile(path, absl::StrCat(what, " has shape ", DimsString(shape.dims), ", expected (", N, ")"));
    }
    if (std::strcmp(key, "actions") == 0 && shape.dims != std::vector<hsize_t>{N, 7}) {
      return BadFile(path, absl::StrCat(what, " has shape ", DimsString(shape.dims), ", expected (", N, ", 7)"));
    }
    if (std::strcmp(key, "states") == 0 && (shape.dims.size() != 2 || shape.dims[1] == 0)) {
      return BadFile(path, absl::StrCat(what, " has shape ", DimsString(shape.dims), ", expected (", N, ", D)"));
    }
  }
  std::vector<std::string> obs_keys, next_obs_keys;
  RETURN_IF_ERROR(ValidateObsGroup(demo.get(), "obs", N, path, where, &obs_keys));
  RETURN_IF_ERROR(ValidateObsGroup(demo.get(), "next_obs", N, path, where, &next_obs_keys));
  for (const std::string& key : obs_keys) {
    if (std::find(next_obs_keys.begin(), next_obs_keys.end(), key) == next_obs_keys.end()) {
      return BadFile(path, absl::StrCat(where, "/next_obs/", key, " is missing (obs/", key, " exists)"));
    }
  }
  info->num_samples = *num_samples;
  info->has_datagen_info = LinkExists(demo.get(), "datagen_info");
  return absl::OkStatus();
}

absl::StatusOr<std::unique_ptr<DatasetReader>> DatasetReader::Open(const std::string& path) {
  QuietHdf5();
  struct stat st;
  if (::stat(path.c_str(), &st) != 0) {
    if (errno == ENOENT) return absl::NotFoundError(absl::StrCat("no dataset file at ", path));
    return absl::PermissionDeniedError(absl::StrCat("cannot stat dataset ", path, ": ", std::strerror(errno)));
  }
  if (S_ISDIR(st.st_mode)) return BadFile(path, "is a directory, not an HDF5 file");
  const htri_t is_hdf5 = H5Fis_hdf5(path.c_str());
  if (is_hdf5 == 0) {
    return BadFile(path, absl::StrCat("is not an HDF5 file (no HDF5 signature in its ", st.st_size, " bytes)"));
  }
  if (is_hdf5 < 0) return H5Error(absl::StatusCode::kDataLoss, absl::StrCat("dataset ", path, ": cannot probe the file"));

  auto impl = std::make_unique<Impl>();
  impl->path = path;
  Hid fapl(H5Pcreate(H5P_FILE_ACCESS), H5Pclose);
  H5Pset_fclose_degree(fapl.get(), H5F_CLOSE_STRONG);
  impl->file = Hid(H5Fopen(path.c_str(), H5F_ACC_RDONLY, fapl.get()), H5Fclose);
  if (!impl->file.valid()) {
    return H5Error(absl::StatusCode::kDataLoss,
                   absl::StrCat("dataset ", path, " (", st.st_size,
                                " bytes) has an HDF5 signature but cannot be opened: truncated or corrupt"));
  }
  if (!LinkExists(impl->file.get(), "data")) return BadFile(path, "has no 'data' group (not a robomimic dataset)");
  ASSIGN_OR_RETURN(impl->data_group, OpenGroup(impl->file.get(), "data", path, ""));
  const hid_t data = impl->data_group.get();

  // env_args.
  absl::StatusOr<std::string> env_args_json = ReadStringAttr(data, "env_args", "data");
  if (!env_args_json.ok()) return BadFile(path, std::string(env_args_json.status().message()));
  const nlohmann::json env_args = nlohmann::json::parse(*env_args_json, nullptr, /*allow_exceptions=*/false);
  if (env_args.is_discarded() || !env_args.is_object()) {
    return BadFile(path, absl::StrCat("data.env_args is not a JSON object: '", env_args_json->substr(0, 200), "'"));
  }
  if (!env_args.contains("env_name") || !env_args["env_name"].is_string()) {
    return BadFile(path, "data.env_args has no string env_name");
  }
  if (!env_args.contains("type") || !env_args["type"].is_number_integer()) {
    return BadFile(path, "data.env_args has no integer type");
  }
  if (!env_args.contains("env_kwargs") || !env_args["env_kwargs"].is_object()) {
    return BadFile(path, "data.env_args has no env_kwargs object");
  }
  impl->env_args.env_name = env_args["env_name"].get<std::string>();
  impl->env_args.type = env_args["type"].get<int>();
  impl->env_args.env_kwargs_json = env_args["env_kwargs"].dump();
  absl::StatusOr<std::string> task_id = ReadStringAttr(data, "task_id", "data");
  if (task_id.ok()) {
    impl->task_id = *task_id;
  } else if (!absl::IsNotFound(task_id.status())) {
    return BadFile(path, std::string(task_id.status().message()));
  }

  // Demos, sorted by index.
  ASSIGN_OR_RETURN(std::vector<std::string> children, ChildNames(data, "data"));
  std::vector<std::pair<int64_t, std::string>> indexed;
  for (const std::string& child : children) {
    int64_t index = 0;
    if (absl::StartsWith(child, "demo_") && absl::SimpleAtoi(child.substr(5), &index)) indexed.emplace_back(index, child);
  }
  std::sort(indexed.begin(), indexed.end());
  int64_t sum_samples = 0;
  for (const auto& [index, name] : indexed) {
    DemoInfo info;
    RETURN_IF_ERROR(impl->ValidateDemo(name, &info));
    sum_samples += info.num_samples;
    impl->names.push_back(name);
    impl->demos[name] = info;
  }
  absl::StatusOr<int64_t> total = ReadInt64Attr(data, "total", "data");
  if (!total.ok()) return BadFile(path, std::string(total.status().message()));
  if (*total != sum_samples) {
    return BadFile(path, absl::StrCat("data.total = ", *total, " but the demos' num_samples sum to ", sum_samples));
  }
  impl->total_samples = *total;
  return std::unique_ptr<DatasetReader>(new DatasetReader(std::move(impl)));
}

int DatasetReader::NumDemos() const { return static_cast<int>(impl_->names.size()); }
const std::vector<std::string>& DatasetReader::DemoNames() const { return impl_->names; }
const DatasetEnvArgs& DatasetReader::EnvArgs() const { return impl_->env_args; }
const std::string& DatasetReader::TaskId() const { return impl_->task_id; }
int64_t DatasetReader::TotalSamples() const { return impl_->total_samples; }

absl::StatusOr<bool> DatasetReader::HasDatagenInfo(const std::string& name) const {
  auto it = impl_->demos.find(name);
  if (it == impl_->demos.end()) return absl::NotFoundError(absl::StrCat("dataset ", impl_->path, " has no demo ", name));
  return it->second.has_datagen_info;
}

absl::StatusOr<std::vector<std::string>> DatasetReader::Mask(const std::string& split) const {
  QuietHdf5();
  const std::string link = absl::StrCat("mask/", split);
  if (!LinkExists(impl_->file.get(), "mask") || !LinkExists(impl_->file.get(), link)) {
    return absl::NotFoundError(absl::StrCat("dataset ", impl_->path, " has no ", link));
  }
  Hid dset(H5Dopen2(impl_->file.get(), link.c_str(), H5P_DEFAULT), H5Dclose);
  if (!dset.valid()) return H5Error(absl::StatusCode::kInvalidArgument, absl::StrCat("dataset ", impl_->path, ": cannot open ", link));
  return ReadStrings(dset.get(), false, link);
}

absl::Status DatasetReader::Impl::ReadObs(hid_t demo, hsize_t N, const std::string& where, EpisodeRecord* r) const {
  const std::string obs_where = where + "/obs", next_where = where + "/next_obs";
  ASSIGN_OR_RETURN(Hid obs, OpenGroup(demo, "obs", path, where));
  ASSIGN_OR_RETURN(Hid next_obs, OpenGroup(demo, "next_obs", path, where));
  ASSIGN_OR_RETURN(std::vector<std::string> keys, ChildNames(obs.get(), obs_where));
  for (const std::string& key : keys) {
    ASSIGN_OR_RETURN(Hid dset, OpenDataset(obs.get(), key, path, obs_where));
    ASSIGN_OR_RETURN(Hid next_dset, OpenDataset(next_obs.get(), key, path, next_where));
    ASSIGN_OR_RETURN(ArrayShape shape, ShapeOf(dset.get(), obs_where + "/" + key));
    ASSIGN_OR_RETURN(ArrayShape next_shape, ShapeOf(next_dset.get(), next_where + "/" + key));
    if (next_shape.dims != shape.dims) {
      return BadFile(path, absl::StrCat(next_where, "/", key, " has shape ", DimsString(next_shape.dims), ", but obs/",
                                        key, " has ", DimsString(shape.dims)));
    }
    if (IsImageShape(shape)) {
      const int H = static_cast<int>(shape.dims[1]), W = static_cast<int>(shape.dims[2]);
      const size_t frame_bytes = static_cast<size_t>(H) * W * 3;
      // Read chunk-sized slabs: whole compressed chunks, without holding all frames twice.
      hsize_t slab_frames = N;
      Hid dcpl(H5Dget_create_plist(dset.get()), H5Pclose);
      hsize_t chunk[4] = {0, 0, 0, 0};
      if (dcpl.valid() && H5Pget_layout(dcpl.get()) == H5D_CHUNKED && H5Pget_chunk(dcpl.get(), 4, chunk) == 4) {
        slab_frames = std::max<hsize_t>(chunk[0], 1);
      }
      std::vector<uint8_t> slab;
      for (hsize_t first = 0; first < N; first += slab_frames) {
        const hsize_t count = std::min(slab_frames, N - first);
        slab.resize(count * frame_bytes);
        RETURN_IF_ERROR(ReadRows(dset.get(), shape.dims, first, count, H5T_NATIVE_UINT8, slab.data(), obs_where + "/" + key));
        for (hsize_t i = 0; i < count; ++i) {
          sim::Image& image = r->observations[first + i].images[key];
          image.width_px = W;
          image.height_px = H;
          image.rgb.assign(slab.begin() + i * frame_bytes, slab.begin() + (i + 1) * frame_bytes);
        }
      }
      sim::Image& last = r->observations[N].images[key];
      last.width_px = W;
      last.height_px = H;
      last.rgb.resize(frame_bytes);
      RETURN_IF_ERROR(ReadRows(next_dset.get(), shape.dims, N - 1, 1, H5T_NATIVE_UINT8, last.rgb.data(), next_where + "/" + key));
      continue;
    }
    const hsize_t dim = shape.dims.size() == 2 ? shape.dims[1] : 1;
    std::vector<double> data;
    RETURN_IF_ERROR(ReadAll(dset.get(), H5T_NATIVE_DOUBLE, N * dim, &data, obs_where + "/" + key));
    for (hsize_t t = 0; t < N; ++t) {
      r->observations[t].low_dim[key].assign(data.begin() + t * dim, data.begin() + (t + 1) * dim);
    }
    std::vector<double>& last = r->observations[N].low_dim[key];
    last.resize(dim);
    RETURN_IF_ERROR(ReadRows(next_dset.get(), shape.dims, N - 1, 1, H5T_NATIVE_DOUBLE, last.data(), next_where + "/" + key));
  }
  return absl::OkStatus();
}

absl::StatusOr<EpisodeRecord> DatasetReader::ReadDemo(const std::string& name) const {
  QuietHdf5();
  const Impl& s = *impl_;
  auto it = s.demos.find(name);
  if (it == s.demos.end()) {
    return absl::NotFoundError(absl::StrCat("dataset ", s.path, " has no demo ", name, " (it has ", s.names.size(), ")"));
  }
  const hsize_t N = static_cast<hsize_t>(it->second.num_samples);
  const std::string where = absl::StrCat("data/", name);
  ASSIGN_OR_RETURN(Hid demo, OpenGroup(s.data_group.get(), name, s.path, "data"));
  const hid_t g = demo.get();
  EpisodeRecord r;

  // Attributes; model_file and success are optional in foreign files.
  absl::StatusOr<std::string> model = ReadStringAttr(g, "model_file", where);
  if (model.ok()) {
    r.model_xml = *std::move(model);
  } else if (!absl::IsNotFound(model.status())) {
    return BadFile(s.path, std::string(model.status().message()));
  }
  absl::StatusOr<int64_t> success = ReadInt64Attr(g, "success", where);
  if (success.ok()) {
    r.success = *success != 0;
  } else if (!absl::IsNotFound(success.status())) {
    return BadFile(s.path, std::string(success.status().message()));
  }

  // Transitions.
  {
    ASSIGN_OR_RETURN(Hid dset, OpenDataset(g, "actions", s.path, where));
    std::vector<double> data;
    RETURN_IF_ERROR(ReadAll(dset.get(), H5T_NATIVE_DOUBLE, N * 7, &data, where + "/actions"));
    r.actions.resize(N);
    for (hsize_t t = 0; t < N; ++t) std::copy_n(data.begin() + 7 * t, 7, r.actions[t].begin());
  }
  {
    ASSIGN_OR_RETURN(Hid dset, OpenDataset(g, "states", s.path, where));
    ASSIGN_OR_RETURN(ArrayShape shape, ShapeOf(dset.get(), where + "/states"));
    const hsize_t D = shape.dims[1];
    std::vector<double> data;
    RETURN_IF_ERROR(ReadAll(dset.get(), H5T_NATIVE_DOUBLE, N * D, &data, where + "/states"));
    r.states.resize(N);
    for (hsize_t t = 0; t < N; ++t) r.states[t].assign(data.begin() + D * t, data.begin() + D * (t + 1));
  }
  ASSIGN_OR_RETURN(r.rewards, ReadPerStepDoubles(g, "rewards", N, s.path, where));
  ASSIGN_OR_RETURN(r.dones, ReadPerStepInts(g, "dones", N, s.path, where));

  // Observations: obs[0..N) and the last next_obs; time from the recorded states' first column.
  r.observations.resize(N + 1);
  RETURN_IF_ERROR(s.ReadObs(g, N, where, &r));
  for (hsize_t t = 0; t <= N; ++t) {
    r.observations[t].step = static_cast<int>(t);
    r.observations[t].time_s = t < N ? r.states[t][0] : r.states[N - 1][0] + sim::kControlPeriod_s;
  }

  // datagen_info.
  if (it->second.has_datagen_info) {
    const std::string dg_where = where + "/datagen_info";
    ASSIGN_OR_RETURN(Hid dg, OpenGroup(g, "datagen_info", s.path, where));
    ASSIGN_OR_RETURN(r.eef_pose_W, ReadPoses(dg.get(), "eef_pose", N, s.path, dg_where));
    ASSIGN_OR_RETURN(r.target_pose_W, ReadPoses(dg.get(), "target_pose", N, s.path, dg_where));
    ASSIGN_OR_RETURN(r.gripper_action, ReadPerStepDoubles(dg.get(), "gripper_action", N, s.path, dg_where));
    if (LinkExists(dg.get(), "object_poses")) {
      const std::string obj_where = dg_where + "/object_poses";
      ASSIGN_OR_RETURN(Hid objects, OpenGroup(dg.get(), "object_poses", s.path, dg_where));
      ASSIGN_OR_RETURN(std::vector<std::string> names, ChildNames(objects.get(), obj_where));
      for (const std::string& obj : names) {
        ASSIGN_OR_RETURN(r.object_poses_W[obj], ReadPoses(objects.get(), obj, N, s.path, obj_where));
      }
    }
    if (LinkExists(dg.get(), "subtask_term_signals")) {
      const std::string sig_where = dg_where + "/subtask_term_signals";
      ASSIGN_OR_RETURN(Hid signals, OpenGroup(dg.get(), "subtask_term_signals", s.path, dg_where));
      ASSIGN_OR_RETURN(std::vector<std::string> names, ChildNames(signals.get(), sig_where));
      for (const std::string& signal : names) {
        ASSIGN_OR_RETURN(r.subtask_term_signals[signal], ReadPerStepInts(signals.get(), signal, N, s.path, sig_where));
      }
    }
  }

  // FLARE labels; foreign files get the writer's defaults.
  if (LinkExists(g, "segment_kind")) {
    ASSIGN_OR_RETURN(r.segment_kind, ReadPerStepInts(g, "segment_kind", N, s.path, where));
  } else {
    r.segment_kind.assign(N, static_cast<int>(SegmentKind::kTask));
  }
  if (LinkExists(g, "train_mask")) {
    ASSIGN_OR_RETURN(r.train_mask, ReadPerStepInts(g, "train_mask", N, s.path, where));
  } else {
    r.train_mask.assign(N, 1);
  }

  // Provenance. MimicGen stores src_demo_labels as per-step integers; those come back as decimal strings.
  if (LinkExists(g, "src_demo_inds")) {
    ASSIGN_OR_RETURN(Hid dset, OpenDataset(g, "src_demo_inds", s.path, where));
    ASSIGN_OR_RETURN(ArrayShape shape, ShapeOf(dset.get(), where + "/src_demo_inds"));
    std::vector<int64_t> data;
    RETURN_IF_ERROR(ReadAll(dset.get(), H5T_NATIVE_INT64, shape.Elements(), &data, where + "/src_demo_inds"));
    r.src_demo_inds.assign(data.begin(), data.end());
  }
  if (LinkExists(g, "src_demo_labels")) {
    const std::string what = where + "/src_demo_labels";
    ASSIGN_OR_RETURN(Hid dset, OpenDataset(g, "src_demo_labels", s.path, where));
    ASSIGN_OR_RETURN(ArrayShape shape, ShapeOf(dset.get(), what));
    if (shape.type_class == H5T_STRING) {
      ASSIGN_OR_RETURN(r.src_demo_labels, ReadStrings(dset.get(), false, what));
    } else {
      std::vector<int64_t> data;
      RETURN_IF_ERROR(ReadAll(dset.get(), H5T_NATIVE_INT64, shape.Elements(), &data, what));
      for (int64_t v : data) r.src_demo_labels.push_back(absl::StrCat(v));
    }
  }
  return r;
}

}  // namespace flare::data
