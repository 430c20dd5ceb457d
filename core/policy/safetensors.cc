#include "core/policy/safetensors.h"

#include <unistd.h>

#include <algorithm>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <limits>
#include <sstream>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"
#include "nlohmann/json.hpp"

namespace flare::policy {
namespace {

using json = nlohmann::json;

// The format is little-endian; this library only runs on little-endian hosts (x86-64, aarch64).
static_assert(__BYTE_ORDER__ == __ORDER_LITTLE_ENDIAN__, "safetensors I/O assumes a little-endian host");

// Header sizes above this are rejected (the reference implementation's limit is 100 MB).
constexpr uint64_t kMaxHeaderBytes = 100'000'000;

std::string ShapeString(const std::vector<int64_t>& shape) {
  return absl::StrCat("[", absl::StrJoin(shape, ", "), "]");
}

float HalfToFloat(uint16_t h) {
  const uint32_t sign = (h & 0x8000u) << 16;
  uint32_t exp = (h >> 10) & 0x1f;
  uint32_t mant = h & 0x3ff;
  uint32_t bits;
  if (exp == 0) {
    if (mant == 0) {
      bits = sign;
    } else {  // subnormal: renormalise
      exp = 127 - 15 + 1;
      while ((mant & 0x400) == 0) {
        mant <<= 1;
        --exp;
      }
      mant &= 0x3ff;
      bits = sign | (exp << 23) | (mant << 13);
    }
  } else if (exp == 0x1f) {
    bits = sign | 0x7f800000u | (mant << 13);
  } else {
    bits = sign | ((exp + 127 - 15) << 23) | (mant << 13);
  }
  float f;
  std::memcpy(&f, &bits, 4);
  return f;
}

}  // namespace

const char* DTypeName(DType dtype) {
  switch (dtype) {
    case DType::kF64: return "F64";
    case DType::kF32: return "F32";
    case DType::kF16: return "F16";
    case DType::kBF16: return "BF16";
    case DType::kI64: return "I64";
    case DType::kI32: return "I32";
    case DType::kI16: return "I16";
    case DType::kI8: return "I8";
    case DType::kU8: return "U8";
    case DType::kBool: return "BOOL";
  }
  return "?";
}

int DTypeSize(DType dtype) {
  switch (dtype) {
    case DType::kF64: case DType::kI64: return 8;
    case DType::kF32: case DType::kI32: return 4;
    case DType::kF16: case DType::kBF16: case DType::kI16: return 2;
    case DType::kI8: case DType::kU8: case DType::kBool: return 1;
  }
  return 1;
}

absl::StatusOr<DType> ParseDType(const std::string& name) {
  for (DType d : {DType::kF64, DType::kF32, DType::kF16, DType::kBF16, DType::kI64, DType::kI32, DType::kI16,
                  DType::kI8, DType::kU8, DType::kBool}) {
    if (name == DTypeName(d)) return d;
  }
  return absl::InvalidArgumentError(absl::StrCat("unknown dtype '", name, "'"));
}

int64_t RawTensor::NumElements() const {
  int64_t n = 1;
  for (int64_t d : shape) n *= d;
  return n;
}

absl::StatusOr<RawTensor> RawTensor::FromF32(std::vector<int64_t> shape, const std::vector<float>& values) {
  RawTensor t;
  t.dtype = DType::kF32;
  t.shape = std::move(shape);
  for (int64_t d : t.shape) {
    if (d < 0) return absl::InvalidArgumentError(absl::StrCat("negative dimension in shape ", ShapeString(t.shape)));
  }
  if (t.NumElements() != static_cast<int64_t>(values.size())) {
    return absl::InvalidArgumentError(absl::StrCat("shape ", ShapeString(t.shape), " holds ", t.NumElements(),
                                                   " elements but ", values.size(), " values were given"));
  }
  t.data.resize(values.size() * 4);
  if (!values.empty()) std::memcpy(t.data.data(), values.data(), t.data.size());
  return t;
}

absl::StatusOr<std::vector<float>> RawTensor::ToF32() const {
  const int64_t n = NumElements();
  if (static_cast<int64_t>(data.size()) != n * DTypeSize(dtype)) {
    return absl::InvalidArgumentError(absl::StrCat("tensor of shape ", ShapeString(shape), " has ", data.size(),
                                                   " bytes, expected ", n * DTypeSize(dtype)));
  }
  std::vector<float> out(n);
  switch (dtype) {
    case DType::kF32:
      if (n) std::memcpy(out.data(), data.data(), n * 4);
      break;
    case DType::kF64:
      for (int64_t i = 0; i < n; ++i) {
        double v;
        std::memcpy(&v, data.data() + 8 * i, 8);
        out[i] = static_cast<float>(v);
      }
      break;
    case DType::kF16:
      for (int64_t i = 0; i < n; ++i) {
        uint16_t h;
        std::memcpy(&h, data.data() + 2 * i, 2);
        out[i] = HalfToFloat(h);
      }
      break;
    case DType::kBF16:
      for (int64_t i = 0; i < n; ++i) {
        uint16_t h;
        std::memcpy(&h, data.data() + 2 * i, 2);
        const uint32_t bits = static_cast<uint32_t>(h) << 16;
        std::memcpy(&out[i], &bits, 4);
      }
      break;
    default:
      return absl::InvalidArgumentError(
          absl::StrCat("cannot convert dtype ", DTypeName(dtype), " to F32 (floating dtypes only)"));
  }
  return out;
}

absl::StatusOr<SafetensorsFile> ParseSafetensors(const std::string& bytes, const std::string& source) {
  auto bad = [&](const std::string& what) { return absl::InvalidArgumentError(absl::StrCat(source, ": ", what)); };
  if (bytes.size() < 8) {
    return bad(absl::StrCat("file has ", bytes.size(), " bytes, fewer than the 8-byte header length"));
  }
  uint64_t header_len = 0;
  std::memcpy(&header_len, bytes.data(), 8);
  if (header_len > kMaxHeaderBytes) return bad(absl::StrCat("header length ", header_len, " exceeds the limit"));
  if (header_len > bytes.size() - 8) {
    return bad(absl::StrCat("header length ", header_len, " runs past the end of the file (", bytes.size() - 8,
                            " bytes after the length)"));
  }
  const std::string header_text = bytes.substr(8, header_len);
  json header;
  try {
    header = json::parse(header_text);
  } catch (const json::exception& e) {
    return bad(absl::StrCat("header is not valid JSON: ", e.what()));
  }
  if (!header.is_object()) return bad("header JSON is not an object");
  const uint64_t data_len = bytes.size() - 8 - header_len;
  const char* data = bytes.data() + 8 + header_len;

  SafetensorsFile out;
  struct Span {
    uint64_t begin, end;
    std::string name;
  };
  std::vector<Span> spans;
  for (auto it = header.begin(); it != header.end(); ++it) {
    const std::string& name = it.key();
    const json& v = it.value();
    if (name == "__metadata__") {
      if (!v.is_object()) return bad("__metadata__ is not an object");
      for (auto m = v.begin(); m != v.end(); ++m) {
        if (!m.value().is_string()) return bad(absl::StrCat("__metadata__ value '", m.key(), "' is not a string"));
        out.metadata[m.key()] = m.value().get<std::string>();
      }
      continue;
    }
    auto tbad = [&](const std::string& what) { return bad(absl::StrCat("tensor '", name, "': ", what)); };
    if (name.empty()) return bad("a tensor has an empty name");
    if (!v.is_object()) return tbad("entry is not an object");
    for (auto f = v.begin(); f != v.end(); ++f) {
      if (f.key() != "dtype" && f.key() != "shape" && f.key() != "data_offsets") {
        return tbad(absl::StrCat("unknown field '", f.key(), "'"));
      }
    }
    if (!v.contains("dtype") || !v["dtype"].is_string()) return tbad("missing or non-string dtype");
    auto dtype = ParseDType(v["dtype"].get<std::string>());
    if (!dtype.ok()) return tbad(std::string(dtype.status().message()));
    if (!v.contains("shape") || !v["shape"].is_array()) return tbad("missing or non-array shape");
    RawTensor t;
    t.dtype = *dtype;
    uint64_t n_elem = 1;
    for (const json& d : v["shape"]) {
      if (!d.is_number_integer() || d.get<int64_t>() < 0) return tbad(absl::StrCat("bad dimension ", d.dump()));
      const uint64_t dim = d.get<uint64_t>();
      if (dim != 0 && n_elem > std::numeric_limits<uint64_t>::max() / 16 / dim) return tbad("shape overflows");
      n_elem *= dim;
      t.shape.push_back(static_cast<int64_t>(dim));
    }
    if (!v.contains("data_offsets") || !v["data_offsets"].is_array() || v["data_offsets"].size() != 2) {
      return tbad("data_offsets must be an array [begin, end]");
    }
    const json& b = v["data_offsets"][0];
    const json& e = v["data_offsets"][1];
    if (!b.is_number_integer() || !e.is_number_integer() || b.get<int64_t>() < 0 || e.get<int64_t>() < 0) {
      return tbad(absl::StrCat("data_offsets ", v["data_offsets"].dump(), " are not non-negative integers"));
    }
    const uint64_t begin = b.get<uint64_t>(), end = e.get<uint64_t>();
    if (begin > end) return tbad(absl::StrCat("data_offsets [", begin, ", ", end, "] end before they begin"));
    if (end > data_len) {
      return tbad(absl::StrCat("data_offsets [", begin, ", ", end, "] run past the data section (", data_len,
                               " bytes)"));
    }
    const uint64_t need = n_elem * DTypeSize(t.dtype);
    if (end - begin != need) {
      return tbad(absl::StrCat("data_offsets [", begin, ", ", end, "] hold ", end - begin, " bytes but shape ",
                               ShapeString(t.shape), " of ", DTypeName(t.dtype), " needs ", need));
    }
    t.data.assign(data + begin, data + end);
    spans.push_back({begin, end, name});
    out.tensors.emplace(name, std::move(t));
  }
  // The data section is exactly covered by the tensors, in some order, without overlap.
  std::sort(spans.begin(), spans.end(), [](const Span& a, const Span& b) { return a.begin < b.begin; });
  uint64_t cursor = 0;
  for (const Span& s : spans) {
    if (s.begin < cursor) return bad(absl::StrCat("tensor '", s.name, "' overlaps the tensor before it"));
    if (s.begin > cursor) return bad(absl::StrCat("a hole of ", s.begin - cursor, " bytes precedes tensor '", s.name, "'"));
    cursor = s.end;
  }
  if (cursor != data_len) {
    return bad(absl::StrCat(data_len - cursor, " trailing bytes after the last tensor"));
  }
  return out;
}

absl::StatusOr<std::string> ReadFileToString(const std::string& path) {
  std::error_code ec;
  if (!std::filesystem::exists(path, ec)) return absl::NotFoundError(absl::StrCat("no file at ", path));
  std::ifstream in(path, std::ios::binary);
  if (!in) return absl::InternalError(absl::StrCat("cannot open ", path));
  std::ostringstream ss;
  ss << in.rdbuf();
  if (in.bad()) return absl::InternalError(absl::StrCat("error reading ", path));
  return ss.str();
}

absl::StatusOr<SafetensorsFile> ReadSafetensors(const std::string& path) {
  auto bytes = ReadFileToString(path);
  if (!bytes.ok()) return bytes.status();
  return ParseSafetensors(*bytes, path);
}

absl::StatusOr<std::string> SerializeSafetensors(const SafetensorsFile& file) {
  json header = json::object();
  if (!file.metadata.empty()) {
    json meta = json::object();
    for (const auto& [k, v] : file.metadata) meta[k] = v;
    header["__metadata__"] = meta;
  }
  uint64_t offset = 0;
  for (const auto& [name, t] : file.tensors) {
    if (name.empty() || name == "__metadata__") {
      return absl::InvalidArgumentError(absl::StrCat("invalid tensor name '", name, "'"));
    }
    for (int64_t d : t.shape) {
      if (d < 0) return absl::InvalidArgumentError(absl::StrCat("tensor '", name, "': negative dimension"));
    }
    const uint64_t need = static_cast<uint64_t>(t.NumElements()) * DTypeSize(t.dtype);
    if (t.data.size() != need) {
      return absl::InvalidArgumentError(absl::StrCat("tensor '", name, "' has ", t.data.size(), " bytes but shape ",
                                                     ShapeString(t.shape), " of ", DTypeName(t.dtype), " needs ",
                                                     need));
    }
    header[name] = {{"dtype", DTypeName(t.dtype)}, {"shape", t.shape}, {"data_offsets", {offset, offset + need}}};
    offset += need;
  }
  std::string text = header.dump();
  while (text.size() % 8 != 0) text.push_back(' ');
  std::string out;
  out.reserve(8 + text.size() + offset);
  const uint64_t len = text.size();
  out.append(reinterpret_cast<const char*>(&len), 8);
  out += text;
  for (const auto& [name, t] : file.tensors) out.append(reinterpret_cast<const char*>(t.data.data()), t.data.size());
  return out;
}


absl::Status WriteSafetensors(const std::string& path, const SafetensorsFile& file) {
  auto bytes = SerializeSafetensors(file);
  if (!bytes.ok()) return bytes.status();
  return WriteFileAtomically(path, *bytes);
}

}  // namespace flare::policy
