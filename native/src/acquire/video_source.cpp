#include "kagemusha/acquire/video_source.h"

#include <cmath>

#include "kagemusha/util/errors.h"

namespace fs = std::filesystem;

namespace kagemusha {
namespace {

std::string fourcc_to_string(double fourcc_value) {
  const auto code = static_cast<unsigned>(fourcc_value);
  std::string s;
  for (int i = 0; i < 4; ++i) {
    const char c = static_cast<char>((code >> (8 * i)) & 0xFF);
    if (c > 31 && c < 127) s += c;
  }
  return s;
}

int normalised_rotation(double degrees) {
  int r = static_cast<int>(std::lround(degrees)) % 360;
  return r < 0 ? r + 360 : r;
}

void check_file_is_readable(const fs::path& path) {
  if (!fs::exists(path))
    throw FileError("video '" + path.string() + "' does not exist: check the path");
  if (fs::is_directory(path))
    throw FileError("'" + path.string() + "' is a folder, not a video file");
  if (fs::file_size(path) == 0)
    throw VideoError("video '" + path.string() + "' is empty (0 bytes): re-export or re-copy it");
}

}  // namespace

FrameRange FrameRange::parse(const std::string& text) {
  const auto colon = text.find(':');
  if (colon == std::string::npos)
    throw InputError("frame range '" + text + "' must look like A:B (e.g. 0:100, 10:, :50)");
  FrameRange r;
  try {
    const std::string a = text.substr(0, colon), b = text.substr(colon + 1);
    size_t used = 0;
    if (!a.empty()) {
      r.begin = std::stoi(a, &used);
      if (used != a.size()) throw std::invalid_argument(a);
    }
    if (!b.empty()) {
      r.end = std::stoi(b, &used);
      if (used != b.size()) throw std::invalid_argument(b);
    }
  } catch (const std::logic_error&) {
    throw InputError("frame range '" + text + "' must be two whole numbers A:B");
  }
  return r;
}

FrameRange FrameRange::resolved(int frame_count) const {
  FrameRange r{begin, end < 0 ? frame_count : end};
  if (r.begin < 0 || r.begin >= frame_count || r.end > frame_count || r.end <= r.begin)
    throw InputError("frame range " + std::to_string(begin) + ":" +
                     (end < 0 ? std::string() : std::to_string(end)) + " is outside the clip's " +
                     std::to_string(frame_count) + " frames (valid: 0:" + std::to_string(frame_count) +
                     ")");
  return r;
}

VideoSource::VideoSource(const fs::path& path) {
  check_file_is_readable(path);
  capture_.open(path.string(), cv::CAP_FFMPEG);
  if (!capture_.isOpened())
    throw VideoError("'" + path.string() +
                     "' is not a video FFmpeg can decode (wrong file, or a codec this build lacks)");
  // Let OpenCV rotate frames by the stream's display matrix, as players do.
  capture_.set(cv::CAP_PROP_ORIENTATION_AUTO, 1);
  info_.path = path.string();
  info_.fps = capture_.get(cv::CAP_PROP_FPS);
  info_.frame_count = static_cast<int>(capture_.get(cv::CAP_PROP_FRAME_COUNT));
  info_.rotation_degrees = normalised_rotation(capture_.get(cv::CAP_PROP_ORIENTATION_META));
  info_.codec = fourcc_to_string(capture_.get(cv::CAP_PROP_FOURCC));

  cv::Mat first;
  if (!capture_.read(first) || first.empty())
    throw VideoError("'" + path.string() + "' opens but holds no decodable frame (truncated or empty stream)");
  info_.width = first.cols;
  info_.height = first.rows;
  if (!(info_.fps > 0.0) || !std::isfinite(info_.fps)) info_.fps = 30.0;  // rare: stream without timing
  if (info_.frame_count <= 0)
    throw VideoError("'" + path.string() + "' does not declare its frame count; re-mux it (ffmpeg -i IN -c copy OUT.mp4)");
  seek(0);
}

VideoSource::~VideoSource() = default;

void VideoSource::seek(int index) {
  if (index < 0 || index >= info_.frame_count)
    throw InputError("frame " + std::to_string(index) + " is outside the clip (0.." +
                     std::to_string(info_.frame_count - 1) + ")");
  if (index == next_index_ && index != 0) return;
  capture_.set(cv::CAP_PROP_POS_FRAMES, index);
  next_index_ = index;
}

bool VideoSource::skip() {
  if (next_index_ >= info_.frame_count) return false;
  if (!capture_.grab()) {
    cv::Mat frame;
    return read(frame);  // same end-of-stream and truncation handling
  }
  ++next_index_;
  return true;
}

bool VideoSource::read(cv::Mat& frame) {
  if (next_index_ >= info_.frame_count) return false;
  if (!capture_.read(frame) || frame.empty()) {
    // Containers sometimes over-count by a frame or two at the very end; a
    // larger shortfall means the file was cut off.
    const int missing = info_.frame_count - next_index_;
    if (missing > 2)
      throw VideoError("video '" + info_.path + "' is truncated: decoding stopped at frame " +
                       std::to_string(next_index_) + " of " + std::to_string(info_.frame_count) +
                       "; re-copy the file or pass --frames 0:" + std::to_string(next_index_));
    info_.frame_count = next_index_;
    return false;
  }
  ++next_index_;
  return true;
}

}  // namespace kagemusha
