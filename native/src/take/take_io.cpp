#include "kagemusha/take/take_io.h"

#include <cstdint>
#include <cstdio>
#include <cstring>
#include <fstream>
#include <string>

#include <zlib.h>

#include <opencv2/imgcodecs.hpp>

#include "kagemusha/util/atomic_file.h"
#include "kagemusha/util/errors.h"

namespace fs = std::filesystem;

namespace kagemusha {
namespace {

nlohmann::json parse_manifest(const fs::path& manifest_path) {
  const std::string text = read_file(manifest_path);
  try {
    return nlohmann::json::parse(text);
  } catch (const nlohmann::json::parse_error& e) {
    throw FormatError(manifest_path.string(), "", std::string("not valid JSON (truncated or edited by hand?): ") +
                                                      e.what());
  }
}

void check_payload_files(const Take& take, const fs::path& take_dir) {
  for (size_t i = 0; i < take.frames.size(); ++i) {
    const auto& mask = take.frames[i].mask;
    if (mask.empty()) continue;
    if (fs::path(mask).is_absolute() || mask.find("..") != std::string::npos)
      throw FormatError((take_dir / kTakeManifestName).string(), "frames[" + std::to_string(i) + "].mask",
                        "must be a path inside the take folder");
    if (!fs::exists(take_dir / mask))
      throw FormatError((take_dir / kTakeManifestName).string(), "frames[" + std::to_string(i) + "].mask",
                        "file '" + mask + "' is missing from the take folder");
  }
}

void append_u32(std::string& out, uint32_t v) {
  const char bytes[4] = {static_cast<char>(v >> 24), static_cast<char>(v >> 16), static_cast<char>(v >> 8),
                         static_cast<char>(v)};
  out.append(bytes, 4);
}

// One PNG chunk: length, type, data, CRC-32 of type and data.
void append_chunk(std::string& out, const char* type, const std::string& data) {
  append_u32(out, static_cast<uint32_t>(data.size()));
  const std::string body = std::string(type, 4) + data;
  out += body;
  append_u32(out, static_cast<uint32_t>(crc32(0L, reinterpret_cast<const Bytef*>(body.data()),
                                               static_cast<uInt>(body.size()))));
}

// A mask row (any non-zero value is the person) as 1-bit pixels, most
// significant bit first, behind PNG's per-row filter byte (0: none).
void pack_row(const uint8_t* src, int width, uint8_t* dst) {
  *dst++ = 0;
  int x = 0;
#if defined(__BYTE_ORDER__) && __BYTE_ORDER__ == __ORDER_LITTLE_ENDIAN__
  // Eight pixels at a time: fold each byte's bits into its lowest, then one
  // multiply gathers the eight lowest bits of the word into its top byte.
  for (; x + 8 <= width; x += 8) {
    uint64_t word;
    std::memcpy(&word, src + x, 8);
    if (word == 0) {
      *dst++ = 0;
      continue;
    }
    word |= word >> 4;
    word |= word >> 2;
    word |= word >> 1;
    *dst++ = static_cast<uint8_t>(((word & 0x0101010101010101ULL) * 0x8040201008040201ULL) >> 56);
  }
#endif
  for (; x < width; x += 8) {
    uint8_t bits = 0;
    for (int k = 0; k < 8 && x + k < width; ++k) bits |= (src[x + k] != 0 ? 1 : 0) << (7 - k);
    *dst++ = bits;
  }
}

// The whole mask as a 1-bit greyscale PNG. Written here rather than through
// OpenCV, whose bilevel PNGs go through libpng's per-pixel packing and
// per-row compression: three times as long for a 1080p mask, and the mask
// pass writes one per frame.
std::string encode_bilevel_png(const cv::Mat& mask) {
  const size_t row_bytes = 1 + (static_cast<size_t>(mask.cols) + 7) / 8;
  std::string raw(row_bytes * static_cast<size_t>(mask.rows), '\0');
  for (int y = 0; y < mask.rows; ++y)
    pack_row(mask.ptr<uint8_t>(y), mask.cols, reinterpret_cast<uint8_t*>(&raw[row_bytes * static_cast<size_t>(y)]));
  uLongf packed_size = compressBound(static_cast<uLong>(raw.size()));
  std::string packed(packed_size, '\0');
  if (compress2(reinterpret_cast<Bytef*>(&packed[0]), &packed_size, reinterpret_cast<const Bytef*>(raw.data()),
                static_cast<uLong>(raw.size()), 1) != Z_OK)
    throw FileError("cannot compress a mask of " + std::to_string(mask.cols) + "x" + std::to_string(mask.rows));
  packed.resize(packed_size);

  std::string header;
  append_u32(header, static_cast<uint32_t>(mask.cols));
  append_u32(header, static_cast<uint32_t>(mask.rows));
  header += std::string("\x01\x00\x00\x00\x00", 5);  // bit depth 1, greyscale, deflate, no filter, no interlace
  std::string png("\x89PNG\r\n\x1a\n", 8);
  append_chunk(png, "IHDR", header);
  append_chunk(png, "IDAT", packed);
  append_chunk(png, "IEND", "");
  return png;
}

}  // namespace

Take read_take(const fs::path& take_dir) {
  if (!fs::is_directory(take_dir))
    throw FileError("take '" + take_dir.string() + "' does not exist or is not a folder");
  const fs::path manifest = take_dir / kTakeManifestName;
  if (!fs::exists(manifest))
    throw FileError("'" + take_dir.string() + "' has no " + kTakeManifestName + ": it is not a kagemusha take");
  Take take = take_from_json(parse_manifest(manifest), manifest.string());
  check_payload_files(take, take_dir);
  return take;
}

std::vector<std::string> validate_take_folder(const fs::path& take_dir) {
  try {
    read_take(take_dir);
    return {};
  } catch (const Error& e) {
    return {e.what()};
  }
}

void write_take(const fs::path& take_dir, const Take& take,
                const std::function<void(const fs::path&)>& write_payload) {
  // Round-trip through the reader's validation before anything touches disk, so
  // a take we could not read back is never written.
  const nlohmann::json manifest = take_to_json(take);
  take_from_json(manifest, (take_dir / kTakeManifestName).string());
  replace_directory_atomic(take_dir, [&](const fs::path& staging) {
    if (write_payload) write_payload(staging);
    write_file_atomic(staging / kTakeManifestName, manifest.dump(1) + "\n");
    check_payload_files(take, staging);
  });
}

void write_mask_png(const fs::path& path, const cv::Mat& mask) {
  CV_Assert(mask.type() == CV_8U);
  fs::create_directories(path.parent_path());
  if (mask.empty()) throw InputError("cannot write an empty mask to '" + path.string() + "'");
  const std::string png = encode_bilevel_png(mask);
  std::ofstream out(path, std::ios::binary | std::ios::trunc);
  out.write(png.data(), static_cast<std::streamsize>(png.size()));
  out.close();
  if (!out) throw FileError("cannot write mask '" + path.string() + "' (disk full or no permission?)");
}

cv::Mat read_mask_png(const fs::path& path) {
  if (!fs::exists(path)) throw FileError("mask '" + path.string() + "' does not exist");
  cv::Mat m = cv::imread(path.string(), cv::IMREAD_GRAYSCALE);
  if (m.empty()) throw FormatError(path.string(), "", "not a readable PNG");
  return m > 127;
}

std::string mask_relative_path(int frame_index) {
  char buf[32];
  std::snprintf(buf, sizeof buf, "masks/%06d.png", frame_index);
  return buf;
}

}  // namespace kagemusha
