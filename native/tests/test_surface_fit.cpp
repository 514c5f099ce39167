// The person's surface fitted to silhouettes: a model mesh built from the
// standard part solids takes on a fuller person's outline from masks of some
// views, and the gain carries to views it never saw.
#include <cmath>
#include <vector>

#include <gtest/gtest.h>

#include "kagemusha/model/body_mesh.h"
#include "kagemusha/model/rasterizer.h"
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

}  // namespace
}  // namespace kagemusha
