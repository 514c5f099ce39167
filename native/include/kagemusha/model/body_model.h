#pragma once
// The articulated body model of the patent: ten parts (head, torso, upper arms,
// forearms, thighs, shins) plus hands and feet, in a tree rooted at the torso.
// Each part is a solid (a tapered capsule with an elliptical cross-section)
// hanging from its joint; the pose is the root's position and orientation plus
// one rotation per joint, relative to the parent part.
//
// Body frame (rest pose, the person standing with arms hanging): x to the
// person's left, y up, z forward (where the person faces). Part frames have the
// same axes at rest; a part's bone runs from its joint along `rest_direction`.
#include <array>
#include <string>
#include <vector>

#include <Eigen/Core>
#include <Eigen/Geometry>

namespace kagemusha {

// Parts in processing order of the patent's EKF (torso first, then outward).
// Every parent comes before its children, so one pass in this order is a
// forward-kinematics sweep.
enum class Part : int {
  kTorso = 0,
  kHead,
  kLeftUpperArm,
  kRightUpperArm,
  kLeftThigh,
  kRightThigh,
  kLeftForearm,
  kRightForearm,
  kLeftShin,
  kRightShin,
  kLeftHand,
  kRightHand,
  kLeftFoot,
  kRightFoot,
};
inline constexpr int kPartCount = 14;

inline int index(Part p) { return static_cast<int>(p); }
Part part_from_index(int i);
// Names as in the take format: "torso", "left_upper_arm", ...
const char* part_name(Part p);
Part part_from_name(const std::string& name);  // throws InputError
Part parent_of(Part p);                         // the torso is its own parent
Part mirror_of(Part p);                         // left <-> right, itself otherwise
// 0 torso, 1 head/upper arms/thighs, 2 forearms/shins, 3 hands/feet.
int chain_level(Part p);

// Dimensions of one part's solid, metres. The bone runs `length` from the
// joint; the cross-section is an ellipse with half-axes (radius_x, radius_z) at
// the joint end and scaled by `taper` at the far end; both ends are capped
// with half-ellipsoids of depth `cap` (0 for the torso's open bottom).
struct PartShape {
  double length = 0.0;
  double radius_x = 0.0;  // half-width across the body (part's x)
  double radius_z = 0.0;  // half-depth front to back (part's z)
  double taper = 1.0;     // radius at the far end / radius at the joint
  double cap_start = 0.0;
  double cap_end = 0.0;
};

// The person's form: part solids and where each joint sits on its parent.
struct BodyShape {
  // The standard adult's stature this form was scaled from: it sets the
  // proportions not estimated (hips, shoulders, widths before refinement).
  // Once the limbs' lengths are the person's, stature() is their height.
  double height = 1.70;
  std::array<PartShape, kPartCount> parts{};
  // Joint position in the parent's frame (the torso's entry is unused).
  std::array<Eigen::Vector3d, kPartCount> joint_offset{};
  // Unit bone direction in the part's own frame at rest.
  std::array<Eigen::Vector3d, kPartCount> rest_direction{};

  // A standard adult of the given height, from published segment-length
  // fractions of stature (Drillis & Contini style anthropometry).
  static BodyShape standard_adult(double height = 1.70);
  // Recompute the joints that follow from bone lengths (the head on the
  // torso's top, forearms, shins, hands and feet at their parent's far end)
  // after part lengths changed.
  void attach_joints_to_bones();
  // Scale every length by `factor` (keeps proportions).
  BodyShape scaled(double factor) const;
  void validate() const;  // throws InputError on non-positive dimensions
  // Standing height of this form (metres): `height` plus how much longer
  // than the standard adult's of that height its torso, head and left leg
  // (thigh + shin) are. Equals `height` for an unmodified standard adult.
  double stature() const;
};

// Pose parameters. All rotations are rotation vectors (axis * angle).
struct BodyPose {
  Eigen::Vector3d root_position = Eigen::Vector3d::Zero();  // pelvis centre
  Eigen::Vector3d root_rotation = Eigen::Vector3d::Zero();  // body -> reference frame
  // Joint rotation of each part relative to its parent (torso entry unused).
  std::array<Eigen::Vector3d, kPartCount> joint_rotation{};

  BodyPose() { joint_rotation.fill(Eigen::Vector3d::Zero()); }
};

// Which rotation components a joint may use and their range (radians, per
// rotation-vector component in the parent frame: x flexion, y twist, z
// abduction). Elbows and knees are hinges: only x.
struct JointLimits {
  Eigen::Vector3d lower = Eigen::Vector3d::Zero();
  Eigen::Vector3d upper = Eigen::Vector3d::Zero();
};
const JointLimits& joint_limits(Part p);
// Clamp every joint of `pose` into its limits (the root is free).
BodyPose clamp_to_limits(const BodyPose& pose);
// Largest amount by which any joint exceeds its limits (0 when inside).
double limit_violation(const BodyPose& pose);

// Rotation matrix of a rotation vector, and the right Jacobian Jr with
// exp(theta + delta) ~ exp(theta) * exp(Jr(theta) * delta).
Eigen::Matrix3d rotation_from_vector(const Eigen::Vector3d& theta);
Eigen::Vector3d vector_from_rotation(const Eigen::Matrix3d& R);
Eigen::Matrix3d right_jacobian(const Eigen::Vector3d& theta);
Eigen::Matrix3d skew(const Eigen::Vector3d& v);

// World (reference-frame) placement of every part for one pose.
struct PartFrame {
  Eigen::Matrix3d rotation = Eigen::Matrix3d::Identity();  // part -> reference
  Eigen::Vector3d joint = Eigen::Vector3d::Zero();          // joint position
  Eigen::Vector3d end = Eigen::Vector3d::Zero();            // far end of the bone
  // Rotation of the parent part's frame (the reference frame for the torso),
  // needed by the Jacobian of this part's joint.
  Eigen::Matrix3d parent_rotation = Eigen::Matrix3d::Identity();
};

struct Kinematics {
  std::array<PartFrame, kPartCount> parts;
  // A point given in part p's frame, in the reference frame.
  Eigen::Vector3d to_reference(Part p, const Eigen::Vector3d& local) const;
};

Kinematics forward_kinematics(const BodyShape& shape, const BodyPose& pose);

// Pose parameters flattened for optimisers: [root_position(3), root_rotation(3),
// joint_rotation of parts 1..13 (3 each)] = 45 numbers.
inline constexpr int kPoseParameterCount = 6 + 3 * (kPartCount - 1);
Eigen::VectorXd pose_to_vector(const BodyPose& pose);
BodyPose pose_from_vector(const Eigen::VectorXd& v);
// Offset of part p's joint parameters in that vector (p != torso).
inline int joint_parameter_offset(Part p) { return 6 + 3 * (index(p) - 1); }

// d(point)/d(pose vector) for a point fixed to part p (given in the reference
// frame for the current pose): 3 x kPoseParameterCount, analytic. Only the
// columns of p's ancestors (and the root) are non-zero.
// With `local_root` the root-rotation columns are for a turn in the torso's
// own frame (see apply_pose_step) instead of the rotation vector's components.
Eigen::Matrix<double, 3, Eigen::Dynamic> point_jacobian(const BodyPose& pose, const Kinematics& kin,
                                                        Part p, const Eigen::Vector3d& point, bool local_root = false);

// One optimiser step on the pose vector. The root's rotation is turned in the
// torso's own frame, R <- R exp(delta[3..5]): a rotation vector near pi (a
// person facing a camera whose y axis points down is about pi from it) has a
// singular Jacobian, the local turn has none. Everything else adds.
BodyPose apply_pose_step(const BodyPose& pose, const Eigen::VectorXd& delta);
// The step that apply_pose_step would need to go from `from` to `to`.
Eigen::VectorXd pose_difference(const BodyPose& to, const BodyPose& from);

// The 14 CMU-named joints used by the ground truth and the joints export, in
// this order: Head Neck LeftArm LeftForeArm LeftHand RightArm RightForeArm
// RightHand LeftUpLeg LeftLeg LeftFoot RightUpLeg RightLeg RightFoot.
const std::vector<std::string>& cmu_joint_names();
std::vector<Eigen::Vector3d> cmu_joints(const BodyShape& shape, const Kinematics& kin);

// Surface sample points of part p's solid in the part frame (rings along the
// bone plus cap points); used by the rasteriser and by the trackers.
std::vector<Eigen::Vector3d> part_surface_samples(const PartShape& shape, const Eigen::Vector3d& direction,
                                                  int rings, int per_ring);

}  // namespace kagemusha
