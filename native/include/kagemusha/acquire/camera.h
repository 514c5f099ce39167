#pragma once
// Pinhole camera with OpenCV's 5-coefficient distortion (k1, k2, p1, p2, k3) and
// world-to-camera extrinsics x_cam = R * X_world + t (metres; x right, y down,
// z forward), the convention of the project's calibration JSON files.
#include <string>

#include <Eigen/Core>
#include <opencv2/core.hpp>

namespace kagemusha {

struct CameraModel {
  std::string name = "camera";
  int width = 0;
  int height = 0;
  Eigen::Matrix3d K = Eigen::Matrix3d::Identity();
  Eigen::Matrix<double, 5, 1> dist = Eigen::Matrix<double, 5, 1>::Zero();
  Eigen::Matrix3d R = Eigen::Matrix3d::Identity();
  Eigen::Vector3d t = Eigen::Vector3d::Zero();
  // "calibration" when read from a file, "default_guess" when made up from the
  // frame size; a take records which so later stages know how far to trust it.
  std::string source = "default_guess";

  // Documented default for footage without calibration: square pixels, the
  // principal point at the image centre, no distortion, identity pose, and a
  // focal length of 1.2 x the longer image side (about 45 degrees across it,
  // the usual guess of structure-from-motion tools for unknown lenses).
  static CameraModel default_guess(int width, int height);

  Eigen::Vector3d centre_world() const { return -R.transpose() * t; }
  bool has_distortion() const { return dist.cwiseAbs().maxCoeff() > 0.0; }

  // Project a world point to pixel coordinates (pixel centres at integers).
  // Points behind the camera give NaN.
  Eigen::Vector2d project(const Eigen::Vector3d& X_world) const;
  // Project a point given in camera coordinates, with distortion; when
  // `jacobian` is given it receives d(pixel)/d(x_cam), analytic.
  Eigen::Vector2d project_camera_point(const Eigen::Vector3d& x_cam,
                                       Eigen::Matrix<double, 2, 3>* jacobian = nullptr) const;
  // Unit ray (camera coordinates) through a distorted pixel.
  Eigen::Vector3d pixel_ray(const Eigen::Vector2d& pixel) const;

  // The camera with its image scaled by `factor` (for working at low resolution).
  CameraModel scaled(double factor) const;

  // Check the numbers make sense (positive focal lengths, R a rotation); throws
  // InputError naming the camera and the problem.
  void validate() const;
};

// Remove lens distortion from frames of one camera; the maps are computed once.
class Undistorter {
 public:
  explicit Undistorter(const CameraModel& camera);
  // The undistorted frame keeps the size and K of the input camera.
  void apply(const cv::Mat& distorted, cv::Mat& undistorted) const;
  // The camera that describes undistorted frames (same K, zero distortion).
  const CameraModel& undistorted_camera() const { return undistorted_; }

 private:
  cv::Mat map_x_, map_y_;
  CameraModel undistorted_;
  bool identity_ = false;
};

}  // namespace kagemusha
