#include "kagemusha/take/take_io.h"

#include <cstdio>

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
  const std::vector<int> bilevel = {cv::IMWRITE_PNG_BILEVEL, 1, cv::IMWRITE_PNG_COMPRESSION, 1};
  if (!cv::imwrite(path.string(), mask, bilevel)) throw FileError("cannot write mask '" + path.string() + "'");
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
