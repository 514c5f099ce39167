#include "kagemusha/model/body_mesh.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <unordered_map>

#include "kagemusha/util/errors.h"

namespace kagemusha {
namespace {

constexpr double kPi = 3.14159265358979323846;

// The part's cross-section axes, as part_surface_samples lays them: u across
// the body (the part's x made perpendicular to the bone), w = bone x u.
void section_axes(const Eigen::Vector3d& d, Eigen::Vector3d& u, Eigen::Vector3d& w) {
  u = Eigen::Vector3d::UnitX() - d * d.x();
  if (u.norm() < 1e-6) u = Eigen::Vector3d::UnitZ() - d * d.z();
  u.normalize();
  w = d.cross(u).normalized();
}

// Cross-section radii at a point `along` the bone.
void radii_at(const PartShape& s, double along, double& rx, double& rz) {
  const double t = std::clamp(along / s.length, 0.0, 1.0);
  const double scale = 1.0 + (s.taper - 1.0) * t;
  rx = s.radius_x * scale;
  rz = s.radius_z * scale;
}

// The body's field at the bind pose: every part's distance, and their smooth
// union -k log(sum exp(-d/k)), which is within k log(n) of the true minimum.
class BodyField {
 public:
  BodyField(const BodyShape& shape, const BodyPose& pose) : shape_(shape), kin_(forward_kinematics(shape, pose)) {}

  double part(Part p, const Eigen::Vector3d& x) const {
    const PartFrame& f = kin_.parts[index(p)];
    return part_distance(shape_, p, f.rotation.transpose() * (x - f.joint));
  }

  double blended(const Eigen::Vector3d& x, double k) const {
    double best = std::numeric_limits<double>::infinity();
    std::array<double, kPartCount> d{};
    for (int i = 0; i < kPartCount; ++i) best = std::min(best, d[i] = part(static_cast<Part>(i), x));
    double sum = 0.0;
    for (double v : d) sum += std::exp(-(v - best) / k);
    return best - k * std::log(sum);
  }

  Eigen::Vector3d gradient(const Eigen::Vector3d& x, double k) const {
    const double h = 5e-4;
    Eigen::Vector3d g;
    for (int a = 0; a < 3; ++a) {
      const Eigen::Vector3d e = Eigen::Vector3d::Unit(a) * h;
      g[a] = (blended(x + e, k) - blended(x - e, k)) / (2 * h);
    }
    return g;
  }

  const Kinematics& kinematics() const { return kin_; }

 private:
  const BodyShape& shape_;
  Kinematics kin_;
};

struct Grid {
  Eigen::Vector3d origin;
  double cell = 0.0;
  int nx = 0, ny = 0, nz = 0;
  std::vector<float> value;  // nx * ny * nz samples of the field
  size_t at(int i, int j, int k) const { return (static_cast<size_t>(k) * ny + j) * nx + i; }
  Eigen::Vector3d point(int i, int j, int k) const { return origin + cell * Eigen::Vector3d(i, j, k); }
};

Grid sample_field(const BodyShape& shape, const BodyField& field, const BodyMeshSpec& spec) {
  Eigen::Vector3d lo = Eigen::Vector3d::Constant(1e9), hi = -lo;
  for (int i = 0; i < kPartCount; ++i)
    for (const Eigen::Vector3d& q : part_surface_samples(shape.parts[i], shape.rest_direction[i], 8, 12)) {
      const Eigen::Vector3d x = field.kinematics().to_reference(static_cast<Part>(i), q);
      lo = lo.cwiseMin(x);
      hi = hi.cwiseMax(x);
    }
  Grid g;
  g.cell = spec.cell;
  g.origin = lo - Eigen::Vector3d::Constant(4 * spec.cell);
  const Eigen::Vector3d extent = hi - lo + Eigen::Vector3d::Constant(8 * spec.cell);
  g.nx = static_cast<int>(std::ceil(extent.x() / spec.cell)) + 1;
  g.ny = static_cast<int>(std::ceil(extent.y() / spec.cell)) + 1;
  g.nz = static_cast<int>(std::ceil(extent.z() / spec.cell)) + 1;
  g.value.resize(static_cast<size_t>(g.nx) * g.ny * g.nz);
  for (int k = 0; k < g.nz; ++k)
    for (int j = 0; j < g.ny; ++j)
      for (int i = 0; i < g.nx; ++i) g.value[g.at(i, j, k)] = static_cast<float>(field.blended(g.point(i, j, k), spec.blend));
  return g;
}

// Naive surface nets: one vertex in every cell the surface crosses (the mean
// of its edges' crossings), one quad across every grid edge with a sign
// change, joining the four cells around it. Closed wherever the field is
// positive at the grid's border.
void surface_nets(const Grid& g, std::vector<Eigen::Vector3f>& positions, std::vector<Eigen::Vector3i>& triangles) {
  std::unordered_map<size_t, int> vertex_of_cell;
  const auto cell_id = [&](int i, int j, int k) { return g.at(i, j, k); };
  static const int corner[8][3] = {{0, 0, 0}, {1, 0, 0}, {0, 1, 0}, {1, 1, 0}, {0, 0, 1}, {1, 0, 1}, {0, 1, 1}, {1, 1, 1}};
  static const int edge[12][2] = {{0, 1}, {2, 3}, {4, 5}, {6, 7}, {0, 2}, {1, 3}, {4, 6}, {5, 7}, {0, 4}, {1, 5}, {2, 6}, {3, 7}};
  for (int k = 0; k + 1 < g.nz; ++k)
    for (int j = 0; j + 1 < g.ny; ++j)
      for (int i = 0; i + 1 < g.nx; ++i) {
        float v[8];
        int inside = 0;
        for (int c = 0; c < 8; ++c) {
          v[c] = g.value[g.at(i + corner[c][0], j + corner[c][1], k + corner[c][2])];
          inside += v[c] < 0;
        }
        if (inside == 0 || inside == 8) continue;
        Eigen::Vector3d sum = Eigen::Vector3d::Zero();
        int crossings = 0;
        for (const auto& e : edge) {
          const float a = v[e[0]], b = v[e[1]];
          if ((a < 0) == (b < 0)) continue;
          const double t = a / (a - b);
          const Eigen::Vector3d pa(corner[e[0]][0], corner[e[0]][1], corner[e[0]][2]);
          const Eigen::Vector3d pb(corner[e[1]][0], corner[e[1]][1], corner[e[1]][2]);
          sum += pa + t * (pb - pa);
          ++crossings;
        }
        vertex_of_cell[cell_id(i, j, k)] = static_cast<int>(positions.size());
        positions.push_back((g.origin + g.cell * (Eigen::Vector3d(i, j, k) + sum / crossings)).cast<float>());
      }
  // Grid edges along each axis; the four cells around an edge along axis a
  // are offset in the two other axes by 0 or -1.
  for (int axis = 0; axis < 3; ++axis) {
    const int b = (axis + 1) % 3, c = (axis + 2) % 3;
    for (int k = 1; k + 1 < g.nz; ++k)
      for (int j = 1; j + 1 < g.ny; ++j)
        for (int i = 1; i + 1 < g.nx; ++i) {
          int p[3] = {i, j, k};
          int q[3] = {i, j, k};
          q[axis] += 1;
          if (q[axis] >= (axis == 0 ? g.nx : axis == 1 ? g.ny : g.nz)) continue;
          const float va = g.value[g.at(p[0], p[1], p[2])], vb = g.value[g.at(q[0], q[1], q[2])];
          if ((va < 0) == (vb < 0)) continue;
          int quad[4];
          bool complete = true;
          const int offsets[4][2] = {{0, 0}, {-1, 0}, {-1, -1}, {0, -1}};
          for (int n = 0; n < 4; ++n) {
            int cell[3] = {i, j, k};
            cell[b] += offsets[n][0];
            cell[c] += offsets[n][1];
            const auto it = vertex_of_cell.find(cell_id(cell[0], cell[1], cell[2]));
            if (it == vertex_of_cell.end()) {
              complete = false;
              break;
            }
            quad[n] = it->second;
          }
          if (!complete) continue;
          // Wind so the normal points from inside (negative) to outside.
          if (va < 0) std::swap(quad[1], quad[3]);
          triangles.emplace_back(quad[0], quad[1], quad[2]);
          triangles.emplace_back(quad[0], quad[2], quad[3]);
        }
  }
}

}  // namespace

BodyPose mesh_bind_pose() {
  BodyPose p;
  p.joint_rotation[index(Part::kLeftUpperArm)] = Eigen::Vector3d(0.0, 0.0, 0.87);   // about 40 degrees below horizontal
  p.joint_rotation[index(Part::kRightUpperArm)] = Eigen::Vector3d(0.0, 0.0, -0.87);
  p.joint_rotation[index(Part::kLeftThigh)] = Eigen::Vector3d(0.0, 0.0, 0.12);
  p.joint_rotation[index(Part::kRightThigh)] = Eigen::Vector3d(0.0, 0.0, -0.12);
  return p;
}

double part_distance(const BodyShape& shape, Part p, const Eigen::Vector3d& local) {
  const PartShape& s = shape.parts[index(p)];
  const Eigen::Vector3d& d = shape.rest_direction[index(p)];
  Eigen::Vector3d u, w;
  section_axes(d, u, w);
  const double a = local.dot(d), b = local.dot(u), c = local.dot(w);
  double rx, rz;
  radii_at(s, a, rx, rz);
  const double side = std::hypot(b / rx, c / rz);
  if (a >= 0.0 && a <= s.length) return (side - 1.0) * std::min(rx, rz);
  const double over = a < 0.0 ? -a : a - s.length;
  const double cap = a < 0.0 ? s.cap_start : s.cap_end;
  if (cap <= 0.0) return std::max((side - 1.0) * std::min(rx, rz), over);  // a flat end
  const double rho = std::sqrt(side * side + (over / cap) * (over / cap));
  return (rho - 1.0) * std::min({rx, rz, cap});
}

Eigen::Vector4f atlas_tile(Part p, const BodyMeshSpec& spec) {
  const int i = index(p);
  const float w = 1.0f / spec.atlas_columns, h = 1.0f / spec.atlas_rows;
  const int col = i % spec.atlas_columns, row = i / spec.atlas_columns;
  return {col * w, 1.0f - (row + 1) * h, w, h};
}

BodyMesh build_body_mesh(const BodyShape& shape, const BodyMeshSpec& spec) {
  shape.validate();
  if (!(spec.cell > 0.002 && spec.cell < 0.1)) throw InputError("body mesh: the cell size must be 2 mm to 10 cm");
  if (spec.atlas_columns * spec.atlas_rows < kPartCount) throw InputError("body mesh: the atlas has fewer tiles than parts");
  BodyMesh mesh;
  mesh.bind_pose = mesh_bind_pose();
  const BodyField field(shape, mesh.bind_pose);
  const Grid grid = sample_field(shape, field, spec);
  surface_nets(grid, mesh.positions, mesh.triangles);
  if (mesh.triangles.empty()) throw InputError("body mesh: the part solids gave no surface");

  // Onto the surface itself (two Newton steps), with the outward normal.
  mesh.normals.resize(mesh.positions.size());
  for (size_t v = 0; v < mesh.positions.size(); ++v) {
    Eigen::Vector3d x = mesh.positions[v].cast<double>();
    for (int step = 0; step < 2; ++step) {
      const Eigen::Vector3d g = field.gradient(x, spec.blend);
      if (g.squaredNorm() > 1e-12) x -= field.blended(x, spec.blend) * g / g.squaredNorm();
    }
    mesh.positions[v] = x.cast<float>();
    mesh.normals[v] = field.gradient(x, spec.blend).normalized().cast<float>();
  }

  // Outward winding, checked against the field's gradient (the quads' order
  // around an edge depends on the axis; this settles it for every triangle).
  for (Eigen::Vector3i& tri : mesh.triangles) {
    const Eigen::Vector3f a = mesh.positions[tri[0]], b = mesh.positions[tri[1]], c = mesh.positions[tri[2]];
    const Eigen::Vector3f n = mesh.normals[tri[0]] + mesh.normals[tri[1]] + mesh.normals[tri[2]];
    if ((b - a).cross(c - a).dot(n) < 0) std::swap(tri[1], tri[2]);
  }

  // Skin weights: parts whose solid lies within `weight_blend` of the
  // nearest one share the vertex, falling smoothly to exactly zero at that
  // distance (so a limb's middle follows its own bone alone).
  mesh.weight_parts.resize(mesh.positions.size());
  mesh.weights.resize(mesh.positions.size());
  for (size_t v = 0; v < mesh.positions.size(); ++v) {
    const Eigen::Vector3d x = mesh.positions[v].cast<double>();
    std::array<std::pair<double, int>, kPartCount> d;
    for (int i = 0; i < kPartCount; ++i) d[i] = {field.part(static_cast<Part>(i), x), i};
    std::partial_sort(d.begin(), d.begin() + 4, d.end());
    double total = 0.0;
    Eigen::Vector4f w;
    for (int n = 0; n < 4; ++n) {
      const double falloff = std::max(0.0, 1.0 - (d[n].first - d[0].first) / spec.weight_blend);
      w[n] = static_cast<float>(falloff * falloff);
      total += w[n];
    }
    for (int n = 0; n < 4; ++n) {
      w[n] /= static_cast<float>(total);
      mesh.weight_parts[v][n] = w[n] > 0.0f ? d[n].second : -1;
      if (mesh.weight_parts[v][n] < 0) w[n] = 0.0f;
    }
    mesh.weights[v] = w / w.sum();
  }

  // UVs: each triangle in the chart of the part that weighs most on it.
  const Kinematics& kin = field.kinematics();
  mesh.corner_uv.resize(mesh.triangles.size());
  mesh.triangle_part.resize(mesh.triangles.size());
  for (size_t t = 0; t < mesh.triangles.size(); ++t) {
    std::array<double, kPartCount> weight{};
    for (int c = 0; c < 3; ++c) {
      const int v = mesh.triangles[t][c];
      for (int n = 0; n < 4; ++n)
        if (mesh.weight_parts[v][n] >= 0) weight[mesh.weight_parts[v][n]] += mesh.weights[v][n];
    }
    const int part = static_cast<int>(std::max_element(weight.begin(), weight.end()) - weight.begin());
    mesh.triangle_part[t] = part;
    const PartShape& s = shape.parts[part];
    const Eigen::Vector3d& d = shape.rest_direction[part];
    Eigen::Vector3d u_axis, w_axis;
    section_axes(d, u_axis, w_axis);
    std::array<Eigen::Vector2d, 3> chart;
    for (int c = 0; c < 3; ++c) {
      const PartFrame& f = kin.parts[part];
      const Eigen::Vector3d local = f.rotation.transpose() * (mesh.positions[mesh.triangles[t][c]].cast<double>() - f.joint);
      double rx, rz;
      radii_at(s, local.dot(d), rx, rz);
      const double angle = std::atan2(local.dot(w_axis) / rz, local.dot(u_axis) / rx);
      chart[c] = {(angle + kPi) / (2 * kPi),
                  std::clamp((local.dot(d) + s.cap_start) / (s.length + s.cap_start + s.cap_end), 0.0, 1.0)};
    }
    // A triangle across the chart's seam (angle +-pi) keeps its corners together.
    const double lo = std::min({chart[0].x(), chart[1].x(), chart[2].x()});
    const double hi = std::max({chart[0].x(), chart[1].x(), chart[2].x()});
    if (hi - lo > 0.5)
      for (auto& ch : chart)
        if (ch.x() < 0.5) ch.x() += 1.0;
    const Eigen::Vector4f tile = atlas_tile(static_cast<Part>(part), spec);
    for (int c = 0; c < 3; ++c) {
      // 4 % margin inside each tile; the chart's u runs to 1.15 at most.
      const double u = std::min(chart[c].x() / 1.15, 1.0), v = chart[c].y();
      mesh.corner_uv[t][c] = {tile[0] + tile[2] * static_cast<float>(0.04 + 0.92 * u),
                              tile[1] + tile[3] * static_cast<float>(0.04 + 0.92 * v)};
    }
  }
  return mesh;
}

BodyMesh offset_body_mesh(const BodyMesh& mesh, const std::vector<float>& offsets) {
  if (offsets.size() != mesh.positions.size()) throw InputError("body mesh: one offset per vertex is needed");
  BodyMesh out = mesh;
  for (size_t v = 0; v < out.positions.size(); ++v) out.positions[v] += offsets[v] * mesh.normals[v];
  // Area-weighted face normals (the triangles are wound outwards).
  std::vector<Eigen::Vector3f> sum(out.positions.size(), Eigen::Vector3f::Zero());
  for (const Eigen::Vector3i& t : out.triangles) {
    const Eigen::Vector3f n = (out.positions[t[1]] - out.positions[t[0]]).cross(out.positions[t[2]] - out.positions[t[0]]);
    for (int c = 0; c < 3; ++c) sum[t[c]] += n;
  }
  for (size_t v = 0; v < out.normals.size(); ++v)
    if (sum[v].squaredNorm() > 1e-20f) out.normals[v] = sum[v].normalized();
  return out;
}

namespace {

void skin_body_mesh(const BodyShape& shape, const BodyMesh& mesh, const BodyPose& pose, const float* offsets,
                    std::vector<Eigen::Vector3f>& positions, std::vector<Eigen::Vector3f>& normals) {
  const Kinematics bind = forward_kinematics(shape, mesh.bind_pose);
  const Kinematics posed = forward_kinematics(shape, pose);
  // Per part: x' = R_pose R_bind^T (x - j_bind) + j_pose.
  std::array<Eigen::Matrix3f, kPartCount> rotation;
  std::array<Eigen::Vector3f, kPartCount> offset;
  for (int i = 0; i < kPartCount; ++i) {
    const Eigen::Matrix3d R = posed.parts[i].rotation * bind.parts[i].rotation.transpose();
    rotation[i] = R.cast<float>();
    offset[i] = (posed.parts[i].joint - R * bind.parts[i].joint).cast<float>();
  }
  positions.resize(mesh.positions.size());
  normals.resize(mesh.positions.size());
  for (size_t v = 0; v < mesh.positions.size(); ++v) {
    const Eigen::Vector3f rest = offsets ? Eigen::Vector3f(mesh.positions[v] + offsets[v] * mesh.normals[v])
                                         : mesh.positions[v];
    Eigen::Vector3f x = Eigen::Vector3f::Zero(), n = Eigen::Vector3f::Zero();
    for (int k = 0; k < 4; ++k) {
      const int p = mesh.weight_parts[v][k];
      if (p < 0) continue;
      const float w = mesh.weights[v][k];
      x += w * (rotation[p] * rest + offset[p]);
      n += w * (rotation[p] * mesh.normals[v]);
    }
    positions[v] = x;
    normals[v] = n.normalized();
  }
}

}  // namespace

void pose_body_mesh(const BodyShape& shape, const BodyMesh& mesh, const BodyPose& pose,
                    std::vector<Eigen::Vector3f>& positions, std::vector<Eigen::Vector3f>& normals) {
  skin_body_mesh(shape, mesh, pose, nullptr, positions, normals);
}

void pose_body_mesh(const BodyShape& shape, const BodyMesh& mesh, const BodyPose& pose,
                    const std::vector<float>& offsets, std::vector<Eigen::Vector3f>& positions,
                    std::vector<Eigen::Vector3f>& normals) {
  if (offsets.size() != mesh.positions.size())
    throw InputError("pose_body_mesh: " + std::to_string(offsets.size()) + " offsets for a mesh of " +
                     std::to_string(mesh.positions.size()) + " vertices");
  skin_body_mesh(shape, mesh, pose, offsets.data(), positions, normals);
}

}  // namespace kagemusha
