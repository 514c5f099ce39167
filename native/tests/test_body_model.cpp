// Geometry of the body model: forward kinematics, the analytic Jacobians
// against finite differences, joint limits, the rasteriser.
#include <cmath>
#include <random>

#include <gtest/gtest.h>
#include <opencv2/imgproc.hpp>

#include "kagemusha/acquire/camera.h"
#include "kagemusha/initialise/initial_pose.h"
#include "kagemusha/model/body_model.h"
#include "kagemusha/model/rasterizer.h"
#include "kagemusha/take/pose_json.h"
#include "kagemusha/util/errors.h"

namespace kagemusha {
namespace {

BodyPose random_pose(std::mt19937& rng) {
  std::uniform_real_distribution<double> u(-1.0, 1.0);
  BodyPose pose;
  pose.root_position = {u(rng), u(rng), 4.0 + u(rng)};
  pose.root_rotation = {2 * u(rng), 2 * u(rng), 2 * u(rng)};
  for (int i = 1; i < kPartCount; ++i) pose.joint_rotation[i] = {u(rng), u(rng), u(rng)};
  return pose;
}

TEST(BodyModel, HierarchyIsRootedAtTheTorsoAndParentsComeFirst) {
  EXPECT_EQ(parent_of(Part::kTorso), Part::kTorso);
  for (int i = 1; i < kPartCount; ++i) EXPECT_LT(index(parent_of(static_cast<Part>(i))), i);
  EXPECT_EQ(parent_of(Part::kLeftForearm), Part::kLeftUpperArm);
  EXPECT_EQ(parent_of(Part::kRightFoot), Part::kRightShin);
  EXPECT_EQ(chain_level(Part::kLeftHand), 3);
  EXPECT_EQ(mirror_of(Part::kLeftThigh), Part::kRightThigh);
  EXPECT_EQ(part_from_name("right_forearm"), Part::kRightForearm);
  EXPECT_THROW(part_from_name("tail"), InputError);
}

TEST(BodyModel, StandardAdultStandsAtItsHeight) {
  const BodyShape s = BodyShape::standard_adult(1.80);
  const Kinematics kin = forward_kinematics(s, BodyPose{});
  // Crown above the ankles by about the stature (the feet add the rest).
  const double crown = kin.parts[index(Part::kHead)].end.y() + s.parts[index(Part::kHead)].cap_end;
  const double ankle = kin.parts[index(Part::kLeftFoot)].joint.y();
  EXPECT_NEAR(crown - ankle, 1.80 * (1.0 - 0.045), 0.05);
  EXPECT_GT(kin.parts[index(Part::kLeftUpperArm)].joint.x(), 0.0);  // x is the person's left
  EXPECT_THROW(BodyShape::standard_adult(0.2), InputError);
}

// Crown above the left ankle, standing at rest.
double crown_over_ankle(const BodyShape& s) {
  const Kinematics kin = forward_kinematics(s, BodyPose{});
  return kin.parts[index(Part::kHead)].end.y() + s.parts[index(Part::kHead)].cap_end -
         kin.parts[index(Part::kLeftFoot)].joint.y();
}

TEST(BodyModel, StatureFollowsTheLegsAndTorsoNotTheArms) {
  const BodyShape standard = BodyShape::standard_adult(1.80);
  EXPECT_DOUBLE_EQ(standard.stature(), 1.80);
  // The person's legs 8 % shorter and arms 6 % longer than the standard
  // adult's (as the clip stage fits them), the torso 2 cm longer.
  BodyShape person = standard;
  for (Part p : {Part::kLeftThigh, Part::kRightThigh, Part::kLeftShin, Part::kRightShin})
    person.parts[index(p)].length *= 0.92;
  for (Part p : {Part::kLeftUpperArm, Part::kRightUpperArm, Part::kLeftForearm, Part::kRightForearm})
    person.parts[index(p)].length *= 1.06;
  person.parts[index(Part::kTorso)].length += 0.02;
  person.attach_joints_to_bones();
  // The body stands as much lower as stature() says (height keeps the scale).
  EXPECT_NEAR(person.stature() - standard.stature(), crown_over_ankle(person) - crown_over_ankle(standard), 1e-9);
  EXPECT_NEAR(person.stature(), 1.80 - 0.08 * (0.245 + 0.235) * 1.80 + 0.02, 1e-9);  // the arms add nothing
  EXPECT_DOUBLE_EQ(person.height, 1.80);
  EXPECT_NEAR(shape_to_json(person)["stature"].get<double>(), person.stature(), 1e-12);
}

TEST(BodyModel, PointJacobianMatchesFiniteDifferences) {
  std::mt19937 rng(7);
  const BodyShape shape = BodyShape::standard_adult();
  for (int trial = 0; trial < 20; ++trial) {
    const BodyPose pose = random_pose(rng);
    const Kinematics kin = forward_kinematics(shape, pose);
    for (const Part p : {Part::kTorso, Part::kHead, Part::kLeftForearm, Part::kRightHand, Part::kLeftFoot}) {
      const Eigen::Vector3d local(0.03, -0.1, 0.02);
      const Eigen::Vector3d point = kin.to_reference(p, local);
      const Eigen::MatrixXd J = point_jacobian(pose, kin, p, point);
      const Eigen::VectorXd v = pose_to_vector(pose);
      for (int k = 0; k < kPoseParameterCount; ++k) {
        const double h = 1e-6;
        Eigen::VectorXd a = v, b = v;
        a[k] += h;
        b[k] -= h;
        const Eigen::Vector3d numeric = (forward_kinematics(shape, pose_from_vector(a)).to_reference(p, local) -
                                         forward_kinematics(shape, pose_from_vector(b)).to_reference(p, local)) /
                                        (2 * h);
        EXPECT_LT((J.col(k) - numeric).norm(), 1e-6) << part_name(p) << " parameter " << k;
      }
    }
  }
}

TEST(BodyModel, RightJacobianLinearisesTheExponential) {
  const Eigen::Vector3d theta(0.4, -1.1, 0.7), delta(1e-5, -2e-5, 3e-5);
  const Eigen::Matrix3d lhs = rotation_from_vector(theta + delta);
  const Eigen::Matrix3d rhs = rotation_from_vector(theta) * rotation_from_vector(right_jacobian(theta) * delta);
  EXPECT_LT((lhs - rhs).norm(), 1e-9);
}

TEST(Camera, ProjectionJacobianWithDistortionMatchesFiniteDifferences) {
  CameraModel c = CameraModel::default_guess(1920, 1080);
  c.dist << -0.12, 0.05, 0.001, -0.002, 0.01;
  const Eigen::Vector3d x(0.4, -0.3, 3.0);
  Eigen::Matrix<double, 2, 3> J;
  c.project_camera_point(x, &J);
  for (int k = 0; k < 3; ++k) {
    Eigen::Vector3d a = x, b = x;
    a[k] += 1e-6;
    b[k] -= 1e-6;
    const Eigen::Vector2d numeric = (c.project_camera_point(a) - c.project_camera_point(b)) / 2e-6;
    EXPECT_LT((J.col(k) - numeric).norm(), 1e-4 * std::max(1.0, numeric.norm()));
  }
  // pixel_ray inverts the projection, distortion included.
  const Eigen::Vector2d uv = c.project_camera_point(x);
  EXPECT_LT((c.pixel_ray(uv) - x.normalized()).norm(), 1e-6);
}

TEST(BodyModel, LimitsClampAndMeasureViolations) {
  BodyPose pose;
  pose.joint_rotation[index(Part::kLeftShin)] = {-1.0, 0.5, 0.0};  // knee bent forward and twisted
  EXPECT_GT(limit_violation(pose), 0.9);
  const BodyPose clamped = clamp_to_limits(pose);
  EXPECT_EQ(limit_violation(clamped), 0.0);
  EXPECT_NEAR(clamped.joint_rotation[index(Part::kLeftShin)].y(), 0.0, 1e-12);  // hinge: no twist
}

TEST(BodyModel, AimPartReachesReachableDirectionsAndRespectsHinges) {
  const BodyShape shape = BodyShape::standard_adult();
  BodyPose pose;
  // Upper arm straight forward (+z in the body frame).
  BodyPose aimed = aim_part(shape, pose, Part::kLeftUpperArm, Eigen::Vector3d(0, 0, 1));
  const Kinematics kin = forward_kinematics(shape, aimed);
  const Eigen::Vector3d dir =
      (kin.parts[index(Part::kLeftUpperArm)].end - kin.parts[index(Part::kLeftUpperArm)].joint).normalized();
  EXPECT_GT(dir.dot(Eigen::Vector3d(0, 0, 1)), 0.999);
  // A knee cannot bend forward: the best it can do is straight.
  aimed = aim_part(shape, pose, Part::kLeftShin, Eigen::Vector3d(0, -0.5, 1.0));
  EXPECT_EQ(limit_violation(aimed), 0.0);
  EXPECT_LT(aimed.joint_rotation[index(Part::kLeftShin)].x(), 0.06);
}

TEST(Rasterizer, NearerPartsCoverFartherOnesAndTheBodyFillsItsBox) {
  const BodyShape shape = BodyShape::standard_adult();
  CameraModel cam = CameraModel::default_guess(640, 480);
  BodyPose pose;
  // Facing the camera 4 m away, upright (body y up -> camera -y).
  pose.root_rotation = vector_from_rotation(Eigen::Vector3d(1, -1, -1).asDiagonal().toDenseMatrix());
  pose.root_position = {0, 0, 4.0};
  pose.joint_rotation[index(Part::kLeftUpperArm)] = {-1.57, 0, 0};  // arm straight at the camera
  const ModelImage image = render_model(shape, forward_kinematics(shape, pose), cam);
  const cv::Rect box = cv::boundingRect(image.mask());
  const double f = cam.K(0, 0);
  EXPECT_NEAR(box.height, f * 1.70 / 4.0, 0.12 * f * 1.70 / 4.0);
  // The arm points at the camera and hides part of the torso; the hand, nearest
  // of all, is hidden by nothing.
  const ProjectedPart& torso = image.parts[index(Part::kTorso)];
  EXPECT_LT(torso.visible_px, torso.area_px * 0.97);
  EXPECT_GT(image.parts[index(Part::kLeftHand)].visible_px, 0.9 * image.parts[index(Part::kLeftHand)].area_px);
}

TEST(PoseJson, RoundTripsAndNamesBadFields) {
  std::mt19937 rng(3);
  const BodyPose pose = random_pose(rng);
  const BodyPose back = pose_from_json(pose_to_json(pose), "test");
  EXPECT_LT((pose_to_vector(back) - pose_to_vector(pose)).norm(), 1e-12);
  nlohmann::json bad = pose_to_json(pose);
  bad["joints"]["left_elbow"] = {0, 0, 0};
  try {
    pose_from_json(bad, "take.json");
    FAIL() << "accepted an unknown joint";
  } catch (const FormatError& e) {
    EXPECT_EQ(e.field(), "pose.joints.left_elbow");
  }
  const BodyShape shape = shape_from_json(shape_to_json(BodyShape::standard_adult(1.62)), "test");
  EXPECT_NEAR(shape.height, 1.62, 1e-12);
  EXPECT_NEAR(shape.parts[index(Part::kLeftShin)].length, BodyShape::standard_adult(1.62).parts[index(Part::kLeftShin)].length, 1e-12);
}

}  // namespace
}  // namespace kagemusha
