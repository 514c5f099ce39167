#pragma once
// Claim 1's motion estimation: model-based optical flow through the body
// model's kinematic chain.
//
// Every visible surface point p of every part should keep its brightness from
// one frame to the next. Its image velocity follows from the pose change ds
// through the perspective projection and the chain's Jacobian J(s) = dp/ds, so
// each point gives one linear row  grad(I) . d(pixel)/dp . J(s) . ds = -E_t
// (the patent's G J(s) ds = -E_t, here with the full distorted projection).
// The rows of all parts are solved together by least squares, coarse to fine
// over an image pyramid with several Gauss-Newton warps per level, with robust
// (Huber) weights, visibility from the parts' depth order, joint limits and a
// two-sided silhouette term that keeps the model on the person's mask.
//
// The tracker works in the camera's frame (x_cam = pose coordinates) and at a
// fixed working scale chosen by the caller, so that every frame of a segment
// is compared at the same resolution.
#include <optional>
#include <vector>

#include <opencv2/core.hpp>

#include "kagemusha/acquire/camera.h"
#include "kagemusha/keypoints/body_keypoints.h"
#include "kagemusha/model/body_model.h"

namespace kagemusha {

struct TrackerSettings {
  int pyramid_levels = 3;           // coarsest level: 1/4 of the working size
  int iterations_per_level = 3;     // Gauss-Newton warps at each level
  int rings = 7, points_per_ring = 14;  // surface samples per part
  double intensity_sigma = 6.0;     // brightness noise, grey levels (0..255)
  double huber = 1.5;               // robust threshold, in sigmas
  bool use_silhouette = true;       // the mask term (off: brightness only, it drifts)
  // Outline-to-mask-edge noise, working pixels. Loose on purpose: the model is
  // not the person (clothes, build), and a tight fit of a wrong outline turns
  // limbs towards or away from the camera, where one view cannot check it.
  double silhouette_sigma = 6.0;
  double silhouette_weight = 1.0;   // relative weight of the mask term
  bool mask_to_model = true;        // also pull the outline towards mask edges it does not reach
  bool limb_search = false;         // render-and-compare turns of each limb after the flow (slow)
  bool reselect_outline = false;    // choose the rim again at every iteration
  double silhouette_reach = 8.0;    // mask edges this far (working px) from the outline pull at full weight
  // Damping of the change per frame (the prior of a pose that moves a little).
  double sigma_root_position = 0.05;  // metres, across the view
  double sigma_root_depth = 0.01;     // metres, along the view (a single camera hardly sees depth)
  double sigma_root_rotation = 0.12;  // radians
  double sigma_joint = 0.10;          // radians
  double sigma_extremity = 0.10;      // hands and feet are small and seldom seen well
  // Per-frame detections (see track()): joint noise, metres, and the gate on
  // their mean distance from the tracked pose.
  double detection_sigma = 0.02;
  double detection_gate = 0.40;
  // Share of the last frame's change carried into the next frame's start.
  double predict = 0.0;
  // Weight of the learned joint-angle prior (model/pose_prior.h; 0: off).
  // On since 2026-12-18: with the keypoint poses pulling the limbs, it no
  // longer holds fast motion back (bench/track: turn 175 -> 145, arms 143 ->
  // 136 mm, walk 74 -> 73; the shared recording's cross-view IoU 0.487 ->
  // 0.486, its error against the triangulated keypoints 205 -> 193 mm).
  double pose_prior_weight = 10.0;
  // Learned 2D keypoints (keypoints/keypoint_detector.h), where the frame has
  // them: each limb joint's projection is pulled towards its keypoint, which
  // knows left from right where the silhouette cannot. Noise in working pixels;
  // keypoints the network believes hidden are not used. BlazePose's heavy
  // network is good to 2-3 % of the body's height (ground truth, person 170 px:
  // 2-6 px median); 4 rather than 8 since 2026-12-22 (bench/track, with the
  // tracking job's keypoint outvote: worst clip 133 -> 125 mm, the shared
  // recording's cross-view IoU 0.488 -> 0.493; docs/tracking.md).
  double keypoint_weight = 1.0;     // 0: off
  double keypoint_sigma = 4.0;
  double keypoint_min_visibility = 0.5;
  // The network's 3D guess of the same joints (BodyKeypoints::world, about
  // the hips, scaled to the model's size): what one view does not show - is
  // the knee in front of the hip or behind it - learned from people. Noise in
  // metres (it is good to about 10 cm). Off by default: measured, its effect
  // is within the bench's spread and not of one sign (docs/tracking.md).
  double world_keypoint_weight = 0.0;
  double world_keypoint_sigma = 0.10;
};

// One frame ready for tracking: grey image, mask and keypoints at the working scale.
struct TrackerFrame {
  cv::Mat grey;  // CV_8U
  cv::Mat mask;  // CV_8U 0/255; empty when the frame has no mask
  std::optional<BodyKeypoints> keypoints;  // working-scale pixels (FlowTracker::prepare_keypoints)
};

struct TrackStep {
  BodyPose pose;            // camera frame
  double iou = 0.0;         // model silhouette vs the mask (0 without a mask)
  bool detection_used = false;  // the frame's own initial pose passed the gate
  int flow_points = 0;      // brightness rows used at the finest level
  int outline_points = 0;   // silhouette rows used at the finest level
  int keypoint_points = 0;  // keypoints that pulled the limb joints
  double flow_residual = 0.0;  // median absolute brightness residual, grey levels
};

class FlowTracker {
 public:
  // `camera` is the real camera; the tracker uses its own frame and the image
  // scaled by `work_scale` (<= 1).
  FlowTracker(const BodyShape& shape, const CameraModel& camera, double work_scale,
              const TrackerSettings& settings = {});

  // Scale a full-resolution frame (BGR or grey) and its mask to the working size.
  TrackerFrame prepare(const cv::Mat& image, const cv::Mat& mask) const;
  cv::Mat prepare_mask(const cv::Mat& mask) const;
  // Full-resolution keypoints to the working scale.
  BodyKeypoints prepare_keypoints(const BodyKeypoints& keypoints) const;

  // Start (or restart) at `frame` with a known pose (camera frame).
  void reset(const TrackerFrame& frame, const BodyPose& pose);

  // Follow the body into the next frame; the tracker then stands on it.
  // `detection`: this frame's own initial pose (silhouette database + EKF,
  // camera frame) with its confidence, if there is one. Its joints, relative
  // to the hips, pull the estimate softly: frame-to-frame tracking drifts in
  // what one view cannot see, a per-frame estimate does not drift. A detection
  // far from the tracked pose (a front/back flip) is ignored (gated).
  TrackStep track(const TrackerFrame& frame, const BodyPose* detection = nullptr, double detection_confidence = 1.0);

  const BodyPose& pose() const { return pose_; }
  const CameraModel& work_camera() const { return work_camera_; }
  void set_shape(const BodyShape& shape) { shape_ = shape; }

  // Silhouette agreement of a pose with a frame's mask, at the working scale.
  double silhouette_iou(const BodyPose& pose, const TrackerFrame& frame) const;

 private:
  struct Level {
    cv::Mat image, grad_x, grad_y;  // CV_32F
    CameraModel camera;
  };
  std::vector<Level> build_pyramid(const cv::Mat& grey) const;
  BodyPose search_limbs(const BodyPose& start, const cv::Mat& mask) const;

  BodyShape shape_;
  CameraModel work_camera_;
  int camera_width_ = 0;      // of the full-resolution camera
  TrackerSettings settings_;
  BodyPose pose_;
  Eigen::VectorXd velocity_;  // last frame's change of the pose vector
  std::vector<Level> previous_;
  cv::Mat previous_mask_;     // the last frame's mask, eroded: where flow points may lie
  bool started_ = false;
};

// Mean distance (metres) between the 14 CMU joints of two poses, each taken
// relative to its own hips: how different two articulations are, whatever
// their position. The tracker's gate on detections uses it.
double articulation_distance(const BodyShape& shape, const BodyPose& a, const BodyPose& b);

// The working scale that makes a person of `person_pixels` (the long side of
// the mask's box at full resolution) about `target_pixels` long, never above 1.
double tracking_work_scale(double person_pixels, double target_pixels = 320.0);

// Light zero-lag smoothing of a pose track: a Gaussian of `sigma` frames over
// the root position, the root orientation (as quaternions) and every joint
// rotation. sigma <= 0 returns the track unchanged.
std::vector<BodyPose> smooth_pose_track(const std::vector<BodyPose>& track, double sigma);

}  // namespace kagemusha
