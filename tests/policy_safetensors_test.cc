// safetensors reader and writer: round trip and every malformed case the reader must reject.
#include "core/policy/safetensors.h"

#include <gmock/gmock.h>
#include <gtest/gtest.h>
#include <unistd.h>

#include <cstring>
#include <filesystem>

namespace flare::policy {
namespace {

using ::testing::HasSubstr;

// A file from a raw header string and a data section.
std::string Build(const std::string& header, const std::string& data) {
  std::string out(8, '\0');
  const uint64_t n = header.size();
  std::memcpy(out.data(), &n, 8);
  return out + header + data;
}

SafetensorsFile Sample() {
  SafetensorsFile f;
  f.tensors["a"] = *RawTensor::FromF32({2, 3}, {1, 2, 3, 4, 5, 6});
  f.tensors["b.bias"] = *RawTensor::FromF32({3}, {-1.5f, 0.25f, 1e-7f});
  RawTensor i;
  i.dtype = DType::kI64;
  i.shape = {2};
  i.data.resize(16);
  const int64_t v[2] = {7, -9};
  std::memcpy(i.data.data(), v, 16);
  f.tensors["step"] = i;
  f.metadata["format"] = "pt";
  return f;
}

TEST(SafetensorsTest, RoundTripKeepsTensorsAndMetadata) {
  const SafetensorsFile f = Sample();
  auto bytes = SerializeSafetensors(f);
  ASSERT_TRUE(bytes.ok()) << bytes.status();
  uint64_t header_len;
  std::memcpy(&header_len, bytes->data(), 8);
  EXPECT_EQ(header_len % 8, 0u);
  auto back = ParseSafetensors(*bytes);
  ASSERT_TRUE(back.ok()) << back.status();
  ASSERT_EQ(back->tensors.size(), 3u);
  for (const auto& [name, t] : f.tensors) {
    const RawTensor& u = back->tensors.at(name);
    EXPECT_EQ(u.dtype, t.dtype) << name;
    EXPECT_EQ(u.shape, t.shape) << name;
    EXPECT_EQ(u.data, t.data) << name;
  }
  EXPECT_EQ(back->metadata.at("format"), "pt");
}

TEST(SafetensorsTest, FileRoundTripIsAtomicAndReadable) {
  const std::string dir = ::testing::TempDir() + "/st_rt_" + std::to_string(getpid());
  std::filesystem::create_directories(dir);
  const std::string path = dir + "/x.safetensors";
  ASSERT_TRUE(WriteSafetensors(path, Sample()).ok());
  for (const auto& e : std::filesystem::directory_iterator(dir)) {
    EXPECT_EQ(e.path().filename(), "x.safetensors") << "temp file left behind";
  }
  auto back = ReadSafetensors(path);
  ASSERT_TRUE(back.ok()) << back.status();
  EXPECT_EQ(*back->tensors.at("a").ToF32(), std::vector<float>({1, 2, 3, 4, 5, 6}));
}

TEST(SafetensorsTest, MissingFileIsNotFound) {
  EXPECT_EQ(ReadSafetensors("/nonexistent/x.safetensors").status().code(), absl::StatusCode::kNotFound);
}

TEST(SafetensorsTest, ConvertsHalfAndBfloat16) {
  RawTensor h;
  h.dtype = DType::kF16;
  h.shape = {3};
  const uint16_t hv[3] = {0x3c00, 0xc000, 0x3555};  // 1, -2, ~0.3333
  h.data.resize(6);
  std::memcpy(h.data.data(), hv, 6);
  auto f = h.ToF32();
  ASSERT_TRUE(f.ok());
  EXPECT_FLOAT_EQ((*f)[0], 1.0f);
  EXPECT_FLOAT_EQ((*f)[1], -2.0f);
  EXPECT_NEAR((*f)[2], 1.0f / 3, 1e-3);
  RawTensor b;
  b.dtype = DType::kBF16;
  b.shape = {1};
  const uint16_t bv = 0x4040;  // 3.0
  b.data.resize(2);
  std::memcpy(b.data.data(), &bv, 2);
  EXPECT_FLOAT_EQ((*b.ToF32())[0], 3.0f);
}

void ExpectInvalid(const std::string& bytes, const std::string& substring) {
  auto r = ParseSafetensors(bytes, "f.safetensors");
  ASSERT_FALSE(r.ok()) << "accepted: " << substring;
  EXPECT_EQ(r.status().code(), absl::StatusCode::kInvalidArgument) << r.status();
  EXPECT_THAT(std::string(r.status().message()), HasSubstr(substring));
  EXPECT_THAT(std::string(r.status().message()), HasSubstr("f.safetensors"));
}

TEST(SafetensorsTest, RejectsFileShorterThanLength) { ExpectInvalid("abc", "fewer than the 8-byte"); }

TEST(SafetensorsTest, RejectsHeaderLengthPastEnd) {
  std::string b = Build("{}", "");
  const uint64_t n = 1000;
  std::memcpy(b.data(), &n, 8);
  ExpectInvalid(b, "runs past the end");
}

TEST(SafetensorsTest, RejectsHeaderThatIsNotJson) { ExpectInvalid(Build("{not json", ""), "not valid JSON"); }

TEST(SafetensorsTest, RejectsHeaderThatIsNotAnObject) { ExpectInvalid(Build("[1, 2]", ""), "not an object"); }

TEST(SafetensorsTest, RejectsUnknownDtype) {
  ExpectInvalid(Build(R"({"w": {"dtype": "F128", "shape": [1], "data_offsets": [0, 4]}})", std::string(4, '\0')),
                "unknown dtype 'F128'");
}

TEST(SafetensorsTest, RejectsNegativeDimension) {
  ExpectInvalid(Build(R"({"w": {"dtype": "F32", "shape": [-1], "data_offsets": [0, 4]}})", std::string(4, '\0')),
                "bad dimension -1");
}

TEST(SafetensorsTest, RejectsOffsetsOutOfRange) {
  ExpectInvalid(Build(R"({"w": {"dtype": "F32", "shape": [2], "data_offsets": [0, 8]}})", std::string(4, '\0')),
                "run past the data section");
}

TEST(SafetensorsTest, RejectsReversedOffsets) {
  ExpectInvalid(Build(R"({"w": {"dtype": "F32", "shape": [1], "data_offsets": [4, 0]}})", std::string(4, '\0')),
                "end before they begin");
}

TEST(SafetensorsTest, RejectsSizeThatDisagreesWithShape) {
  ExpectInvalid(Build(R"({"w": {"dtype": "F32", "shape": [2, 2], "data_offsets": [0, 12]}})", std::string(12, '\0')),
                "hold 12 bytes but shape [2, 2] of F32 needs 16");
}

TEST(SafetensorsTest, RejectsOverlappingTensors) {
  ExpectInvalid(Build(R"({"a": {"dtype": "F32", "shape": [2], "data_offsets": [0, 8]},
                          "b": {"dtype": "F32", "shape": [1], "data_offsets": [4, 8]}})",
                      std::string(8, '\0')),
                "overlaps");
}

TEST(SafetensorsTest, RejectsHoleBetweenTensors) {
  ExpectInvalid(Build(R"({"a": {"dtype": "F32", "shape": [1], "data_offsets": [4, 8]}})", std::string(8, '\0')),
                "hole of 4 bytes");
}

TEST(SafetensorsTest, RejectsTrailingBytes) {
  ExpectInvalid(Build(R"({"a": {"dtype": "F32", "shape": [1], "data_offsets": [0, 4]}})", std::string(8, '\0')),
                "4 trailing bytes");
}

TEST(SafetensorsTest, RejectsMissingField) {
  ExpectInvalid(Build(R"({"a": {"dtype": "F32", "data_offsets": [0, 4]}})", std::string(4, '\0')),
                "tensor 'a': missing or non-array shape");
}

TEST(SafetensorsTest, RejectsUnknownField) {
  ExpectInvalid(Build(R"({"a": {"dtype": "F32", "shape": [1], "data_offsets": [0, 4], "x": 1}})", std::string(4, '\0')),
                "unknown field 'x'");
}

TEST(SafetensorsTest, RejectsNonStringMetadata) {
  ExpectInvalid(Build(R"({"__metadata__": {"k": 1}})", ""), "__metadata__ value 'k' is not a string");
}

TEST(SafetensorsTest, WriterRejectsBytesThatDisagreeWithShape) {
  SafetensorsFile f;
  RawTensor t;
  t.shape = {3};
  t.data.resize(8);
  f.tensors["w"] = t;
  auto r = SerializeSafetensors(f);
  EXPECT_EQ(r.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(std::string(r.status().message()), HasSubstr("tensor 'w' has 8 bytes"));
}

}  // namespace
}  // namespace flare::policy
