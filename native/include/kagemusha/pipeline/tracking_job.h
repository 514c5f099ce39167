#pragma once
// The tracking stage over a take: from a confident (or hand-set) initial pose
// the model-based optical-flow tracker follows the person forwards to the
// clip's end and backwards to its start. When the model's silhouette stops
// agreeing with the mask the frames are marked lost and, with recovery on, the
// tracker restarts from the next frame whose initial pose is confident. The
// take is rewritten with per-frame poses, confidence and the marks.
#include <algorithm>
#include <cmath>
#include <filesystem>
#include <optional>
#include <vector>

#include <nlohmann/json.hpp>

#include "kagemusha/pipeline/progress.h"
#include "kagemusha/track/flow_tracker.h"
#include "kagemusha/track/surface_fit.h"

namespace kagemusha {

struct TrackingJobOptions {
  std::filesystem::path take;          // input take (masks + initial poses)
  std::filesystem::path output_take;   // "" = replace the input take
  TrackerSettings tracker;
  double work_person_size = 320.0;     // the person's box at the working scale, pixels
  // Temporal smoothing, Gaussian sigma in frames (0 = off; negative = the
  // default, a fifteenth of a second: 4 frames at 60 fps). On the ground-truth
  // walk 4 frames instead of 1 took 78/79 mm to 72/76 mm with the karate and
  // the pirouettes unharmed (docs/tracking.md).
  double smoothing = -1.0;
  double smoothing_frames(double fps) const { return smoothing >= 0 ? smoothing : std::max(1.0, fps / 15.0); }
  // How far (seconds) to either side of a frame posed by hand the track is
  // bent to pass through it (docs/tracking.md, keys).
  double key_reach = 0.5;
  int key_reach_frames(double fps) const { return std::max(1, static_cast<int>(std::lround(key_reach * fps))); }
  bool recovery = true;                // re-initialise from confident initial poses when lost
  double lost_iou = 0.5;               // silhouette agreement below which a frame counts as bad
  int lost_after = 2;                  // consecutive bad frames before the track counts as lost
  bool use_detections = true;          // each frame's initial pose softly pulls the track (against drift)
  // Where the initial-pose stage lifted a keypoint pose from the network's 3D
  // guess (the silhouette's reading disagreed with it), that pose pulls and
  // restarts the track instead; the anchor stays the silhouette's reading.
  bool use_keypoint_poses = true;
  // The least weight a keypoint pose pulls with (0..1; an initial pose pulls
  // with its confidence, at least 0.2): the lifted poses are the better guess
  // of the limbs wherever the silhouette's reading disagrees with them.
  double keypoint_pose_confidence = 1.0;
  // Restart on the frame's initial pose (or keypoint pose) when its limb
  // joints project onto the frame's keypoints clearly closer than the
  // track's - by `keypoint_outvote_margin` of the person's height, and to at
  // most `keypoint_outvote_ratio` of the track's error - this many frames in
  // a row. The detection's pull is soft and nearly symmetric about a body
  // turned round (a standing body flipped passes the gate), so a track that
  // turned round or crossed a limb over stays so without it. 0: off.
  int keypoint_outvote_frames = 3;
  double keypoint_outvote_margin = 0.02;
  double keypoint_outvote_ratio = 0.6;
  bool refine_widths = true;           // fit the parts' widths to the masks of well-tracked frames
  // Fit the body mesh's surface to the masks of well-tracked frames
  // (track/surface_fit) before it is stored: the double then has this
  // person's outline, not the part solids'.
  bool fit_surface = true;
  SurfaceFitSettings surface;
  int surface_samples = 40;            // frames the surface is fitted to, spread over the clip
  // Then every tracked frame gets its own surface on top of that one, fitted
  // to its own mask (track/surface_fit, FrameSurfaceSettings), stored as
  // surface_frames.kgsurf: the double's outline of each moment.
  bool fit_frame_surfaces = true;
  // Empty: chosen by where the take's masks came from - the user's mattes
  // (FrameSurfaceSettings::for_mattes()) or the silhouette stage's own
  // masks (the default settings).
  std::optional<FrameSurfaceSettings> frame_surface;
};

struct TrackingJobReport {
  int frames = 0;                      // frames with a tracked pose
  int anchor_frame = -1;               // where tracking started (source frame number)
  std::vector<int> lost_frames;        // frames while the track was lost
  std::vector<int> reinitialised_frames;
  std::vector<int> key_frames;         // frames posed by hand, other than the anchor, the track was made to pass through
  double iou_mean = 0.0, iou_median = 0.0;
  double seconds = 0.0;
  double seconds_decode = 0.0;         // reading and scaling frames
  double seconds_track = 0.0;          // the tracker itself
  double seconds_mesh = 0.0;           // building (and fitting) the body mesh (body_mesh.kgmesh) at the end
  double frames_per_second = 0.0;      // tracked frames over the whole stage
  double work_scale = 1.0;
  int detections_used = 0;             // frames whose initial pose passed the gate and pulled the track
  int keypoint_frames = 0;             // frames whose keypoints (the keypoint stage's) pulled the track
  double width_iou_before = 0.0, width_iou_after = 0.0;  // silhouette agreement the width fit gained
  int surface_frames = 0;              // frames the surface was fitted to (0: not fitted)
  double surface_iou_before = 0.0, surface_iou_after = 0.0;  // the mesh's silhouettes against their masks
  int frame_surfaces = 0;              // frames with a surface of their own
  double frame_surface_iou_before = 0.0, frame_surface_iou_after = 0.0;  // their mean silhouette agreement
  double seconds_frame_surfaces = 0.0;
  nlohmann::json to_json() const;
};

TrackingJobReport run_tracking_job(const TrackingJobOptions& options, const ProgressCallback& progress);

}  // namespace kagemusha
