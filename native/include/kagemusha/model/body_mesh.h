#pragma once
// One body surface for both halves of kagemusha: the C++ side textures it and
// Blender deforms and renders it, so it is built once, here, from the
// person's part solids. The surface is the smooth union of the parts (a
// log-sum-exp blend of their distance fields) meshed by surface nets on a
// regular grid: closed, crack-free, one piece. Each vertex carries skin
// weights (the same blend, at most four parts); each triangle corner a UV in
// one atlas where every part has its own tile with a cylindrical chart
// (angle around the bone, position along it).
//
// The mesh is built in a bind pose with the arms and legs apart (so the blend
// never glues an arm to the torso); skinning maps it to any pose (weights
// blend only within a few centimetres of where parts meet):
//   v' = sum_p w_p * T_p(pose) * T_p(bind)^-1 * v.
#include <array>
#include <vector>

#include <Eigen/Core>

#include "kagemusha/model/body_model.h"

namespace kagemusha {

struct BodyMeshSpec {
  double cell = 0.012;         // grid spacing, metres (the surface's detail)
  double blend = 0.012;        // smooth-union width, metres
  double weight_blend = 0.04;  // width of the skin-weight blend between parts, metres
  int atlas_columns = 4;       // atlas tiles: columns x rows >= number of parts
  int atlas_rows = 4;
};

struct BodyMesh {
  BodyPose bind_pose;                           // the pose the vertices are in (body frame, root at the origin)
  std::vector<Eigen::Vector3f> positions;       // metres
  std::vector<Eigen::Vector3f> normals;         // unit, outward
  std::vector<Eigen::Vector3i> triangles;       // counter-clockwise seen from outside
  std::vector<std::array<Eigen::Vector2f, 3>> corner_uv;  // atlas coordinates in [0,1]^2, v up
  std::vector<int> triangle_part;               // the part whose chart each triangle is in
  std::vector<std::array<int, 4>> weight_parts;  // per vertex: part indices (-1: unused)
  std::vector<Eigen::Vector4f> weights;         // per vertex: weights of those parts, summing to 1
};

// The bind pose: arms lowered 40 degrees from horizontal, legs a little apart.
BodyPose mesh_bind_pose();

// Signed distance (approximate, metres; negative inside) of a point in part
// p's frame to that part's solid.
double part_distance(const BodyShape& shape, Part p, const Eigen::Vector3d& local);

// The atlas tile of a part: lower-left corner and size, in [0,1]^2 UV units.
Eigen::Vector4f atlas_tile(Part p, const BodyMeshSpec& spec = {});

BodyMesh build_body_mesh(const BodyShape& shape, const BodyMeshSpec& spec = {});

// The mesh with each vertex moved `offsets[v]` metres along its normal (in
// the bind pose; negative: inwards) and the normals renewed from the moved
// triangles. Triangles, UVs and skin weights stay: the surface keeps its
// atlas and its rig, only its shape changes.
BodyMesh offset_body_mesh(const BodyMesh& mesh, const std::vector<float>& offsets);

// The mesh's vertices and normals in `pose` (linear blend skinning from its
// bind pose), in the pose's frame: what the tracker's pose of a frame looks
// like as a surface (texturing projects these into the frame).
void pose_body_mesh(const BodyShape& shape, const BodyMesh& mesh, const BodyPose& pose,
                    std::vector<Eigen::Vector3f>& positions, std::vector<Eigen::Vector3f>& normals);

// The same with every vertex first moved `offsets[v]` metres along its bind-
// pose normal (a frame's own surface, track/surface_fit); the normals stay
// the mesh's (the offsets are a few centimetres of smooth change).
void pose_body_mesh(const BodyShape& shape, const BodyMesh& mesh, const BodyPose& pose,
                    const std::vector<float>& offsets, std::vector<Eigen::Vector3f>& positions,
                    std::vector<Eigen::Vector3f>& normals);

}  // namespace kagemusha
