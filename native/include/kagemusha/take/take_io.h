#pragma once
// Reading and writing take folders. Writes are atomic at the folder level: the
// new take is assembled in a staging folder beside the target and swapped in
// only when complete, so an interrupted write leaves the previous take intact.
#include <filesystem>
#include <functional>

#include <opencv2/core.hpp>

#include "kagemusha/take/take.h"

namespace kagemusha {

// Read and validate TAKE/take.json; checks that referenced files exist.
Take read_take(const std::filesystem::path& take_dir);

// Validation errors as a list of "field: problem" strings (empty: valid).
std::vector<std::string> validate_take_folder(const std::filesystem::path& take_dir);

// Write `take` as a new folder `take_dir`. `write_payload(staging)` writes the
// image files the manifest references into the staging folder first.
void write_take(const std::filesystem::path& take_dir, const Take& take,
                const std::function<void(const std::filesystem::path&)>& write_payload);

// Masks are stored as 1-bit PNG, a few kB per 1080p frame.
void write_mask_png(const std::filesystem::path& path, const cv::Mat& mask);
cv::Mat read_mask_png(const std::filesystem::path& path);

// Mask file name for a source frame number: masks/000123.png.
std::string mask_relative_path(int frame_index);

}  // namespace kagemusha
