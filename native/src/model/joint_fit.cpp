#include "kagemusha/model/joint_fit.h"

#include <Eigen/Cholesky>

#include "kagemusha/util/errors.h"

namespace kagemusha {
namespace {

// Indices into cmu_joint_names().
enum Joint { kHead, kNeck, kLArm, kLForeArm, kLHand, kRArm, kRForeArm, kRHand, kLUpLeg, kLLeg, kLFoot, kRUpLeg, kRLeg, kRFoot };

// The torso's orientation from the hips, shoulders and neck: body x to the
// left, y up the spine, z forward.
Eigen::Matrix3d torso_rotation(const std::vector<Eigen::Vector3d>& j) {
  const Eigen::Vector3d hip = 0.5 * (j[kLUpLeg] + j[kRUpLeg]);
  const Eigen::Vector3d up = (j[kNeck] - hip).normalized();
  const Eigen::Vector3d left_raw = (j[kLUpLeg] - j[kRUpLeg]) + (j[kLArm] - j[kRArm]);
  const Eigen::Vector3d left = (left_raw - up * up.dot(left_raw)).normalized();
  Eigen::Matrix3d R;
  R.col(0) = left;
  R.col(1) = up;
  R.col(2) = left.cross(up);
  return R;
}

}  // namespace

Part part_carrying_cmu_joint(int joint) {
  static const Part carriers[14] = {Part::kHead,         Part::kTorso,       Part::kTorso,        Part::kLeftUpperArm,
                                    Part::kLeftForearm,  Part::kTorso,       Part::kRightUpperArm, Part::kRightForearm,
                                    Part::kTorso,        Part::kLeftThigh,   Part::kLeftShin,     Part::kTorso,
                                    Part::kRightThigh,   Part::kRightShin};
  if (joint < 0 || joint >= 14) throw InputError("CMU joint index out of range");
  return carriers[joint];
}

BodyShape shape_fitted_to_joints(const std::vector<Eigen::Vector3d>& j) {
  if (j.size() != 14) throw InputError("joint fit: expected the 14 CMU joints");
  const BodyShape standard = BodyShape::standard_adult();
  const Kinematics kin = forward_kinematics(standard, BodyPose());
  const std::vector<Eigen::Vector3d> rest = cmu_joints(standard, kin);
  const int bones[][2] = {{kLArm, kLForeArm}, {kLForeArm, kLHand}, {kRArm, kRForeArm}, {kRForeArm, kRHand},
                          {kLUpLeg, kLLeg},   {kLLeg, kLFoot},     {kRUpLeg, kRLeg},   {kRLeg, kRFoot},
                          {kNeck, kLUpLeg},   {kNeck, kRUpLeg},    {kLArm, kRArm},     {kLUpLeg, kRUpLeg}};
  double want = 0.0, have = 0.0;
  for (const auto& b : bones) {
    want += (j[b[0]] - j[b[1]]).norm();
    have += (rest[b[0]] - rest[b[1]]).norm();
  }
  return standard.scaled(want / have);
}

JointFit fit_pose_to_joints(const BodyShape& shape, const std::vector<Eigen::Vector3d>& targets, const BodyPose* start,
                            int iterations) {
  JointFitOptions options;
  options.iterations = iterations;
  return fit_pose_to_joints(shape, targets, start, options);
}

namespace {

void check_fit_options(const JointFitOptions& options) {
  if (!options.joint_weights.empty() && options.joint_weights.size() != 14)
    throw InputError("joint fit: expected 14 joint weights, got " + std::to_string(options.joint_weights.size()));
  for (double w : options.joint_weights)
    if (!(w >= 0.0)) throw InputError("joint fit: joint weights must be >= 0");
  for (const PartPointTarget& t : options.extra_targets)
    if (!(t.weight >= 0.0)) throw InputError("joint fit: target weights must be >= 0");
}

// Adds one weighted point residual to the normal equations.
void accumulate_point(const BodyPose& pose, const Kinematics& kin, Part part, const Eigen::Vector3d& point,
                      const Eigen::Vector3d& target, double weight, Eigen::MatrixXd& H, Eigen::VectorXd& g) {
  if (weight <= 0.0) return;
  const Eigen::Matrix<double, 3, Eigen::Dynamic> J = point_jacobian(pose, kin, part, point, true);
  const Eigen::Vector3d r = point - target;
  H += weight * J.transpose() * J;
  g += weight * J.transpose() * r;
}

}  // namespace

JointFit fit_pose_to_joints(const BodyShape& shape, const std::vector<Eigen::Vector3d>& targets, const BodyPose* start,
                            const JointFitOptions& options) {
  if (targets.size() != 14) throw InputError("joint fit: expected the 14 CMU joints");
  check_fit_options(options);
  BodyPose pose;
  if (start) {
    pose = *start;
  } else {
    pose.root_position = 0.5 * (targets[kLUpLeg] + targets[kRUpLeg]);
    pose.root_rotation = vector_from_rotation(torso_rotation(targets));
  }
  JointFit fit;
  const double lambda = 1e-4;  // keeps twists (unseen by joints) where they start
  for (fit.iterations = 0; fit.iterations < options.iterations; ++fit.iterations) {
    const Kinematics kin = forward_kinematics(shape, pose);
    const std::vector<Eigen::Vector3d> joints = cmu_joints(shape, kin);
    Eigen::MatrixXd H = Eigen::MatrixXd::Identity(kPoseParameterCount, kPoseParameterCount) * lambda;
    Eigen::VectorXd g = Eigen::VectorXd::Zero(kPoseParameterCount);
    for (int i = 0; i < 14; ++i) {
      const double w = options.joint_weights.empty() ? 1.0 : options.joint_weights[i];
      accumulate_point(pose, kin, part_carrying_cmu_joint(i), joints[i], targets[i], w, H, g);
    }
    for (const PartPointTarget& t : options.extra_targets)
      accumulate_point(pose, kin, t.part, kin.to_reference(t.part, t.local), t.target, t.weight, H, g);
    const Eigen::VectorXd delta = H.ldlt().solve(-g);
    pose = clamp_to_limits(apply_pose_step(pose, delta));
    if (delta.norm() < 1e-7) break;
  }
  const std::vector<Eigen::Vector3d> joints = cmu_joints(shape, forward_kinematics(shape, pose));
  double sum = 0.0;
  for (int i = 0; i < 14; ++i) sum += (joints[i] - targets[i]).squaredNorm();
  fit.pose = pose;
  fit.rms_m = std::sqrt(sum / 14.0);
  return fit;
}

}  // namespace kagemusha
