#include "kagemusha/keypoints/keypoint_detector.h"

#include <algorithm>
#include <cmath>

#include <opencv2/dnn.hpp>
#include <opencv2/imgproc.hpp>

#include "kagemusha/util/errors.h"
#include "kagemusha/util/model_files.h"

namespace fs = std::filesystem;

namespace kagemusha {

namespace {

constexpr int kInputSize = 256;
constexpr int kValuesPerLandmark = 5;  // x, y, z, visibility logit, presence logit
constexpr int kNetworkLandmarks = 39;  // 33 body points + 6 the tracker of the original uses for its crop
constexpr double kCropScale = 1.25;

double sigmoid(double x) { return 1.0 / (1.0 + std::exp(-x)); }

}  // namespace

struct KeypointDetector::Impl {
  mutable cv::dnn::Net net;
};

KeypointDetector::KeypointDetector(const fs::path& onnx_model) : impl_(std::make_unique<Impl>()) {
  impl_->net = load_onnx_model(onnx_model, "keypoint model", "tools/setup_keypoints.py");
}

KeypointDetector::~KeypointDetector() = default;
KeypointDetector::KeypointDetector(KeypointDetector&&) noexcept = default;

BodyKeypoints KeypointDetector::detect(const cv::Mat& frame_bgr, const cv::Rect& person_box) const {
  if (frame_bgr.empty() || frame_bgr.type() != CV_8UC3) throw InputError("keypoints need an 8-bit BGR frame");
  if (person_box.area() <= 0) throw InputError("keypoints need a non-empty person box");
  // The crop by an affine warp rather than a sub-image: near the frame's edge
  // the square reaches outside it, and the network wants the person centred.
  const double side = kCropScale * std::max(person_box.width, person_box.height);
  const double scale = kInputSize / side;
  const double cx = person_box.x + 0.5 * person_box.width, cy = person_box.y + 0.5 * person_box.height;
  const double ox = 0.5 * kInputSize - scale * cx, oy = 0.5 * kInputSize - scale * cy;
  const cv::Mat warp = (cv::Mat_<double>(2, 3) << scale, 0, ox, 0, scale, oy);
  cv::Mat crop;
  cv::warpAffine(frame_bgr, crop, warp, cv::Size(kInputSize, kInputSize), cv::INTER_AREA, cv::BORDER_CONSTANT);
  const cv::Mat blob = cv::dnn::blobFromImage(crop, 1.0 / 255.0, cv::Size(), cv::Scalar(), /*swapRB=*/true, false);
  impl_->net.setInput(blob, "input");
  std::vector<cv::Mat> outputs;
  impl_->net.forward(outputs, std::vector<cv::String>{"landmarks", "presence", "world_landmarks"});
  if (outputs.size() != 3 || outputs[0].total() != kNetworkLandmarks * kValuesPerLandmark || outputs[1].total() != 1 ||
      outputs[2].total() != kNetworkLandmarks * 3)
    throw FormatError("keypoint model", "", "unexpected output shapes (is it tools/setup_keypoints.py's model?)");
  const float* v = outputs[0].ptr<float>();
  BodyKeypoints out;
  for (int i = 0; i < BodyKeypoints::kCount; ++i) {
    const float* p = v + i * kValuesPerLandmark;
    out.pixel[static_cast<size_t>(i)] = Eigen::Vector2d((p[0] - ox) / scale, (p[1] - oy) / scale);
    out.visibility[static_cast<size_t>(i)] = sigmoid(p[3]);
  }
  out.presence = outputs[1].ptr<float>()[0];  // the network ends in a sigmoid here
  const float* w = outputs[2].ptr<float>();
  for (int i = 0; i < BodyKeypoints::kCount; ++i)
    out.world[static_cast<size_t>(i)] = Eigen::Vector3d(w[3 * i], w[3 * i + 1], w[3 * i + 2]);
  out.has_world = true;
  return out;
}

std::optional<fs::path> KeypointDetector::default_model() {
  return installed_model("KAGEMUSHA_KEYPOINT_MODEL", "blazepose_landmark_heavy.onnx");
}

}  // namespace kagemusha
