#include "kagemusha/pipeline/initial_pose_job.h"

#include <algorithm>
#include <cmath>
#include <cstdlib>

#include <opencv2/imgproc.hpp>

#include "kagemusha/pipeline/floor.h"
#include "kagemusha/pipeline/take_update.h"
#include "kagemusha/track/shape_refinement.h"
#include "kagemusha/take/pose_json.h"
#include "kagemusha/take/take_io.h"
#include "kagemusha/util/errors.h"
#include "kagemusha/util/statistics.h"
#include "kagemusha/util/timing.h"
#include "kagemusha/version.h"

namespace kagemusha {
namespace fs = std::filesystem;
namespace {

nlohmann::json pose_record(const InitialPose& r, const CameraModel& camera, double confidence) {
  const BodyPose world_pose = pose_camera_to_world(r.refined, camera);
  nlohmann::json pose = pose_to_json(world_pose);
  pose["confidence"] = confidence;
  pose["source"] = "silhouette_database+ekf";
  nlohmann::json parts = nlohmann::json::object();
  for (int i = 0; i < kPartCount; ++i) parts[part_name(static_cast<Part>(i))] = r.parts[i].observed ? r.parts[i].confidence : 0.0;
  pose["part_confidence"] = parts;
  pose["match"] = {{"distance", r.match_distance}, {"family", pose_family_name(r.family)},
                   {"iou", r.iou_refined}, {"spread_m", r.spread_m}, {"facing_swapped", r.facing_swapped}};
  if (r.keypoint_error >= 0)
    pose["keypoints"] = {{"error", r.keypoint_error}, {"twin_chosen", r.twin_chosen}};
  if (r.world_error >= 0) pose["keypoints"]["world_error"] = r.world_error;
  if (r.has_keypoint_pose) pose["keypoint_pose"] = pose_to_json(pose_camera_to_world(r.keypoint_pose, camera));
  return pose;
}

}  // namespace

nlohmann::json InitialPoseJobReport::to_json() const {
  return {{"frames", frames},
          {"confident_frames", confident_frames},
          {"best_frame", best_frame},
          {"height", height},
          {"height_source", height_source},
          {"seconds", seconds},
          {"median_ms_match", median_ms_match},
          {"median_ms_ekf", median_ms_ekf},
          {"length_frames", length_frames},
          {"length_scale", length_scale_json()},
          {"facing_swaps", facing_swaps},
          {"keypoint_frames", keypoint_frames},
          {"twins_chosen", twins_chosen},
          {"keypoint_poses", keypoint_poses}};
}

nlohmann::json InitialPoseJobReport::length_scale_json() const {
  nlohmann::json j = nlohmann::json::object();
  for (const Part p : {Part::kLeftUpperArm, Part::kLeftForearm, Part::kLeftThigh, Part::kLeftShin})
    j[std::string(part_name(p)).substr(5)] = length_scale[index(p)];  // "upper_arm": left and right share it
  return j;
}

fs::path default_database_path() {
  if (const char* env = std::getenv("KAGEMUSHA_DATABASE"); env && *env) return env;
  const DatabaseSpec spec;
  const char* home = std::getenv("HOME");
  const fs::path base = home && *home ? fs::path(home) / ".cache" / "kagemusha" : fs::temp_directory_path() / "kagemusha";
  return base / ("silhouettes-" + std::string(kVersion) + "-p" + std::to_string(spec.poses) + "-y" +
                 std::to_string(spec.yaws) + "-s" + std::to_string(spec.seed) + ".kgsdb");
}

SilhouetteDatabase load_or_build_database(const fs::path& path, const ProgressCallback& progress) {
  const fs::path file = path.empty() ? default_database_path() : path;
  if (fs::exists(file)) return SilhouetteDatabase::load(file);
  if (!path.empty()) throw FileError("silhouette database '" + path.string() + "' does not exist (build one with ./kagemusha build-db -o FILE)");
  report_progress(progress, 0.0, "building the silhouette database (once): " + file.string());
  SilhouetteDatabase db = SilhouetteDatabase::build(DatabaseSpec{}, [&](double f) { report_progress(progress, f, "building the silhouette database"); });
  fs::create_directories(file.parent_path());
  db.save(file);
  return db;
}

namespace {

// Model-vs-mask IoU above which a frame may vote on the height from the
// floor when too few frames are confident.
constexpr double kFloorFallbackIou = 0.6;

// The median of the values within +-`relative` of the value that has the
// most such neighbours.
double densest_cluster_median(const std::vector<double>& values, double relative) {
  std::vector<double> best;
  for (const double centre : values) {
    std::vector<double> near;
    for (const double v : values)
      if (std::abs(v - centre) <= relative * centre) near.push_back(v);
    if (near.size() > best.size()) best = near;
  }
  return median(best);
}

// 0 (estimate it) or a plausible adult height in metres.
void check_height(double height) {
  if (height != 0.0 && !(height > 0.5 && height < 2.6))
    throw InputError("height " + std::to_string(height) + " m is not a plausible adult height (give metres, e.g. 1.75)");
}

// The height scale (of `start`) that stands the placed bodies on the floor of
// a calibrated camera; 1 and a warning when it cannot be told.
double floor_height_scale(const std::vector<InitialPose>& estimates, const BodyShape& start, const CameraModel& camera,
                          double confident, ClipInitialPose& out) {
  std::vector<double> scales, fallback;
  for (const InitialPose& e : estimates) {
    const auto s = floor_scale(start, e.refined, camera);
    if (!s) continue;
    if (e.confidence >= confident) scales.push_back(*s);
    if (e.iou_refined >= kFloorFallbackIou && !e.truncated) fallback.push_back(*s);
  }
  double s = median(scales);
  out.height_source = "floor_plane";
  if (scales.size() < 3 && fallback.size() >= 5) {
    // No (or too few) confident frames, as with a person who jumps or
    // turns on one spot: every frame whose model fits its mask well votes.
    // Frames with a foot on the floor agree with each other; frames with
    // both feet in the air ask for larger scales, each its own (it would be
    // pushed down to the floor). So the densest cluster of votes wins.
    s = densest_cluster_median(fallback, 0.03);
    out.height_source = "floor_plane_all_frames";
  }
  if ((scales.size() >= 3 || fallback.size() >= 5) && s * start.height > 1.2 && s * start.height < 2.2) return s;
  out.height_source = "default";
  out.warnings.push_back("initial pose: could not estimate the person's height from the floor; using 1.70 m");
  return 1.0;
}

void scale_about_camera(InitialPose& e, double s) {
  // Scaling about the camera centre keeps the image: only depth changes.
  e.matched.root_position *= s;
  e.refined.root_position *= s;
  e.alternative.root_position *= s;
  e.alternative_matched.root_position *= s;
}

// Confident frames whose body is whole in the picture (where fewer than
// `enough` are confident: those whose model fits with IoU >= 0.6, as for the
// height), at most `limit` spread over the clip, with their masks at a size
// the refinement can afford (the frame scaled by `scale`).
std::vector<ShapeSample> length_samples(const std::vector<InitialPose>& estimates, const MaskSource& mask_of,
                                        double confident, size_t enough, double scale, size_t limit) {
  std::vector<size_t> picked;
  for (size_t k = 0; k < estimates.size(); ++k)
    if (estimates[k].confidence >= confident && !estimates[k].truncated) picked.push_back(k);
  if (picked.size() < enough) {
    picked.clear();
    for (size_t k = 0; k < estimates.size(); ++k)
      if (estimates[k].iou_refined >= kFloorFallbackIou && !estimates[k].truncated) picked.push_back(k);
  }
  std::vector<ShapeSample> samples;
  const size_t step = std::max<size_t>(1, (picked.size() + limit - 1) / limit);
  for (size_t n = 0; n < picked.size(); n += step) {
    cv::Mat mask = mask_of(picked[n]), small;
    if (scale < 1.0) {
      cv::resize(mask, small, cv::Size(), scale, scale, cv::INTER_AREA);
      cv::threshold(small, small, 127, 255, cv::THRESH_BINARY);
    } else {
      small = mask;
    }
    samples.push_back({estimates[picked[n]].refined, small});
  }
  return samples;
}

// The keypoints with each frame's 3D guess replaced by the median of it and
// its neighbours' (two each side, in time order): the network's depth is
// guessed frame by frame and now and then turns a limb over for one frame,
// which would drag the track with it.
std::vector<std::optional<BodyKeypoints>> temporally_filtered_world(const std::vector<std::optional<BodyKeypoints>>& in) {
  constexpr int kHalfWindow = 2;
  std::vector<std::optional<BodyKeypoints>> out = in;
  const int n = static_cast<int>(in.size());
  for (int k = 0; k < n; ++k) {
    if (!in[static_cast<size_t>(k)] || !in[static_cast<size_t>(k)]->has_world) continue;
    std::vector<const BodyKeypoints*> window;
    for (int m = std::max(0, k - kHalfWindow); m <= std::min(n - 1, k + kHalfWindow); ++m)
      if (in[static_cast<size_t>(m)] && in[static_cast<size_t>(m)]->has_world) window.push_back(&*in[static_cast<size_t>(m)]);
    for (size_t p = 0; p < BodyKeypoints::kCount; ++p)
      for (int axis = 0; axis < 3; ++axis) {
        std::vector<double> values;
        for (const BodyKeypoints* w : window) values.push_back(w->world[p][axis]);
        out[static_cast<size_t>(k)]->world[p][axis] = median(values);
      }
  }
  return out;
}

}  // namespace

ClipInitialPose initialise_clip(const std::vector<int>& frames, const MaskSource& mask_of, const CameraModel& camera,
                                const SilhouetteDatabase& db, const ClipInitialPoseOptions& o,
                                const ProgressCallback& progress) {
  check_height(o.height);
  if (frames.empty()) throw InputError("initial pose: no frame to estimate");
  if (!o.keypoints.empty() && o.keypoints.size() != frames.size())
    throw InputError("initial pose: one keypoint set (or none) per frame");
  ClipInitialPose out;
  const BodyShape start = BodyShape::standard_adult(o.height > 0 ? o.height : 1.70);
  const bool lengths_wanted = o.refine_lengths;
  const double pass_share = lengths_wanted ? 0.45 : 0.9;
  auto estimate_all = [&](const BodyShape& shape, double from, const char* what) {
    std::vector<InitialPose> estimates;
    for (size_t k = 0; k < frames.size(); ++k) {
      report_progress(progress, from + pass_share * static_cast<double>(k) / frames.size(),
                      std::string(what) + ", frame " + std::to_string(frames[k]));
      const BodyKeypoints* keypoints = k < o.keypoints.size() && o.keypoints[k] ? &*o.keypoints[k] : nullptr;
      estimates.push_back(estimate_initial_pose(mask_of(k), camera, shape, db, o.settings, keypoints));
    }
    return estimates;
  };
  out.estimates = estimate_all(start, 0.0, "initial pose");
  out.first_pass_confident = static_cast<int>(
      std::count_if(out.estimates.begin(), out.estimates.end(), [&](const InitialPose& e) { return e.confidence >= o.confident; }));

  // Height: given, or from the floor of a calibrated camera.
  double scale = 1.0;
  out.height_source = o.height > 0 ? "given" : "default";
  if (o.height <= 0 && camera.source == "calibration") scale = floor_height_scale(out.estimates, start, camera, o.confident, out);
  out.shape = start.scaled(scale);
  for (InitialPose& e : out.estimates) scale_about_camera(e, scale);
  out.length_scale.fill(1.0);

  // Limb lengths from the confident frames' silhouettes, then every frame
  // again with them (a forearm 10 % too long pulls the matched pose off).
  const double work = std::min(1.0, 640.0 / camera.width);
  const CameraModel work_camera = camera_frame_of(work < 1.0 ? camera.scaled(work) : camera);
  BodyShape sized = out.shape;
  for (int round = 0; lengths_wanted && round < o.length_rounds; ++round) {
    const size_t enough = static_cast<size_t>(std::max(1, o.min_length_frames));
    const std::vector<ShapeSample> samples = length_samples(out.estimates, mask_of, o.confident, enough, work, 40);
    if (samples.size() < enough) break;
    out.length_frames = static_cast<int>(samples.size());
    report_progress(progress, 0.46, "limb lengths from " + std::to_string(samples.size()) + " frames");
    const LengthRefinement r = refine_part_lengths(out.shape, samples, work_camera, o.lowest_length, o.highest_length);
    // The bounds hold for the product over rounds (against the standard
    // adult of this height), so rounds cannot wander off together.
    std::array<double, kPartCount> total{};
    bool changed = false;
    for (int i = 0; i < kPartCount; ++i) {
      total[i] = std::clamp(out.length_scale[i] * r.length_scale[i], o.lowest_length, o.highest_length);
      changed = changed || std::abs(total[i] / out.length_scale[i] - 1.0) > 0.01;
    }
    if (!changed) break;
    out.length_scale = total;
    out.shape = with_length_scales(sized, total);
    out.estimates = estimate_all(out.shape, 0.5, "initial pose with the person's limb lengths");
    // Other legs stand the body differently on the floor: its size again.
    if (o.height <= 0 && camera.source == "calibration" && out.height_source != "default") {
      ClipInitialPose again;
      const double s = floor_height_scale(out.estimates, out.shape, camera, o.confident, again);
      if (again.height_source != "default") {
        sized = sized.scaled(s);
        out.shape = out.shape.scaled(s);
        for (InitialPose& e : out.estimates) scale_about_camera(e, s);
      }
    }
  }
  if (o.resolve_facing) {
    std::vector<InitialPose*> sequence;
    for (InitialPose& e : out.estimates) sequence.push_back(&e);
    out.facing_swaps = resolve_facing(sequence, frames, camera);
    // The swapped frames' confidence follows their new pose's fit.
    for (InitialPose& e : out.estimates)
      if (e.facing_swapped) e.confidence = frame_confidence(e);
  }
  // The network's 3D guess, where the kept reading disagrees with it.
  if (o.settings.use_keypoints) {
    const std::vector<std::optional<BodyKeypoints>> steady = temporally_filtered_world(o.keypoints);
    for (size_t k = 0; k < out.estimates.size() && k < steady.size(); ++k)
      if (steady[k]) attach_keypoint_pose(out.estimates[k], out.shape, *steady[k], o.settings);
  }
  return out;
}

InitialPoseJobReport run_initial_pose_job(const InitialPoseJobOptions& o, const ProgressCallback& progress) {
  const auto t0 = Clock::now();
  Take take = read_take(o.take);
  const CameraModel& camera = take.camera;
  if (o.stride < 1) throw InputError("stride must be at least 1");
  check_height(o.height);
  const SilhouetteDatabase db = load_or_build_database(o.database, progress);

  std::vector<size_t> todo;
  for (size_t i = 0; i < take.frames.size(); ++i)
    if (take.frames[i].quality.person_found && !take.frames[i].mask.empty()) todo.push_back(i);
  if (todo.empty()) throw InputError(o.take.string() + ": no frame of this take has a person mask; run ./kagemusha silhouettes first");
  std::vector<size_t> chosen;
  std::vector<int> frame_numbers;
  for (size_t k = 0; k < todo.size(); k += static_cast<size_t>(o.stride)) {
    chosen.push_back(todo[k]);
    frame_numbers.push_back(take.frames[todo[k]].index);
  }
  const MaskSource mask_of = [&](size_t k) { return read_mask_png(o.take / take.frames[chosen[k]].mask); };
  ClipInitialPoseOptions clip = o.clip;
  for (size_t index : chosen) clip.keypoints.push_back(take.frames[index].keypoints);
  clip.height = o.height;
  clip.confident = o.confident;
  clip.settings = o.settings;
  ClipInitialPose result = initialise_clip(frame_numbers, mask_of, camera, db, clip, [&](double f, const std::string& m) {
    return !progress || progress(0.05 + 0.9 * f, m);
  });
  for (const std::string& w : result.warnings) take.warnings.push_back(w);

  InitialPoseJobReport rep;
  rep.height_source = result.height_source;
  rep.length_scale = result.length_scale;
  rep.length_frames = result.length_frames;
  rep.facing_swaps = result.facing_swaps;
  const BodyShape& shape = result.shape;
  rep.height = shape.height;
  std::vector<double> ms_match, ms_ekf;
  for (const InitialPose& e : result.estimates) {
    rep.keypoint_frames += e.keypoint_error >= 0;
    rep.twins_chosen += e.twin_chosen;
    rep.keypoint_poses += e.has_keypoint_pose;
    ms_match.push_back(e.seconds_match * 1000);
    ms_ekf.push_back(e.seconds_ekf * 1000);
  }

  double best = -1.0;
  for (size_t k = 0; k < chosen.size(); ++k) {
    const InitialPose& e = result.estimates[k];
    TakeFrame& frame = take.frames[chosen[k]];
    frame.pose = pose_record(e, camera, e.confidence);
    remove_flag(frame.quality, "init_confident");
    if (e.confidence >= o.confident) {
      add_flag(frame.quality, "init_confident");
      rep.confident_frames.push_back(frame.index);
    }
    if (e.confidence > best) {
      best = e.confidence;
      rep.best_frame = frame.index;
    }
  }
  if (rep.confident_frames.empty())
    take.warnings.push_back("initial pose: no frame matched the silhouette database confidently; pose a frame by hand in Blender (Kagemusha > Initial pose)");
  rep.frames = static_cast<int>(result.estimates.size());
  rep.median_ms_match = median(ms_match);
  rep.median_ms_ekf = median(ms_ekf);
  take.body_model = shape_to_json(shape);
  take.body_model.value()["height_source"] = rep.height_source;

  rep.seconds = seconds_since(t0);
  const nlohmann::json settings = {{"database", (o.database.empty() ? default_database_path() : o.database).string()},
                                   {"database_entries", db.size()},
                                   {"height", o.height},
                                   {"stride", o.stride},
                                   {"confident", o.confident},
                                   {"candidates", o.settings.candidates},
                                   {"ekf", o.settings.run_ekf},
                                   {"ekf_passes", o.settings.ekf_passes},
                                   {"pose_prior", o.settings.prior_weight},
                                   {"keypoints", o.settings.use_keypoints},
                                   {"keypoint_lift", o.settings.use_keypoints && o.settings.keypoint_lift},
                                   {"keypoint_lift_threshold", o.settings.keypoint_lift_threshold}};
  record_stage(take, "initial_pose", settings, rep.seconds, rep.to_json());
  report_progress(progress, 0.97, "writing the take");
  write_updated_take(o.take, o.output_take.empty() ? o.take : o.output_take, take);
  report_progress(progress, 1.0, "initial pose done");
  return rep;
}

void set_take_frame_pose(const fs::path& take_dir, int frame_index, const nlohmann::json& pose) {
  Take take = read_take(take_dir);
  auto it = std::find_if(take.frames.begin(), take.frames.end(), [&](const TakeFrame& f) { return f.index == frame_index; });
  if (it == take.frames.end())
    throw InputError("frame " + std::to_string(frame_index) + " is not in the take (frames " +
                     std::to_string(take.frame_range.begin) + ".." + std::to_string(take.frame_range.end - 1) + ")");
  nlohmann::json record = pose_to_json(pose_from_json(pose, "manual pose"));
  record["confidence"] = 1.0;
  record["source"] = "manual";
  it->pose = record;
  add_flag(it->quality, "init_manual");
  if (!take.body_model) take.body_model = shape_to_json(BodyShape::standard_adult());
  write_updated_take(take_dir, take_dir, take);
}

}  // namespace kagemusha
