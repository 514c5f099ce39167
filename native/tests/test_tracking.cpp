// The tracking stage on synthetic sequences with known motion: the body model
// is drawn with a dotted texture fixed to its surface (so brightness moves with
// the parts, as on a real person), the masks are its exact silhouettes.
// Also the pose-track smoothing, the width refinement and the joint fit.
#include <cmath>
#include <random>

#include <gtest/gtest.h>
#include <opencv2/imgproc.hpp>

#include "kagemusha/initialise/initial_pose.h"
#include "kagemusha/model/joint_fit.h"
#include "kagemusha/model/pose_prior.h"
#include "kagemusha/model/rasterizer.h"
#include "kagemusha/track/flow_tracker.h"
#include "kagemusha/track/shape_refinement.h"
#include "kagemusha/util/errors.h"

namespace kagemusha {
namespace {

CameraModel test_camera() { return CameraModel::default_guess(640, 480); }

BodyPose standing(double x = 0.0) {
  BodyPose p;
  p.root_position = Eigen::Vector3d(x, 0.15, 4.0);
  // Body y (up) to camera -y (image up), facing the camera (body z -> camera -z).
  p.root_rotation = Eigen::Vector3d(3.14159265358979, 0.0, 0.0);
  p.joint_rotation[index(Part::kLeftUpperArm)] = Eigen::Vector3d(0.0, 0.0, 0.4);  // +z lifts the left arm sideways
  p.joint_rotation[index(Part::kRightUpperArm)] = Eigen::Vector3d(0.0, 0.0, -0.4);
  p.joint_rotation[index(Part::kLeftForearm)] = Eigen::Vector3d(-0.5, 0.0, 0.0);
  return p;
}

// The model drawn as a grey body with random dots fixed to its surface
// (hidden where a nearer part covers them), on a plain background.
cv::Mat textured_render(const BodyShape& shape, const BodyPose& pose, const CameraModel& camera, cv::Mat* mask) {
  const Kinematics kin = forward_kinematics(shape, pose);
  const ModelImage img = render_model(shape, kin, camera, false);
  cv::Mat image(camera.height, camera.width, CV_8U, cv::Scalar(128));
  image.setTo(90, img.labels != kNoPart);
  std::mt19937 rng(5);
  std::uniform_int_distribution<int> grey(20, 235);
  for (int i = 0; i < kPartCount; ++i) {
    const Part p = static_cast<Part>(i);
    for (const Eigen::Vector3d& local : part_surface_samples(shape.parts[i], shape.rest_direction[i], 24, 20)) {
      const int value = grey(rng);  // drawn for every point so each keeps its value between frames
      const Eigen::Vector3d X = kin.to_reference(p, local);
      const Eigen::Vector3d axis = shape.rest_direction[i];
      const Eigen::Vector3d normal = kin.parts[i].rotation * (local - axis * axis.dot(local));
      if (normal.dot(X) >= 0) continue;  // faces away from the camera
      const Eigen::Vector2d x = camera.project_camera_point(X);
      const cv::Point c(static_cast<int>(std::lround(x.x())), static_cast<int>(std::lround(x.y())));
      if (c.x < 0 || c.y < 0 || c.x >= camera.width || c.y >= camera.height) continue;
      if (img.labels.at<uint8_t>(c) != i) continue;
      // Sub-pixel centres (shift 4: 1/16 px), so the texture moves smoothly with the surface.
      const cv::Point fine(static_cast<int>(std::lround(x.x() * 16)), static_cast<int>(std::lround(x.y() * 16)));
      cv::circle(image, fine, 2 * 16, cv::Scalar(value), cv::FILLED, cv::LINE_AA, 4);
    }
  }
  if (mask) *mask = img.mask();
  return image;
}

double mean_joint_error(const BodyShape& shape, const BodyPose& a, const BodyPose& b) {
  const auto ja = cmu_joints(shape, forward_kinematics(shape, a));
  const auto jb = cmu_joints(shape, forward_kinematics(shape, b));
  double sum = 0.0;
  for (size_t i = 0; i < ja.size(); ++i) sum += (ja[i] - jb[i]).norm();
  return sum / ja.size();
}

// A short move: sideways step, torso turning, left arm rising, right knee bending.
BodyPose moving(int frame) {
  BodyPose p = standing(0.012 * frame);
  p.root_rotation = vector_from_rotation(rotation_from_vector(standing().root_rotation) *
                                         rotation_from_vector(Eigen::Vector3d(0.0, 0.015 * frame, 0.0)));
  p.joint_rotation[index(Part::kLeftUpperArm)].z() += 0.04 * frame;
  p.joint_rotation[index(Part::kRightShin)].x() += 0.03 * frame;
  return p;
}

// A person facing a y-down camera is about pi from it, where a rotation
// vector's Jacobian is singular: the optimisers step the root in its own frame.
TEST(PoseStep, RootTurnsInItsOwnFrameWithoutASingularityAtPi) {
  const BodyShape shape = BodyShape::standard_adult();
  BodyPose pose = standing();
  pose.root_rotation = Eigen::Vector3d(3.14159265358979 - 1e-4, 0.0, 0.0);
  Eigen::VectorXd step = Eigen::VectorXd::Zero(kPoseParameterCount);
  step.segment<3>(3) = Eigen::Vector3d(0.02, -0.05, 0.03);
  step[joint_parameter_offset(Part::kLeftThigh)] = -0.1;
  const BodyPose moved = apply_pose_step(pose, step);
  EXPECT_LT((pose_difference(moved, pose) - step).norm(), 1e-9);
  // The local-root Jacobian is the derivative of apply_pose_step.
  const Kinematics kin = forward_kinematics(shape, pose);
  const Eigen::Vector3d point = kin.to_reference(Part::kLeftShin, Eigen::Vector3d(0.02, -0.1, 0.03));
  const Eigen::MatrixXd J = point_jacobian(pose, kin, Part::kLeftShin, point, true);
  const Eigen::Vector3d local = kin.parts[index(Part::kLeftShin)].rotation.transpose() * (point - kin.parts[index(Part::kLeftShin)].joint);
  for (int k = 0; k < kPoseParameterCount; ++k) {
    Eigen::VectorXd d = Eigen::VectorXd::Zero(kPoseParameterCount);
    d[k] = 1e-6;
    const Eigen::Vector3d plus = forward_kinematics(shape, apply_pose_step(pose, d)).to_reference(Part::kLeftShin, local);
    const Eigen::Vector3d minus = forward_kinematics(shape, apply_pose_step(pose, -d)).to_reference(Part::kLeftShin, local);
    EXPECT_LT((J.col(k) - (plus - minus) / 2e-6).norm(), 1e-6) << "parameter " << k;
  }
}

TEST(FlowTracker, HoldsStillOnAStillFrame) {
  const BodyShape shape = BodyShape::standard_adult();
  const CameraModel camera = test_camera();
  cv::Mat mask;
  const cv::Mat image = textured_render(shape, standing(), camera, &mask);
  FlowTracker tracker(shape, camera, 1.0);
  tracker.reset(tracker.prepare(image, mask), standing());
  for (int i = 0; i < 5; ++i) tracker.track(tracker.prepare(image, mask));
  EXPECT_LT(mean_joint_error(shape, tracker.pose(), standing()), 0.01);
}

TEST(FlowTracker, FollowsAKnownMotionFarBetterThanStandingStill) {
  const BodyShape shape = BodyShape::standard_adult();
  const CameraModel camera = test_camera();
  for (const bool silhouette : {true, false}) {
    TrackerSettings settings;
    settings.use_silhouette = silhouette;
    FlowTracker tracker(shape, camera, 1.0, settings);
    cv::Mat mask;
    tracker.reset(tracker.prepare(textured_render(shape, moving(0), camera, &mask), mask), moving(0));
    TrackStep step;
    for (int f = 1; f <= 12; ++f) {
      step = tracker.track(tracker.prepare(textured_render(shape, moving(f), camera, &mask), mask));
    }
    const double tracked = mean_joint_error(shape, step.pose, moving(12));
    const double still = mean_joint_error(shape, moving(0), moving(12));
    SCOPED_TRACE(silhouette ? "with the silhouette term" : "brightness only");
    EXPECT_LT(tracked, 0.25 * still) << "tracked " << tracked << " m, standing still " << still << " m";
    EXPECT_LT(tracked, 0.03);
    if (silhouette) {
      EXPECT_GT(step.iou, 0.85);
    }
    EXPECT_GT(step.flow_points, 300);
  }
}

TEST(FlowTracker, RejectsFramesItDidNotPrepare) {
  const BodyShape shape = BodyShape::standard_adult();
  FlowTracker tracker(shape, test_camera(), 0.5);
  EXPECT_THROW(tracker.track(TrackerFrame{}), InputError);  // not started
  cv::Mat wrong(100, 100, CV_8U, cv::Scalar(0));
  TrackerFrame unprepared;
  unprepared.grey = wrong;
  EXPECT_THROW(tracker.reset(unprepared, standing()), InputError);
  EXPECT_THROW(FlowTracker(shape, test_camera(), 1.5), InputError);
}

TEST(PosePrior, GradientMatchesFiniteDifferences) {
  BodyPose pose = standing();
  pose.joint_rotation[index(Part::kLeftThigh)] = Eigen::Vector3d(-0.6, 0.1, 0.2);
  pose.joint_rotation[index(Part::kRightShin)] = Eigen::Vector3d(0.9, 0.0, 0.0);
  pose.joint_rotation[index(Part::kHead)] = Eigen::Vector3d(0.2, -0.3, 0.05);
  const PosePriorTerm term = pose_prior_term(pose);
  const Eigen::VectorXd v = pose_to_vector(pose);
  int checked = 0;
  for (int i = 6; i < kPoseParameterCount; ++i) {
    Eigen::VectorXd up = v, down = v;
    up[i] += 1e-6;
    down[i] -= 1e-6;
    const double numeric =
        (pose_prior_term(pose_from_vector(up), false).cost - pose_prior_term(pose_from_vector(down), false).cost) / 2e-6;
    EXPECT_NEAR(term.gradient[i], numeric, 1e-4 * std::max(1.0, std::abs(numeric))) << "parameter " << i;
    checked += term.gradient[i] != 0.0;
  }
  EXPECT_EQ(checked, pose_prior_dimensions());
  EXPECT_EQ(pose_prior_dimensions(), 19);
}

TEST(PosePrior, PrefersPosesPeopleTake) {
  // Standing with the elbows a little bent against the same body with its
  // thighs thrown out sideways and its upper arms twisted a half turn: both
  // within the joint limits, only one of them common.
  const BodyPose usual = standing();
  BodyPose odd = usual;
  odd.joint_rotation[index(Part::kLeftThigh)] = Eigen::Vector3d(0.3, 0.0, 1.0);
  odd.joint_rotation[index(Part::kRightThigh)] = Eigen::Vector3d(0.3, 0.0, -1.0);
  odd.joint_rotation[index(Part::kLeftUpperArm)] = Eigen::Vector3d(0.0, 1.5, 0.4);
  const double usual_cost = pose_prior_term(usual, false).cost, odd_cost = pose_prior_term(odd, false).cost;
  EXPECT_LT(usual_cost, 50.0);  // everyday motion: 35-45 (pose_prior.h)
  EXPECT_GT(odd_cost, usual_cost + 20.0);
}

TEST(PoseSmoothing, KeepsConstantTracksAndDampsJitter) {
  std::vector<BodyPose> still(9, standing()), noisy;
  for (const BodyPose& p : smooth_pose_track(still, 1.5))
    EXPECT_LT(mean_joint_error(BodyShape::standard_adult(), p, standing()), 1e-9);
  std::mt19937 rng(3);
  std::normal_distribution<double> g(0.0, 0.05);
  for (int i = 0; i < 30; ++i) {
    BodyPose p = standing();
    p.joint_rotation[index(Part::kLeftForearm)].x() += g(rng);
    p.root_position.x() += 0.3 * g(rng);
    noisy.push_back(p);
  }
  const std::vector<BodyPose> smooth = smooth_pose_track(noisy, 1.5);
  double before = 0.0, after = 0.0;
  for (size_t i = 0; i < noisy.size(); ++i) {
    before += mean_joint_error(BodyShape::standard_adult(), noisy[i], standing());
    after += mean_joint_error(BodyShape::standard_adult(), smooth[i], standing());
  }
  EXPECT_LT(after, 0.75 * before);
  EXPECT_EQ(smooth_pose_track(noisy, 0.0).size(), noisy.size());
}

TEST(WidthRefinement, RecoversThickerLimbs) {
  const BodyShape standard = BodyShape::standard_adult();
  BodyShape thick = standard;
  for (PartShape& p : thick.parts) {
    p.radius_x *= 1.3;
    p.radius_z *= 1.3;
  }
  const CameraModel camera = test_camera();
  std::vector<ShapeSample> samples;
  for (int f = 0; f < 12; f += 3) samples.push_back({moving(f), render_model(thick, forward_kinematics(thick, moving(f)), camera, false).mask()});
  const WidthRefinement w = refine_part_widths(standard, samples, camera);
  EXPECT_GT(w.iou_after, w.iou_before + 0.03);
  EXPECT_NEAR(w.width_scale[index(Part::kTorso)], 1.3, 0.2);
  EXPECT_NEAR(w.width_scale[index(Part::kLeftThigh)], 1.3, 0.25);
  EXPECT_DOUBLE_EQ(w.width_scale[index(Part::kLeftThigh)], w.width_scale[index(Part::kRightThigh)]);
}

TEST(LengthRefinement, RecoversShorterArmsAndKeepsTheLegs) {
  const BodyShape standard = BodyShape::standard_adult();
  BodyShape person = standard;
  for (const Part p : {Part::kLeftUpperArm, Part::kRightUpperArm, Part::kLeftForearm, Part::kRightForearm})
    person.parts[index(p)].length *= 0.88;
  person.attach_joints_to_bones();
  const CameraModel camera = test_camera();
  std::vector<ShapeSample> samples;
  for (int f = 0; f < 24; f += 3) {
    BodyPose pose = moving(f);
    // Arms out to the side, where the silhouette shows where they end.
    pose.joint_rotation[index(Part::kLeftUpperArm)].z() = 0.9 + 0.02 * f;
    pose.joint_rotation[index(Part::kRightUpperArm)].z() = -0.8;
    samples.push_back({pose, render_model(person, forward_kinematics(person, pose), camera, false).mask()});
  }
  const LengthRefinement r = refine_part_lengths(standard, samples, camera);
  EXPECT_GT(r.iou_after, r.iou_before + 0.01);
  const double arm = (r.length_scale[index(Part::kLeftUpperArm)] * standard.parts[index(Part::kLeftUpperArm)].length +
                      r.length_scale[index(Part::kLeftForearm)] * standard.parts[index(Part::kLeftForearm)].length) /
                     (standard.parts[index(Part::kLeftUpperArm)].length + standard.parts[index(Part::kLeftForearm)].length);
  EXPECT_NEAR(arm, 0.88, 0.04);
  EXPECT_NEAR(r.length_scale[index(Part::kLeftThigh)], 1.0, 0.04);
  EXPECT_NEAR(r.length_scale[index(Part::kLeftShin)], 1.0, 0.04);
  EXPECT_DOUBLE_EQ(r.length_scale[index(Part::kLeftForearm)], r.length_scale[index(Part::kRightForearm)]);
  EXPECT_DOUBLE_EQ(r.length_scale[index(Part::kTorso)], 1.0);
  EXPECT_THROW(refine_part_lengths(standard, {}, camera), InputError);
}

TEST(JointFit, RecoversAPoseFromItsJoints) {
  const BodyShape shape = BodyShape::standard_adult(1.8);
  BodyPose truth = moving(10);
  truth.joint_rotation[index(Part::kLeftThigh)] = Eigen::Vector3d(-0.6, 0.0, 0.1);
  truth.joint_rotation[index(Part::kRightForearm)] = Eigen::Vector3d(-1.2, 0.0, 0.0);
  const std::vector<Eigen::Vector3d> joints = cmu_joints(shape, forward_kinematics(shape, truth));
  const JointFit fit = fit_pose_to_joints(shape, joints);
  EXPECT_LT(fit.rms_m, 0.005);
  EXPECT_NEAR(shape_fitted_to_joints(joints).height, 1.8, 0.05);
  EXPECT_THROW(fit_pose_to_joints(shape, std::vector<Eigen::Vector3d>(3)), InputError);
}

}  // namespace
}  // namespace kagemusha

