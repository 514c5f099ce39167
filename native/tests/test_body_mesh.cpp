// The body mesh both halves share: closed and crack-free, on the parts'
// smooth union, skin weights that sum to one, UVs inside each part's tile.
#include <algorithm>
#include <filesystem>
#include <fstream>
#include <cmath>
#include <map>
#include <set>

#include <gtest/gtest.h>

#include "kagemusha/model/body_mesh.h"
#include "kagemusha/take/mesh_io.h"
#include "test_helpers.h"
#include "kagemusha/util/errors.h"

namespace kagemusha {
namespace {

class BodyMeshTest : public ::testing::Test {
 protected:
  static void SetUpTestSuite() { mesh_ = new BodyMesh(build_body_mesh(BodyShape::standard_adult(1.75))); }
  static void TearDownTestSuite() { delete mesh_; }
  static BodyMesh* mesh_;
};
BodyMesh* BodyMeshTest::mesh_ = nullptr;

TEST_F(BodyMeshTest, IsOneClosedOrientedSurface) {
  const BodyMesh& m = *mesh_;
  ASSERT_GT(m.triangles.size(), 5000u);
  // Every edge in exactly two triangles, once in each direction: no cracks,
  // no flipped faces.
  std::map<std::pair<int, int>, int> directed;
  for (const Eigen::Vector3i& t : m.triangles)
    for (int c = 0; c < 3; ++c) ++directed[{t[c], t[(c + 1) % 3]}];
  size_t undirected = 0;
  for (const auto& [edge, count] : directed) {
    EXPECT_EQ(count, 1) << "edge " << edge.first << "-" << edge.second << " used twice the same way";
    EXPECT_EQ(directed.count({edge.second, edge.first}), 1u) << "open edge " << edge.first << "-" << edge.second;
    ++undirected;
  }
  undirected /= 2;
  // One piece of genus 0 (no handle where an arm touches the body): V - E + F = 2.
  const long euler = static_cast<long>(m.positions.size()) - static_cast<long>(undirected) + static_cast<long>(m.triangles.size());
  EXPECT_EQ(euler, 2);
}

TEST_F(BodyMeshTest, LiesOnThePartsAndFacesOutwards) {
  const BodyShape shape = BodyShape::standard_adult(1.75);
  const Kinematics kin = forward_kinematics(shape, mesh_->bind_pose);
  const double blend = BodyMeshSpec{}.blend;
  std::vector<double> offsets;
  for (size_t v = 0; v < mesh_->positions.size(); v += 7) {
    const Eigen::Vector3d x = mesh_->positions[v].cast<double>();
    double nearest = 1e9;
    for (int i = 0; i < kPartCount; ++i) {
      const PartFrame& f = kin.parts[i];
      nearest = std::min(nearest, part_distance(shape, static_cast<Part>(i), f.rotation.transpose() * (x - f.joint)));
    }
    // On the smooth union: never inside a solid, and outside the nearest one
    // only where parts meet, by at most the blend's reach (k log 4).
    offsets.push_back(nearest);
    EXPECT_LT(nearest, blend * std::log(4.0)) << "vertex " << v << " floats off the body";
    EXPECT_GT(nearest, -0.002) << "vertex " << v << " sinks into the body";
    EXPECT_NEAR(mesh_->normals[v].norm(), 1.0f, 1e-4);
  }
  std::nth_element(offsets.begin(), offsets.begin() + static_cast<long>(offsets.size() / 2), offsets.end());
  EXPECT_LT(offsets[offsets.size() / 2], 0.0015);  // most of the surface is the parts' own
  // The mesh is as tall as the person (bind pose: standing, arms lowered).
  float lo = 1e9f, hi = -1e9f;
  for (const Eigen::Vector3f& p : mesh_->positions) {
    lo = std::min(lo, p.y());
    hi = std::max(hi, p.y());
  }
  EXPECT_NEAR(hi - lo, 1.75, 0.08);
}

TEST_F(BodyMeshTest, WeightsAndUvsAreWellFormed) {
  const BodyMesh& m = *mesh_;
  for (size_t v = 0; v < m.positions.size(); ++v) {
    EXPECT_NEAR(m.weights[v].sum(), 1.0f, 1e-4);
    EXPECT_GE(m.weight_parts[v][0], 0);
  }
  std::set<int> parts_with_triangles;
  for (size_t t = 0; t < m.triangles.size(); ++t) {
    const Eigen::Vector4f tile = atlas_tile(static_cast<Part>(m.triangle_part[t]));
    parts_with_triangles.insert(m.triangle_part[t]);
    for (const Eigen::Vector2f& uv : m.corner_uv[t]) {
      EXPECT_GE(uv.x(), tile[0]);
      EXPECT_LE(uv.x(), tile[0] + tile[2]);
      EXPECT_GE(uv.y(), tile[1]);
      EXPECT_LE(uv.y(), tile[1] + tile[3]);
    }
  }
  EXPECT_EQ(parts_with_triangles.size(), static_cast<size_t>(kPartCount));  // every part has its chart
}

TEST_F(BodyMeshTest, SkinsToAnyPoseRigidlyWherePartsDoNotBlend) {
  const BodyShape shape = BodyShape::standard_adult(1.75);
  std::vector<Eigen::Vector3f> p, n;
  pose_body_mesh(shape, *mesh_, mesh_->bind_pose, p, n);
  for (size_t v = 0; v < p.size(); v += 11) EXPECT_LT((p[v] - mesh_->positions[v]).norm(), 1e-5f);
  // Bend the left elbow and turn the body: a vertex held by the forearm alone
  // keeps its place in the forearm's frame.
  BodyPose pose = mesh_->bind_pose;
  pose.root_position = Eigen::Vector3f(0.3f, 0.9f, 2.0f).cast<double>();
  pose.root_rotation = Eigen::Vector3d(0.0, 0.7, 0.0);
  pose.joint_rotation[index(Part::kLeftForearm)] = Eigen::Vector3d(-1.2, 0.0, 0.0);
  pose_body_mesh(shape, *mesh_, pose, p, n);
  const Kinematics bind = forward_kinematics(shape, mesh_->bind_pose), posed = forward_kinematics(shape, pose);
  const PartFrame& fb = bind.parts[index(Part::kLeftForearm)];
  const PartFrame& fp = posed.parts[index(Part::kLeftForearm)];
  int checked = 0;
  for (size_t v = 0; v < p.size(); ++v) {
    if (mesh_->weight_parts[v][0] != index(Part::kLeftForearm) || mesh_->weights[v][0] < 0.999f) continue;
    const Eigen::Vector3d local = fb.rotation.transpose() * (mesh_->positions[v].cast<double>() - fb.joint);
    EXPECT_LT((p[v].cast<double>() - (fp.joint + fp.rotation * local)).norm(), 1e-4);
    ++checked;
  }
  EXPECT_GT(checked, 50);
  for (const Eigen::Vector3f& normal : n) ASSERT_NEAR(normal.norm(), 1.0f, 1e-3f);
}

TEST_F(BodyMeshTest, FileRoundTripsAndRejectsDamage) {
  testing::TempDir dir("mesh");
  const auto path = dir.path() / kBodyMeshFile;
  write_body_mesh(path, *mesh_);
  const BodyMesh back = read_body_mesh(path);
  ASSERT_EQ(back.positions.size(), mesh_->positions.size());
  ASSERT_EQ(back.triangles.size(), mesh_->triangles.size());
  for (size_t v = 0; v < back.positions.size(); v += 13) {
    EXPECT_EQ(back.positions[v], mesh_->positions[v]);
    EXPECT_EQ(back.weight_parts[v], mesh_->weight_parts[v]);
  }
  for (size_t t = 0; t < back.triangles.size(); t += 17) {
    EXPECT_EQ(back.triangles[t], mesh_->triangles[t]);
    EXPECT_EQ(back.corner_uv[t][2], mesh_->corner_uv[t][2]);
  }
  EXPECT_LT((back.bind_pose.joint_rotation[index(Part::kLeftUpperArm)] -
             mesh_->bind_pose.joint_rotation[index(Part::kLeftUpperArm)]).norm(), 1e-12);
  // Truncated and foreign files are clear errors.
  const auto size = std::filesystem::file_size(path);
  std::filesystem::resize_file(path, size / 2);
  EXPECT_THROW(read_body_mesh(path), FormatError);
  std::ofstream(path) << "not a mesh";
  EXPECT_THROW(read_body_mesh(path), FormatError);
  EXPECT_THROW(read_body_mesh(dir.path() / "missing.kgmesh"), FileError);
}

TEST(BodyMesh, RejectsBadSpecs) {
  BodyMeshSpec spec;
  spec.cell = 0.5;
  EXPECT_THROW(build_body_mesh(BodyShape::standard_adult(), spec), InputError);
  spec = BodyMeshSpec{};
  spec.atlas_columns = 2;
  spec.atlas_rows = 2;
  EXPECT_THROW(build_body_mesh(BodyShape::standard_adult(), spec), InputError);
}

}  // namespace
}  // namespace kagemusha
