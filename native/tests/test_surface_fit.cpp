// The person's surface fitted to silhouettes: a model mesh built from the
// standard part solids takes on a fuller person's outline from masks of some
// views, and the gain carries to views it never saw.
#include <algorithm>
#include <cmath>
#include <filesystem>
#include <vector>

#include <gtest/gtest.h>

#include "kagemusha/model/body_mesh.h"
#include "kagemusha/model/rasterizer.h"
#include "kagemusha/take/mesh_io.h"
#include "kagemusha/track/surface_fit.h"
#include "kagemusha/util/errors.h"

namespace kagemusha {
namespace {

constexpr double kPi = 3.14159265358979;

CameraModel test_camera() { return CameraModel::default_guess(640, 480); }

// Standing about 4 m in front of the camera, turned `yaw` about the vertical,
// arms a little away from the body and one elbow bent.
BodyPose turned(double yaw) {
  BodyPose p;
  p.root_position = Eigen::Vector3d(0.0, 0.15, 4.0);
  p.root_rotation = vector_from_rotation(rotation_from_vector(Eigen::Vector3d(kPi, 0.0, 0.0)) *
                                         rotation_from_vector(Eigen::Vector3d(0.0, yaw, 0.0)));
  p.joint_rotation[index(Part::kLeftUpperArm)] = Eigen::Vector3d(0.0, 0.0, 0.35);
  p.joint_rotation[index(Part::kRightUpperArm)] = Eigen::Vector3d(0.0, 0.0, -0.35);
  p.joint_rotation[index(Part::kLeftForearm)] = Eigen::Vector3d(-0.6, 0.0, 0.0);
  return p;
}

// The standard adult in looser clothes: wider torso and thighs, fuller arms.
BodyShape fuller(const BodyShape& base) {
  BodyShape s = base;
  for (Part p : {Part::kTorso, Part::kLeftThigh, Part::kRightThigh}) {
    s.parts[index(p)].radius_x *= 1.2;
    s.parts[index(p)].radius_z *= 1.2;
  }
  for (Part p : {Part::kLeftUpperArm, Part::kRightUpperArm}) {
    s.parts[index(p)].radius_x *= 1.3;
    s.parts[index(p)].radius_z *= 1.3;
  }
  return s;
}

double mean_iou(const BodyShape& shape, const BodyMesh& mesh, const std::vector<ShapeSample>& samples,
                const CameraModel& camera) {
  double sum = 0.0;
  for (const ShapeSample& s : samples) sum += mask_iou(body_mesh_silhouette(shape, mesh, s.pose, camera), s.mask);
  return sum / samples.size();
}

TEST(SurfaceFit, TakesOnAFullerPersonsOutlineAndKeepsItInViewsItNeverSaw) {
  const CameraModel camera = test_camera();
  const BodyShape model = BodyShape::standard_adult(1.75), person = fuller(model);
  const BodyMesh model_mesh = build_body_mesh(model), person_mesh = build_body_mesh(person);
  std::vector<ShapeSample> seen, unseen;
  for (int k = 0; k < 12; ++k) {
    const BodyPose pose = turned(k * kPi / 6.0);
    (k % 2 == 0 ? seen : unseen).push_back({pose, body_mesh_silhouette(person, person_mesh, pose, camera)});
  }
  const double before = mean_iou(model, model_mesh, unseen, camera);
  const SurfaceFit fit = fit_surface_to_masks(model, model_mesh, seen, camera);
  const double after = mean_iou(model, fit.mesh, unseen, camera);
  EXPECT_GT(fit.iou_after, fit.iou_before + 0.05);
  EXPECT_GT(after, before + 0.05) << "views left out of the fit: " << before << " -> " << after;
  EXPECT_GT(after, 0.96);
  EXPECT_EQ(fit.frames, 6);
  // The torso grew (its vertices moved out on average), within the bound.
  double torso = 0.0;
  int count = 0;
  for (size_t v = 0; v < model_mesh.positions.size(); ++v) {
    if (model_mesh.weight_parts[v][0] != index(Part::kTorso) || model_mesh.weights[v][0] < 0.99f) continue;
    torso += fit.offsets[v];
    ++count;
    ASSERT_LE(fit.offsets[v], SurfaceFitSettings{}.max_outward + 1e-6);
  }
  ASSERT_GT(count, 100);
  EXPECT_GT(torso / count, 0.01) << "mean torso offset, metres";
  // Only the shape changed: the same triangles, UVs and skin weights.
  EXPECT_EQ(fit.mesh.triangles, model_mesh.triangles);
  EXPECT_EQ(fit.mesh.weight_parts, model_mesh.weight_parts);
}

TEST(SurfaceFit, MatchingMasksLeaveTheSurfaceWhereItIs) {
  const CameraModel camera = test_camera();
  const BodyShape model = BodyShape::standard_adult(1.75);
  const BodyMesh mesh = build_body_mesh(model);
  std::vector<ShapeSample> samples;
  for (int k = 0; k < 4; ++k) {
    const BodyPose pose = turned(k * kPi / 2.0);
    samples.push_back({pose, body_mesh_silhouette(model, mesh, pose, camera)});
  }
  const SurfaceFit fit = fit_surface_to_masks(model, mesh, samples, camera);
  double largest = 0.0;
  for (const float x : fit.offsets) largest = std::max(largest, static_cast<double>(std::abs(x)));
  EXPECT_LT(largest, 0.01) << "metres";
  EXPECT_GE(fit.iou_after, fit.iou_before - 1e-9);
}

TEST(SurfaceFit, RefusesMasksOfAnotherSizeAndOffsetsOfAnotherCount) {
  const CameraModel camera = test_camera();
  const BodyShape model = BodyShape::standard_adult(1.75);
  const BodyMesh mesh = build_body_mesh(model);
  const std::vector<ShapeSample> wrong{{turned(0.0), cv::Mat(240, 320, CV_8U, cv::Scalar(0))}};
  EXPECT_THROW(fit_surface_to_masks(model, mesh, wrong, camera), InputError);
  EXPECT_THROW(fit_surface_to_masks(model, mesh, {}, camera), InputError);
  EXPECT_THROW(offset_body_mesh(mesh, std::vector<float>(3, 0.0f)), InputError);
}

// A person whose clothes change over the clip (a jacket put on halfway):
// one surface for the clip cannot be both; each frame's own surface follows
// its mask, within its bound, and a frame without a mask keeps the clip's.
TEST(FrameSurfaces, EachFrameTakesItsOwnOutline) {
  const CameraModel camera = test_camera();
  const BodyShape model = BodyShape::standard_adult(1.75), jacket = fuller(model);
  const BodyMesh model_mesh = build_body_mesh(model), jacket_mesh = build_body_mesh(jacket);
  std::vector<ShapeSample> frames;
  for (int k = 0; k < 7; ++k) {
    const BodyPose pose = turned(k * kPi / 7.0);
    const bool wears_jacket = k >= 4;
    frames.push_back({pose, body_mesh_silhouette(wears_jacket ? jacket : model, wears_jacket ? jacket_mesh : model_mesh,
                                                 pose, camera)});
  }
  frames[2].mask = cv::Mat();  // a lost frame
  size_t reported = 0;
  FrameSurfaceSettings settings;
  settings.temporal_sigma = settings.temporal_sigma_frames(60.0);
  EXPECT_EQ(settings.temporal_sigma, 2.0);
  const FrameSurfaces fits = fit_frame_surfaces(
      model, model_mesh, frames.size(), [&](size_t i) { return frames[i]; }, camera, settings,
      [&](size_t done) { reported = std::max(reported, done); });
  ASSERT_EQ(fits.offsets.size(), frames.size());
  EXPECT_EQ(fits.fitted, 6);
  EXPECT_EQ(reported, frames.size());
  for (const float x : fits.offsets[2]) ASSERT_EQ(x, 0.0f) << "a frame without a mask has no surface of its own";
  const double bound = FrameSurfaceSettings{}.fit.max_outward;
  for (size_t i = 4; i < frames.size(); ++i) {
    const double clip = mask_iou(body_mesh_silhouette(model, model_mesh, frames[i].pose, camera), frames[i].mask);
    const double own = mask_iou(body_mesh_silhouette(model, model_mesh, frames[i].pose, camera, &fits.offsets[i]),
                                frames[i].mask);
    EXPECT_GT(own, clip + 0.03) << "frame " << i << ": " << clip << " -> " << own;
    for (const float x : fits.offsets[i]) ASSERT_LE(std::abs(x), bound + 1e-6);
  }
  // Without the jacket the surface stays about where it was.
  double largest = 0.0;
  for (const float x : fits.offsets[0]) largest = std::max(largest, static_cast<double>(std::abs(x)));
  EXPECT_LT(largest, 0.012);
  EXPECT_GT(fits.iou_after, fits.iou_before);
}

// Exact mattes (a padded coat's own silhouettes, as a compositor's roto
// would give them: the torso 7 cm wider each side) are followed more closely
// by the mattes' settings than by those for computed masks, whose bound and
// smoothing keep a mask's noise out.
TEST(FrameSurfaces, ExactMattesAreFollowedCloser) {
  const CameraModel camera = test_camera();
  const BodyShape model = BodyShape::standard_adult(1.75);
  BodyShape jacket = model;
  jacket.parts[index(Part::kTorso)].radius_x += 0.07;
  const BodyMesh model_mesh = build_body_mesh(model), jacket_mesh = build_body_mesh(jacket);
  std::vector<ShapeSample> frames;
  for (int k = 0; k < 5; ++k) {
    const BodyPose pose = turned(0.05 * k);  // turning 3 degrees a frame
    frames.push_back({pose, body_mesh_silhouette(jacket, jacket_mesh, pose, camera)});
  }
  auto mean_own_iou = [&](FrameSurfaceSettings settings) {
    settings.temporal_sigma = settings.temporal_sigma_frames(60.0);
    const FrameSurfaces fits = fit_frame_surfaces(model, model_mesh, frames.size(), [&](size_t i) { return frames[i]; },
                                                  camera, settings, [](size_t) {});
    double sum = 0.0;
    for (size_t i = 0; i < frames.size(); ++i)
      sum += mask_iou(body_mesh_silhouette(model, model_mesh, frames[i].pose, camera, &fits.offsets[i]), frames[i].mask);
    return sum / frames.size();
  };
  const double computed = mean_own_iou(FrameSurfaceSettings{});
  const double mattes = mean_own_iou(FrameSurfaceSettings::for_mattes());
  EXPECT_EQ(FrameSurfaceSettings::for_mattes().temporal_sigma_frames(60.0), 1.0);
  EXPECT_GT(mattes, computed + 0.005) << computed << " -> " << mattes;
}

TEST(FrameSurfaces, SmoothingOverTimeStopsAtFramesWithoutAFit) {
  std::vector<std::vector<float>> offsets{{0.0f}, {0.01f}, {0.0f}, {0.02f}, {0.02f}};
  const std::vector<bool> fitted{true, true, false, true, true};
  smooth_offsets_over_time(offsets, fitted, 1.0);
  EXPECT_GT(offsets[0][0], 0.0f);
  EXPECT_LT(offsets[1][0], 0.01f);
  EXPECT_EQ(offsets[2][0], 0.0f);
  EXPECT_FLOAT_EQ(offsets[3][0], 0.02f) << "frame 1's offset must not reach across the unfitted frame 2";
  EXPECT_FLOAT_EQ(offsets[4][0], 0.02f);
}

TEST(FrameSurfaces, PosingWithOffsetsIsPosingTheOffsetMesh) {
  const BodyShape model = BodyShape::standard_adult(1.75);
  const BodyMesh mesh = build_body_mesh(model);
  std::vector<float> offsets(mesh.positions.size());
  for (size_t v = 0; v < offsets.size(); ++v) offsets[v] = 0.02f * std::sin(0.01f * static_cast<float>(v));
  std::vector<Eigen::Vector3f> a, b, na, nb;
  pose_body_mesh(model, mesh, turned(0.7), offsets, a, na);
  pose_body_mesh(model, offset_body_mesh(mesh, offsets), turned(0.7), b, nb);
  double worst = 0.0;
  for (size_t v = 0; v < a.size(); ++v) worst = std::max(worst, static_cast<double>((a[v] - b[v]).norm()));
  EXPECT_LT(worst, 1e-5);
  EXPECT_THROW(pose_body_mesh(model, mesh, turned(0.7), std::vector<float>(5), a, na), InputError);
}

TEST(FrameSurfaces, FileKeepsOffsetsToHalfAStepAndRefusesTruncation) {
  const std::filesystem::path path = std::filesystem::temp_directory_path() / "kagemusha_test_surfaces.kgsurf";
  FrameSurfaceOffsets s;
  s.first_frame = 12;
  s.offsets = {{0.03f, -0.01f, 0.0f}, {-0.03f, 0.004f, 0.0123f}};
  write_frame_surfaces(path, s);
  const FrameSurfaceOffsets back = read_frame_surfaces(path);
  EXPECT_EQ(back.first_frame, 12);
  ASSERT_EQ(back.offsets.size(), 2u);
  for (size_t f = 0; f < 2; ++f)
    for (size_t v = 0; v < 3; ++v) EXPECT_NEAR(back.offsets[f][v], s.offsets[f][v], 0.5 * 0.03 / 127 + 1e-7);
  std::filesystem::resize_file(path, std::filesystem::file_size(path) - 1);
  EXPECT_THROW(read_frame_surfaces(path), FormatError);
  std::filesystem::remove(path);
  EXPECT_THROW(read_frame_surfaces(path), FileError);
  s.offsets[1].pop_back();
  EXPECT_THROW(write_frame_surfaces(path, s), InputError);
}

}  // namespace
}  // namespace kagemusha
