#pragma once
// Claim 1's initial pose for one frame: the person's silhouette is matched
// against the silhouette database, the best entries are placed in the real
// camera, their parts give centre lines, and one extended Kalman filter per
// part (torso, then head/upper arms/thighs, then forearms/shins, then
// hands/feet) refines the matched pose into one articulated pose.
#include <array>
#include <vector>

#include <opencv2/core.hpp>

#include "kagemusha/acquire/camera.h"
#include "kagemusha/initialise/centre_lines.h"
#include "kagemusha/initialise/part_ekf.h"
#include "kagemusha/initialise/silhouette_database.h"
#include "kagemusha/keypoints/body_keypoints.h"
#include "kagemusha/model/body_model.h"

namespace kagemusha {

struct InitialPoseSettings {
  int candidates = 8;          // database matches placed and used for centre lines
  // The frame is processed scaled so the person's box is about this many
  // pixels long (never enlarged; 0: as is).
  int work_person_size = 256;
  bool run_ekf = true;
  int ekf_passes = 3;          // re-render and re-filter this many times
  // Matches within this distance of the best (normalised pixels) may be
  // chosen as the consensus pose of the candidates.
  double consensus_tolerance = 0.05;
  // The consensus pick may also weigh how common each candidate's joint
  // angles are (model/pose_prior.h): metres of joint disagreement per unit of
  // prior cost; 0: off (the default). The database's poses are jittered by
  // hand-made rules, and of several that cast the silhouette alike the one
  // people take is likelier right: 0.02 took bench/init from 82.1 to 79.5 mm,
  // but the tracking it feeds got worse on two of three clips
  // (docs/initial-pose.md), so it is not on by default.
  double prior_weight = 0.0;
  double pixel_sigma = 2.5;    // centre-line noise, working-resolution pixels
  double rotation_sigma_torso = 0.25, rotation_sigma_limb = 0.45;  // radians
  double translation_sigma_torso = 0.06;  // metres across the view (depth: 4x)
  double translation_sigma_limb = 0.01;   // a limb stays on its parent's joint
  // Also estimate the best pose that faces the other way (a silhouette says
  // little about front and back: a body seen from behind with its limbs
  // mirrored casts nearly the same one), from database matches within
  // `alternative_tolerance` of the best among the best `alternative_search`.
  // A clip can then choose between the two by continuity (resolve_facing).
  bool facing_alternative = true;
  int alternative_search = 48;
  double alternative_tolerance = 0.12;
  // With the frame's keypoints (keypoints/body_keypoints.h): the refined
  // pose, its alternative and the depth-mirrored twin of each (the other leg
  // forward, the same outline) are refined alike and the one whose limb
  // joints project closest to the keypoints is kept: the silhouette cannot
  // tell them apart, the keypoints know left from right.
  bool use_keypoints = true;
  double keypoint_min_visibility = 0.5;
  double keypoint_twin_margin = 0.01;  // person heights a twin must be closer by to be kept
  // The keypoints choose only where a reading agrees with them this well
  // (mean joint distance, person heights; right readings of the ground truth
  // are 0.02-0.04 off): if none does, the silhouette's own reading stays.
  double keypoint_agreement = 0.06;
  // The keypoints' bone lines also join each part's candidate lines in the
  // EKF (the plane through the camera and the line between two keypoints is
  // the patent's measurement exactly: the bone lies in it).
  bool keypoint_lines = true;
  // Then the kept reading is fitted onto the keypoints (fit_pose_to_keypoints)
  // where that does not cost more than `keypoint_fit_iou_loss` of silhouette
  // agreement: the database's poses are a few hundred, people's are not.
  bool keypoint_fit = false;
  double keypoint_fit_iou_loss = 0.03;
  // Where the kept reading's limbs disagree with the network's own 3D guess
  // (BodyKeypoints::world; world_keypoint_error above this share of the
  // limbs' reach), the body model fitted onto that guess is kept beside it as
  // the frame's keypoint pose (lift_pose_from_keypoints): the database holds a
  // few hundred poses, the network has seen many more. The tracker pulls
  // towards it; the silhouette's reading stays the frame's initial pose.
  bool keypoint_lift = true;
  double keypoint_lift_threshold = 0.35;
};

struct PartEstimate {
  bool observed = false;        // a centre line passed the gate and updated the part
  double confidence = 0.0;      // centre-line confidence when observed, else 0
  double mahalanobis = -1.0;    // k of the chosen line (-1: none)
  int candidate_lines = 0;      // lines that passed the overlap test
  CentreLine line;              // the chosen line, full-resolution pixels
};

// A pose in the camera's frame (x_cam = R X + t of `camera`).
struct InitialPose {
  std::vector<DatabaseMatch> matches;
  int entry = -1;
  int family = -1;
  BodyPose matched;             // the best match placed in the camera
  BodyPose refined;             // after the per-part EKF (== matched without it)
  std::array<PartEstimate, kPartCount> parts{};
  double match_distance = 0.0;  // normalised pixels
  double iou_matched = 0.0;     // model silhouette vs the mask, at working size
  double iou_refined = 0.0;
  double spread_m = 0.0;        // median joint disagreement among the candidates
  bool truncated = false;       // the silhouette touches the frame's edge (part of the body is outside)
  double confidence = 0.0;      // 0..1, used to choose frames fit for processing
  double seconds_match = 0.0, seconds_ekf = 0.0;
  // The best estimate facing the other way (see InitialPoseSettings).
  bool has_alternative = false;
  BodyPose alternative;          // refined
  BodyPose alternative_matched;  // as placed, before the EKF
  std::array<PartEstimate, kPartCount> alternative_parts{};  // its EKF's record
  double iou_alternative = 0.0;
  double alternative_match_distance = 0.0;
  bool facing_swapped = false;  // resolve_facing took the alternative
  // Mean distance of the limb joints' projections from the keypoints, in
  // person heights (capped at 0.25 a joint); -1 without keypoints.
  double keypoint_error = -1.0;
  double alternative_keypoint_error = -1.0;
  bool twin_chosen = false;     // the keypoints chose a depth-mirrored twin
  bool alternative_twin = false;
  // Keypoint error of each reading weighed: the pose, its alternative (if
  // any), then their twins in the same order.
  std::vector<double> reading_keypoint_errors;
  // The refined pose's disagreement with the network's 3D guess
  // (world_keypoint_error; -1 without it), and the pose lifted from that
  // guess where the disagreement is large (attach_keypoint_pose).
  double world_error = -1.0;
  bool has_keypoint_pose = false;
  BodyPose keypoint_pose;
};

// Throws InputError when the mask is empty or the camera does not fit it.
// `keypoints` (full-resolution pixels), when given, choose among the pose,
// its alternative and their twins (InitialPoseSettings::use_keypoints).
InitialPose estimate_initial_pose(const cv::Mat& mask, const CameraModel& camera, const BodyShape& shape,
                                  const SilhouetteDatabase& database, const InitialPoseSettings& settings = {},
                                  const BodyKeypoints* keypoints = nullptr);

// The pose's depth-mirrored twin for a camera at the origin (camera frame):
// the joints reflected through the plane across the ray to the hips, left and
// right exchanged, and the body model fitted to them. From the side it is the
// same walk with the other leg forward; its silhouette is nearly the same.
BodyPose depth_mirrored_twin(const BodyShape& shape, const BodyPose& pose);

// Mean distance of a pose's limb joints, projected by `camera` (camera
// frame), from their keypoints, as a share of `person_height_px` (each joint
// capped at 0.25); -1 when fewer than 4 keypoints are visible enough.
double keypoint_error(const BodyShape& shape, const BodyPose& pose, const CameraModel& camera,
                      const BodyKeypoints& keypoints, double person_height_px, double min_visibility);

// The pose moved so its limb joints project onto their keypoints
// (Gauss-Newton through the chain's Jacobian, Huber with 2 % of the person's
// height as the keypoints' noise), held near `start` - the silhouette's
// reading, whose placement and limb depths the keypoints cannot see - and
// inside the joint limits.
BodyPose fit_pose_to_keypoints(const BodyShape& shape, const BodyPose& start, const CameraModel& camera,
                               const BodyKeypoints& keypoints, double person_height_px, double min_visibility,
                               int iterations = 10);

// How far a pose's limb joints (camera frame, about the hips' midpoint) are
// from the keypoint network's 3D guess of them, the guess scaled to fit best:
// mean distance as a share of the joints' mean distance from the hips (0:
// the same body configuration; a leg swung the other way along the view
// ray: 0.3 or more). -1 when the keypoints carry no 3D guess.
double world_keypoint_error(const BodyShape& shape, const BodyPose& pose, const BodyKeypoints& keypoints);

// The body model fitted (fit_pose_to_joints) onto the keypoint network's 3D
// guess: the guess scaled so its bones are as long as the body's, its hips
// put on `start`'s (camera frame), the head and neck from the ears and
// shoulders weighed less. `start` gives the twists the joints cannot show.
BodyPose lift_pose_from_keypoints(const BodyShape& shape, const BodyPose& start, const BodyKeypoints& keypoints);

// Sets `estimate.world_error` of its refined pose and, where it exceeds
// `settings.keypoint_lift_threshold` (and keypoint_lift is on), its keypoint
// pose. Runs once the clip has chosen each frame's facing.
void attach_keypoint_pose(InitialPose& estimate, const BodyShape& shape, const BodyKeypoints& keypoints,
                          const InitialPoseSettings& settings);

// The body's forward direction (its z) projected onto the horizontal plane
// of `up`, normalised; zero when the body lies along `up`.
Eigen::Vector3d horizontal_facing(const BodyPose& pose, const Eigen::Vector3d& up);

// Over a clip (estimates in time order, `frames` their frame numbers),
// choose each frame's facing — the refined pose or its alternative — so the
// body turns as little as it can from frame to frame while each frame's
// choice still fits its silhouette (Viterbi over the two states per frame).
// Swapped frames get the alternative as `refined` (and the old refined pose
// as the alternative), with `facing_swapped` set. Returns how many swapped.
int resolve_facing(std::vector<InitialPose*>& estimates, const std::vector<int>& frames, const CameraModel& camera);

// Frame confidence of an estimate (0..1): silhouette agreement, match
// distance and the agreement of the best matches among themselves; 0 for a
// silhouette cut by the frame's edge. Sets InitialPose::confidence.
double frame_confidence(const InitialPose& estimate);

// Place a database entry in a real camera from the query's normalisation:
// the pelvis on its ray, depth from the silhouette's size, the body turned as
// the database saw it but at the real camera's elevation above the person
// (`up`: the world's up direction in camera coordinates), then a few
// render-and-compare steps on the silhouette's box.
BodyPose place_entry(const DatabaseEntry& entry, const NormalisedSilhouette& query, const cv::Mat& mask,
                     const CameraModel& camera, const BodyShape& shape, const SilhouetteDatabase& database,
                     const Eigen::Vector3d& up);

// The world's up direction in camera coordinates: +z of a calibration's
// world, or straight up for a level camera without one.
Eigen::Vector3d world_up_in_camera(const CameraModel& camera);

// Rotation (virtual camera -> camera) of a view along `ray` at the real
// elevation, times the database's view rotation for `yaw`.
Eigen::Matrix3d view_on_ray(const Eigen::Vector3d& ray, const Eigen::Vector3d& up, double yaw);

// Turn part p (within its joint's limits, keeping its twist) so its bone
// points along `direction` (camera/reference frame).
BodyPose aim_part(const BodyShape& shape, const BodyPose& pose, Part p, const Eigen::Vector3d& direction);

// Express a camera-frame pose in the world frame of `camera` (x_cam = R X + t).
BodyPose pose_camera_to_world(const BodyPose& pose, const CameraModel& camera);
BodyPose pose_world_to_camera(const BodyPose& pose, const CameraModel& camera);

// The camera's frame as its own world (R = I, t = 0).
CameraModel camera_frame_of(const CameraModel& camera);

}  // namespace kagemusha
