#pragma once
// The room without the person. A fixed camera films the same room in every
// frame and the person covers a different part of it in each, so per pixel
// the median of the frames in which the person is elsewhere is the empty
// room: the backdrop the double is re-filmed into from the source camera
// (`./kagemusha render --background room`) when the motion is edited, where
// the source frames themselves would still show the original person.
//
// Each frame's mask is grown by a margin first: the soft rim of the person
// and the shadow at her feet are not room. Pixels the person never leaves
// (she stood on them throughout) are filled from around them (inpainting)
// and counted, so a caller can say how much of the plate is guessed.
#include <vector>

#include <opencv2/core.hpp>

namespace kagemusha {

struct RoomPlateSettings {
  double margin = 0.012;  // the masks grow by this share of the image's longer side (8 px at 640 wide)
  int min_frames = 3;     // fewer frames with a mask than this: no plate (the median would be the person)
};

struct RoomPlate {
  cv::Mat image;                 // CV_8UC3, the frames' size
  int frames = 0;                // frames it was made from
  double never_free_share = 0.0;  // share of pixels the person covered in every frame (inpainted)
};

// Frames are offered one by one (the caller picks which: a few dozen spread
// over the clip is plenty); only those with a mask count.
class RoomPlateBuilder {
 public:
  explicit RoomPlateBuilder(const RoomPlateSettings& settings = {});

  // `bgr` CV_8UC3, `mask` CV_8U (person > 0) of the same size; every frame
  // must have the first one's size.
  void add(const cv::Mat& bgr, const cv::Mat& mask);
  int frames() const { return static_cast<int>(images_.size()); }
  bool ready() const { return frames() >= settings_.min_frames; }

  // Throws InputError when fewer than min_frames frames were offered.
  RoomPlate build() const;

 private:
  RoomPlateSettings settings_;
  std::vector<cv::Mat> images_, free_;  // free_: 255 where the frame sees the room
};

}  // namespace kagemusha
