#pragma once
// Inverse kinematics onto 3D joints: the body-model pose whose 14 CMU joints
// come closest to given joint positions (least squares, Gauss-Newton through
// the chain's Jacobian, joint limits kept). Used to put the model onto
// ground-truth or mocap joints (benchmarks, retargeting), where only joint
// positions are known.
#include <array>
#include <vector>

#include <Eigen/Core>

#include "kagemusha/model/body_model.h"

namespace kagemusha {

struct JointFit {
  BodyPose pose;
  double rms_m = 0.0;   // joint residual after the fit
  int iterations = 0;
};

// `targets`: the 14 joints in cmu_joint_names() order, metres, any frame with
// z or y up. `start`: a pose to begin from; without one the torso is set from
// the hips, shoulders and neck. Twists about a bone (which joints cannot show)
// stay as in the start pose.
JointFit fit_pose_to_joints(const BodyShape& shape, const std::vector<Eigen::Vector3d>& targets,
                            const BodyPose* start = nullptr, int iterations = 40);

// The part whose motion carries each CMU joint (the part the joint is fixed to).
Part part_carrying_cmu_joint(int joint);

// The standard adult scaled so its bones match the joints' mean bone lengths.
BodyShape shape_fitted_to_joints(const std::vector<Eigen::Vector3d>& targets);

}  // namespace kagemusha
