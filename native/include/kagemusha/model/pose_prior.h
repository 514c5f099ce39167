#pragma once
// A learned prior on the body's joint angles. One camera sees a limb's turn
// about the viewing ray well and its tilt towards or away from the camera
// hardly at all; of the poses that look alike, people take some far more
// often than others. The prior is a Gaussian mixture over the angles of the
// head, upper arms, elbows, thighs and knees, fitted to CMU motion capture by
// tools/build_pose_prior.py (the clips the Blender ground truth is made from
// held out) and compiled into the library.
#include <Eigen/Core>

#include "kagemusha/model/body_model.h"

namespace kagemusha {

struct PosePriorTerm {
  // -log of the mixture density of the pose's angles, less the log of the
  // highest component's peak (about 0 at that component's mean; the other
  // components' mass can take it a little below), 35-45 for the poses of everyday
  // motion (walking, martial arts), 60 and more for the same poses with 0.4
  // radians of noise on every joint (measured on held-out CMU clips).
  double cost = 0.0;
  // With respect to the pose parameters (pose_to_vector order; only the
  // joints in the prior are non-zero); the Hessian is the Gauss-Newton one
  // (the components' precisions weighted by their responsibilities).
  Eigen::VectorXd gradient;
  Eigen::MatrixXd hessian;
};

PosePriorTerm pose_prior_term(const BodyPose& pose, bool with_derivatives = true);

// Number of joint angles the prior covers.
int pose_prior_dimensions();

}  // namespace kagemusha
