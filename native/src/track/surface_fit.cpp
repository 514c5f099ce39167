#include "kagemusha/track/surface_fit.h"

#include <algorithm>
#include <cmath>
#include <utility>

#include <Eigen/SparseCholesky>

#include "kagemusha/model/rasterizer.h"
#include "kagemusha/util/errors.h"

namespace kagemusha {
namespace {

bool inside_image(const Eigen::Vector2d& p, const cv::Mat& image) {
  return p.x() >= 0.0 && p.y() >= 0.0 && p.x() <= image.cols - 1.0 && p.y() <= image.rows - 1.0;
}

template <typename T>
T at_pixel(const cv::Mat& image, const Eigen::Vector2d& p) {
  return image.at<T>(static_cast<int>(std::lround(p.y())), static_cast<int>(std::lround(p.x())));
}

// Signed distance in pixels from p along d to the mask's edge: positive when
// p is inside the mask (the edge lies further out), negative when outside.
// False when no edge is met within `search` pixels or the search leaves the image.
bool distance_to_mask_edge(const cv::Mat& mask, const Eigen::Vector2d& p, const Eigen::Vector2d& d, double search,
                           double& out) {
  const bool inside = at_pixel<uint8_t>(mask, p) > 0;
  const Eigen::Vector2d step = inside ? d : Eigen::Vector2d(-d);
  for (int k = 1; k <= static_cast<int>(search); ++k) {
    const Eigen::Vector2d q = p + k * step;
    if (!inside_image(q, mask)) return false;
    if ((at_pixel<uint8_t>(mask, q) > 0) != inside) {
      out = inside ? k - 0.5 : -(k - 0.5);
      return true;
    }
  }
  return false;
}

// One frame's outline measurements: for each vertex on the posed mesh's outer
// outline, the move along its normal (metres) that would put it on the mask's edge.
void measure_outline(const std::vector<Eigen::Vector3f>& positions, const std::vector<Eigen::Vector3f>& normals,
                     const MeshImage& seen, const cv::Mat& mask, const CameraModel& camera,
                     const SurfaceFitSettings& s, std::vector<std::vector<float>>& moves) {
  for (size_t v = 0; v < positions.size(); ++v) {
    const Eigen::Vector3d X = positions[v].cast<double>(), n = normals[v].cast<double>();
    if (X.z() <= 0.05) continue;
    if (std::abs(n.dot(X.normalized())) >= s.rim_facing) continue;  // faces the camera or away: not on the rim
    Eigen::Matrix<double, 2, 3> J;
    const Eigen::Vector2d p = camera.project_camera_point(X, &J);
    const Eigen::Vector2d g = J * n;  // pixels the outline moves per metre along the normal
    const double pixels_per_metre = g.norm();
    if (!inside_image(p, mask) || pixels_per_metre < 0.3 * camera.K(0, 0) / X.z()) continue;
    const Eigen::Vector2d d = g / pixels_per_metre;
    if (at_pixel<float>(seen.depth, p) < X.z() - 0.02) continue;  // hidden behind a nearer part
    // On the outer outline only: an outline over another part of the body
    // (an arm across the chest) has no edge in the mask to go by.
    bool outer = true;
    for (const double k : {2.0, 4.0}) {
      const Eigen::Vector2d q = p + k * d;
      outer = outer && inside_image(q, mask) && !std::isfinite(at_pixel<float>(seen.depth, q));
    }
    double distance = 0.0;
    if (!outer || !distance_to_mask_edge(mask, p, d, s.search_px, distance)) continue;
    moves[v].push_back(static_cast<float>(distance / pixels_per_metre));
  }
}

// The graph Laplacian of the mesh's edges (each edge once).
Eigen::SparseMatrix<double> mesh_laplacian(const BodyMesh& mesh) {
  std::vector<std::pair<int, int>> edges;
  edges.reserve(mesh.triangles.size() * 3);
  for (const Eigen::Vector3i& t : mesh.triangles)
    for (int c = 0; c < 3; ++c) edges.emplace_back(std::min(t[c], t[(c + 1) % 3]), std::max(t[c], t[(c + 1) % 3]));
  std::sort(edges.begin(), edges.end());
  edges.erase(std::unique(edges.begin(), edges.end()), edges.end());
  std::vector<Eigen::Triplet<double>> entries;
  entries.reserve(edges.size() * 4);
  for (const auto& [a, b] : edges) {
    entries.emplace_back(a, a, 1.0);
    entries.emplace_back(b, b, 1.0);
    entries.emplace_back(a, b, -1.0);
    entries.emplace_back(b, a, -1.0);
  }
  const int n = static_cast<int>(mesh.positions.size());
  Eigen::SparseMatrix<double> L(n, n);
  L.setFromTriplets(entries.begin(), entries.end());
  return L;
}

float median_of(std::vector<float>& values) {
  const auto middle = values.begin() + static_cast<std::ptrdiff_t>(values.size() / 2);
  std::nth_element(values.begin(), middle, values.end());
  return *middle;
}

struct PooledIou {
  double intersection = 0.0, either = 0.0;
  void add(const cv::Mat& model, const cv::Mat& mask) {
    cv::Mat a, b, both, any;
    cv::compare(model, 0, a, cv::CMP_GT);
    cv::compare(mask, 0, b, cv::CMP_GT);
    cv::bitwise_and(a, b, both);
    cv::bitwise_or(a, b, any);
    intersection += cv::countNonZero(both);
    either += cv::countNonZero(any);
  }
  double value() const { return either > 0 ? intersection / either : 0.0; }
};

void check_samples(const std::vector<ShapeSample>& samples, const CameraModel& camera) {
  if (samples.empty()) throw InputError("surface fit: no frames to fit the body's surface to");
  for (const ShapeSample& s : samples)
    if (s.mask.type() != CV_8U || s.mask.cols != camera.width || s.mask.rows != camera.height)
      throw InputError("surface fit: every mask must be 8-bit and the camera's size (" + std::to_string(camera.width) +
                       "x" + std::to_string(camera.height) + ")");
}

}  // namespace

cv::Mat body_mesh_silhouette(const BodyShape& shape, const BodyMesh& mesh, const BodyPose& pose,
                             const CameraModel& camera) {
  std::vector<Eigen::Vector3f> positions, normals;
  pose_body_mesh(shape, mesh, pose, positions, normals);
  return render_mesh_depth(positions, mesh.triangles, camera, {camera.width, camera.height}).mask();
}

SurfaceFit fit_surface_to_masks(const BodyShape& shape, const BodyMesh& mesh, const std::vector<ShapeSample>& samples,
                                const CameraModel& camera, const SurfaceFitSettings& s) {
  check_samples(samples, camera);
  if (s.rounds < 1 || !(s.smoothness > 0) || !(s.search_px >= 1)) throw InputError("surface fit: bad settings");
  const size_t n = mesh.positions.size();
  const Eigen::SparseMatrix<double> laplacian = mesh_laplacian(mesh);
  Eigen::VectorXd offsets = Eigen::VectorXd::Zero(static_cast<Eigen::Index>(n));
  auto as_floats = [](const Eigen::VectorXd& x) {
    std::vector<float> out(static_cast<size_t>(x.size()));
    for (Eigen::Index i = 0; i < x.size(); ++i) out[static_cast<size_t>(i)] = static_cast<float>(x[i]);
    return out;
  };

  SurfaceFit best{mesh, std::vector<float>(n, 0.0f), 0.0, 0.0, 0.0, static_cast<int>(samples.size())};
  std::vector<Eigen::Vector3f> positions, normals;
  for (int round = 0; round <= s.rounds; ++round) {
    const BodyMesh current = round == 0 ? mesh : offset_body_mesh(mesh, as_floats(offsets));
    std::vector<std::vector<float>> moves(n);
    PooledIou iou;
    for (const ShapeSample& sample : samples) {
      pose_body_mesh(shape, current, sample.pose, positions, normals);
      const MeshImage seen = render_mesh_depth(positions, current.triangles, camera, sample.mask.size());
      iou.add(seen.mask(), sample.mask);
      if (round < s.rounds) measure_outline(positions, normals, seen, sample.mask, camera, s, moves);
    }
    if (round == 0) best.iou_before = best.iou_after = iou.value();
    else if (iou.value() > best.iou_after) {
      best.iou_after = iou.value();
      best.offsets = as_floats(offsets);
      best.mesh = current;
    }
    if (round == s.rounds) break;

    // Each measured vertex pulls towards its current offset plus its median
    // move; the Laplacian keeps the surface smooth and fills the rest.
    Eigen::VectorXd weight = Eigen::VectorXd::Zero(static_cast<Eigen::Index>(n));
    Eigen::VectorXd target = offsets;
    int measured = 0;
    for (size_t v = 0; v < n; ++v) {
      if (static_cast<int>(moves[v].size()) < s.min_observations) continue;
      const auto i = static_cast<Eigen::Index>(v);
      weight[i] = std::min(1.0, moves[v].size() / 4.0);
      target[i] += median_of(moves[v]);
      ++measured;
    }
    if (round == 0) best.measured_share = static_cast<double>(measured) / static_cast<double>(n);
    if (measured == 0) break;
    Eigen::SparseMatrix<double> system = s.smoothness * laplacian;
    for (Eigen::Index i = 0; i < system.rows(); ++i) system.coeffRef(i, i) += weight[i] + 1e-4;
    Eigen::SimplicialLDLT<Eigen::SparseMatrix<double>> solver(system);
    if (solver.info() != Eigen::Success) throw Error("surface fit: the smoothness system did not factorise");
    offsets = solver.solve(weight.cwiseProduct(target)).cwiseMax(-s.max_inward).cwiseMin(s.max_outward);
  }
  return best;
}

}  // namespace kagemusha
