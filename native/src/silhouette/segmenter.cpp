#include "kagemusha/silhouette/segmenter.h"

#include <algorithm>
#include <cmath>

#include <opencv2/dnn.hpp>
#include <opencv2/imgproc.hpp>

#include "kagemusha/util/model_files.h"

namespace fs = std::filesystem;

namespace kagemusha {

struct Segmenter::Impl {
  cv::dnn::Net net;
  int input_size = 1024;
};

Segmenter::Segmenter(const fs::path& onnx_model, int input_size) : impl_(std::make_unique<Impl>()) {
  impl_->net = load_onnx_model(onnx_model, "segmenter model", "tools/setup_isnet.py");
  impl_->input_size = input_size;
}

Segmenter::~Segmenter() = default;
Segmenter::Segmenter(Segmenter&&) noexcept = default;

cv::Mat Segmenter::probability(const cv::Mat& frame_bgr, const cv::Rect& square_crop) {
  const cv::Rect crop = square_crop & cv::Rect(0, 0, frame_bgr.cols, frame_bgr.rows);
  cv::Mat out = cv::Mat::zeros(frame_bgr.size(), CV_32F);
  if (crop.empty()) return out;
  const int s = impl_->input_size;
  const cv::Mat blob = cv::dnn::blobFromImage(frame_bgr(crop), 1.0 / 256.0, cv::Size(s, s),
                                              cv::Scalar(128, 128, 128), /*swapRB=*/true, /*crop=*/false);
  impl_->net.setInput(blob, "input");
  cv::Mat result = impl_->net.forward("output");  // 1x1xSxS
  const cv::Mat map(s, s, CV_32F, result.ptr<float>());
  cv::Mat resized;
  cv::resize(map, resized, crop.size(), 0, 0, cv::INTER_LINEAR);
  resized.copyTo(out(crop));
  return out;
}

std::optional<fs::path> Segmenter::default_model() {
  return installed_model("KAGEMUSHA_SEGMENTER_MODEL", "isnet_person_fp32.onnx");
}

cv::Rect square_around(const cv::Rect& box, cv::Size frame, double scale) {
  const int side = std::min({static_cast<int>(std::lround(std::max(box.width, box.height) * scale)),
                             frame.width, frame.height});
  const int cx = box.x + box.width / 2, cy = box.y + box.height / 2;
  const int x = std::clamp(cx - side / 2, 0, frame.width - side);
  const int y = std::clamp(cy - side / 2, 0, frame.height - side);
  return {x, y, side, side};
}

}  // namespace kagemusha
