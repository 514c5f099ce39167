#pragma once
// 2D body keypoints of one frame, as a keypoint network gives them
// (keypoints/keypoint_detector.h), and how they map onto the body model's
// joints. Plain data: the take stores them per frame.
#include <array>
#include <string>
#include <vector>

#include <Eigen/Core>

namespace kagemusha {

struct BodyKeypoints {
  static constexpr int kCount = 33;             // BlazePose's landmarks, in its order
  std::array<Eigen::Vector2d, kCount> pixel{};  // full-frame pixels (OpenCV convention)
  std::array<double, kCount> visibility{};      // 0..1: the network's belief the point is in view
  double presence = 0.0;                        // 0..1: a person fills the crop
  // The network's own 3D guess of the same points: metres about the hips'
  // midpoint, axes as the image's (x right, y down, z away from the camera).
  // A learned prior on depth, good to about 10 cm (docs/keypoints.md).
  bool has_world = false;
  std::array<Eigen::Vector3d, kCount> world{};
};

// BlazePose's landmark names ("nose", "left_shoulder", ...), in its order.
const std::array<std::string, BodyKeypoints::kCount>& keypoint_names();

// The keypoint that marks a CMU joint (index into cmu_joint_names()), or -1
// where there is none: the 12 limb joints have one (shoulder, elbow, wrist,
// hip, knee, ankle); Head and Neck (bone heads inside the neck) do not.
int keypoint_of_cmu_joint(int cmu_joint);

// A limb joint and its keypoint: indices into cmu_joint_names() and into the 33 points.
struct LimbKeypoint {
  int joint;
  int point;
};
// The limb joints whose keypoint the network believes in view (visibility >=
// min_visibility), in cmu_joint_names() order.
std::vector<LimbKeypoint> limb_keypoints(const BodyKeypoints& keypoints, double min_visibility);

// The network's 3D guess of point `point` (an index into the 33) about the
// hips' midpoint (the guess's own origin only roughly): how the initial pose
// and the tracker compare it with a pose's joints about its hips.
Eigen::Vector3d world_about_hips(const BodyKeypoints& keypoints, int point);

// The keypoints of a frame resized by `scale`, with the resized image's
// pixel-centre convention: x' = (x + 0.5) s - 0.5.
BodyKeypoints scaled_keypoints(const BodyKeypoints& keypoints, double scale);

}  // namespace kagemusha
