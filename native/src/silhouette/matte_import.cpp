#include "kagemusha/silhouette/matte_import.h"

#include <algorithm>
#include <cstdio>

#include <ImfArray.h>
#include <ImfRgbaFile.h>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "kagemusha/util/errors.h"

namespace fs = std::filesystem;

namespace kagemusha {
namespace {

std::string lower_extension(const fs::path& p) {
  std::string e = p.extension().string();
  std::transform(e.begin(), e.end(), e.begin(), [](unsigned char c) { return static_cast<char>(std::tolower(c)); });
  return e;
}

// EXR through OpenEXR itself: OpenCV disables its EXR reader by default.
cv::Mat read_exr_coverage(const fs::path& path) {
  try {
    Imf::RgbaInputFile file(path.c_str());
    const Imath::Box2i window = file.dataWindow();
    const int width = window.max.x - window.min.x + 1, height = window.max.y - window.min.y + 1;
    Imf::Array2D<Imf::Rgba> pixels(height, width);
    file.setFrameBuffer(&pixels[0][0] - window.min.x - window.min.y * width, 1, static_cast<size_t>(width));
    file.readPixels(window.min.y, window.max.y);
    const bool has_alpha = (file.channels() & Imf::WRITE_A) != 0;
    cv::Mat coverage(height, width, CV_32F);
    for (int y = 0; y < height; ++y)
      for (int x = 0; x < width; ++x) {
        const Imf::Rgba& p = pixels[y][x];
        coverage.at<float>(y, x) = has_alpha ? float(p.a) : (float(p.r) + float(p.g) + float(p.b)) / 3.0f;
      }
    return coverage;
  } catch (const std::exception& e) {
    throw FormatError(path.string(), "", std::string("not a readable EXR: ") + e.what());
  }
}

cv::Mat read_png_coverage(const fs::path& path) {
  cv::Mat image = cv::imread(path.string(), cv::IMREAD_UNCHANGED);
  if (image.empty()) throw FormatError(path.string(), "", "not a readable image");
  cv::Mat channel;
  if (image.channels() == 4)
    cv::extractChannel(image, channel, 3);
  else if (image.channels() == 3)
    cv::cvtColor(image, channel, cv::COLOR_BGR2GRAY);
  else
    channel = image;
  const double full_scale = channel.depth() == CV_16U ? 65535.0 : 255.0;
  cv::Mat coverage;
  channel.convertTo(coverage, CV_32F, 1.0 / full_scale);
  return coverage;
}

}  // namespace

std::vector<fs::path> list_matte_files(const std::string& folder_or_pattern, int first_frame, int frame_count) {
  std::vector<fs::path> files;
  if (fs::is_directory(folder_or_pattern)) {
    for (const auto& entry : fs::directory_iterator(folder_or_pattern)) {
      const std::string ext = lower_extension(entry.path());
      if (entry.is_regular_file() && (ext == ".png" || ext == ".exr")) files.push_back(entry.path());
    }
    std::sort(files.begin(), files.end());
    if (files.empty()) throw FileError("matte folder '" + folder_or_pattern + "' has no .png or .exr files");
    if (static_cast<int>(files.size()) < first_frame + frame_count)
      throw InputError("matte folder '" + folder_or_pattern + "' has " + std::to_string(files.size()) +
                       " images but frames up to " + std::to_string(first_frame + frame_count) + " are needed");
    return {files.begin() + first_frame, files.begin() + first_frame + frame_count};
  }
  if (folder_or_pattern.find('%') == std::string::npos)
    throw FileError("mattes '" + folder_or_pattern + "' is neither a folder nor a pattern like shot_%04d.png");
  for (int i = first_frame; i < first_frame + frame_count; ++i) {
    std::vector<char> buf(folder_or_pattern.size() + 32);
    std::snprintf(buf.data(), buf.size(), folder_or_pattern.c_str(), i);
    const fs::path p(buf.data());
    if (!fs::exists(p)) throw FileError("matte for frame " + std::to_string(i) + " is missing: '" + p.string() + "'");
    files.push_back(p);
  }
  return files;
}

cv::Mat read_matte(const fs::path& path, cv::Size expected_size) {
  const cv::Mat coverage = lower_extension(path) == ".exr" ? read_exr_coverage(path) : read_png_coverage(path);
  if (coverage.size() != expected_size)
    throw InputError("matte '" + path.string() + "' is " + std::to_string(coverage.cols) + "x" +
                     std::to_string(coverage.rows) + " but the video is " + std::to_string(expected_size.width) +
                     "x" + std::to_string(expected_size.height));
  return coverage >= 0.5f;
}

}  // namespace kagemusha
