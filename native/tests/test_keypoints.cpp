// Keypoints: their take form, the depth-mirrored twin they tell apart, and
// their use by the initial pose and the tracker (keypoints made here by
// projecting a known pose's joints, so the truth is exact).
#include <cmath>

#include <gtest/gtest.h>
#include <opencv2/imgproc.hpp>

#include "kagemusha/initialise/initial_pose.h"
#include "kagemusha/initialise/silhouette_database.h"
#include "kagemusha/keypoints/body_keypoints.h"
#include "kagemusha/model/rasterizer.h"
#include "kagemusha/take/pose_json.h"
#include "kagemusha/take/take.h"
#include "kagemusha/track/flow_tracker.h"
#include "kagemusha/util/errors.h"

namespace kagemusha {
namespace {

constexpr double kPi = 3.14159265358979323846;

// A walker seen from the side by a level camera at the origin (camera frame:
// x right, y down, z forward), 4 m away, mid-stride: left leg forward.
BodyPose side_walk() {
  BodyPose p;
  p.root_position = Eigen::Vector3d(0, 0.05, 4.0);
  // Body frame (y up, z forward) turned to face the camera's +x, upright (camera y is down).
  const Eigen::Matrix3d upright = Eigen::AngleAxisd(kPi, Eigen::Vector3d::UnitX()).toRotationMatrix();
  p.root_rotation = vector_from_rotation(Eigen::AngleAxisd(kPi / 2, Eigen::Vector3d::UnitY()).toRotationMatrix() * upright);
  p.joint_rotation[index(Part::kLeftThigh)] = Eigen::Vector3d(-0.45, 0, 0);
  p.joint_rotation[index(Part::kRightThigh)] = Eigen::Vector3d(0.35, 0, 0);
  p.joint_rotation[index(Part::kRightShin)] = Eigen::Vector3d(0.5, 0, 0);
  p.joint_rotation[index(Part::kLeftUpperArm)] = Eigen::Vector3d(0.35, 0, 0);
  p.joint_rotation[index(Part::kRightUpperArm)] = Eigen::Vector3d(-0.35, 0, 0);
  return clamp_to_limits(p);
}

CameraModel level_camera() { return camera_frame_of(CameraModel::default_guess(960, 540)); }

// The keypoints a perfect network would give: the limb joints projected.
BodyKeypoints exact_keypoints(const BodyShape& shape, const BodyPose& pose, const CameraModel& camera) {
  BodyKeypoints k;
  const auto joints = cmu_joints(shape, forward_kinematics(shape, pose));
  for (int j = 0; j < static_cast<int>(joints.size()); ++j) {
    const int i = keypoint_of_cmu_joint(j);
    if (i < 0) continue;
    k.pixel[static_cast<size_t>(i)] = camera.project_camera_point(joints[static_cast<size_t>(j)]);
    k.visibility[static_cast<size_t>(i)] = 1.0;
  }
  k.presence = 1.0;
  return k;
}

double mean_joint_distance(const BodyShape& shape, const BodyPose& a, const BodyPose& b) {
  const auto ja = cmu_joints(shape, forward_kinematics(shape, a)), jb = cmu_joints(shape, forward_kinematics(shape, b));
  double s = 0;
  for (size_t j = 0; j < ja.size(); ++j) s += (ja[j] - jb[j]).norm();
  return s / static_cast<double>(ja.size());
}

double person_height_px(const cv::Mat& mask) { return cv::boundingRect(mask).height; }

TEST(Keypoints, JsonRoundTripAndClearErrors) {
  BodyKeypoints k;
  for (int i = 0; i < BodyKeypoints::kCount; ++i) {
    k.pixel[static_cast<size_t>(i)] = Eigen::Vector2d(10.25 + i, 300.5 - i);
    k.visibility[static_cast<size_t>(i)] = i / 40.0;
  }
  k.presence = 0.97;
  k.has_world = true;
  for (int i = 0; i < BodyKeypoints::kCount; ++i) k.world[static_cast<size_t>(i)] = Eigen::Vector3d(0.01 * i, -0.5, 0.2);
  const BodyKeypoints back = keypoints_from_json(keypoints_to_json(k), "t");
  ASSERT_TRUE(back.has_world);
  EXPECT_NEAR((back.world[7] - Eigen::Vector3d(0.07, -0.5, 0.2)).norm(), 0.0, 1e-4);
  for (int i = 0; i < BodyKeypoints::kCount; ++i) {
    EXPECT_NEAR((back.pixel[static_cast<size_t>(i)] - k.pixel[static_cast<size_t>(i)]).norm(), 0.0, 1e-3);
    EXPECT_NEAR(back.visibility[static_cast<size_t>(i)], k.visibility[static_cast<size_t>(i)], 1e-3);
  }
  EXPECT_NEAR(back.presence, 0.97, 1e-3);
  EXPECT_EQ(keypoint_names()[11], "left_shoulder");
  EXPECT_EQ(keypoint_names()[28], "right_ankle");

  nlohmann::json bad = keypoints_to_json(k);
  bad["points"][3][2] = 1.5;
  try {
    keypoints_from_json(bad, "take.json");
    FAIL() << "a visibility of 1.5 was accepted";
  } catch (const FormatError& e) {
    EXPECT_EQ(e.field(), "keypoints.points[3]");
  }
  bad = keypoints_to_json(k);
  bad["world"][2] = {1, 2};
  EXPECT_THROW(keypoints_from_json(bad, "take.json"), FormatError);
  bad = keypoints_to_json(k);
  bad["points"].erase(0);
  EXPECT_THROW(keypoints_from_json(bad, "take.json"), FormatError);
  EXPECT_THROW(keypoints_from_json(nlohmann::json::array(), "take.json"), FormatError);
}

TEST(Keypoints, TakeFramesCarryThemAndOldTakesReadWithout) {
  Take take;
  take.source.path = "/v.mp4";
  take.source.video = VideoInfo{};
  take.source.video.frame_count = 2;
  take.source.video.width = 64;
  take.source.video.height = 48;
  take.source.video.fps = 30;
  take.frame_range = {0, 2};
  take.fps = 30;
  take.camera = CameraModel::default_guess(64, 48);
  take.frames.resize(2);
  take.frames[1].index = 1;
  BodyKeypoints k;
  k.pixel[15] = Eigen::Vector2d(12, 34);
  k.visibility[15] = 0.8;
  take.frames[1].keypoints = k;
  const nlohmann::json j = take_to_json(take);
  EXPECT_FALSE(j["frames"][0].contains("keypoints")) << "frames without keypoints write no field";
  const Take back = take_from_json(j, "take.json");
  EXPECT_FALSE(back.frames[0].keypoints.has_value());
  ASSERT_TRUE(back.frames[1].keypoints.has_value());
  EXPECT_NEAR((back.frames[1].keypoints->pixel[15] - Eigen::Vector2d(12, 34)).norm(), 0.0, 1e-9);
  nlohmann::json broken = j;
  broken["frames"][1]["keypoints"]["presence"] = "high";
  EXPECT_THROW(take_from_json(broken, "take.json"), FormatError);

  nlohmann::json lifted = j;
  lifted["frames"][1]["pose"] = pose_to_json(side_walk());
  lifted["frames"][1]["pose"]["keypoint_pose"] = pose_to_json(side_walk());
  EXPECT_NO_THROW(take_from_json(lifted, "take.json"));
  lifted["frames"][1]["pose"]["keypoint_pose"]["root_position"] = {1, 2};
  EXPECT_THROW(take_from_json(lifted, "take.json"), FormatError) << "a malformed keypoint pose is refused";
}

TEST(Keypoints, TwinCastsTheSameSilhouetteAndTheKeypointsTellItApart) {
  const BodyShape shape = BodyShape::standard_adult(1.75);
  const CameraModel camera = level_camera();
  const BodyPose pose = side_walk();
  const BodyPose twin = depth_mirrored_twin(shape, pose);
  const cv::Mat mask = render_model(shape, forward_kinematics(shape, pose), camera, false).mask();
  const cv::Mat twin_mask = render_model(shape, forward_kinematics(shape, twin), camera, false).mask();
  EXPECT_GT(mask_iou(mask, twin_mask), 0.8) << "the twin is the silhouette's other reading (4 m away: 0.83)";
  EXPECT_GT(mean_joint_distance(shape, pose, twin), 0.08) << "... of a different pose";
  EXPECT_LT(mean_joint_distance(shape, depth_mirrored_twin(shape, twin), pose), 0.03) << "the twin's twin is the pose";

  const BodyKeypoints keypoints = exact_keypoints(shape, pose, camera);
  const double h = person_height_px(mask);
  const double own = keypoint_error(shape, pose, camera, keypoints, h, 0.5);
  const double other = keypoint_error(shape, twin, camera, keypoints, h, 0.5);
  EXPECT_LT(own, 1e-6);
  EXPECT_GT(other, 0.03) << "the twin's left leg is where the pose's right leg is";
  BodyKeypoints hidden = keypoints;
  hidden.visibility.fill(0.2);
  EXPECT_EQ(keypoint_error(shape, pose, camera, hidden, h, 0.5), -1.0) << "too few keypoints believed in view";
}

TEST(Keypoints, InitialPoseTakesTheReadingTheKeypointsAgreeWith) {
  const SilhouetteDatabase db = SilhouetteDatabase::build(DatabaseSpec{});  // the library's (a few seconds)
  const BodyShape shape = db.shape();
  const CameraModel camera = level_camera();
  const BodyPose truth = side_walk();
  const cv::Mat mask = render_model(shape, forward_kinematics(shape, truth), camera).mask();
  const BodyKeypoints keypoints = exact_keypoints(shape, truth, camera);
  const InitialPose with = estimate_initial_pose(mask, camera, shape, db, {}, &keypoints);
  InitialPoseSettings no_lines;
  no_lines.keypoint_lines = false;
  const InitialPose choice_only = estimate_initial_pose(mask, camera, shape, db, no_lines, &keypoints);
  ASSERT_GE(with.keypoint_error, 0.0);

  EXPECT_LT(with.keypoint_error, 0.03) << "the kept reading agrees with the keypoints";
  EXPECT_LE(with.keypoint_error, choice_only.keypoint_error + 1e-9) << "the keypoints' lines help the EKF";
  ASSERT_FALSE(with.reading_keypoint_errors.empty());
  for (double e : with.reading_keypoint_errors)
    if (e >= 0) {
      EXPECT_LE(with.keypoint_error, e + 0.01 + 1e-9) << "no reading agreed clearly better";
    }
  // The labelled legs: the estimate's left knee is the truth's, not the right one.
  const auto est = cmu_joints(shape, forward_kinematics(shape, with.refined));
  const auto tru = cmu_joints(shape, forward_kinematics(shape, truth));
  constexpr size_t kLeftKnee = 9, kRightKnee = 12;
  const Eigen::Vector2d left = camera.project_camera_point(est[kLeftKnee]);
  EXPECT_LT((left - camera.project_camera_point(tru[kLeftKnee])).norm(),
            (left - camera.project_camera_point(tru[kRightKnee])).norm());
}

// The network's 3D guess of a pose: its joints about the hips, in an average
// person's metres (scaled), with the head and neck points where BlazePose has them.
BodyKeypoints world_guess(const BodyShape& shape, const BodyPose& pose, double scale) {
  BodyKeypoints k;
  const auto joints = cmu_joints(shape, forward_kinematics(shape, pose));
  const Eigen::Vector3d hips = 0.5 * (joints[8] + joints[11]);
  for (int j = 0; j < static_cast<int>(joints.size()); ++j)
    if (const int i = keypoint_of_cmu_joint(j); i >= 0) k.world[static_cast<size_t>(i)] = scale * (joints[static_cast<size_t>(j)] - hips);
  k.world[7] = k.world[8] = scale * (joints[0] - hips);  // ears: the head's bone head
  k.presence = 1.0;
  k.has_world = true;
  return k;
}

TEST(Keypoints, WorldGuessTellsTheTwinAndLiftsThePose) {
  const BodyShape shape = BodyShape::standard_adult(1.75);
  const BodyPose truth = side_walk();
  const BodyPose twin = depth_mirrored_twin(shape, truth);
  const BodyKeypoints guess = world_guess(shape, truth, 0.93);  // the network's person is a little smaller
  EXPECT_LT(world_keypoint_error(shape, truth, guess), 0.01) << "scale does not count";
  const double twin_error = world_keypoint_error(shape, twin, guess);
  EXPECT_GT(twin_error, InitialPoseSettings{}.keypoint_lift_threshold)
      << "the twin's legs go the other way along the view ray: the 2D keypoints cannot see it, the 3D guess can";

  const BodyPose lifted = lift_pose_from_keypoints(shape, twin, guess);
  EXPECT_LT(mean_joint_distance(shape, lifted, truth), 0.03) << "lifted from the twin back onto the truth";
  EXPECT_LT(world_keypoint_error(shape, lifted, guess), 0.1);
  BodyKeypoints flat = guess;
  flat.has_world = false;
  EXPECT_EQ(world_keypoint_error(shape, truth, flat), -1.0) << "no 3D guess, no error";

  InitialPose estimate;
  estimate.refined = twin;
  attach_keypoint_pose(estimate, shape, guess, {});
  ASSERT_TRUE(estimate.has_keypoint_pose);
  EXPECT_NEAR(estimate.world_error, twin_error, 1e-12);
  estimate.refined = truth;
  attach_keypoint_pose(estimate, shape, guess, {});
  EXPECT_FALSE(estimate.has_keypoint_pose) << "a reading that agrees keeps no keypoint pose";
  estimate.refined = twin;
  BodyKeypoints absent = guess;
  absent.presence = 0.2;
  attach_keypoint_pose(estimate, shape, absent, {});
  EXPECT_FALSE(estimate.has_keypoint_pose) << "the network saw no person";
}

TEST(Keypoints, TrackerTermPullsALimbOntoItsKeypoint) {
  const BodyShape shape = BodyShape::standard_adult(1.75);
  const CameraModel camera = CameraModel::default_guess(960, 540);
  BodyPose truth = side_walk();
  truth.joint_rotation[index(Part::kLeftForearm)] = Eigen::Vector3d(-1.0, 0, 0);
  BodyPose start = truth;
  start.joint_rotation[index(Part::kLeftForearm)] = Eigen::Vector3d(-0.75, 0, 0);
  const cv::Mat mask = render_model(shape, forward_kinematics(shape, truth), camera_frame_of(camera), false).mask();
  cv::Mat grey(mask.size(), CV_8U, cv::Scalar(90));
  grey.setTo(160, mask);  // flat shading: the flow sees only the outline
  constexpr size_t kLeftHand = 4;
  const auto wrist_error = [&](double weight) {
    TrackerSettings settings;
    settings.keypoint_weight = weight;
    settings.pose_prior_weight = 0.0;  // the keypoint term alone (the prior holds a forearm bend back)
    FlowTracker tracker(shape, camera, 0.5, settings);
    tracker.reset(tracker.prepare(grey, mask), start);
    TrackerFrame frame = tracker.prepare(grey, mask);
    frame.keypoints = tracker.prepare_keypoints(exact_keypoints(shape, truth, camera_frame_of(camera)));
    // The same frame a few times: the pull per frame is soft (the tracker's
    // prior on the change between frames), it adds up over frames.
    TrackStep step;
    for (int k = 0; k < 6; ++k) step = tracker.track(frame);
    if (weight > 0) {
      EXPECT_EQ(step.keypoint_points, 12);
    }
    const auto est = cmu_joints(shape, forward_kinematics(shape, step.pose));
    const auto tru = cmu_joints(shape, forward_kinematics(shape, truth));
    return (camera.project_camera_point(est[kLeftHand]) - camera.project_camera_point(tru[kLeftHand])).norm();
  };
  const double without = wrist_error(0.0), with = wrist_error(1.0);
  // A soft pull (8 px of noise against the prior on a frame's change): it
  // moves the wrist a quarter of the way here (20 -> 15 px).
  EXPECT_LT(with, 0.85 * without) << "without keypoints " << without << " px, with " << with << " px";
}

}  // namespace
}  // namespace kagemusha
