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
  double rms_m = 0.0;   // joint residual after the fit (the 14 joints, unweighted)
  int iterations = 0;
};

// A further point to pull onto a target: `local` is fixed to `part` (its
// frame), e.g. a foot's far end onto the toe of a mocap skeleton.
struct PartPointTarget {
  Part part = Part::kTorso;
  Eigen::Vector3d local = Eigen::Vector3d::Zero();
  Eigen::Vector3d target = Eigen::Vector3d::Zero();
  double weight = 1.0;
};

struct JointFitOptions {
  // One weight per CMU joint (empty: all 1). Retargeting weights planted
  // ankles up so the feet stay where they were put while the rest gives way.
  std::vector<double> joint_weights;
  std::vector<PartPointTarget> extra_targets;
  int iterations = 40;
};

// `targets`: the 14 joints in cmu_joint_names() order, metres, any frame with
// z or y up. `start`: a pose to begin from; without one the torso is set from
// the hips, shoulders and neck. Twists about a bone (which joints cannot show)
// stay as in the start pose.
JointFit fit_pose_to_joints(const BodyShape& shape, const std::vector<Eigen::Vector3d>& targets,
                            const BodyPose* start = nullptr, int iterations = 40);
// The same with weights and extra part points (throws InputError on a weight
// list of the wrong length or a negative weight).
JointFit fit_pose_to_joints(const BodyShape& shape, const std::vector<Eigen::Vector3d>& targets,
                            const BodyPose* start, const JointFitOptions& options);

// The part whose motion carries each CMU joint (the part the joint is fixed to).
Part part_carrying_cmu_joint(int joint);

// The standard adult scaled so its bones match the joints' mean bone lengths.
BodyShape shape_fitted_to_joints(const std::vector<Eigen::Vector3d>& targets);

}  // namespace kagemusha
