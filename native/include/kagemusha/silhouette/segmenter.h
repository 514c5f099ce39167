#pragma once
// Optional learned person segmenter (ISNet, run by OpenCV's dnn module). It is
// slow (seconds per frame on a CPU), so the silhouette stage runs it on a few
// key frames only, to learn what the background looks like behind a person who
// never leaves their spot. The model file comes from the optional, user-run
// tools/setup_isnet.py; see docs/segmenter.md for the tensor contract.
#include <filesystem>
#include <memory>
#include <optional>

#include <opencv2/core.hpp>

namespace kagemusha {

class Segmenter {
 public:
  // Loads an ONNX model that takes 1x3xSxS RGB (x - 128) / 256 and returns
  // 1x1xSxS probabilities. Throws FileError / FormatError.
  Segmenter(const std::filesystem::path& onnx_model, int input_size);
  ~Segmenter();
  Segmenter(Segmenter&&) noexcept;

  // Person probability (CV_32F, 0..1) for the whole frame; only `square_crop`
  // is looked at (the model works far better on a square crop around the
  // person than on a stretched frame), the rest is 0.
  cv::Mat probability(const cv::Mat& frame_bgr, const cv::Rect& square_crop);

  // The default model location: $KAGEMUSHA_SEGMENTER_MODEL, else
  // ${KAGEMUSHA_CACHE:-~/.cache/kagemusha}/models/isnet_person_fp32.onnx, if it exists.
  static std::optional<std::filesystem::path> default_model();

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

// The largest square inside the frame centred on `box`, at least `scale` x
// the box's longer side where the frame allows.
cv::Rect square_around(const cv::Rect& box, cv::Size frame, double scale);

}  // namespace kagemusha
