#include "kagemusha/acquire/camera.h"

#include <cmath>
#include <Eigen/LU>  // determinant()
#include <limits>
#include <vector>

#include <opencv2/calib3d.hpp>
#include <opencv2/imgproc.hpp>

#include "kagemusha/util/errors.h"

namespace kagemusha {

CameraModel CameraModel::default_guess(int width, int height) {
  if (width <= 0 || height <= 0) throw InputError("camera guess needs a positive frame size");
  CameraModel c;
  c.name = "default";
  c.width = width;
  c.height = height;
  const double f = 1.2 * std::max(width, height);
  c.K << f, 0, (width - 1) / 2.0, 0, f, (height - 1) / 2.0, 0, 0, 1;
  c.source = "default_guess";
  return c;
}

Eigen::Vector2d CameraModel::project(const Eigen::Vector3d& X_world) const {
  return project_camera_point(R * X_world + t);
}

Eigen::Vector2d CameraModel::project_camera_point(const Eigen::Vector3d& x,
                                                  Eigen::Matrix<double, 2, 3>* jacobian) const {
  if (x.z() <= 1e-9) {
    if (jacobian) jacobian->setZero();
    return Eigen::Vector2d::Constant(std::numeric_limits<double>::quiet_NaN());
  }
  const double a = x.x() / x.z(), b = x.y() / x.z();
  const double r2 = a * a + b * b;
  const double k1 = dist[0], k2 = dist[1], p1 = dist[2], p2 = dist[3], k3 = dist[4];
  const double radial = 1 + k1 * r2 + k2 * r2 * r2 + k3 * r2 * r2 * r2;
  const double ad = a * radial + 2 * p1 * a * b + p2 * (r2 + 2 * a * a);
  const double bd = b * radial + p1 * (r2 + 2 * b * b) + 2 * p2 * a * b;
  if (jacobian) {
    // Chain rule: pixel <- distorted (ad, bd) <- normalised (a, b) <- x_cam.
    const double dradial_dr2 = k1 + 2 * k2 * r2 + 3 * k3 * r2 * r2;
    Eigen::Matrix2d D;  // d(ad, bd) / d(a, b)
    D(0, 0) = radial + a * dradial_dr2 * 2 * a + 2 * p1 * b + p2 * 6 * a;
    D(0, 1) = a * dradial_dr2 * 2 * b + 2 * p1 * a + p2 * 2 * b;
    D(1, 0) = b * dradial_dr2 * 2 * a + p1 * 2 * a + 2 * p2 * b;
    D(1, 1) = radial + b * dradial_dr2 * 2 * b + p1 * 6 * b + 2 * p2 * a;
    Eigen::Matrix<double, 2, 3> N;  // d(a, b) / d(x_cam)
    N << 1 / x.z(), 0, -a / x.z(), 0, 1 / x.z(), -b / x.z();
    Eigen::Matrix2d Kp;
    Kp << K(0, 0), K(0, 1), 0, K(1, 1);
    *jacobian = Kp * D * N;
  }
  return {K(0, 0) * ad + K(0, 1) * bd + K(0, 2), K(1, 1) * bd + K(1, 2)};
}

Eigen::Vector3d CameraModel::pixel_ray(const Eigen::Vector2d& pixel) const {
  cv::Mat Kcv(3, 3, CV_64F), dcv(1, 5, CV_64F);
  for (int r = 0; r < 3; ++r)
    for (int c = 0; c < 3; ++c) Kcv.at<double>(r, c) = K(r, c);
  for (int i = 0; i < 5; ++i) dcv.at<double>(0, i) = dist[i];
  std::vector<cv::Point2d> in{{pixel.x(), pixel.y()}}, out;
  cv::undistortPoints(in, out, Kcv, dcv);
  return Eigen::Vector3d(out[0].x, out[0].y, 1.0).normalized();
}

CameraModel CameraModel::scaled(double factor) const {
  CameraModel c = *this;
  c.width = static_cast<int>(std::lround(width * factor));
  c.height = static_cast<int>(std::lround(height * factor));
  // Pixel centres sit at integers, so the principal point scales about -0.5.
  c.K(0, 0) *= factor;
  c.K(0, 1) *= factor;
  c.K(1, 1) *= factor;
  c.K(0, 2) = (K(0, 2) + 0.5) * factor - 0.5;
  c.K(1, 2) = (K(1, 2) + 0.5) * factor - 0.5;
  return c;
}

void CameraModel::validate() const {
  const std::string who = "camera '" + name + "': ";
  if (width <= 0 || height <= 0) throw InputError(who + "image_size must be positive");
  if (!(K(0, 0) > 0 && K(1, 1) > 0)) throw InputError(who + "focal lengths K[0][0], K[1][1] must be positive");
  if (std::abs(K(2, 2) - 1.0) > 1e-9 || K(2, 0) != 0 || K(2, 1) != 0)
    throw InputError(who + "K's last row must be [0, 0, 1]");
  const double orthogonality = (R * R.transpose() - Eigen::Matrix3d::Identity()).norm();
  if (orthogonality > 1e-4 || R.determinant() < 0)
    throw InputError(who + "R is not a rotation matrix (R*R^T != I or det < 0)");
  if (!K.allFinite() || !dist.allFinite() || !t.allFinite())
    throw InputError(who + "contains NaN or infinite numbers");
}

namespace {
cv::Mat to_cv(const Eigen::Matrix3d& m) {
  cv::Mat out(3, 3, CV_64F);
  for (int r = 0; r < 3; ++r)
    for (int c = 0; c < 3; ++c) out.at<double>(r, c) = m(r, c);
  return out;
}
}  // namespace

Undistorter::Undistorter(const CameraModel& camera) : undistorted_(camera) {
  undistorted_.dist.setZero();
  identity_ = !camera.has_distortion();
  if (identity_) return;
  cv::Mat dist(1, 5, CV_64F);
  for (int i = 0; i < 5; ++i) dist.at<double>(0, i) = camera.dist[i];
  const cv::Mat K = to_cv(camera.K);
  cv::initUndistortRectifyMap(K, dist, cv::Mat(), K, cv::Size(camera.width, camera.height), CV_32FC1,
                              map_x_, map_y_);
}

void Undistorter::apply(const cv::Mat& distorted, cv::Mat& undistorted) const {
  if (identity_) {
    if (&distorted != &undistorted) distorted.copyTo(undistorted);
    return;
  }
  if (distorted.cols != map_x_.cols || distorted.rows != map_x_.rows)
    throw InputError("frame size " + std::to_string(distorted.cols) + "x" + std::to_string(distorted.rows) +
                     " does not match camera '" + undistorted_.name + "' (" +
                     std::to_string(map_x_.cols) + "x" + std::to_string(map_x_.rows) + ")");
  cv::remap(distorted, undistorted, map_x_, map_y_, cv::INTER_LINEAR, cv::BORDER_REPLICATE);
}

}  // namespace kagemusha
