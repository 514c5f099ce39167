#include "kagemusha/track/surface_fit.h"

#include <algorithm>
#include <atomic>
#include <cmath>
#include <deque>
#include <mutex>
#include <thread>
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
                             const CameraModel& camera, const std::vector<float>* offsets) {
  std::vector<Eigen::Vector3f> positions, normals;
  if (offsets) pose_body_mesh(shape, mesh, pose, *offsets, positions, normals);
  else pose_body_mesh(shape, mesh, pose, positions, normals);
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

FrameSurfaces fit_frame_surfaces(const BodyShape& shape, const BodyMesh& mesh, size_t frames,
                                 const std::function<ShapeSample(size_t)>& sample_of, const CameraModel& camera,
                                 const FrameSurfaceSettings& s, const std::function<void(size_t done)>& on_frame) {
  if (s.temporal_sigma < 0)
    throw InputError("frame surfaces: the temporal sigma's default depends on the frame rate; resolve it with "
                     "temporal_sigma_frames(fps) first");
  FrameSurfaces out;
  out.offsets.assign(frames, std::vector<float>(mesh.positions.size(), 0.0f));
  std::vector<double> before(frames, -1.0), after(frames, -1.0);
  // Frames are independent: one worker per core, the calling thread among
  // them (it alone reports progress: the callback may not be thread-safe).
  std::atomic<size_t> next{0};
  std::exception_ptr failure;
  std::mutex failure_lock;
  // The first failure is kept and ends every worker's loop; it is rethrown once all have joined.
  auto work = [&](bool reports) {
    try {
      for (size_t i = next++; i < frames; i = next++) {
        const ShapeSample sample = sample_of(i);
        if (!sample.mask.empty()) {
          const SurfaceFit fit = fit_surface_to_masks(shape, mesh, {sample}, camera, s.fit);
          out.offsets[i] = fit.offsets;
          before[i] = fit.iou_before;
          after[i] = fit.iou_after;
        }
        if (reports && on_frame) on_frame(std::min<size_t>(next, frames));
      }
    } catch (...) {
      std::lock_guard<std::mutex> hold(failure_lock);
      if (!failure) failure = std::current_exception();
      next = frames;
    }
  };
  const unsigned helpers = std::max(1u, std::thread::hardware_concurrency()) - 1;
  std::vector<std::thread> threads;
  for (unsigned k = 0; k < helpers && k + 1 < frames; ++k) threads.emplace_back(work, false);
  work(true);
  for (std::thread& t : threads) t.join();
  if (failure) std::rethrow_exception(failure);

  std::vector<bool> fitted(frames);
  for (size_t i = 0; i < frames; ++i) {
    fitted[i] = before[i] >= 0.0;
    if (!fitted[i]) continue;
    out.iou_before += before[i];
    out.iou_after += after[i];
    ++out.fitted;
  }
  if (out.fitted > 0) {
    out.iou_before /= out.fitted;
    out.iou_after /= out.fitted;
  }
  smooth_offsets_over_time(out.offsets, fitted, s.temporal_sigma);
  return out;
}

void smooth_offsets_over_time(std::vector<std::vector<float>>& offsets, const std::vector<bool>& fitted, double sigma) {
  if (!(sigma > 0) || offsets.size() < 2) return;
  if (fitted.size() != offsets.size()) throw InputError("smooth_offsets_over_time: one flag per frame");
  const int radius = static_cast<int>(std::ceil(2.5 * sigma));
  std::vector<double> kernel(static_cast<size_t>(radius) + 1);
  for (int k = 0; k <= radius; ++k) kernel[static_cast<size_t>(k)] = std::exp(-0.5 * k * k / (sigma * sigma));
  // Rows are smoothed in place, in order: frames after i are still raw, the
  // raw rows of the `radius` frames before it are kept aside.
  std::deque<std::vector<float>> before;  // raw rows i - before.size() .. i - 1
  const int n = static_cast<int>(offsets.size());
  for (int i = 0; i < n; ++i) {
    std::vector<float> raw = offsets[static_cast<size_t>(i)];
    if (fitted[static_cast<size_t>(i)]) {
      std::vector<double> sum(raw.size(), 0.0);
      double total = 0.0;
      // A frame without a fit ends the neighbourhood: the surface does not
      // reach across a lost stretch of the track.
      for (const int direction : {-1, 1})
        for (int k = direction < 0 ? 0 : 1; k <= radius; ++k) {
          const int j = i + direction * k;
          if (j < 0 || j >= n || !fitted[static_cast<size_t>(j)]) break;
          const std::vector<float>& row =
              j == i ? raw : j > i ? offsets[static_cast<size_t>(j)] : before[before.size() - static_cast<size_t>(k)];
          const double w = kernel[static_cast<size_t>(k)];
          for (size_t v = 0; v < row.size(); ++v) sum[v] += w * row[v];
          total += w;
        }
      for (size_t v = 0; v < sum.size(); ++v) offsets[static_cast<size_t>(i)][v] = static_cast<float>(sum[v] / total);
    }
    before.push_back(std::move(raw));
    if (static_cast<int>(before.size()) > radius) before.pop_front();
  }
}

}  // namespace kagemusha
