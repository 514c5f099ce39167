#include "kagemusha/pipeline/initial_pose_job.h"

#include <algorithm>
#include <cmath>
#include <cstdlib>

#include "kagemusha/pipeline/floor.h"
#include "kagemusha/pipeline/take_update.h"
#include "kagemusha/take/pose_json.h"
#include "kagemusha/take/take_io.h"
#include "kagemusha/util/errors.h"
#include "kagemusha/util/statistics.h"
#include "kagemusha/util/timing.h"
#include "kagemusha/version.h"

namespace kagemusha {
namespace fs = std::filesystem;
namespace {

nlohmann::json pose_record(const InitialPose& r, const BodyPose& world_pose, double confidence) {
  nlohmann::json pose = pose_to_json(world_pose);
  pose["confidence"] = confidence;
  pose["source"] = "silhouette_database+ekf";
  nlohmann::json parts = nlohmann::json::object();
  for (int i = 0; i < kPartCount; ++i) parts[part_name(static_cast<Part>(i))] = r.parts[i].observed ? r.parts[i].confidence : 0.0;
  pose["part_confidence"] = parts;
  pose["match"] = {{"distance", r.match_distance}, {"family", pose_family_name(r.family)},
                   {"iou", r.iou_refined}, {"spread_m", r.spread_m}};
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
          {"median_ms_ekf", median_ms_ekf}};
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

InitialPoseJobReport run_initial_pose_job(const InitialPoseJobOptions& o, const ProgressCallback& progress) {
  const auto t0 = Clock::now();
  Take take = read_take(o.take);
  const CameraModel& camera = take.camera;
  if (o.stride < 1) throw InputError("stride must be at least 1");
  if (o.height != 0.0 && !(o.height > 0.5 && o.height < 2.6))
    throw InputError("height " + std::to_string(o.height) + " m is not a plausible adult height (give metres, e.g. 1.75)");
  const SilhouetteDatabase db = load_or_build_database(o.database, progress);
  const BodyShape start_shape = BodyShape::standard_adult(o.height > 0 ? o.height : 1.70);

  struct Estimate {
    size_t frame;
    InitialPose pose;
  };
  std::vector<Estimate> estimates;
  std::vector<size_t> todo;
  for (size_t i = 0; i < take.frames.size(); ++i)
    if (take.frames[i].quality.person_found && !take.frames[i].mask.empty()) todo.push_back(i);
  if (todo.empty()) throw InputError(o.take.string() + ": no frame of this take has a person mask; run ./kagemusha silhouettes first");
  std::vector<double> ms_match, ms_ekf;
  for (size_t k = 0; k < todo.size(); k += static_cast<size_t>(o.stride)) {
    const size_t i = todo[k];
    report_progress(progress, 0.05 + 0.9 * static_cast<double>(k) / todo.size(),
           "initial pose, frame " + std::to_string(take.frames[i].index));
    const cv::Mat mask = read_mask_png(o.take / take.frames[i].mask);
    InitialPose r = estimate_initial_pose(mask, camera, start_shape, db, o.settings);
    ms_match.push_back(r.seconds_match * 1000);
    ms_ekf.push_back(r.seconds_ekf * 1000);
    estimates.push_back({i, std::move(r)});
  }

  InitialPoseJobReport rep;
  // Height: given, or from the floor on confident frames of a calibrated camera.
  double scale = 1.0;
  rep.height_source = o.height > 0 ? "given" : "default";
  if (o.height <= 0 && camera.source == "calibration") {
    std::vector<double> scales, fallback;
    for (const Estimate& e : estimates) {
      const auto s = floor_scale(start_shape, e.pose.refined, camera);
      if (!s) continue;
      if (e.pose.confidence >= o.confident) scales.push_back(*s);
      if (e.pose.iou_refined >= kFloorFallbackIou && !e.pose.truncated) fallback.push_back(*s);
    }
    double s = median(scales);
    rep.height_source = "floor_plane";
    if (scales.size() < 3 && fallback.size() >= 5) {
      // No (or too few) confident frames, as with a person who jumps or
      // turns on one spot: every frame whose model fits its mask well votes.
      // Frames with a foot on the floor agree with each other; frames with
      // both feet in the air ask for larger scales, each its own (it would be
      // pushed down to the floor). So the densest cluster of votes wins.
      s = densest_cluster_median(fallback, 0.03);
      rep.height_source = "floor_plane_all_frames";
    }
    if ((scales.size() >= 3 || fallback.size() >= 5) && s * start_shape.height > 1.2 && s * start_shape.height < 2.2) {
      scale = s;
    } else {
      rep.height_source = "default";
      take.warnings.push_back("initial pose: could not estimate the person's height from the floor; using 1.70 m");
    }
  }
  const BodyShape shape = start_shape.scaled(scale);
  rep.height = shape.height;

  double best = -1.0;
  for (Estimate& e : estimates) {
    TakeFrame& frame = take.frames[e.frame];
    // Scaling about the camera centre keeps the image: only depth changes.
    BodyPose camera_pose = e.pose.refined;
    camera_pose.root_position *= scale;
    frame.pose = pose_record(e.pose, pose_camera_to_world(camera_pose, camera), e.pose.confidence);
    remove_flag(frame.quality, "init_confident");
    if (e.pose.confidence >= o.confident) {
      add_flag(frame.quality, "init_confident");
      rep.confident_frames.push_back(frame.index);
    }
    if (e.pose.confidence > best) {
      best = e.pose.confidence;
      rep.best_frame = frame.index;
    }
  }
  if (rep.confident_frames.empty())
    take.warnings.push_back("initial pose: no frame matched the silhouette database confidently; pose a frame by hand in Blender (Kagemusha > Initial pose)");
  rep.frames = static_cast<int>(estimates.size());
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
                                   {"ekf_passes", o.settings.ekf_passes}};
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
