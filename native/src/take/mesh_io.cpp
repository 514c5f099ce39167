#include "kagemusha/take/mesh_io.h"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <fstream>
#include <sstream>

#include "kagemusha/util/atomic_file.h"
#include "kagemusha/util/errors.h"

namespace kagemusha {
namespace {

constexpr char kMagic[8] = {'K', 'G', 'M', 'M', 'E', 'S', 'H', '1'};

class Writer {
 public:
  template <typename T>
  void put(const T& v) { out_.write(reinterpret_cast<const char*>(&v), sizeof(T)); }
  std::string str() const { return out_.str(); }
  void raw(const char* p, size_t n) { out_.write(p, static_cast<std::streamsize>(n)); }

 private:
  std::ostringstream out_;
};

class Reader {
 public:
  Reader(std::string bytes, std::string origin, std::string what = "body mesh")
      : bytes_(std::move(bytes)), origin_(std::move(origin)), what_(std::move(what)) {}
  template <typename T>
  T get() {
    if (pos_ + sizeof(T) > bytes_.size())
      throw FormatError(origin_, "", "truncated " + what_ + " file (ends at byte " + std::to_string(bytes_.size()) + ")");
    T v;
    std::memcpy(&v, bytes_.data() + pos_, sizeof(T));
    pos_ += sizeof(T);
    return v;
  }
  bool at_end() const { return pos_ == bytes_.size(); }
  size_t left() const { return bytes_.size() - pos_; }
  const char* here() const { return bytes_.data() + pos_; }
  void skip(size_t n) { pos_ += n; }

 private:
  std::string bytes_;
  std::string origin_;
  std::string what_;
  size_t pos_ = 0;
};

constexpr char kSurfacesMagic[8] = {'K', 'G', 'S', 'U', 'R', 'F', '0', '1'};

std::string read_whole_file(const std::filesystem::path& path, const std::string& what) {
  std::ifstream in(path, std::ios::binary);
  if (!in) throw FileError(what + " '" + path.string() + "' cannot be read");
  std::stringstream buffer;
  buffer << in.rdbuf();
  return buffer.str();
}

}  // namespace

void write_body_mesh(const std::filesystem::path& path, const BodyMesh& mesh) {
  Writer w;
  w.raw(kMagic, sizeof(kMagic));
  w.put<uint32_t>(static_cast<uint32_t>(mesh.positions.size()));
  w.put<uint32_t>(static_cast<uint32_t>(mesh.triangles.size()));
  for (const Eigen::Vector3d& r : mesh.bind_pose.joint_rotation) for (int k = 0; k < 3; ++k) w.put<double>(r[k]);
  for (int k = 0; k < 3; ++k) w.put<double>(mesh.bind_pose.root_position[k]);
  for (int k = 0; k < 3; ++k) w.put<double>(mesh.bind_pose.root_rotation[k]);
  for (size_t v = 0; v < mesh.positions.size(); ++v) {
    for (int k = 0; k < 3; ++k) w.put<float>(mesh.positions[v][k]);
    for (int k = 0; k < 3; ++k) w.put<float>(mesh.normals[v][k]);
    for (int k = 0; k < 4; ++k) w.put<int8_t>(static_cast<int8_t>(mesh.weight_parts[v][k]));
    for (int k = 0; k < 4; ++k) w.put<float>(mesh.weights[v][k]);
  }
  for (size_t t = 0; t < mesh.triangles.size(); ++t) {
    for (int k = 0; k < 3; ++k) w.put<uint32_t>(static_cast<uint32_t>(mesh.triangles[t][k]));
    for (int c = 0; c < 3; ++c) for (int k = 0; k < 2; ++k) w.put<float>(mesh.corner_uv[t][c][k]);
    w.put<uint8_t>(static_cast<uint8_t>(mesh.triangle_part[t]));
  }
  write_file_atomic(path, w.str());
}

BodyMesh read_body_mesh(const std::filesystem::path& path) {
  Reader r(read_whole_file(path, "body mesh"), path.string());
  for (char c : kMagic)
    if (r.get<char>() != c) throw FormatError(path.string(), "", "not a kagemusha body mesh (no KGMMESH1 header)");
  BodyMesh mesh;
  const uint32_t vertices = r.get<uint32_t>(), triangles = r.get<uint32_t>();
  for (Eigen::Vector3d& j : mesh.bind_pose.joint_rotation) for (int k = 0; k < 3; ++k) j[k] = r.get<double>();
  for (int k = 0; k < 3; ++k) mesh.bind_pose.root_position[k] = r.get<double>();
  for (int k = 0; k < 3; ++k) mesh.bind_pose.root_rotation[k] = r.get<double>();
  mesh.positions.resize(vertices);
  mesh.normals.resize(vertices);
  mesh.weight_parts.resize(vertices);
  mesh.weights.resize(vertices);
  for (uint32_t v = 0; v < vertices; ++v) {
    for (int k = 0; k < 3; ++k) mesh.positions[v][k] = r.get<float>();
    for (int k = 0; k < 3; ++k) mesh.normals[v][k] = r.get<float>();
    for (int k = 0; k < 4; ++k) {
      const int part = r.get<int8_t>();
      if (part < -1 || part >= kPartCount) throw FormatError(path.string(), "", "skin weight of an unknown part");
      mesh.weight_parts[v][k] = part;
    }
    for (int k = 0; k < 4; ++k) mesh.weights[v][k] = r.get<float>();
  }
  mesh.triangles.resize(triangles);
  mesh.corner_uv.resize(triangles);
  mesh.triangle_part.resize(triangles);
  for (uint32_t t = 0; t < triangles; ++t) {
    for (int k = 0; k < 3; ++k) {
      const uint32_t index = r.get<uint32_t>();
      if (index >= vertices) throw FormatError(path.string(), "", "a triangle names a vertex that does not exist");
      mesh.triangles[t][k] = static_cast<int>(index);
    }
    for (int c = 0; c < 3; ++c) for (int k = 0; k < 2; ++k) mesh.corner_uv[t][c][k] = r.get<float>();
    const int part = r.get<uint8_t>();
    if (part >= kPartCount) throw FormatError(path.string(), "", "a triangle's chart names an unknown part");
    mesh.triangle_part[t] = part;
  }
  if (!r.at_end()) throw FormatError(path.string(), "", "trailing bytes after the body mesh");
  return mesh;
}

void write_frame_surfaces(const std::filesystem::path& path, const FrameSurfaceOffsets& surfaces) {
  const size_t vertices = surfaces.offsets.empty() ? 0 : surfaces.offsets.front().size();
  float largest = 0.0f;
  for (const std::vector<float>& frame : surfaces.offsets) {
    if (frame.size() != vertices) throw InputError("frame surfaces: every frame needs one offset per vertex");
    for (const float x : frame) {
      if (!std::isfinite(x)) throw InputError("frame surfaces: an offset is not a number");
      largest = std::max(largest, std::abs(x));
    }
  }
  const float step = std::max(largest / 127.0f, 1e-6f);
  Writer w;
  w.raw(kSurfacesMagic, sizeof(kSurfacesMagic));
  w.put<uint32_t>(static_cast<uint32_t>(vertices));
  w.put<int32_t>(surfaces.first_frame);
  w.put<uint32_t>(static_cast<uint32_t>(surfaces.offsets.size()));
  w.put<float>(step);
  std::vector<int8_t> row(vertices);
  for (const std::vector<float>& frame : surfaces.offsets) {
    for (size_t v = 0; v < vertices; ++v)
      row[v] = static_cast<int8_t>(std::clamp(std::lround(frame[v] / step), -127L, 127L));
    w.raw(reinterpret_cast<const char*>(row.data()), row.size());
  }
  write_file_atomic(path, w.str());
}

FrameSurfaceOffsets read_frame_surfaces(const std::filesystem::path& path) {
  Reader r(read_whole_file(path, "frame surfaces"), path.string(), "frame surfaces");
  for (char c : kSurfacesMagic)
    if (r.get<char>() != c) throw FormatError(path.string(), "", "not kagemusha frame surfaces (no KGSURF01 header)");
  FrameSurfaceOffsets out;
  const uint32_t vertices = r.get<uint32_t>();
  out.first_frame = r.get<int32_t>();
  const uint32_t frames = r.get<uint32_t>();
  const float step = r.get<float>();
  if (!(step > 0) || !std::isfinite(step)) throw FormatError(path.string(), "", "frame surfaces: bad step");
  if (r.left() != static_cast<size_t>(vertices) * frames)
    throw FormatError(path.string(), "", "frame surfaces: " + std::to_string(r.left()) + " bytes of offsets for " +
                                         std::to_string(frames) + " frames of " + std::to_string(vertices) +
                                         " vertices (truncated or foreign file)");
  out.offsets.assign(frames, std::vector<float>(vertices));
  for (std::vector<float>& frame : out.offsets) {
    const auto* values = reinterpret_cast<const int8_t*>(r.here());
    for (uint32_t v = 0; v < vertices; ++v) frame[v] = values[v] * step;
    r.skip(vertices);
  }
  return out;
}

}  // namespace kagemusha
