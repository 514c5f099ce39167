#pragma once
// The patent's extended Kalman filter for one body part. The state
// a = [r, d] is a rotation vector and a translation applied to the part's
// model segment (endpoints p1, p2 in camera coordinates): p' = R(r)(p - c) + c + d,
// with c the part's joint, so a limb turns about its joint rather than about
// the camera centre (the patent's R p + d, re-centred; same model, better
// conditioned). An observed 2D centre line defines the plane through the
// camera centre and the line, normal n = q1' x q2' / |q1' x q2'| for the two
// endpoint rays q'; the measurement is h(a) = [n.p1', n.p2'], ideally zero.
#include <vector>

#include <Eigen/Core>

namespace kagemusha {

using Vector6d = Eigen::Matrix<double, 6, 1>;
using Matrix6d = Eigen::Matrix<double, 6, 6>;

// Candidate observation: the plane's unit normal, plus the measurement noise
// (std. dev., metres) of each endpoint's distance to the plane.
struct PlaneObservation {
  Eigen::Vector3d normal = Eigen::Vector3d::UnitX();
  double sigma = 0.01;
};

// Unit normal of the plane through the camera centre and the segment whose
// endpoints have rays q1, q2 (camera coordinates, any length).
Eigen::Vector3d plane_normal(const Eigen::Vector3d& q1, const Eigen::Vector3d& q2);

struct PartEkfSettings {
  Matrix6d prior_covariance = Matrix6d::Identity() * 0.01;
  double gate = 9.21;   // chi-square, 2 degrees of freedom, 99 %
  int iterations = 4;   // re-linearisations (iterated EKF)
};

struct PartEkfResult {
  bool updated = false;
  int chosen = -1;                     // index of the candidate used, -1 none
  std::vector<double> mahalanobis;     // k = h^T Z^-1 h per candidate
  Vector6d state = Vector6d::Zero();
  Matrix6d covariance = Matrix6d::Zero();
  Eigen::Vector3d start{0, 0, 0}, end{0, 0, 0};  // refined segment
};

// Measurement and its Jacobian (2x6) at state a.
Eigen::Vector2d plane_measurement(const Vector6d& a, const Eigen::Vector3d& p1, const Eigen::Vector3d& p2,
                                  const Eigen::Vector3d& joint, const Eigen::Vector3d& normal,
                                  Eigen::Matrix<double, 2, 6>* jacobian);

// Gate every candidate by its Mahalanobis distance at the prior, take the
// smallest one below the gate, and update with it.
PartEkfResult refine_part(const Eigen::Vector3d& p1, const Eigen::Vector3d& p2, const Eigen::Vector3d& joint,
                          const std::vector<PlaneObservation>& candidates, const PartEkfSettings& settings);

// Apply a state to a point.
Eigen::Vector3d apply_part_state(const Vector6d& a, const Eigen::Vector3d& p, const Eigen::Vector3d& joint);

}  // namespace kagemusha
