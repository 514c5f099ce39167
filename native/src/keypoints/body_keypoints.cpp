#include "kagemusha/keypoints/body_keypoints.h"

namespace kagemusha {

const std::array<std::string, BodyKeypoints::kCount>& keypoint_names() {
  static const std::array<std::string, BodyKeypoints::kCount> names{
      "nose",           "left_eye_inner", "left_eye",       "left_eye_outer",  "right_eye_inner",  "right_eye",
      "right_eye_outer", "left_ear",      "right_ear",      "mouth_left",      "mouth_right",      "left_shoulder",
      "right_shoulder", "left_elbow",     "right_elbow",    "left_wrist",      "right_wrist",      "left_pinky",
      "right_pinky",    "left_index",     "right_index",    "left_thumb",      "right_thumb",      "left_hip",
      "right_hip",      "left_knee",      "right_knee",     "left_ankle",      "right_ankle",      "left_heel",
      "right_heel",     "left_foot_index", "right_foot_index"};
  return names;
}

namespace {

// cmu_joint_names(): Head Neck LeftArm LeftForeArm LeftHand RightArm
// RightForeArm RightHand LeftUpLeg LeftLeg LeftFoot RightUpLeg RightLeg RightFoot.
constexpr std::array<int, 14> kKeypointOfCmuJoint{-1, -1, 11, 13, 15, 12, 14, 16, 23, 25, 27, 24, 26, 28};

}  // namespace

int keypoint_of_cmu_joint(int cmu_joint) {
  return cmu_joint >= 0 && cmu_joint < static_cast<int>(kKeypointOfCmuJoint.size())
             ? kKeypointOfCmuJoint[static_cast<size_t>(cmu_joint)]
             : -1;
}

std::vector<LimbKeypoint> limb_keypoints(const BodyKeypoints& keypoints, double min_visibility) {
  std::vector<LimbKeypoint> out;
  for (int j = 0; j < static_cast<int>(kKeypointOfCmuJoint.size()); ++j) {
    const int k = keypoint_of_cmu_joint(j);
    if (k < 0 || keypoints.visibility[static_cast<size_t>(k)] < min_visibility) continue;
    out.push_back({j, k});
  }
  return out;
}

Eigen::Vector3d world_about_hips(const BodyKeypoints& keypoints, int point) {
  constexpr size_t kLeftHip = 23, kRightHip = 24;
  return keypoints.world[static_cast<size_t>(point)] - 0.5 * (keypoints.world[kLeftHip] + keypoints.world[kRightHip]);
}

BodyKeypoints scaled_keypoints(const BodyKeypoints& keypoints, double scale) {
  BodyKeypoints out = keypoints;
  for (Eigen::Vector2d& p : out.pixel) p = (p.array() + 0.5) * scale - 0.5;
  return out;
}

}  // namespace kagemusha
