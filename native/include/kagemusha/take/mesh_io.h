#pragma once
// The body mesh's file in a take (docs/take-format.md, "body_mesh"): little-
// endian binary, magic "KGMMESH1", then counts and the arrays as BodyMesh
// holds them. Written atomically; a truncated or foreign file is a FormatError.
#include <filesystem>
#include <vector>

#include "kagemusha/model/body_mesh.h"

namespace kagemusha {

inline constexpr const char* kBodyMeshFile = "body_mesh.kgmesh";

void write_body_mesh(const std::filesystem::path& path, const BodyMesh& mesh);
BodyMesh read_body_mesh(const std::filesystem::path& path);

// Per-frame surfaces (docs/take-format.md, "frame_surfaces"): little-endian,
// magic "KGSURF01", uint32 vertex count, int32 first source frame, uint32
// frame count, float32 metres per step, then for each frame in turn one int8
// per vertex (offset = value x step, along the body mesh's normals). A byte
// a vertex and frame keeps a 1,000-frame take of a 16,000-vertex mesh at
// 16 MB: the pose stream stays a compact code (the step is a fraction of a
// millimetre for offsets of a few centimetres).
inline constexpr const char* kFrameSurfacesFile = "surface_frames.kgsurf";

struct FrameSurfaceOffsets {
  int first_frame = 0;                        // source frame of offsets[0]; then one per source frame
  std::vector<std::vector<float>> offsets;    // metres, one per mesh vertex
};

void write_frame_surfaces(const std::filesystem::path& path, const FrameSurfaceOffsets& surfaces);
FrameSurfaceOffsets read_frame_surfaces(const std::filesystem::path& path);

}  // namespace kagemusha
