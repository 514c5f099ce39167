#pragma once
// The body mesh's file in a take (docs/take-format.md, "body_mesh"): little-
// endian binary, magic "KGMMESH1", then counts and the arrays as BodyMesh
// holds them. Written atomically; a truncated or foreign file is a FormatError.
#include <filesystem>

#include "kagemusha/model/body_mesh.h"

namespace kagemusha {

inline constexpr const char* kBodyMeshFile = "body_mesh.kgmesh";

void write_body_mesh(const std::filesystem::path& path, const BodyMesh& mesh);
BodyMesh read_body_mesh(const std::filesystem::path& path);

}  // namespace kagemusha
