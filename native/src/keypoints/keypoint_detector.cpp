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
constexpr const char* kSegmentationOutput = "segmentation";
constexpr float kOutsideCropLogit = -100.0f;
constexpr float kMinPresence = 0.5f;

double sigmoid(double x) { return 1.0 / (1.0 + std::exp(-x)); }

// The network's input: a square 1.25 times the box's long side around its centre, at
// 256 x 256. By an affine warp rather than a sub-image: near the frame's edge the square
// reaches outside it, and the network wants the person centred.
struct Crop {
  double scale, ox, oy;
  cv::Mat warp() const { return (cv::Mat_<double>(2, 3) << scale, 0, ox, 0, scale, oy); }
};

Crop crop_of(const cv::Rect& person_box) {
  const double side = kCropScale * std::max(person_box.width, person_box.height);
  const double scale = kInputSize / side;
  const double cx = person_box.x + 0.5 * person_box.width, cy = person_box.y + 0.5 * person_box.height;
  return {scale, 0.5 * kInputSize - scale * cx, 0.5 * kInputSize - scale * cy};
}

cv::Mat network_input(const cv::Mat& frame_bgr, const cv::Rect& person_box, const Crop& c) {
  if (frame_bgr.empty() || frame_bgr.type() != CV_8UC3) throw InputError("keypoints need an 8-bit BGR frame");
  if (person_box.area() <= 0) throw InputError("keypoints need a non-empty person box");
  cv::Mat crop;
  cv::warpAffine(frame_bgr, crop, c.warp(), cv::Size(kInputSize, kInputSize), cv::INTER_AREA, cv::BORDER_CONSTANT);
  return cv::dnn::blobFromImage(crop, 1.0 / 255.0, cv::Size(), cv::Scalar(), /*swapRB=*/true, false);
}

}  // namespace

struct KeypointDetector::Impl {
  mutable cv::dnn::Net net;
  bool has_segmentation = false;  // converted with the person-segmentation output (since 2026-12-22)
};

KeypointDetector::KeypointDetector(const fs::path& onnx_model) : impl_(std::make_unique<Impl>()) {
  impl_->net = load_onnx_model(onnx_model, "keypoint model", "tools/setup_keypoints.py");
  const std::vector<cv::String> names = impl_->net.getLayerNames();
  impl_->has_segmentation = std::find(names.begin(), names.end(), cv::String(kSegmentationOutput)) != names.end();
}

KeypointDetector::~KeypointDetector() = default;
KeypointDetector::KeypointDetector(KeypointDetector&&) noexcept = default;

BodyKeypoints KeypointDetector::detect(const cv::Mat& frame_bgr, const cv::Rect& person_box) const {
  const Crop c = crop_of(person_box);
  const double scale = c.scale, ox = c.ox, oy = c.oy;
  const cv::Mat blob = network_input(frame_bgr, person_box, c);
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

bool KeypointDetector::has_person_segmentation() const { return impl_->has_segmentation; }

cv::Mat KeypointDetector::person_logits(const cv::Mat& frame_bgr, const cv::Rect& person_box) const {
  if (!has_person_segmentation())
    throw FormatError("keypoint model", "", "it has no person segmentation: run tools/setup_keypoints.py --force");
  const Crop c = crop_of(person_box);
  impl_->net.setInput(network_input(frame_bgr, person_box, c), "input");
  std::vector<cv::Mat> outputs;
  impl_->net.forward(outputs, std::vector<cv::String>{kSegmentationOutput, "presence"});
  if (outputs.size() != 2 || outputs[0].total() != static_cast<size_t>(kInputSize) * kInputSize ||
      outputs[1].total() != 1)
    throw FormatError("keypoint model", "", "unexpected segmentation shape (is it tools/setup_keypoints.py's model?)");
  // Without a person in the crop the segmentation means nothing (MediaPipe reads it only then).
  if (outputs[1].ptr<float>()[0] < kMinPresence) return cv::Mat();
  const cv::Mat logits(kInputSize, kInputSize, CV_32F, outputs[0].ptr<float>());
  // Back into the frame; what the crop does not cover is not the person.
  cv::Mat frame_logits;
  cv::warpAffine(logits, frame_logits, c.warp(), frame_bgr.size(), cv::INTER_LINEAR | cv::WARP_INVERSE_MAP,
                 cv::BORDER_CONSTANT, cv::Scalar(kOutsideCropLogit));
  return frame_logits;
}

std::optional<fs::path> KeypointDetector::default_model() {
  return installed_model("KAGEMUSHA_KEYPOINT_MODEL", "blazepose_landmark_heavy.onnx");
}

}  // namespace kagemusha
