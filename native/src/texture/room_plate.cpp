#include "kagemusha/texture/room_plate.h"

#include <algorithm>
#include <cmath>

#include <opencv2/imgproc.hpp>
#include <opencv2/photo.hpp>

#include "kagemusha/util/errors.h"

namespace kagemusha {

RoomPlateBuilder::RoomPlateBuilder(const RoomPlateSettings& settings) : settings_(settings) {
  if (!(settings.margin >= 0.0 && settings.margin < 0.5) || settings.min_frames < 1)
    throw InputError("room plate: the margin must be in [0, 0.5) and at least one frame is needed");
}

void RoomPlateBuilder::add(const cv::Mat& bgr, const cv::Mat& mask) {
  if (bgr.empty() || bgr.type() != CV_8UC3) throw InputError("room plate: frames must be 8-bit BGR");
  if (mask.type() != CV_8U || mask.size() != bgr.size())
    throw InputError("room plate: the mask must be 8-bit and the frame's size");
  if (!images_.empty() && bgr.size() != images_.front().size())
    throw InputError("room plate: every frame must have the first one's size (" +
                     std::to_string(images_.front().cols) + "x" + std::to_string(images_.front().rows) + ")");
  const int grow = static_cast<int>(std::lround(settings_.margin * std::max(bgr.cols, bgr.rows)));
  cv::Mat person;
  cv::compare(mask, 0, person, cv::CMP_GT);
  if (grow > 0) cv::dilate(person, person, cv::getStructuringElement(cv::MORPH_ELLIPSE, {2 * grow + 1, 2 * grow + 1}));
  cv::Mat room;
  cv::bitwise_not(person, room);
  images_.push_back(bgr.clone());
  free_.push_back(room);
}

RoomPlate RoomPlateBuilder::build() const {
  if (!ready())
    throw InputError("room plate: " + std::to_string(frames()) + " frames with a mask, at least " +
                     std::to_string(settings_.min_frames) + " are needed");
  const int rows = images_.front().rows, cols = images_.front().cols;
  RoomPlate out;
  out.frames = frames();
  out.image = cv::Mat(rows, cols, CV_8UC3, cv::Scalar::all(0));
  cv::Mat never_free(rows, cols, CV_8U, cv::Scalar(0));
  std::vector<uchar> values[3];
  for (auto& v : values) v.reserve(images_.size());
  for (int y = 0; y < rows; ++y) {
    for (int x = 0; x < cols; ++x) {
      for (auto& v : values) v.clear();
      for (size_t k = 0; k < images_.size(); ++k) {
        if (!free_[k].at<uchar>(y, x)) continue;
        const cv::Vec3b c = images_[k].at<cv::Vec3b>(y, x);
        for (int ch = 0; ch < 3; ++ch) values[ch].push_back(c[ch]);
      }
      if (values[0].empty()) {
        never_free.at<uchar>(y, x) = 255;
        continue;
      }
      // Per channel: the room's colour does not vary, the passing person's
      // shadow and noise do, and the median ignores them.
      cv::Vec3b& c = out.image.at<cv::Vec3b>(y, x);
      for (int ch = 0; ch < 3; ++ch) {
        auto middle = values[ch].begin() + static_cast<std::ptrdiff_t>(values[ch].size() / 2);
        std::nth_element(values[ch].begin(), middle, values[ch].end());
        c[ch] = *middle;
      }
    }
  }
  const int unseen = cv::countNonZero(never_free);
  out.never_free_share = static_cast<double>(unseen) / (static_cast<double>(rows) * cols);
  if (unseen > 0) cv::inpaint(out.image, never_free, out.image, 5, cv::INPAINT_TELEA);
  return out;
}

}  // namespace kagemusha
