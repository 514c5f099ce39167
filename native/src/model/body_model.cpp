#include "kagemusha/model/body_model.h"

#include <algorithm>
#include <cmath>

#include "kagemusha/util/errors.h"

namespace kagemusha {
namespace {

constexpr std::array<const char*, kPartCount> kPartNames = {
    "torso",         "head",          "left_upper_arm", "right_upper_arm", "left_thigh",
    "right_thigh",   "left_forearm",  "right_forearm",  "left_shin",       "right_shin",
    "left_hand",     "right_hand",    "left_foot",      "right_foot"};

constexpr std::array<Part, kPartCount> kParents = {
    Part::kTorso,        Part::kTorso,         Part::kTorso,     Part::kTorso,     Part::kTorso,
    Part::kTorso,        Part::kLeftUpperArm,  Part::kRightUpperArm, Part::kLeftThigh, Part::kRightThigh,
    Part::kLeftForearm,  Part::kRightForearm,  Part::kLeftShin,  Part::kRightShin};

constexpr double kPi = 3.14159265358979323846;

// Range of motion, radians, per rotation-vector component (x flexion, y twist,
// z abduction) in the parent frame. Values follow the usual clinical ranges,
// slightly widened because the single-segment torso cannot bend itself.
JointLimits limits(double x0, double x1, double y0, double y1, double z0, double z1) {
  JointLimits l;
  l.lower = {x0, y0, z0};
  l.upper = {x1, y1, z1};
  return l;
}

std::array<JointLimits, kPartCount> make_limits() {
  std::array<JointLimits, kPartCount> l{};
  const double inf = 1e9;
  l[index(Part::kTorso)] = limits(-inf, inf, -inf, inf, -inf, inf);
  l[index(Part::kHead)] = limits(-0.9, 0.9, -1.3, 1.3, -0.7, 0.7);
  // Arm hanging down: -x swings it forward (flexion up to ~170 deg), +z lifts
  // the left arm sideways (abduction), -z the right one.
  l[index(Part::kLeftUpperArm)] = limits(-3.1, 1.1, -1.6, 1.6, -0.6, 3.1);
  l[index(Part::kRightUpperArm)] = limits(-3.1, 1.1, -1.6, 1.6, -3.1, 0.6);
  // Elbow: hinge, flexion brings the forearm forward (-x).
  l[index(Part::kLeftForearm)] = limits(-2.7, 0.05, 0, 0, 0, 0);
  l[index(Part::kRightForearm)] = limits(-2.7, 0.05, 0, 0, 0, 0);
  l[index(Part::kLeftHand)] = limits(-1.3, 1.3, 0, 0, -0.6, 0.6);
  l[index(Part::kRightHand)] = limits(-1.3, 1.3, 0, 0, -0.6, 0.6);
  // Hip: -x flexes the thigh forward (up to ~125 deg), +x extends it back.
  l[index(Part::kLeftThigh)] = limits(-2.4, 0.6, -0.9, 0.9, -0.5, 1.2);
  l[index(Part::kRightThigh)] = limits(-2.4, 0.6, -0.9, 0.9, -1.2, 0.5);
  // Knee: hinge, flexion folds the shin backward (+x).
  l[index(Part::kLeftShin)] = limits(-0.05, 2.7, 0, 0, 0, 0);
  l[index(Part::kRightShin)] = limits(-0.05, 2.7, 0, 0, 0, 0);
  l[index(Part::kLeftFoot)] = limits(-0.9, 0.7, 0, 0, -0.5, 0.5);
  l[index(Part::kRightFoot)] = limits(-0.9, 0.7, 0, 0, -0.5, 0.5);
  return l;
}

}  // namespace

Part part_from_index(int i) {
  if (i < 0 || i >= kPartCount) throw InputError("body part index " + std::to_string(i) + " out of range");
  return static_cast<Part>(i);
}

const char* part_name(Part p) { return kPartNames[index(p)]; }

Part part_from_name(const std::string& name) {
  for (int i = 0; i < kPartCount; ++i)
    if (name == kPartNames[i]) return static_cast<Part>(i);
  std::string known;
  for (const char* n : kPartNames) known += std::string(known.empty() ? "" : ", ") + n;
  throw InputError("unknown body part '" + name + "' (known: " + known + ")");
}

Part parent_of(Part p) { return kParents[index(p)]; }

Part mirror_of(Part p) {
  const std::string name = part_name(p);
  if (name.rfind("left_", 0) == 0) return part_from_name("right_" + name.substr(5));
  if (name.rfind("right_", 0) == 0) return part_from_name("left_" + name.substr(6));
  return p;
}

int chain_level(Part p) {
  int level = 0;
  while (p != Part::kTorso) {
    p = parent_of(p);
    ++level;
  }
  return level;
}

BodyShape BodyShape::standard_adult(double height) {
  if (!(height > 0.5 && height < 2.6))
    throw InputError("body height " + std::to_string(height) + " m is not a plausible adult height");
  const double H = height;
  BodyShape s;
  s.height = H;
  auto set = [&](Part p, double length, double rx, double rz, double taper, double cap0, double cap1,
                 Eigen::Vector3d direction) {
    PartShape& ps = s.parts[index(p)];
    ps.length = length * H;
    ps.radius_x = rx * H;
    ps.radius_z = rz * H;
    ps.taper = taper;
    ps.cap_start = cap0 * H;
    ps.cap_end = cap1 * H;
    s.rest_direction[index(p)] = direction.normalized();
  };
  const Eigen::Vector3d up(0, 1, 0), down(0, -1, 0);
  // Joint heights as fractions of stature: hip 0.530 H, knee 0.28, ankle
  // 0.045, shoulder (glenohumeral centre) 0.835, neck base 0.85. Arm segments
  // are joint-centre to joint-centre (upper arm 0.165, forearm 0.145, hand
  // 0.095), shorter than the surface landmarks of anthropometric tables.
  set(Part::kTorso, 0.32, 0.092, 0.062, 1.0, 0.02, 0.03, up);
  set(Part::kHead, 0.15, 0.052, 0.060, 0.95, 0.0, 0.03, up);
  for (Part p : {Part::kLeftUpperArm, Part::kRightUpperArm}) set(p, 0.165, 0.027, 0.028, 0.8, 0.025, 0.02, down);
  for (Part p : {Part::kLeftForearm, Part::kRightForearm}) set(p, 0.145, 0.022, 0.022, 0.75, 0.015, 0.015, down);
  for (Part p : {Part::kLeftHand, Part::kRightHand}) set(p, 0.095, 0.027, 0.010, 0.8, 0.005, 0.012, down);
  for (Part p : {Part::kLeftThigh, Part::kRightThigh}) set(p, 0.245, 0.048, 0.050, 0.65, 0.02, 0.02, down);
  for (Part p : {Part::kLeftShin, Part::kRightShin}) set(p, 0.235, 0.032, 0.034, 0.65, 0.015, 0.015, down);
  for (Part p : {Part::kLeftFoot, Part::kRightFoot})
    set(p, 0.12, 0.025, 0.020, 0.8, 0.03, 0.012, Eigen::Vector3d(0, -0.30, 0.95));

  s.joint_offset.fill(Eigen::Vector3d::Zero());
  s.joint_offset[index(Part::kLeftUpperArm)] = {0.100 * H, 0.305 * H, 0};
  s.joint_offset[index(Part::kRightUpperArm)] = {-0.100 * H, 0.305 * H, 0};
  s.joint_offset[index(Part::kLeftThigh)] = {0.058 * H, 0, 0};
  s.joint_offset[index(Part::kRightThigh)] = {-0.058 * H, 0, 0};
  s.attach_joints_to_bones();
  return s;
}

void BodyShape::attach_joints_to_bones() {
  // The head sits on the torso's top; below the first level a joint sits at
  // the far end of its parent's bone.
  joint_offset[index(Part::kHead)] = {0, parts[index(Part::kTorso)].length, 0};
  for (int i = 0; i < kPartCount; ++i) {
    const Part p = static_cast<Part>(i);
    if (chain_level(p) >= 2) {
      const Part q = parent_of(p);
      joint_offset[i] = rest_direction[index(q)] * parts[index(q)].length;
    }
  }
}

double BodyShape::stature() const {
  // The standard adult's lengths are fractions of its height: those of a
  // 1 m one, scaled (so any height works, even one standard_adult refuses).
  static const BodyShape unit = standard_adult(1.0);
  double s = height;
  for (Part p : {Part::kTorso, Part::kHead, Part::kLeftThigh, Part::kLeftShin})
    s += parts[index(p)].length - unit.parts[index(p)].length * height;
  return s;
}

BodyShape BodyShape::scaled(double factor) const {
  BodyShape s = *this;
  s.height *= factor;
  for (auto& p : s.parts) {
    p.length *= factor;
    p.radius_x *= factor;
    p.radius_z *= factor;
    p.cap_start *= factor;
    p.cap_end *= factor;
  }
  for (auto& o : s.joint_offset) o *= factor;
  return s;
}

void BodyShape::validate() const {
  for (int i = 0; i < kPartCount; ++i) {
    const PartShape& p = parts[i];
    if (!(p.length > 0 && p.radius_x > 0 && p.radius_z > 0 && p.taper > 0))
      throw InputError(std::string("body model part '") + kPartNames[i] +
                       "' needs positive length, radii and taper");
    if (std::abs(rest_direction[i].norm() - 1.0) > 1e-6)
      throw InputError(std::string("body model part '") + kPartNames[i] + "' rest direction must be a unit vector");
  }
}

const JointLimits& joint_limits(Part p) {
  static const std::array<JointLimits, kPartCount> table = make_limits();
  return table[index(p)];
}

BodyPose clamp_to_limits(const BodyPose& pose) {
  BodyPose out = pose;
  for (int i = 1; i < kPartCount; ++i) {
    const JointLimits& l = joint_limits(static_cast<Part>(i));
    out.joint_rotation[i] = pose.joint_rotation[i].cwiseMax(l.lower).cwiseMin(l.upper);
  }
  return out;
}

double limit_violation(const BodyPose& pose) {
  double worst = 0.0;
  for (int i = 1; i < kPartCount; ++i) {
    const JointLimits& l = joint_limits(static_cast<Part>(i));
    const Eigen::Vector3d& r = pose.joint_rotation[i];
    worst = std::max(worst, (l.lower - r).cwiseMax(0.0).maxCoeff());
    worst = std::max(worst, (r - l.upper).cwiseMax(0.0).maxCoeff());
  }
  return worst;
}

Eigen::Matrix3d skew(const Eigen::Vector3d& v) {
  Eigen::Matrix3d m;
  m << 0, -v.z(), v.y(), v.z(), 0, -v.x(), -v.y(), v.x(), 0;
  return m;
}

Eigen::Matrix3d rotation_from_vector(const Eigen::Vector3d& theta) {
  const double angle = theta.norm();
  if (angle < 1e-12) return Eigen::Matrix3d::Identity() + skew(theta);
  return Eigen::AngleAxisd(angle, theta / angle).toRotationMatrix();
}

Eigen::Vector3d vector_from_rotation(const Eigen::Matrix3d& R) {
  const Eigen::AngleAxisd aa(R);
  return aa.axis() * aa.angle();
}

Eigen::Matrix3d right_jacobian(const Eigen::Vector3d& theta) {
  const double a = theta.norm();
  const Eigen::Matrix3d S = skew(theta);
  if (a < 1e-6) return Eigen::Matrix3d::Identity() - 0.5 * S + S * S / 6.0;
  return Eigen::Matrix3d::Identity() - (1 - std::cos(a)) / (a * a) * S + (a - std::sin(a)) / (a * a * a) * S * S;
}

Eigen::Vector3d Kinematics::to_reference(Part p, const Eigen::Vector3d& local) const {
  const PartFrame& f = parts[index(p)];
  return f.joint + f.rotation * local;
}

Kinematics forward_kinematics(const BodyShape& shape, const BodyPose& pose) {
  Kinematics kin;
  for (int i = 0; i < kPartCount; ++i) {
    const Part p = static_cast<Part>(i);
    PartFrame& f = kin.parts[i];
    if (p == Part::kTorso) {
      f.parent_rotation = Eigen::Matrix3d::Identity();
      f.rotation = rotation_from_vector(pose.root_rotation);
      f.joint = pose.root_position;
    } else {
      const PartFrame& parent = kin.parts[index(parent_of(p))];
      f.parent_rotation = parent.rotation;
      f.rotation = parent.rotation * rotation_from_vector(pose.joint_rotation[i]);
      f.joint = parent.joint + parent.rotation * shape.joint_offset[i];
    }
    f.end = f.joint + f.rotation * (shape.rest_direction[i] * shape.parts[i].length);
  }
  return kin;
}

Eigen::VectorXd pose_to_vector(const BodyPose& pose) {
  Eigen::VectorXd v(kPoseParameterCount);
  v.segment<3>(0) = pose.root_position;
  v.segment<3>(3) = pose.root_rotation;
  for (int i = 1; i < kPartCount; ++i) v.segment<3>(joint_parameter_offset(static_cast<Part>(i))) = pose.joint_rotation[i];
  return v;
}

BodyPose pose_from_vector(const Eigen::VectorXd& v) {
  if (v.size() != kPoseParameterCount)
    throw InputError("pose vector must have " + std::to_string(kPoseParameterCount) + " numbers");
  BodyPose pose;
  pose.root_position = v.segment<3>(0);
  pose.root_rotation = v.segment<3>(3);
  for (int i = 1; i < kPartCount; ++i) pose.joint_rotation[i] = v.segment<3>(joint_parameter_offset(static_cast<Part>(i)));
  return pose;
}

Eigen::Matrix<double, 3, Eigen::Dynamic> point_jacobian(const BodyPose& pose, const Kinematics& kin, Part p,
                                                        const Eigen::Vector3d& point, bool local_root) {
  Eigen::Matrix<double, 3, Eigen::Dynamic> J = Eigen::Matrix<double, 3, Eigen::Dynamic>::Zero(3, kPoseParameterCount);
  // A joint's rotation turns everything below it about the joint centre c:
  // d p / d theta = -[p - c]x * R_parent * E(theta) * Jr(theta), with R_parent*E
  // the part's own rotation (see docs/body-model.md for the derivation).
  for (Part a = p;; a = parent_of(a)) {
    const PartFrame& f = kin.parts[index(a)];
    const Eigen::Vector3d& theta = (a == Part::kTorso) ? pose.root_rotation : pose.joint_rotation[index(a)];
    const bool local = local_root && a == Part::kTorso;
    const Eigen::Matrix3d block = -skew(point - f.joint) * f.rotation * (local ? Eigen::Matrix3d::Identity() : right_jacobian(theta));
    const int column = (a == Part::kTorso) ? 3 : joint_parameter_offset(a);
    J.block<3, 3>(0, column) = block;
    if (a == Part::kTorso) break;
  }
  J.block<3, 3>(0, 0) = Eigen::Matrix3d::Identity();
  return J;
}

BodyPose apply_pose_step(const BodyPose& pose, const Eigen::VectorXd& delta) {
  BodyPose out = pose_from_vector(pose_to_vector(pose) + delta);
  out.root_rotation = vector_from_rotation(rotation_from_vector(pose.root_rotation) *
                                           rotation_from_vector(delta.segment<3>(3)));
  return out;
}

Eigen::VectorXd pose_difference(const BodyPose& to, const BodyPose& from) {
  Eigen::VectorXd d = pose_to_vector(to) - pose_to_vector(from);
  d.segment<3>(3) = vector_from_rotation(rotation_from_vector(from.root_rotation).transpose() *
                                         rotation_from_vector(to.root_rotation));
  return d;
}

const std::vector<std::string>& cmu_joint_names() {
  static const std::vector<std::string> names = {
      "Head",     "Neck",    "LeftArm",  "LeftForeArm", "LeftHand",  "RightArm", "RightForeArm",
      "RightHand", "LeftUpLeg", "LeftLeg", "LeftFoot",  "RightUpLeg", "RightLeg", "RightFoot"};
  return names;
}

std::vector<Eigen::Vector3d> cmu_joints(const BodyShape& shape, const Kinematics& kin) {
  const auto joint = [&](Part p) { return kin.parts[index(p)].joint; };
  // CMU's "Head" joint is the top of the neck (skull base), about 0.4 of
  // the way from the neck base to the crown.
  const Eigen::Vector3d head =
      kin.to_reference(Part::kHead, shape.rest_direction[index(Part::kHead)] * (0.40 * shape.parts[index(Part::kHead)].length));
  return {head,
          kin.parts[index(Part::kTorso)].end,
          joint(Part::kLeftUpperArm),
          joint(Part::kLeftForearm),
          joint(Part::kLeftHand),
          joint(Part::kRightUpperArm),
          joint(Part::kRightForearm),
          joint(Part::kRightHand),
          joint(Part::kLeftThigh),
          joint(Part::kLeftShin),
          joint(Part::kLeftFoot),
          joint(Part::kRightThigh),
          joint(Part::kRightShin),
          joint(Part::kRightFoot)};
}

std::vector<Eigen::Vector3d> part_surface_samples(const PartShape& shape, const Eigen::Vector3d& direction,
                                                  int rings, int per_ring) {
  // Cross-section axes: u across the body (the part's x made perpendicular to
  // the bone), w = bone x u.
  Eigen::Vector3d u = Eigen::Vector3d::UnitX() - direction * direction.x();
  if (u.norm() < 1e-6) u = Eigen::Vector3d::UnitZ() - direction * direction.z();
  u.normalize();
  const Eigen::Vector3d w = direction.cross(u).normalized();
  std::vector<Eigen::Vector3d> points;
  points.reserve(static_cast<size_t>((rings + 4) * per_ring + 2));
  const auto ring = [&](double along, double scale) {
    for (int k = 0; k < per_ring; ++k) {
      const double phi = 2 * kPi * k / per_ring;
      points.push_back(direction * along + u * (shape.radius_x * scale * std::cos(phi)) +
                       w * (shape.radius_z * scale * std::sin(phi)));
    }
  };
  for (int r = 0; r < rings; ++r) {
    const double s = rings == 1 ? 0.0 : static_cast<double>(r) / (rings - 1);
    ring(s * shape.length, 1.0 + (shape.taper - 1.0) * s);
  }
  // Caps: two rings inside each half-ellipsoid plus its tip.
  for (const double c : {0.5, 0.87}) {
    ring(-shape.cap_start * c, std::sqrt(1 - c * c));
    ring(shape.length + shape.cap_end * c, shape.taper * std::sqrt(1 - c * c));
  }
  points.push_back(-direction * shape.cap_start);
  points.push_back(direction * (shape.length + shape.cap_end));
  return points;
}

}  // namespace kagemusha
