// The initial-pose stage: the per-part EKF on synthetic segments, chi-square
// gating, the silhouette database (self-queries, coarse index, file round
// trip) and the whole match + EKF on model renders with known poses.
#include <cmath>
#include <fstream>
#include <numeric>
#include <random>

#include <gtest/gtest.h>
#include <opencv2/imgproc.hpp>

#include "kagemusha/initialise/centre_lines.h"
#include "kagemusha/initialise/initial_pose.h"
#include "kagemusha/initialise/part_ekf.h"
#include "kagemusha/initialise/silhouette_database.h"
#include "kagemusha/model/rasterizer.h"
#include "kagemusha/util/errors.h"
#include "test_helpers.h"

namespace kagemusha {
namespace {

constexpr double kPi = 3.14159265358979323846;

// Plane through the camera centre and the image of a 3D segment.
PlaneObservation observe(const Eigen::Vector3d& a, const Eigen::Vector3d& b, double sigma) {
  PlaneObservation o;
  o.normal = plane_normal(a, b);
  o.sigma = sigma;
  return o;
}

double plane_residual(const PlaneObservation& o, const Eigen::Vector3d& a, const Eigen::Vector3d& b) {
  return std::hypot(o.normal.dot(a), o.normal.dot(b));
}

TEST(PartEkf, MeasurementJacobianMatchesFiniteDifferences) {
  const Eigen::Vector3d p1(0.1, -0.2, 3.0), p2(0.2, 0.1, 3.2), joint = p1;
  const Eigen::Vector3d n = Eigen::Vector3d(0.3, -0.8, 0.2).normalized();
  Vector6d a;
  a << 0.2, -0.1, 0.3, 0.01, 0.02, -0.03;
  Eigen::Matrix<double, 2, 6> H;
  plane_measurement(a, p1, p2, joint, n, &H);
  for (int k = 0; k < 6; ++k) {
    Vector6d x = a, y = a;
    x[k] += 1e-6;
    y[k] -= 1e-6;
    const Eigen::Vector2d numeric =
        (plane_measurement(x, p1, p2, joint, n, nullptr) - plane_measurement(y, p1, p2, joint, n, nullptr)) / 2e-6;
    EXPECT_LT((H.col(k) - numeric).norm(), 1e-7) << k;
  }
}

TEST(PartEkf, ConvergesOntoTheObservedPlane) {
  std::mt19937 rng(11);
  std::normal_distribution<double> g(0.0, 1.0);
  for (int trial = 0; trial < 50; ++trial) {
    // True forearm; the model's guess is turned by up to ~20 degrees about its joint.
    const Eigen::Vector3d joint(0.2 * g(rng), 0.2 * g(rng), 3.5);
    const Eigen::Vector3d truth_end = joint + Eigen::Vector3d(0.2, 0.15, 0.05 * g(rng));
    const Eigen::Vector3d err(0.2 * g(rng), 0.2 * g(rng), 0.2 * g(rng));
    const Eigen::Vector3d model_end = joint + rotation_from_vector(err) * (truth_end - joint);
    const PlaneObservation obs = observe(joint, truth_end, 0.002);
    PartEkfSettings s;
    s.prior_covariance.setZero();
    s.prior_covariance.diagonal() << 0.25, 0.25, 0.25, 1e-4, 1e-4, 1e-4;
    s.gate = 1e9;  // this test is about the update, not the gate
    const PartEkfResult r = refine_part(joint, model_end, joint, {obs}, s);
    ASSERT_TRUE(r.updated);
    const double before = plane_residual(obs, joint, model_end);
    const double after = plane_residual(obs, r.start, r.end);
    EXPECT_LT(after, 0.1 * before + 0.004) << "trial " << trial;
    // The posterior is tighter than the prior in the observed directions.
    EXPECT_LT(r.covariance.trace(), s.prior_covariance.trace());
  }
}

TEST(PartEkf, GateRejectsOutliersAndPicksTheNearestCandidate) {
  const Eigen::Vector3d joint(0.0, 0.0, 3.0), end(0.0, 0.4, 3.0);
  PartEkfSettings s;
  s.prior_covariance.setZero();
  s.prior_covariance.diagonal() << 0.01, 0.01, 0.01, 1e-4, 1e-4, 1e-4;
  // Candidates: a line 1 m off to the side (outlier), one slightly off, one a bit more.
  const std::vector<PlaneObservation> candidates = {
      observe(joint + Eigen::Vector3d(1.0, 0, 0), end + Eigen::Vector3d(1.0, 0, 0), 0.005),
      observe(joint + Eigen::Vector3d(0.01, 0, 0), end + Eigen::Vector3d(0.02, 0, 0), 0.005),
      observe(joint + Eigen::Vector3d(0.03, 0, 0), end + Eigen::Vector3d(0.05, 0, 0), 0.005)};
  const PartEkfResult r = refine_part(joint, end, joint, candidates, s);
  ASSERT_EQ(r.mahalanobis.size(), 3u);
  EXPECT_GT(r.mahalanobis[0], 9.21);
  EXPECT_EQ(r.chosen, 1);
  EXPECT_TRUE(r.updated);
  // Only the outlier: nothing passes, nothing changes.
  const PartEkfResult none = refine_part(joint, end, joint, {candidates[0]}, s);
  EXPECT_FALSE(none.updated);
  EXPECT_EQ(none.chosen, -1);
  EXPECT_EQ((none.end - end).norm(), 0.0);
}

TEST(CentreLines, OverlapTestAndPrincipalAxis) {
  EXPECT_TRUE(segments_overlap({0, 0}, {10, 0}, {5, 3}, {15, 3}));
  EXPECT_FALSE(segments_overlap({0, 0}, {10, 0}, {20, 3}, {30, 3}));
  // A bar region fully inside the person gives a line along the bar.
  ModelImage model;
  model.labels = cv::Mat(100, 100, CV_8U, cv::Scalar(kNoPart));
  cv::rectangle(model.labels, cv::Rect(20, 45, 60, 10), cv::Scalar(index(Part::kLeftForearm)), cv::FILLED);
  ProjectedPart& p = model.parts[index(Part::kLeftForearm)];
  p.in_view = true;
  p.area_px = p.visible_px = 600;
  p.joint_px = {20, 50};
  p.end_px = {80, 50};
  p.hull = {{20, 45}, {79, 45}, {79, 54}, {20, 54}};
  p.exposed_outline = 1.0;
  cv::Mat mask = cv::Mat::zeros(100, 100, CV_8U);
  cv::rectangle(mask, cv::Rect(20, 46, 60, 8), cv::Scalar(255), cv::FILLED);
  const auto lines = centre_lines(mask, model);
  const CentreLine& l = lines[index(Part::kLeftForearm)];
  ASSERT_TRUE(l.valid);
  EXPECT_NEAR(l.start.y(), 49.5, 0.6);
  EXPECT_NEAR(l.end.y(), 49.5, 0.6);
  EXPECT_LT(l.start.x(), 25);  // oriented from the joint
  EXPECT_GT(l.end.x(), 75);
  EXPECT_FALSE(lines[index(Part::kTorso)].valid);
}

DatabaseSpec small_spec() {
  DatabaseSpec s;
  s.poses = 30;
  s.yaws = 12;
  s.elevations_deg = {0.0, 20.0};
  return s;
}

TEST(SilhouetteDatabase, EntriesFindThemselvesAndTheCoarseIndexAgrees) {
  const SilhouetteDatabase db = SilhouetteDatabase::build(small_spec());
  ASSERT_EQ(db.size(), 30u * 12u * 2u);
  // Re-render a few entries as query silhouettes: each must come back first.
  const CameraModel cam = [] {
    CameraModel c;
    c.width = c.height = 256;
    c.K << 380, 0, 127.5, 0, 380, 127.5, 0, 0, 1;
    return c;
  }();
  int agree = 0;
  for (size_t i = 0; i < db.size(); i += 37) {
    BodyPose pose = db.entry(i).pose;
    pose.root_position = {0, 0, 4.0};
    const cv::Mat mask = render_model(db.shape(), forward_kinematics(db.shape(), pose), cam).mask();
    const auto d = silhouette_descriptor(normalise_silhouette(mask).mask);
    const auto fast = db.query(d, 3);
    const auto exact = db.query_exhaustive(d, 3);
    EXPECT_EQ(exact.front().entry, static_cast<int>(i));
    EXPECT_NEAR(exact.front().distance, 0.0, 1e-9);
    agree += fast.front().entry == exact.front().entry;
  }
  EXPECT_EQ(agree, static_cast<int>((db.size() + 36) / 37));
}

TEST(SilhouetteDatabase, FileRoundTripIsExactAndReproducible) {
  testing::TempDir dir("db");
  const SilhouetteDatabase db = SilhouetteDatabase::build(small_spec());
  db.save(dir.path() / "a.kgsdb");
  SilhouetteDatabase::build(small_spec()).save(dir.path() / "b.kgsdb");
  std::ifstream a(dir.path() / "a.kgsdb", std::ios::binary), b(dir.path() / "b.kgsdb", std::ios::binary);
  const std::string sa((std::istreambuf_iterator<char>(a)), {}), sb((std::istreambuf_iterator<char>(b)), {});
  EXPECT_EQ(sa, sb) << "same spec and seed must give the same bytes";
  const SilhouetteDatabase back = SilhouetteDatabase::load(dir.path() / "a.kgsdb");
  ASSERT_EQ(back.size(), db.size());
  EXPECT_EQ(back.entry(100).family, db.entry(100).family);
  EXPECT_LT((back.entry(100).pose.root_rotation - db.entry(100).pose.root_rotation).norm(), 1e-6);
  // Truncated and foreign files are refused with a clear error.
  std::ofstream(dir.path() / "cut.kgsdb", std::ios::binary) << sa.substr(0, sa.size() / 2);
  EXPECT_THROW(SilhouetteDatabase::load(dir.path() / "cut.kgsdb"), FormatError);
  std::ofstream(dir.path() / "text.kgsdb") << "not a database";
  EXPECT_THROW(SilhouetteDatabase::load(dir.path() / "text.kgsdb"), FormatError);
  EXPECT_THROW(SilhouetteDatabase::load(dir.path() / "missing.kgsdb"), FileError);
}

TEST(InitialPose, RecoversPosesOfModelRendersAndTheEkfHelps) {
  // Query poses: database poses with every joint moved by up to ~0.15 rad and
  // turned to yaws between the database's, seen by a calibrated camera from
  // 12 degrees above (the database has 0, 15 and 30).
  DatabaseSpec spec;
  spec.poses = 120;
  const SilhouetteDatabase db = SilhouetteDatabase::build(spec);
  const BodyShape shape = db.shape();
  CameraModel cam = CameraModel::default_guess(960, 540);
  cam.source = "calibration";
  const double e = 12.0 * 3.14159265 / 180.0;
  // World z up; the camera 4.5 m away on -y, looking along +y and down by e.
  Eigen::Matrix3d R;
  R << 1, 0, 0, 0, -std::sin(e), -std::cos(e), 0, std::cos(e), -std::sin(e);
  cam.R = R;
  cam.t = -R * Eigen::Vector3d(0, -4.5, 1.0 + 4.5 * std::tan(e));
  auto poses = make_pose_set(spec.poses, spec.seed);
  poses.resize(30);
  std::uniform_real_distribution<double> jitter(-0.15, 0.15);
  std::mt19937 jitter_rng(17);
  for (auto& [family, body] : poses) {
    for (int i = 1; i < kPartCount; ++i)
      for (int c = 0; c < 3; ++c) body.joint_rotation[i][c] += jitter(jitter_rng);
    body = clamp_to_limits(body);
  }
  std::vector<double> matched, refined, ious_matched, ious_refined;
  std::mt19937 rng(5);
  std::uniform_real_distribution<double> yaw(0, 6.283);
  for (const auto& [family, body] : poses) {
    BodyPose world = body;
    // Upright body frame (y up) -> world (z up), turned by a random yaw.
    Eigen::Matrix3d up;
    up << 1, 0, 0, 0, 0, -1, 0, 1, 0;
    world.root_rotation = vector_from_rotation(Eigen::AngleAxisd(yaw(rng), Eigen::Vector3d::UnitZ()) * up *
                                               rotation_from_vector(body.root_rotation));
    world.root_position = {0, 0, 1.0};
    const cv::Mat mask = render_model(shape, forward_kinematics(shape, world), cam).mask();
    const InitialPose r = estimate_initial_pose(mask, cam, shape, db);
    const auto truth = cmu_joints(shape, forward_kinematics(shape, world));
    // Mean joint error with the pelvis aligned (one camera cannot fix depth).
    const auto error = [&](const BodyPose& estimate_camera) {
      const BodyPose est_world = pose_camera_to_world(estimate_camera, cam);
      const auto est = cmu_joints(shape, forward_kinematics(shape, est_world));
      double s = 0;
      for (size_t j = 0; j < est.size(); ++j)
        s += ((est[j] - est_world.root_position) - (truth[j] - world.root_position)).norm();
      return s / static_cast<double>(est.size());
    };
    matched.push_back(error(r.matched));
    refined.push_back(error(r.refined));
    ious_matched.push_back(r.iou_matched);
    ious_refined.push_back(r.iou_refined);
  }
  std::sort(matched.begin(), matched.end());
  std::sort(refined.begin(), refined.end());
  const double med_matched = matched[matched.size() / 2], med_refined = refined[refined.size() / 2];
  EXPECT_LT(med_refined, 0.10) << "median joint error after the EKF, metres";
  const auto mean = [](const std::vector<double>& v) { return std::accumulate(v.begin(), v.end(), 0.0) / v.size(); };
  EXPECT_GE(mean(ious_refined), mean(ious_matched)) << "the EKF must bring the model closer to the silhouette";
  EXPECT_LE(med_refined, med_matched + 0.005);
  std::cout << "model renders: median joint error matched " << med_matched * 1000 << " mm, refined "
            << med_refined * 1000 << " mm\n";
}

// A pose of a body turned `yaw` about the vertical from facing the camera
// (level camera: the world's up is the camera's -y).
BodyPose facing_pose(double yaw) {
  BodyPose p;
  p.root_position = Eigen::Vector3d(0, 0.1, 4.0);
  p.root_rotation = vector_from_rotation(Eigen::AngleAxisd(yaw, Eigen::Vector3d::UnitY()).toRotationMatrix() *
                                         Eigen::AngleAxisd(kPi, Eigen::Vector3d::UnitX()).toRotationMatrix());
  return p;
}

TEST(InitialPose, ResolveFacingTurnsIsolatedFlipsBackByContinuity) {
  const CameraModel camera = CameraModel::default_guess(640, 480);
  const Eigen::Vector3d up = world_up_in_camera(camera);
  std::vector<InitialPose> clip(12);
  std::vector<int> frames;
  for (int k = 0; k < 12; ++k) {
    InitialPose& e = clip[static_cast<size_t>(k)];
    const double yaw = 0.05 * k;  // turning slowly
    const bool flipped = k == 4 || k == 5;
    e.refined = facing_pose(flipped ? yaw + kPi : yaw);
    e.alternative = facing_pose(flipped ? yaw : yaw + kPi);
    e.has_alternative = true;
    e.iou_refined = flipped ? 0.80 : 0.82;
    e.iou_alternative = flipped ? 0.79 : 0.60;  // the right facing fits about as well
    frames.push_back(3 * k);
  }
  // The last frame has no alternative: it stays as it is.
  clip.back().has_alternative = false;
  std::vector<InitialPose*> sequence;
  for (InitialPose& e : clip) sequence.push_back(&e);
  EXPECT_EQ(resolve_facing(sequence, frames, camera), 2);
  for (int k = 0; k < 12; ++k) {
    const InitialPose& e = clip[static_cast<size_t>(k)];
    EXPECT_EQ(e.facing_swapped, k == 4 || k == 5) << k;
    EXPECT_GT(horizontal_facing(e.refined, up).dot(horizontal_facing(facing_pose(0.05 * k), up)), 0.9) << k;
  }
  EXPECT_DOUBLE_EQ(clip[4].iou_refined, 0.79);  // the pose's own fit came with it

  // One frame cannot turn round on its own, however much better the other
  // facing fits it; a run of frames whose other facing fits clearly better can.
  for (InitialPose& e : clip) {
    e.facing_swapped = false;
    e.iou_refined = 0.82;
    e.iou_alternative = 0.60;
  }
  clip[8].iou_refined = 0.40;
  clip[8].iou_alternative = 0.99;
  EXPECT_EQ(resolve_facing(sequence, frames, camera), 0);
  for (int k = 6; k <= 10; ++k) {
    clip[static_cast<size_t>(k)].iou_refined = 0.5;
    clip[static_cast<size_t>(k)].iou_alternative = 0.8;
  }
  EXPECT_EQ(resolve_facing(sequence, frames, camera), 5);
  for (int k = 0; k < 12; ++k) EXPECT_EQ(clip[static_cast<size_t>(k)].facing_swapped, k >= 6 && k <= 10) << k;
  EXPECT_THROW(resolve_facing(sequence, std::vector<int>(3), camera), InputError);
}

TEST(InitialPose, RefusesEmptyMasksAndWrongSizes) {
  const SilhouetteDatabase db = SilhouetteDatabase::build(small_spec());
  const CameraModel cam = CameraModel::default_guess(320, 240);
  EXPECT_THROW(estimate_initial_pose(cv::Mat::zeros(240, 320, CV_8U), cam, db.shape(), db), InputError);
  EXPECT_THROW(estimate_initial_pose(cv::Mat::zeros(100, 100, CV_8U), cam, db.shape(), db), InputError);
}

}  // namespace
}  // namespace kagemusha
