// The safetensors file format (https://github.com/huggingface/safetensors), read and written without
// any tensor library: an 8-byte little-endian header length N, N bytes of JSON mapping each tensor name
// to {"dtype", "shape", "data_offsets": [begin, end]} (offsets relative to the end of the header), an
// optional "__metadata__" object of string values, then the raw little-endian tensor bytes.
//
// The reader validates every field: header length within the file, JSON an object, known dtypes,
// non-negative shapes, offsets in range, byte counts equal to the product of the shape times the
// element size, and tensors neither overlapping nor leaving holes (the format's own rules).
#pragma once

#include <cstdint>
#include <map>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "core/common/file_io.h"

namespace flare::policy {

enum class DType { kF64, kF32, kF16, kBF16, kI64, kI32, kI16, kI8, kU8, kBool };
const char* DTypeName(DType dtype);  // the format's spelling: "F32", "BF16", ...
int DTypeSize(DType dtype);          // bytes per element
// INVALID_ARGUMENT for a name the format does not define.
absl::StatusOr<DType> ParseDType(const std::string& name);

// One tensor: dtype, shape and its raw little-endian bytes (row-major).
struct RawTensor {
  DType dtype = DType::kF32;
  std::vector<int64_t> shape;
  std::vector<uint8_t> data;

  int64_t NumElements() const;
  // A float32 tensor from values; INVALID_ARGUMENT when shape and size disagree.
  static absl::StatusOr<RawTensor> FromF32(std::vector<int64_t> shape, const std::vector<float>& values);
  // The values converted to float32 (F32, F64, F16 and BF16); INVALID_ARGUMENT for other dtypes.
  absl::StatusOr<std::vector<float>> ToF32() const;
};

struct SafetensorsFile {
  std::map<std::string, RawTensor> tensors;       // sorted by name
  std::map<std::string, std::string> metadata;    // "__metadata__"
};

// Parses a whole file's bytes; `source` names it in messages. INVALID_ARGUMENT for every malformed case,
// the message naming the tensor and field (e.g. "tensor 'w': data_offsets [0, 12] hold 12 bytes but
// shape [2, 2] of F32 needs 16").
absl::StatusOr<SafetensorsFile> ParseSafetensors(const std::string& bytes, const std::string& source = "buffer");
// NOT_FOUND when the file is missing; otherwise as ParseSafetensors.
absl::StatusOr<SafetensorsFile> ReadSafetensors(const std::string& path);

// Serialises with tensors in name order, the header padded with spaces to a multiple of 8 bytes.
// INVALID_ARGUMENT when a tensor's bytes do not match its shape or a name is empty or "__metadata__".
absl::StatusOr<std::string> SerializeSafetensors(const SafetensorsFile& file);
// Writes to `<path>.tmp-<pid>` then renames it over `path`.
absl::Status WriteSafetensors(const std::string& path, const SafetensorsFile& file);

// Writes `contents` to `path` atomically (temp file, then rename).
using ::flare::WriteFileAtomically;  // core/common/file_io.h
// NOT_FOUND when missing, INTERNAL when unreadable.
absl::StatusOr<std::string> ReadFileToString(const std::string& path);

}  // namespace flare::policy
