#include "kagemusha/initialise/part_ekf.h"

#include <limits>

#include <Eigen/LU>

#include "kagemusha/model/body_model.h"

namespace kagemusha {

Eigen::Vector3d plane_normal(const Eigen::Vector3d& q1, const Eigen::Vector3d& q2) {
  return q1.cross(q2).normalized();
}

Eigen::Vector3d apply_part_state(const Vector6d& a, const Eigen::Vector3d& p, const Eigen::Vector3d& joint) {
  return rotation_from_vector(a.head<3>()) * (p - joint) + joint + a.tail<3>();
}

Eigen::Vector2d plane_measurement(const Vector6d& a, const Eigen::Vector3d& p1, const Eigen::Vector3d& p2,
                                  const Eigen::Vector3d& joint, const Eigen::Vector3d& normal,
                                  Eigen::Matrix<double, 2, 6>* jacobian) {
  const Eigen::Matrix3d R = rotation_from_vector(a.head<3>());
  const Eigen::Matrix3d Jr = right_jacobian(a.head<3>());
  Eigen::Vector2d h;
  const Eigen::Vector3d* points[2] = {&p1, &p2};
  for (int i = 0; i < 2; ++i) {
    const Eigen::Vector3d v = *points[i] - joint;
    h[i] = normal.dot(R * v + joint + a.tail<3>());
    if (jacobian) {
      // d(R v)/dr = -R [v]x Jr(r).
      jacobian->block<1, 3>(i, 0) = -normal.transpose() * R * skew(v) * Jr;
      jacobian->block<1, 3>(i, 3) = normal.transpose();
    }
  }
  return h;
}

PartEkfResult refine_part(const Eigen::Vector3d& p1, const Eigen::Vector3d& p2, const Eigen::Vector3d& joint,
                          const std::vector<PlaneObservation>& candidates, const PartEkfSettings& settings) {
  PartEkfResult result;
  result.covariance = settings.prior_covariance;
  result.start = p1;
  result.end = p2;
  const Matrix6d& P0 = settings.prior_covariance;
  double best = std::numeric_limits<double>::infinity();
  for (size_t c = 0; c < candidates.size(); ++c) {
    Eigen::Matrix<double, 2, 6> H;
    const Eigen::Vector2d h = plane_measurement(Vector6d::Zero(), p1, p2, joint, candidates[c].normal, &H);
    const Eigen::Matrix2d Rm = Eigen::Vector2d::Constant(candidates[c].sigma * candidates[c].sigma).asDiagonal();
    const Eigen::Matrix2d Z = H * P0 * H.transpose() + Rm;
    const double k = h.dot(Z.inverse() * h);
    result.mahalanobis.push_back(k);
    if (k < settings.gate && k < best) {
      best = k;
      result.chosen = static_cast<int>(c);
    }
  }
  if (result.chosen < 0) return result;
  const PlaneObservation& obs = candidates[static_cast<size_t>(result.chosen)];
  const Eigen::Matrix2d Rm = Eigen::Vector2d::Constant(obs.sigma * obs.sigma).asDiagonal();
  // Iterated EKF: re-linearise about the current estimate; the prior mean is 0.
  Vector6d a = Vector6d::Zero();
  Eigen::Matrix<double, 6, 2> K;
  Eigen::Matrix<double, 2, 6> H;
  for (int it = 0; it < std::max(1, settings.iterations); ++it) {
    const Eigen::Vector2d h = plane_measurement(a, p1, p2, joint, obs.normal, &H);
    K = P0 * H.transpose() * (H * P0 * H.transpose() + Rm).inverse();
    // z = 0: a_new = K (z - h(a) - H (0 - a)).
    a = K * (-h + H * a);
  }
  result.state = a;
  result.covariance = (Matrix6d::Identity() - K * H) * P0;
  result.start = apply_part_state(a, p1, joint);
  result.end = apply_part_state(a, p2, joint);
  result.updated = true;
  return result;
}

}  // namespace kagemusha
