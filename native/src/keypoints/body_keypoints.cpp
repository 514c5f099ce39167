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

int keypoint_of_cmu_joint(int cmu_joint) {
  // cmu_joint_names(): Head Neck LeftArm LeftForeArm LeftHand RightArm
  // RightForeArm RightHand LeftUpLeg LeftLeg LeftFoot RightUpLeg RightLeg RightFoot.
  static constexpr std::array<int, 14> map{-1, -1, 11, 13, 15, 12, 14, 16, 23, 25, 27, 24, 26, 28};
  return cmu_joint >= 0 && cmu_joint < static_cast<int>(map.size()) ? map[static_cast<size_t>(cmu_joint)] : -1;
}

}  // namespace kagemusha
