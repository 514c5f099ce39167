#pragma once
// Streaming video input through OpenCV's FFmpeg backend. Frames are decoded one
// at a time; nothing holds the whole clip in memory.
#include <filesystem>
#include <memory>
#include <optional>
#include <string>

#include <opencv2/core.hpp>
#include <opencv2/videoio.hpp>

namespace kagemusha {

struct VideoInfo {
  std::string path;
  int width = 0;             // after applying the rotation metadata
  int height = 0;
  double fps = 0.0;
  int frame_count = 0;       // as the container declares it; see VideoSource::read
  int rotation_degrees = 0;  // rotation metadata of the stream (0, 90, 180, 270)
  std::string codec;         // FourCC, e.g. "h264", "vp09"
  double duration_seconds() const { return fps > 0 ? frame_count / fps : 0.0; }
};

// A half-open frame interval [begin, end) in source frame numbers.
struct FrameRange {
  int begin = 0;
  int end = -1;  // -1: to the end of the clip
  int size() const { return end - begin; }
  // Parse "A:B", "A:" or ":B"; throws InputError on malformed text.
  static FrameRange parse(const std::string& text);
  // Clamp `end == -1` to `frame_count` and check the range lies in the clip.
  FrameRange resolved(int frame_count) const;
};

class VideoSource {
 public:
  // Opens the file and decodes its first frame to prove it is a video; throws
  // FileError (missing/unreadable) or VideoError (empty, not a video).
  explicit VideoSource(const std::filesystem::path& path);
  ~VideoSource();
  VideoSource(const VideoSource&) = delete;
  VideoSource& operator=(const VideoSource&) = delete;

  const VideoInfo& info() const { return info_; }

  // Position the reader so that the next read() returns frame `index`.
  void seek(int index);

  // Decode the next frame (BGR, 8-bit, rotation applied). Returns false at the
  // end of the stream. Throws VideoError when the stream stops well before the
  // frame count its container declares (a truncated file).
  bool read(cv::Mat& frame);

  // Step over the next frame without converting it to BGR (cheaper than read()).
  bool skip();

  // Index of the frame the next read() returns.
  int position() const { return next_index_; }

 private:
  VideoInfo info_;
  cv::VideoCapture capture_;
  int next_index_ = 0;
};

}  // namespace kagemusha
