#pragma once
// A clip's frames in order, read through FFmpeg's decoder directly (the one
// OpenCV's reader uses) and kept as the decoder's own YUV pictures until
// someone asks for pixels. Stages that look at most of a frame only at a
// reduced size, and at full resolution only near the person, get both
// without paying for a full-resolution BGR conversion and copy per frame:
// at 1080p those cost as much as a third of decoding.
#include <filesystem>
#include <memory>

#include <opencv2/core.hpp>

#include "kagemusha/acquire/video_source.h"

namespace kagemusha {

// One decoded picture. Cheap to copy (shares FFmpeg's reference-counted
// buffer); safe to read from any thread, one BgrConverter per thread.
class DecodedFrame {
 public:
  DecodedFrame();
  ~DecodedFrame();
  DecodedFrame(const DecodedFrame&);
  DecodedFrame& operator=(const DecodedFrame&);
  DecodedFrame(DecodedFrame&&) noexcept;
  DecodedFrame& operator=(DecodedFrame&&) noexcept;

  bool empty() const;
  cv::Size size() const;

  struct Picture;  // FFmpeg's frame, private to the reader
  explicit DecodedFrame(std::shared_ptr<const Picture> picture);
  const Picture* picture() const { return picture_.get(); }

 private:
  std::shared_ptr<const Picture> picture_;
};

// Turns decoded pictures into BGR images. Keeps its scaler set-ups between
// calls; one per thread.
class BgrConverter {
 public:
  BgrConverter();
  ~BgrConverter();
  BgrConverter(const BgrConverter&) = delete;
  BgrConverter& operator=(const BgrConverter&) = delete;

  // The whole frame at `size` (area averaging when smaller), into `out`
  // (its buffer is reused when it already has that size).
  void whole(const DecodedFrame& frame, cv::Size size, cv::Mat& out);
  // Full-resolution pixels of `region` (inside the frame), pixel for pixel
  // what OpenCV's reader gives for the same part of the frame.
  cv::Mat region(const DecodedFrame& frame, const cv::Rect& region);

 private:
  struct Scalers;
  std::unique_ptr<Scalers> scalers_;
};

class DecodedFrameReader {
 public:
  // The frames of `range` (resolved against the clip) of `video`, in order;
  // nullptr when this reader cannot serve the file exactly as VideoSource
  // would (rotated video, a first frame that is not the one asked for, an
  // unusual pixel layout): read it with VideoSource then.
  static std::unique_ptr<DecodedFrameReader> open(const std::filesystem::path& video, FrameRange range);
  ~DecodedFrameReader();

  // The next frame of the range; false after its last frame or where the
  // stream ends early. Throws VideoError where decoding fails.
  bool next(DecodedFrame& frame);
  // Frames handed out so far.
  int frames_read() const { return read_; }

 private:
  struct State;
  explicit DecodedFrameReader(std::unique_ptr<State> state);
  std::unique_ptr<State> state_;
  int read_ = 0;
};

}  // namespace kagemusha
