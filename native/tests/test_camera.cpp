#include <gtest/gtest.h>
#include <Eigen/Geometry>

#include <opencv2/calib3d.hpp>
#include <opencv2/imgproc.hpp>

#include "kagemusha/acquire/calibration_io.h"
#include "kagemusha/util/errors.h"
#include "test_helpers.h"

using namespace kagemusha;

namespace {
CameraModel test_camera() {
  CameraModel c;
  c.name = "test";
  c.width = 1920;
  c.height = 1080;
  c.K << 1500, 0, 950, 0, 1490, 560, 0, 0, 1;
  c.dist << -0.2, 0.05, 0.001, -0.002, 0.01;
  c.R = Eigen::AngleAxisd(0.3, Eigen::Vector3d(0.2, 1, 0.1).normalized()).toRotationMatrix();
  c.t << 0.1, -0.2, 4.0;
  return c;
}
}  // namespace

TEST(Camera, ProjectionAgreesWithOpenCV) {
  const CameraModel c = test_camera();
  cv::Mat K(3, 3, CV_64F), dist(1, 5, CV_64F), R(3, 3, CV_64F), rvec, tvec(3, 1, CV_64F);
  for (int r = 0; r < 3; ++r) {
    for (int k = 0; k < 3; ++k) K.at<double>(r, k) = c.K(r, k), R.at<double>(r, k) = c.R(r, k);
    tvec.at<double>(r) = c.t[r];
  }
  for (int i = 0; i < 5; ++i) dist.at<double>(i) = c.dist[i];
  cv::Rodrigues(R, rvec);
  std::vector<cv::Point3d> points = {{0, 0, 0}, {0.5, -0.3, 0.2}, {-0.4, 0.8, -0.5}};
  std::vector<cv::Point2d> expected;
  cv::projectPoints(points, rvec, tvec, K, dist, expected);
  for (size_t i = 0; i < points.size(); ++i) {
    const Eigen::Vector2d p = c.project({points[i].x, points[i].y, points[i].z});
    EXPECT_NEAR(p.x(), expected[i].x, 1e-6);
    EXPECT_NEAR(p.y(), expected[i].y, 1e-6);
  }
}

TEST(Camera, ScaledCameraProjectsToScaledPixels) {
  CameraModel c = test_camera();
  c.dist.setZero();
  const CameraModel half = c.scaled(0.25);
  const Eigen::Vector3d X(0.3, 0.2, 0.1);
  const Eigen::Vector2d full = c.project(X), small = half.project(X);
  // Pixel centres: x_small = (x_full + 0.5) * s - 0.5.
  EXPECT_NEAR(small.x(), (full.x() + 0.5) * 0.25 - 0.5, 1e-9);
  EXPECT_NEAR(small.y(), (full.y() + 0.5) * 0.25 - 0.5, 1e-9);
  EXPECT_EQ(half.width, 480);
  EXPECT_EQ(half.height, 270);
}

TEST(Camera, DefaultGuessCentresThePrincipalPoint) {
  const CameraModel c = CameraModel::default_guess(1080, 1920);
  EXPECT_DOUBLE_EQ(c.K(0, 0), 1.2 * 1920);
  EXPECT_DOUBLE_EQ(c.K(0, 2), 539.5);
  EXPECT_DOUBLE_EQ(c.K(1, 2), 959.5);
  EXPECT_EQ(c.source, "default_guess");
  EXPECT_THROW(CameraModel::default_guess(0, 10), InputError);
}

TEST(Calibration, RoundTripsThroughJson) {
  const CameraModel c = test_camera();
  const auto back = parse_calibration(calibration_to_json({c}), "memory");
  ASSERT_EQ(back.size(), 1u);
  EXPECT_EQ(back[0].name, "test");
  EXPECT_LT((back[0].K - c.K).norm(), 1e-12);
  EXPECT_LT((back[0].R - c.R).norm(), 1e-12);
  EXPECT_LT((back[0].dist - c.dist).norm(), 1e-12);
}

TEST(Calibration, ErrorsNameTheField) {
  const std::string no_k = R"({"cameras":[{"name":"a","image_size":[10,10],"dist":[0,0,0,0,0],
      "R":[[1,0,0],[0,1,0],[0,0,1]],"t":[0,0,0]}]})";
  try {
    parse_calibration(no_k, "calib.json");
    FAIL() << "no error for a missing K";
  } catch (const FormatError& e) {
    EXPECT_EQ(e.field(), "cameras[0].K");
    EXPECT_NE(std::string(e.what()).find("calib.json"), std::string::npos);
  }
  const std::string bad_r = R"({"cameras":[{"name":"a","image_size":[10,10],"K":[[5,0,5],[0,5,5],[0,0,1]],
      "dist":[0,0,0,0,0],"R":[[2,0,0],[0,1,0],[0,0,1]],"t":[0,0,0]}]})";
  EXPECT_THROW(parse_calibration(bad_r, "calib.json"), FormatError);
  EXPECT_THROW(parse_calibration("{not json", "calib.json"), FormatError);
}

TEST(Calibration, ReadsTheSharedFourCameraFile) {
  KAGEMUSHA_REQUIRE_SHARED_DATA();
  const auto path = kagemusha::testing::shared_data() / "calibration" / "pose2sim_single_opencv_pp_refined.json";
  const auto cameras = read_calibration(path);
  ASSERT_EQ(cameras.size(), 4u);
  const CameraModel cam1 = select_camera(cameras, cameras[0].name, path.string());
  EXPECT_GT(cam1.K(0, 0), 500);
  EXPECT_THROW(select_camera(cameras, "no_such_camera", path.string()), InputError);
  // All four cameras look at the treadmill near the world origin.
  for (const auto& c : cameras) {
    const Eigen::Vector2d p = c.project(Eigen::Vector3d(0, 0, 0));
    EXPECT_GT(p.x(), 0);
    EXPECT_LT(p.x(), c.width);
    EXPECT_GT(p.y(), 0);
    EXPECT_LT(p.y(), c.height);
  }
}

TEST(Undistorter, StraightensADistortedGrid) {
  CameraModel c = test_camera();
  c.width = 640;
  c.height = 480;
  c.K << 500, 0, 320, 0, 500, 240, 0, 0, 1;
  c.R.setIdentity();
  c.t.setZero();
  c.dist << -0.3, 0.08, 0, 0, 0;
  // Draw a point at the distorted projection of a 3D point; after undistortion it
  // must sit at the ideal pinhole projection.
  const Eigen::Vector3d X(0.35, 0.25, 1.0);
  const Eigen::Vector2d distorted = c.project(X);
  cv::Mat image(480, 640, CV_8UC3, cv::Scalar(0, 0, 0));
  cv::circle(image, cv::Point(static_cast<int>(std::lround(distorted.x())), static_cast<int>(std::lround(distorted.y()))), 3,
             cv::Scalar(255, 255, 255), -1);
  cv::Mat out;
  Undistorter u(c);
  u.apply(image, out);
  cv::Mat grey;
  cv::cvtColor(out, grey, cv::COLOR_BGR2GRAY);
  const cv::Moments m = cv::moments(grey, false);
  const double ideal_x = 500 * 0.35 + 320, ideal_y = 500 * 0.25 + 240;
  EXPECT_NEAR(m.m10 / m.m00, ideal_x, 1.0);
  EXPECT_NEAR(m.m01 / m.m00, ideal_y, 1.0);
  EXPECT_FALSE(u.undistorted_camera().has_distortion());
}
