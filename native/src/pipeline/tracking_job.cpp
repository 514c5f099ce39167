#include "kagemusha/pipeline/tracking_job.h"

#include <algorithm>
#include <cmath>
#include <numeric>
#include <optional>

#include <opencv2/imgproc.hpp>

#include "kagemusha/acquire/video_source.h"
#include "kagemusha/initialise/initial_pose.h"
#include "kagemusha/pipeline/take_update.h"
#include "kagemusha/silhouette/person_region.h"
#include "kagemusha/take/mesh_io.h"
#include "kagemusha/take/pose_json.h"
#include "kagemusha/take/take_io.h"
#include "kagemusha/track/shape_refinement.h"
#include "kagemusha/util/errors.h"
#include "kagemusha/util/statistics.h"
#include "kagemusha/util/timing.h"

namespace kagemusha {
namespace fs = std::filesystem;
namespace {

// Flags this stage owns (cleared before a re-run).
const char* const kLost = "track_lost";
const char* const kReinitialised = "reinitialised";
const char* const kAnchor = "track_anchor";
const char* const kKey = "track_key";

// The initial-pose record of a frame: kept under "initial" once tracked.
const nlohmann::json* initial_record(const TakeFrame& f) {
  if (!f.pose) return nullptr;
  if (f.pose->contains("initial")) return &f.pose->at("initial");
  const std::string source = f.pose->value("source", "");
  return source == "flow" ? nullptr : &*f.pose;
}

// A frame the user posed by hand (Blender's Initial Pose panel).
bool hand_set(const TakeFrame& f) { return has_flag(f.quality, "init_manual") && initial_record(f) != nullptr; }

bool usable_initial_pose(const TakeFrame& f) {
  return initial_record(f) && (has_flag(f.quality, "init_confident") || has_flag(f.quality, "init_manual"));
}

// Hand-set frames first (the user knows best), else the most confident one;
// `any_pose`: also frames not marked confident (the best of a poor lot).
int choose_anchor(const std::vector<TakeFrame>& frames, bool any_pose) {
  for (size_t i = 0; i < frames.size(); ++i)
    if (hand_set(frames[i])) return static_cast<int>(i);
  int best = -1;
  double best_confidence = -1.0;
  for (size_t i = 0; i < frames.size(); ++i) {
    if (!(any_pose ? initial_record(frames[i]) != nullptr : usable_initial_pose(frames[i]))) continue;
    const double c = initial_record(frames[i])->value("confidence", 0.0);
    if (c > best_confidence) {
      best_confidence = c;
      best = static_cast<int>(i);
    }
  }
  return best;
}

double pose_confidence(double iou) { return std::clamp((iou - 0.3) / 0.5, 0.0, 1.0); }

// What the tracker made of one frame.
struct FrameResult {
  std::optional<BodyPose> pose;  // camera frame
  double iou = 0.0;
  bool lost = false;
  bool reinitialised = false;
  bool key = false;              // posed by hand (not the anchor): the track was made to pass through it
  int segment = -1;              // frames of one segment were tracked without a restart
};

// Runs the tracker over frames in one direction, restarting on confident
// initial poses when the track is lost.
class DirectionalPass {
 public:
  DirectionalPass(FlowTracker& tracker, const TrackingJobOptions& o, const Take& take, const CameraModel& camera,
                  const BodyShape& shape, std::vector<FrameResult>& results, int& segments)
      : tracker_(tracker), o_(o), take_(take), camera_(camera), shape_(shape), results_(results), segments_(segments) {}

  int detections_used = 0;

  // `continuing`: the segment this start carries on (the backward pass from
  // the anchor continues the forward pass's first segment through the anchor),
  // or -1 for a new one.
  void start(size_t i, const TrackerFrame& frame, const BodyPose& camera_pose, int continuing = -1) {
    tracker_.reset(frame, camera_pose);
    segment_ = continuing >= 0 ? continuing : segments_++;
    FrameResult& r = results_[i];
    r.pose = camera_pose;
    r.iou = tracker_.silhouette_iou(camera_pose, frame);
    r.segment = segment_;
    last_iou_ = r.iou;
    bad_ = 0;
    disagreeing_ = 0;
    steady_ = 0;
    keypoint_outvoting_ = 0;
    lost_ = false;
    started_ = true;
  }

  void step(size_t i, const TrackerFrame& frame) {
    FrameResult& r = results_[i];
    if (started_ && !lost_ && has_flag(take_.frames[i].quality, "sudden_change")) {
      // The silhouette stage refused this frame (the whole scene changed at
      // once, e.g. the exposure): the person has not gone, so the pose is
      // carried over it and the next frame is tracked from the one before.
      r.pose = tracker_.pose();
      r.segment = segment_;
      return;
    }
    if (!started_ || frame.mask.empty() || cv::countNonZero(frame.mask) == 0) {
      // No person here: nothing to follow; the track must restart after it.
      r.lost = started_;
      lost_ = started_;
      last_iou_ = 0.0;  // the track has nothing to agree with here
      if (started_ && try_restart(i, frame)) return;
      if (started_ && !frame.mask.empty()) tracker_.reset(frame, tracker_.pose());
      return;
    }
    if (lost_ && try_restart(i, frame)) return;
    // The frame's own initial pose, if any, keeps the track from drifting.
    std::optional<BodyPose> detection;
    double confidence = 0.0;
    if (o_.use_detections) {
      if (const nlohmann::json* record = initial_record(take_.frames[i])) {
        detection = frame_detection(*record);
        confidence = record->value("confidence", 0.0);
        if (offers_keypoint_pose(*record)) confidence = std::max(confidence, o_.keypoint_pose_confidence);
      }
    }
    const TrackStep s = tracker_.track(frame, detection ? &*detection : nullptr, confidence);
    if (s.detection_used) ++detections_used;
    r.pose = s.pose;
    r.iou = s.iou;
    r.segment = segment_;
    last_iou_ = s.iou;
    bad_ = s.iou < o_.lost_iou ? bad_ + 1 : 0;
    // Confident initial poses that keep disagreeing with the track (beyond
    // the gate) mean the track has gone wrong in what the silhouette cannot
    // show - a limb or the facing turned over - as surely as a bad overlap.
    const bool confident = has_flag(take_.frames[i].quality, "init_confident");
    disagreeing_ = confident && detection && !s.detection_used ? disagreeing_ + 1 : (confident ? 0 : disagreeing_);
    // Initial poses that agree with one another frame after frame, but not
    // with the track, outvote it even when none is confident on its own.
    if (detection && !s.detection_used) {
      steady_ = previous_detection_ && articulation_distance(shape_, *detection, *previous_detection_) < kSteady
                    ? steady_ + 1 : 1;
    } else {
      steady_ = 0;
    }
    previous_detection_ = detection;
    // Initial poses the keypoints side with, frame after frame, outvote the
    // track too: a body turned round in a side view, or a limb crossed over,
    // drew the track into a pose the detection's soft pull cannot undo.
    keypoint_outvoting_ = detection && keypoints_prefer(*detection, s.pose, frame)
                              ? keypoint_outvoting_ + 1 : 0;
    if (bad_ >= o_.lost_after || disagreeing_ >= o_.lost_after) lost_ = true;
    const bool outvoted = steady_ >= kOutvote ||
                          (o_.keypoint_outvote_frames > 0 && keypoint_outvoting_ >= o_.keypoint_outvote_frames);
    if (o_.recovery && outvoted && detection) {
      start(i, frame, *detection);
      results_[i].reinitialised = true;
      return;
    }
    r.lost = lost_;
    if (lost_) try_restart(i, frame);
  }

 private:
  // Whether the frame's keypoints side with the detection against the
  // tracked pose (TrackingJobOptions::keypoint_outvote_*).
  bool keypoints_prefer(const BodyPose& detection, const BodyPose& tracked, const TrackerFrame& frame) const {
    if (o_.keypoint_outvote_frames <= 0 || !frame.keypoints || frame.mask.empty()) return false;
    const double height = mask_long_side(frame.mask);
    const CameraModel& camera = tracker_.work_camera();
    constexpr double kMinVisibility = 0.5;
    const double track = keypoint_error(shape_, tracked, camera, *frame.keypoints, height, kMinVisibility);
    const double own = keypoint_error(shape_, detection, camera, *frame.keypoints, height, kMinVisibility);
    return track >= 0 && own >= 0 && track - own >= o_.keypoint_outvote_margin &&
           own <= o_.keypoint_outvote_ratio * track;
  }

  // Restart a lost track on this frame's initial pose: a confident one, or
  // (clips whose poses the database covers poorly may have none for a long
  // while) any that fits the silhouette clearly better than the lost track
  // did on its last frame (`last_iou_`) and well enough not to be lost itself.
  bool try_restart(size_t i, const TrackerFrame& frame) {
    if (!o_.recovery || frame.mask.empty()) return false;
    const nlohmann::json* record = initial_record(take_.frames[i]);
    if (!record) return false;
    const BodyPose camera_pose = frame_detection(*record);
    if (!usable_initial_pose(take_.frames[i])) {
      const double fit = tracker_.silhouette_iou(camera_pose, frame);
      if (fit < o_.lost_iou || fit < last_iou_ + kBetterFit) return false;
    }
    start(i, frame, camera_pose);
    results_[i].reinitialised = true;
    return true;
  }

  // What a frame's initial-pose record offers the track (camera frame): the
  // keypoint pose where the stage lifted one, else the silhouette's reading.
  BodyPose frame_detection(const nlohmann::json& record) const {
    const nlohmann::json& pose = offers_keypoint_pose(record) ? record.at("keypoint_pose") : record;
    return pose_world_to_camera(pose_from_json(pose, "initial pose"), camera_);
  }

  bool offers_keypoint_pose(const nlohmann::json& record) const {
    return o_.use_keypoint_poses && record.contains("keypoint_pose");
  }

  FlowTracker& tracker_;
  const TrackingJobOptions& o_;
  const Take& take_;
  const CameraModel& camera_;
  const BodyShape& shape_;
  std::vector<FrameResult>& results_;
  int& segments_;
  int segment_ = -1;
  int bad_ = 0;
  int disagreeing_ = 0;  // confident initial poses in a row the gate turned away
  int steady_ = 0;       // rejected initial poses in a row that agree with each other
  int keypoint_outvoting_ = 0;  // initial poses in a row the keypoints prefer to the track
  std::optional<BodyPose> previous_detection_;
  static constexpr double kSteady = 0.12;  // metres between consecutive frames' articulations
  static constexpr int kOutvote = 8;       // frames of steady disagreement before a restart
  static constexpr double kBetterFit = 0.1;  // IoU by which an unconfident initial pose must beat a lost track
  double last_iou_ = 0.0;                  // the track's silhouette agreement on the last frame
  bool lost_ = false;
  bool started_ = false;
};

BodyPose hand_set_pose(const TakeFrame& f, const CameraModel& camera) {
  return pose_world_to_camera(pose_from_json(*initial_record(f), "manual pose"), camera);
}

// The fade of a key's correction `distance` frames from it: 1 at the key,
// 0 from `reach` frames on, smooth (a raised cosine) in between.
double key_fade(int distance, int reach) {
  if (distance >= reach) return 0.0;
  constexpr double kPi = 3.14159265358979323846;
  return 0.5 * (1.0 + std::cos(kPi * static_cast<double>(distance) / reach));
}

// A frame posed by hand, and what its pose differs from the track there.
struct TrackKey {
  int frame;      // index into the take's frames
  int segment;
  Eigen::VectorXd correction;
};

// The correction the keys ask of frame f of `segment`: a key's own at the key;
// between two keys of the segment nearer than 2 `reach`, from the one to the
// other; else each key's faded by its distance.
Eigen::VectorXd key_correction(const std::vector<TrackKey>& keys, int f, int segment, int reach) {
  const TrackKey* before = nullptr;  // the nearest keys of the segment at or before / at or after f
  const TrackKey* after = nullptr;
  for (const TrackKey& k : keys) {
    if (k.segment != segment) continue;
    if (k.frame <= f && (!before || k.frame > before->frame)) before = &k;
    if (k.frame >= f && (!after || k.frame < after->frame)) after = &k;
  }
  if (before && before == after) return before->correction;
  if (before && after && after->frame - before->frame <= 2 * reach) {
    const double u = static_cast<double>(f - before->frame) / (after->frame - before->frame);
    return (1.0 - u) * before->correction + u * after->correction;
  }
  Eigen::VectorXd correction = Eigen::VectorXd::Zero(kPoseParameterCount);
  for (const TrackKey* k : {before, after})
    if (k) correction += key_fade(std::abs(f - k->frame), reach) * k->correction;
  return correction;
}

// Frames posed by hand are keys the (smoothed) track must pass through: an
// artist fixing the frames it got wrong - and the anchor, if it was set by
// hand, which the smoothing moved a little. What the key differs from the
// track there is added to the track around it, in full at the key and fading
// out over `reach` frames to either side; between two keys nearer than twice
// that, from the one correction to the other. So the track meets every key
// exactly and without a jump, and keeps its own motion in between, as an
// animator's offset layer would. A restart (a segment's cut) stops a key's reach.
void pass_through_keys(std::vector<FrameResult>& results, const Take& take, const CameraModel& camera, int anchor,
                       int reach) {
  std::vector<TrackKey> keys;
  for (size_t i = 0; i < results.size(); ++i) {
    if (!results[i].pose || !hand_set(take.frames[i])) continue;
    keys.push_back({static_cast<int>(i), results[i].segment,
                    pose_difference(hand_set_pose(take.frames[i], camera), *results[i].pose)});
    results[i].key = static_cast<int>(i) != anchor;
  }
  if (keys.empty()) return;
  for (size_t i = 0; i < results.size(); ++i) {
    if (!results[i].pose) continue;
    const Eigen::VectorXd correction = key_correction(keys, static_cast<int>(i), results[i].segment, reach);
    if (correction.squaredNorm() > 0.0) results[i].pose = clamp_to_limits(apply_pose_step(*results[i].pose, correction));
  }
}

// Smooth each segment's poses on their own, in frame order: a restart is a cut.
void smooth_segments(std::vector<FrameResult>& results, double sigma, int segments) {
  for (int s = 0; s < segments; ++s) {
    std::vector<size_t> members;
    for (size_t i = 0; i < results.size(); ++i)
      if (results[i].segment == s && results[i].pose) members.push_back(i);
    std::vector<BodyPose> track;
    for (size_t i : members) track.push_back(*results[i].pose);
    const std::vector<BodyPose> smooth = smooth_pose_track(track, sigma);
    for (size_t k = 0; k < members.size(); ++k) results[members[k]].pose = smooth[k];
  }
}

nlohmann::json tracked_record(const TakeFrame& frame, const FrameResult& r, const BodyPose& world) {
  nlohmann::json pose = pose_to_json(world);
  pose["confidence"] = pose_confidence(r.iou);
  pose["source"] = "flow";
  pose["iou"] = r.iou;
  if (const nlohmann::json* initial = initial_record(frame)) {
    nlohmann::json keep = *initial;
    keep.erase("initial");
    pose["initial"] = keep;
  }
  return pose;
}

// The anchor, with a warning in the take when it is only the best of a poor
// lot; the warnings of an earlier run of this stage are replaced.
int choose_anchor_or_warn(Take& take, const fs::path& take_dir) {
  take.drop_warnings("tracking:");
  int anchor = choose_anchor(take.frames, false);
  if (anchor >= 0) return anchor;
  anchor = choose_anchor(take.frames, true);
  if (anchor < 0)
    throw InputError(take_dir.string() + ": no frame has an initial pose; run ./kagemusha init first, or pose a "
                     "frame by hand in Blender (Kagemusha > Initial Pose)");
  take.warnings.push_back("tracking: no frame had a confident initial pose; started from the best one (frame " +
                          std::to_string(take.frames[static_cast<size_t>(anchor)].index) +
                          "); check it, or pose a frame by hand in Blender (Kagemusha > Initial Pose) and track again");
  return anchor;
}

// Part widths: once enough well-tracked frames have been seen, fit the
// model's cross-sections to their masks; the tracker goes on with the result.
class WidthFit {
 public:
  WidthFit(const BodyShape& shape, bool enabled) : shape_(shape), done_(!enabled) {}
  void offer(const FrameResult& r, const TrackerFrame& frame, size_t i, FlowTracker& tracker, TrackingJobReport& rep) {
    if (done_ || !r.pose || r.iou < 0.55 || i % 3 != 0) return;
    samples_.push_back({*r.pose, frame.mask});
    if (samples_.size() < 12) return;
    const WidthRefinement w = refine_part_widths(shape_, samples_, tracker.work_camera());
    shape_ = w.shape;
    tracker.set_shape(shape_);
    rep.width_iou_before = w.iou_before;
    rep.width_iou_after = w.iou_after;
    done_ = true;
  }
  const BodyShape& shape() const { return shape_; }

 private:
  BodyShape shape_;
  std::vector<ShapeSample> samples_;
  bool done_;
};

// The camera the surface is fitted at: twice the tracker's working scale
// (the outline's detail), never above the video's own.
CameraModel surface_fit_camera(const Take& take, double work_scale) {
  const double scale = std::min(1.0, 2.0 * work_scale);
  return camera_frame_of(scale < 1.0 ? take.camera.scaled(scale) : take.camera);
}

cv::Mat mask_for_surface_fit(const fs::path& path, const CameraModel& camera) {
  cv::Mat mask = read_mask_png(path);
  if (mask.cols != camera.width || mask.rows != camera.height) {
    cv::resize(mask, mask, {camera.width, camera.height}, 0, 0, cv::INTER_AREA);
    cv::threshold(mask, mask, 127, 255, cv::THRESH_BINARY);
  }
  return mask;
}

// The body mesh fitted to the masks of up to `surface_samples` well-tracked
// frames spread over the clip, at twice the tracker's working scale (the
// outline's detail); nothing when too few frames agree well enough.
std::optional<SurfaceFit> fit_surface_to_take(const Take& take, const std::vector<FrameResult>& results,
                                              const BodyShape& shape, const BodyMesh& mesh, double work_scale,
                                              const TrackingJobOptions& o) {
  std::vector<size_t> good;
  for (size_t i = 0; i < results.size(); ++i)
    if (results[i].pose && !results[i].lost && results[i].iou >= 0.55 && !take.frames[i].mask.empty()) good.push_back(i);
  if (good.size() < 4 || o.surface_samples < 1) return std::nullopt;
  const CameraModel camera = surface_fit_camera(take, work_scale);
  const size_t count = std::min(good.size(), static_cast<size_t>(o.surface_samples));
  std::vector<ShapeSample> samples;
  for (size_t k = 0; k < count; ++k) {
    const size_t i = good[k * good.size() / count];
    samples.push_back({*results[i].pose, mask_for_surface_fit(o.take / take.frames[i].mask, camera)});
  }
  return fit_surface_to_masks(shape, mesh, samples, camera, o.surface);
}

// Every frame from the first to the last tracked one gets its own surface
// (frames lost or without a mask: none, offsets 0), at the clip fit's scale.
std::optional<FrameSurfaceOffsets> fit_surfaces_per_frame(const Take& take, const std::vector<FrameResult>& results,
                                                         const BodyShape& shape, const BodyMesh& mesh,
                                                         double work_scale, const TrackingJobOptions& o,
                                                         const ProgressCallback& progress, TrackingJobReport& rep) {
  auto usable = [&](size_t i) { return results[i].pose && !results[i].lost && !take.frames[i].mask.empty(); };
  size_t first = take.frames.size(), last = 0;
  for (size_t i = 0; i < take.frames.size(); ++i)
    if (usable(i)) first = std::min(first, i), last = i;
  if (first > last) return std::nullopt;
  const int first_frame = take.frames[first].index;
  const size_t count = static_cast<size_t>(take.frames[last].index - first_frame + 1);
  std::vector<int> take_row(count, -1);  // source frame -> take.frames row
  for (size_t i = first; i <= last; ++i) take_row[static_cast<size_t>(take.frames[i].index - first_frame)] = static_cast<int>(i);
  const CameraModel camera = surface_fit_camera(take, work_scale);
  FrameSurfaceSettings settings = *o.frame_surface;
  settings.temporal_sigma = settings.temporal_sigma_frames(take.fps);
  FrameSurfaces fits = fit_frame_surfaces(
      shape, mesh, count,
      [&](size_t k) -> ShapeSample {
        const int i = take_row[k];
        if (i < 0 || !usable(static_cast<size_t>(i))) return {};
        return {*results[static_cast<size_t>(i)].pose, mask_for_surface_fit(o.take / take.frames[static_cast<size_t>(i)].mask, camera)};
      },
      camera, settings,
      [&](size_t done) {
        report_progress(progress, 0.95 + 0.02 * static_cast<double>(done) / count,
                        "a surface for every frame, " + std::to_string(done) + " of " + std::to_string(count));
      });
  rep.frame_surfaces = fits.fitted;
  rep.frame_surface_iou_before = fits.iou_before;
  rep.frame_surface_iou_after = fits.iou_after;
  return FrameSurfaceOffsets{first_frame, std::move(fits.offsets)};
}

nlohmann::json frame_surfaces_record(const FrameSurfaceOffsets& s, const TrackingJobReport& rep,
                                     const TrackingJobOptions& o, double take_fps) {
  double largest = 0.0;
  for (const std::vector<float>& frame : s.offsets)
    for (const float x : frame) largest = std::max(largest, static_cast<double>(std::abs(x)));
  return {{"file", kFrameSurfacesFile}, {"format", "KGSURF01"}, {"first", s.first_frame},
          {"last", s.first_frame + static_cast<int>(s.offsets.size()) - 1}, {"fitted_frames", rep.frame_surfaces},
          {"iou_before", rep.frame_surface_iou_before}, {"iou_after", rep.frame_surface_iou_after},
          {"max_offset_mm", 1000.0 * largest},
          {"bound_mm", 1000.0 * std::max(o.frame_surface->fit.max_inward, o.frame_surface->fit.max_outward)},
          {"smoothness", o.frame_surface->fit.smoothness},
          {"temporal_sigma_frames", o.frame_surface->temporal_sigma_frames(take_fps)}};
}

nlohmann::json surface_fit_record(const SurfaceFit& fit) {
  double sum = 0.0, largest = 0.0;
  for (const float x : fit.offsets) {
    sum += std::abs(x);
    largest = std::max(largest, static_cast<double>(std::abs(x)));
  }
  return {{"frames", fit.frames},
          {"iou_before", fit.iou_before},
          {"iou_after", fit.iou_after},
          {"measured_share", fit.measured_share},
          {"mean_offset_mm", 1000.0 * sum / std::max<size_t>(1, fit.offsets.size())},
          {"max_offset_mm", 1000.0 * largest}};
}

// Flags, poses and the report's per-frame lists from the passes' results.
void record_results(Take& take, std::vector<FrameResult>& results, int anchor, const FlowTracker& tracker,
                    const TrackingJobOptions& o, TrackingJobReport& rep) {
  std::vector<double> ious;
  for (size_t i = 0; i < take.frames.size(); ++i) {
    TakeFrame& f = take.frames[i];
    FrameResult& r = results[i];
    for (const char* flag : {kLost, kReinitialised, kAnchor, kKey}) remove_flag(f.quality, flag);
    if (static_cast<int>(i) == anchor) add_flag(f.quality, kAnchor);
    if (r.lost) {
      add_flag(f.quality, kLost);
      rep.lost_frames.push_back(f.index);
    }
    if (r.reinitialised) {
      add_flag(f.quality, kReinitialised);
      rep.reinitialised_frames.push_back(f.index);
    }
    if (r.key) {
      add_flag(f.quality, kKey);
      rep.key_frames.push_back(f.index);
    }
    if (!r.pose) continue;
    if (!f.mask.empty() && o.smoothing > 0) {
      // The agreement reported is that of the pose stored (after smoothing):
      // one render per frame at the working size.
      TrackerFrame masked;
      masked.mask = tracker.prepare_mask(read_mask_png(o.take / f.mask));
      r.iou = tracker.silhouette_iou(*r.pose, masked);
    }
    f.pose = tracked_record(f, r, pose_camera_to_world(*r.pose, take.camera));
    ious.push_back(r.iou);
    ++rep.frames;
  }
  rep.iou_mean = ious.empty() ? 0.0 : std::accumulate(ious.begin(), ious.end(), 0.0) / ious.size();
  rep.iou_median = median(ious);
}

nlohmann::json tracking_settings(const TrackingJobOptions& o) {
  return {{"work_person_size", o.work_person_size},
                    {"smoothing", o.smoothing},  // frames; negative: the default, fps / 15
                    {"recovery", o.recovery},
                    {"lost_iou", o.lost_iou},
                    {"lost_after", o.lost_after},
                    {"silhouette_term", o.tracker.use_silhouette},
                    {"pose_prior_weight", o.tracker.pose_prior_weight},
                    {"keypoint_weight", o.tracker.keypoint_weight},
                    {"keypoint_sigma", o.tracker.keypoint_sigma},
                    {"world_keypoint_weight", o.tracker.world_keypoint_weight},
                    {"refine_widths", o.refine_widths},
                    {"fit_surface", o.fit_surface},
                    {"surface_samples", o.surface_samples},
                    {"fit_frame_surfaces", o.fit_frame_surfaces},
                    {"frame_surface_smoothness", o.frame_surface->fit.smoothness},
                    {"frame_surface_bound_m", o.frame_surface->fit.max_outward},
                    {"frame_surface_temporal_sigma", o.frame_surface->temporal_sigma},  // negative: fps / 30
                    {"frame_surface_rim_facing", o.frame_surface->fit.rim_facing},
                    {"frame_surface_search_px", o.frame_surface->fit.search_px},
                    {"use_detections", o.use_detections},
                    {"use_keypoint_poses", o.use_keypoint_poses},
                    {"keypoint_pose_confidence", o.keypoint_pose_confidence},
                    {"pyramid_levels", o.tracker.pyramid_levels},
                    {"iterations_per_level", o.tracker.iterations_per_level}};
}

// The user's own mattes put the person's edge where it is; the silhouette
// stage's masks are a pixel or two off here and there.
bool masks_are_mattes(const Take& take) {
  const TakeStage* silhouettes = take.stage("silhouettes");
  return silhouettes && silhouettes->settings.value("mode_used", std::string()) == "mattes";
}

}  // namespace

nlohmann::json TrackingJobReport::to_json() const {
  return {{"frames", frames},
          {"anchor_frame", anchor_frame},
          {"lost_frames", lost_frames},
          {"reinitialised_frames", reinitialised_frames},
          {"key_frames", key_frames},
          {"iou_mean", iou_mean},
          {"iou_median", iou_median},
          {"seconds", seconds},
          {"seconds_decode", seconds_decode},
          {"seconds_track", seconds_track},
          {"seconds_mesh", seconds_mesh},
          {"frames_per_second", frames_per_second},
          {"work_scale", work_scale},
          {"detections_used", detections_used},
          {"keypoint_frames", keypoint_frames},
          {"width_iou_before", width_iou_before},
          {"width_iou_after", width_iou_after},
          {"surface_frames", surface_frames},
          {"surface_iou_before", surface_iou_before},
          {"surface_iou_after", surface_iou_after},
          {"frame_surfaces", frame_surfaces},
          {"frame_surface_iou_before", frame_surface_iou_before},
          {"frame_surface_iou_after", frame_surface_iou_after},
          {"seconds_frame_surfaces", seconds_frame_surfaces}};
}

TrackingJobReport run_tracking_job(const TrackingJobOptions& options, const ProgressCallback& progress) {
  const auto t0 = Clock::now();
  Take take = read_take(options.take);
  TrackingJobOptions o = options;
  if (!o.frame_surface) o.frame_surface = masks_are_mattes(take) ? FrameSurfaceSettings::for_mattes() : FrameSurfaceSettings{};
  if (take.frames.empty()) throw InputError(o.take.string() + ": the take has no frames");
  if (!std::isfinite(o.smoothing)) throw InputError("smoothing must be 0 (off) or a positive number of frames");
  if (!(o.key_reach > 0.0 && std::isfinite(o.key_reach)))
    throw InputError("key reach must be a positive number of seconds (how far a frame posed by hand bends the track)");
  const int anchor = choose_anchor_or_warn(take, o.take);
  const CameraModel& camera = take.camera;
  const BodyShape shape = take.body_model ? shape_from_json(*take.body_model, "body_model") : BodyShape::standard_adult();
  const TakeFrame& anchor_frame = take.frames[static_cast<size_t>(anchor)];
  const cv::Mat anchor_mask = read_mask_png(o.take / anchor_frame.mask);
  const double scale = tracking_work_scale(mask_long_side(anchor_mask), o.work_person_size);
  FlowTracker tracker(shape, camera, scale, o.tracker);

  TrackingJobReport rep;
  rep.anchor_frame = anchor_frame.index;
  rep.work_scale = scale;
  std::vector<FrameResult> results(take.frames.size());
  int segments = 0;
  const BodyPose anchor_pose = pose_world_to_camera(pose_from_json(*initial_record(anchor_frame), "initial pose"), camera);

  // One forward read of the video: frames before the anchor are kept at the
  // working size for the backward pass; from the anchor on they are tracked
  // as they come.
  VideoSource video(take.source.path);
  video.seek(take.frames.front().index);
  std::vector<TrackerFrame> before;
  TrackerFrame anchor_prepared;
  DirectionalPass forward(tracker, o, take, camera, shape, results, segments);
  WidthFit widths(shape, o.refine_widths);
  cv::Mat image;
  for (size_t i = 0; i < take.frames.size(); ++i) {
    const TakeFrame& f = take.frames[i];
    report_progress(progress, 0.9 * static_cast<double>(i) / take.frames.size(), "tracking, frame " + std::to_string(f.index));
    auto td = Clock::now();
    if (video.position() != f.index) video.seek(f.index);
    if (!video.read(image))
      throw VideoError(take.source.path + ": the video ends at frame " + std::to_string(f.index) + ", before the take does");
    const cv::Mat mask = f.mask.empty() ? cv::Mat() : read_mask_png(o.take / f.mask);
    TrackerFrame frame = tracker.prepare(image, mask);
    if (f.keypoints) {
      // The tracker's terms use them by its settings; the keypoint outvote, always.
      frame.keypoints = tracker.prepare_keypoints(*f.keypoints);
      if (o.tracker.keypoint_weight > 0 || o.tracker.world_keypoint_weight > 0) ++rep.keypoint_frames;
    }
    rep.seconds_decode += seconds_since(td);
    const auto tt = Clock::now();
    if (static_cast<int>(i) < anchor) {
      before.push_back(std::move(frame));
    } else if (static_cast<int>(i) == anchor) {
      forward.start(i, frame, anchor_pose);
      anchor_prepared = frame;
    } else {
      forward.step(i, frame);
      widths.offer(results[i], frame, i, tracker, rep);
    }
    rep.seconds_track += seconds_since(tt);
  }
  const auto tb = Clock::now();
  DirectionalPass backward(tracker, o, take, camera, shape, results, segments);
  if (!before.empty()) {
    // The anchor opens both passes; its own result stays the forward one's,
    // and the two halves are one segment, smoothed as one track through it
    // (smoothed apart, they met with a jump at the anchor: the physics replay
    // of the test walk then started with the body thrown at 3 m/s).
    const FrameResult anchor_result = results[static_cast<size_t>(anchor)];
    backward.start(static_cast<size_t>(anchor), anchor_prepared, anchor_pose, anchor_result.segment);
    results[static_cast<size_t>(anchor)] = anchor_result;
    for (int i = anchor - 1; i >= 0; --i) {
      report_progress(progress, 0.9, "tracking backwards, frame " + std::to_string(take.frames[static_cast<size_t>(i)].index));
      backward.step(static_cast<size_t>(i), before[static_cast<size_t>(i)]);
      // The widths learn from either pass: an anchor late in the clip leaves
      // the forward pass too few frames.
      widths.offer(results[static_cast<size_t>(i)], before[static_cast<size_t>(i)], static_cast<size_t>(i), tracker, rep);
    }
  }
  rep.seconds_track += seconds_since(tb);
  rep.detections_used = forward.detections_used + backward.detections_used;

  smooth_segments(results, o.smoothing_frames(take.fps), segments);
  pass_through_keys(results, take, camera, anchor, o.key_reach_frames(take.fps));
  record_results(take, results, anchor, tracker, o, rep);
  nlohmann::json body = take.body_model ? *take.body_model : shape_to_json(shape);
  if (o.refine_widths && rep.width_iou_after > 0) {
    const nlohmann::json keep = body;
    body = shape_to_json(widths.shape());
    if (keep.contains("height_source")) body["height_source"] = keep.at("height_source");
    body["widths_source"] = "tracking";
  }
  // The surface both halves texture and deform, built once from the final shape.
  report_progress(progress, 0.93, "building the body mesh");
  const auto tm = Clock::now();
  BodyMesh mesh = build_body_mesh(widths.shape());
  body["mesh"] = {{"file", kBodyMeshFile}, {"format", "KGMMESH1"}, {"vertices", mesh.positions.size()},
                  {"triangles", mesh.triangles.size()}};
  if (o.fit_surface) {
    report_progress(progress, 0.95, "fitting the body's surface to the masks");
    if (const auto fit = fit_surface_to_take(take, results, widths.shape(), mesh, scale, o)) {
      mesh = fit->mesh;
      rep.surface_frames = fit->frames;
      rep.surface_iou_before = fit->iou_before;
      rep.surface_iou_after = fit->iou_after;
      body["mesh"]["surface_fit"] = surface_fit_record(*fit);
    }
  }
  rep.seconds_mesh = seconds_since(tm);
  std::optional<FrameSurfaceOffsets> frame_surfaces;
  if (o.fit_frame_surfaces) {
    const auto tf = Clock::now();
    report_progress(progress, 0.95, "a surface for every frame");
    frame_surfaces = fit_surfaces_per_frame(take, results, widths.shape(), mesh, scale, o, progress, rep);
    if (frame_surfaces) body["mesh"]["frame_surfaces"] = frame_surfaces_record(*frame_surfaces, rep, o, take.fps);
    rep.seconds_frame_surfaces = seconds_since(tf);
  }
  take.body_model = body;
  rep.seconds = seconds_since(t0);
  rep.frames_per_second = rep.seconds > 0 ? rep.frames / rep.seconds : 0.0;
  record_stage(take, "tracking", tracking_settings(o), rep.seconds, rep.to_json());
  report_progress(progress, 0.97, "writing the take");
  // An earlier run's per-frame surfaces (of another mesh) are not carried over.
  write_updated_take(o.take, o.output_take.empty() ? o.take : o.output_take, take, {kFrameSurfacesFile},
                     [&](const fs::path& staging) {
                       write_body_mesh(staging / kBodyMeshFile, mesh);
                       if (frame_surfaces) write_frame_surfaces(staging / kFrameSurfacesFile, *frame_surfaces);
                     });
  report_progress(progress, 1.0, "tracking done");
  return rep;
}

}  // namespace kagemusha
