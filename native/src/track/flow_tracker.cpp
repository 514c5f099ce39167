#include "kagemusha/track/flow_tracker.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <limits>

#include <Eigen/Cholesky>
#include <opencv2/imgproc.hpp>

#include "kagemusha/initialise/initial_pose.h"
#include "kagemusha/model/rasterizer.h"
#include "kagemusha/util/errors.h"

namespace kagemusha {
namespace {

constexpr int kParams = kPoseParameterCount;
constexpr double kPi = 3.14159265358979323846;

// A pyramid level halves the image about pixel 0 (cv::pyrDown keeps the
// centre of pixel 2i at output pixel i), so the principal point halves too.
CameraModel halved(const CameraModel& c) {
  CameraModel h = c;
  h.width = (c.width + 1) / 2;
  h.height = (c.height + 1) / 2;
  h.K.topRows<2>() *= 0.5;
  return h;
}

bool inside(const cv::Mat& img, double x, double y) {
  return x >= 0.0 && y >= 0.0 && x < img.cols - 1.0 && y < img.rows - 1.0;
}

// Bilinear sample of a CV_32F image at a point `inside` it.
float bilinear(const cv::Mat& img, double x, double y) {
  const int x0 = static_cast<int>(x), y0 = static_cast<int>(y);
  const float ax = static_cast<float>(x - x0), ay = static_cast<float>(y - y0);
  const float* r0 = img.ptr<float>(y0) + x0;
  const float* r1 = img.ptr<float>(y0 + 1) + x0;
  return (1 - ay) * ((1 - ax) * r0[0] + ax * r0[1]) + ay * ((1 - ax) * r1[0] + ax * r1[1]);
}

// Huber weight of a residual already divided by its sigma.
double huber_weight(double normalised, double threshold) {
  const double a = std::abs(normalised);
  return a <= threshold ? 1.0 : threshold / a;
}

// A point on a part's surface, in the part's frame, with its outward normal
// (radial from the bone, which is exact for the capsule's sides).
struct SurfacePoint {
  Part part;
  Eigen::Vector3d local;
  Eigen::Vector3d normal;
};

std::vector<SurfacePoint> model_surface(const BodyShape& shape, const TrackerSettings& s) {
  std::vector<SurfacePoint> out;
  for (int i = 0; i < kPartCount; ++i) {
    const Part p = static_cast<Part>(i);
    const Eigen::Vector3d& d = shape.rest_direction[i];
    const double length = shape.parts[i].length;
    for (const Eigen::Vector3d& x : part_surface_samples(shape.parts[i], d, s.rings, s.points_per_ring)) {
      const Eigen::Vector3d n = x - d * std::clamp(x.dot(d), 0.0, length);
      if (n.norm() < 1e-9) continue;
      out.push_back({p, x, n.normalized()});
    }
  }
  return out;
}

// One row of the linear system, sparse over the pose vector: the root's six
// columns and three for each joint between the part and the torso.
struct SparseRow {
  int count = 0;
  std::array<int, 18> column{};
  std::array<double, 18> value{};
};

// Per part, what its points' rows need: for every joint up the chain its
// centre and (part rotation x right Jacobian), so that for an image-space
// direction v = grad(I)^T d(pixel)/dp the row block is ((p - c) x v)^T A.
struct ChainBlocks {
  struct Link {
    int column;
    Eigen::Vector3d centre;
    Eigen::Matrix3d A;
  };
  std::array<std::vector<Link>, kPartCount> links;
};

ChainBlocks chain_blocks(const BodyPose& pose, const Kinematics& kin) {
  ChainBlocks b;
  for (int i = 0; i < kPartCount; ++i) {
    for (Part a = static_cast<Part>(i);; a = parent_of(a)) {
      const PartFrame& f = kin.parts[index(a)];
      const bool root = a == Part::kTorso;
      const Eigen::Vector3d& theta = root ? pose.root_rotation : pose.joint_rotation[index(a)];
      b.links[i].push_back({root ? 3 : joint_parameter_offset(a), f.joint, f.rotation * right_jacobian(theta)});
      if (root) break;
    }
  }
  return b;
}

SparseRow make_row(const ChainBlocks& blocks, Part p, const Eigen::Vector3d& X, const Eigen::Vector3d& v) {
  SparseRow r;
  for (int k = 0; k < 3; ++k) {
    r.column[r.count] = k;
    r.value[r.count++] = v[k];
  }
  for (const ChainBlocks::Link& link : blocks.links[index(p)]) {
    const Eigen::RowVector3d block = (X - link.centre).cross(v).transpose() * link.A;
    for (int k = 0; k < 3; ++k) {
      r.column[r.count] = link.column + k;
      r.value[r.count++] = block[k];
    }
  }
  return r;
}

struct NormalEquations {
  Eigen::MatrixXd H = Eigen::MatrixXd::Zero(kParams, kParams);
  Eigen::VectorXd g = Eigen::VectorXd::Zero(kParams);
  void add(const SparseRow& row, double residual, double weight) {
    for (int a = 0; a < row.count; ++a) {
      const double wa = weight * row.value[a];
      g[row.column[a]] += wa * residual;
      for (int b = 0; b < row.count; ++b) H(row.column[a], row.column[b]) += wa * row.value[b];
    }
  }
};

// The prior's inverse variances, per pose parameter.
Eigen::VectorXd damping(const TrackerSettings& s) {
  Eigen::VectorXd d(kParams);
  d.segment<3>(0).setConstant(1.0 / (s.sigma_root_position * s.sigma_root_position));
  d[2] = 1.0 / (s.sigma_root_depth * s.sigma_root_depth);  // camera z: what one view sees least
  d.segment<3>(3).setConstant(1.0 / (s.sigma_root_rotation * s.sigma_root_rotation));
  for (int i = 1; i < kPartCount; ++i) {
    const Part p = static_cast<Part>(i);
    const bool extremity = chain_level(p) == 3;
    const double sigma = extremity ? s.sigma_extremity : s.sigma_joint;
    d.segment<3>(joint_parameter_offset(p)).setConstant(1.0 / (sigma * sigma));
  }
  return d;
}

Eigen::Vector3d wrap_rotation(const Eigen::Vector3d& theta) {
  const double a = theta.norm();
  return a > kPi ? Eigen::Vector3d(theta * (1.0 - 2.0 * kPi / a)) : theta;
}

// The mask's signed distance (positive outside, pixels) and its gradient.
struct MaskField {
  cv::Mat distance, grad_x, grad_y;
  std::vector<Eigen::Vector2d> contour;  // outer edge, every few pixels
};

MaskField mask_field(const cv::Mat& mask) {
  MaskField f;
  cv::Mat outside, inside_d, inverted;
  cv::bitwise_not(mask, inverted);
  cv::distanceTransform(inverted, outside, cv::DIST_L2, 3);
  cv::distanceTransform(mask, inside_d, cv::DIST_L2, 3);
  // Distances run between pixel centres: the edge lies half a pixel beyond
  // the last pixel on either side, so shift each side by 0.5 to make the
  // field zero on the edge itself (otherwise every outline is pulled 1 px out).
  cv::Mat inside_mask = mask > 0;
  f.distance = outside - inside_d;
  f.distance -= 0.5;
  cv::add(f.distance, 1.0, f.distance, inside_mask);
  cv::min(f.distance, 30.0, f.distance);
  cv::max(f.distance, -30.0, f.distance);
  cv::Sobel(f.distance, f.grad_x, CV_32F, 1, 0, 3, 1.0 / 8);
  cv::Sobel(f.distance, f.grad_y, CV_32F, 0, 1, 3, 1.0 / 8);
  std::vector<std::vector<cv::Point>> contours;
  cv::findContours(mask.clone(), contours, cv::RETR_EXTERNAL, cv::CHAIN_APPROX_NONE);
  for (const auto& c : contours) {
    if (c.size() < 20) continue;  // specks
    for (size_t i = 0; i < c.size(); i += 3) f.contour.emplace_back(c[i].x, c[i].y);
  }
  return f;
}

double median_of(std::vector<double> v) {
  if (v.empty()) return 0.0;
  std::nth_element(v.begin(), v.begin() + static_cast<std::ptrdiff_t>(v.size() / 2), v.end());
  return v[v.size() / 2];
}

}  // namespace

double tracking_work_scale(double person_pixels, double target_pixels) {
  if (!(person_pixels > 0)) return 1.0;
  return std::min(1.0, target_pixels / person_pixels);
}

FlowTracker::FlowTracker(const BodyShape& shape, const CameraModel& camera, double work_scale,
                         const TrackerSettings& settings)
    : shape_(shape), settings_(settings) {
  if (!(work_scale > 0.0 && work_scale <= 1.0)) throw InputError("tracking: the working scale must be in (0, 1]");
  if (settings.pyramid_levels < 1 || settings.iterations_per_level < 1)
    throw InputError("tracking: pyramid levels and iterations must be at least 1");
  work_camera_ = camera_frame_of(work_scale < 1.0 ? camera.scaled(work_scale) : camera);
}

TrackerFrame FlowTracker::prepare(const cv::Mat& image, const cv::Mat& mask) const {
  if (image.empty()) throw InputError("tracking: empty frame");
  TrackerFrame f;
  cv::Mat grey;
  if (image.channels() == 3) cv::cvtColor(image, grey, cv::COLOR_BGR2GRAY);
  else grey = image;
  const cv::Size size(work_camera_.width, work_camera_.height);
  if (grey.size() == size) f.grey = grey.clone();
  else cv::resize(grey, f.grey, size, 0, 0, cv::INTER_AREA);
  f.mask = prepare_mask(mask);
  return f;
}

cv::Mat FlowTracker::prepare_mask(const cv::Mat& mask) const {
  cv::Mat out;
  if (mask.empty()) return out;
  const cv::Size size(work_camera_.width, work_camera_.height);
  if (mask.size() == size) {
    cv::compare(mask, 0, out, cv::CMP_GT);
  } else {
    cv::resize(mask, out, size, 0, 0, cv::INTER_AREA);
    cv::threshold(out, out, 127, 255, cv::THRESH_BINARY);
  }
  return out;
}

std::vector<FlowTracker::Level> FlowTracker::build_pyramid(const cv::Mat& grey) const {
  std::vector<Level> levels(static_cast<size_t>(settings_.pyramid_levels));
  grey.convertTo(levels[0].image, CV_32F);
  levels[0].camera = work_camera_;
  for (size_t l = 1; l < levels.size(); ++l) {
    cv::pyrDown(levels[l - 1].image, levels[l].image);
    levels[l].camera = halved(levels[l - 1].camera);
  }
  for (Level& l : levels) {
    // Light blur first: derivatives of raw pixels are dominated by noise.
    cv::Mat smooth;
    cv::GaussianBlur(l.image, smooth, cv::Size(3, 3), 0.8);
    cv::Sobel(smooth, l.grad_x, CV_32F, 1, 0, 3, 1.0 / 8);
    cv::Sobel(smooth, l.grad_y, CV_32F, 0, 1, 3, 1.0 / 8);
  }
  return levels;
}

void FlowTracker::reset(const TrackerFrame& frame, const BodyPose& pose) {
  if (frame.grey.size() != cv::Size(work_camera_.width, work_camera_.height))
    throw InputError("tracking: frame not prepared for this tracker (use FlowTracker::prepare)");
  previous_ = build_pyramid(frame.grey);
  pose_ = clamp_to_limits(pose);
  velocity_ = Eigen::VectorXd::Zero(kParams);
  started_ = true;
}

double FlowTracker::silhouette_iou(const BodyPose& pose, const TrackerFrame& frame) const {
  if (frame.mask.empty()) return 0.0;
  const ModelImage img = render_model(shape_, forward_kinematics(shape_, pose), work_camera_, false);
  return mask_iou(img.mask(), frame.mask);
}

TrackStep FlowTracker::track(const TrackerFrame& frame) {
  if (!started_) throw InputError("tracking: reset() the tracker on a first frame before track()");
  if (frame.grey.size() != cv::Size(work_camera_.width, work_camera_.height))
    throw InputError("tracking: frame not prepared for this tracker (use FlowTracker::prepare)");
  const std::vector<Level> current = build_pyramid(frame.grey);
  const int levels = settings_.pyramid_levels;

  // Points chosen on the previous frame, where the pose is known: facing the
  // camera and not hidden by a nearer part (the rasteriser's depth order).
  const Kinematics kin0 = forward_kinematics(shape_, pose_);
  const ModelImage labels = render_model(shape_, kin0, work_camera_, false);
  cv::Mat model_inside;
  cv::distanceTransform(labels.mask(), model_inside, cv::DIST_L2, 3);
  struct FlowPoint {
    Part part;
    Eigen::Vector3d local;
    std::vector<float> brightness;  // the previous frame's value, per level
  };
  struct OutlinePoint {
    Part part;
    Eigen::Vector3d local;
  };
  std::vector<FlowPoint> flow;
  std::vector<OutlinePoint> outline;
  for (const SurfacePoint& s : model_surface(shape_, settings_)) {
    const PartFrame& f = kin0.parts[index(s.part)];
    const Eigen::Vector3d X = f.joint + f.rotation * s.local;
    if (X.z() <= 0.05) continue;
    const Eigen::Vector2d x = work_camera_.project_camera_point(X);
    if (!inside(previous_[0].image, x.x(), x.y())) continue;
    const uint8_t label = labels.labels.at<uint8_t>(static_cast<int>(std::lround(x.y())), static_cast<int>(std::lround(x.x())));
    const double facing = -(f.rotation * s.normal).dot(X.normalized());
    if (label == index(s.part) && facing > 0.15) {
      FlowPoint fp{s.part, s.local, std::vector<float>(static_cast<size_t>(levels))};
      bool ok = true;
      for (int l = 0; l < levels && ok; ++l) {
        const Eigen::Vector2d xl = previous_[l].camera.project_camera_point(X);
        ok = inside(previous_[l].image, xl.x(), xl.y());
        if (ok) fp.brightness[l] = bilinear(previous_[l].image, xl.x(), xl.y());
      }
      if (ok) flow.push_back(std::move(fp));
    }
    const float edge = model_inside.at<float>(static_cast<int>(std::lround(x.y())), static_cast<int>(std::lround(x.x())));
    if (std::abs(facing) < 0.25 && (label == index(s.part) || label == kNoPart) && edge <= 2.0f)
      outline.push_back({s.part, s.local});
  }

  const bool silhouette = settings_.use_silhouette && !frame.mask.empty() && cv::countNonZero(frame.mask) > 0;
  MaskField field;
  if (silhouette) field = mask_field(frame.mask);

  const Eigen::VectorXd prior = damping(settings_);
  // Start from (and hold the prior at) the pose moved on by part of the last
  // frame's change: limbs in full swing keep going.
  const Eigen::VectorXd previous = pose_to_vector(pose_);
  const Eigen::VectorXd start =
      pose_to_vector(clamp_to_limits(pose_from_vector(previous + settings_.predict * velocity_)));
  Eigen::VectorXd s = start;
  const double sil_w = settings_.silhouette_weight / (settings_.silhouette_sigma * settings_.silhouette_sigma);
  const double int_w = 1.0 / (settings_.intensity_sigma * settings_.intensity_sigma);
  TrackStep step;
  std::vector<double> residuals;
  for (int l = levels - 1; l >= 0; --l) {
    const Level& level = current[static_cast<size_t>(l)];
    for (int it = 0; it < settings_.iterations_per_level; ++it) {
      const BodyPose pose = pose_from_vector(s);
      const Kinematics kin = forward_kinematics(shape_, pose);
      const ChainBlocks blocks = chain_blocks(pose, kin);
      NormalEquations ne;
      residuals.clear();
      Eigen::Matrix<double, 2, 3> Jp;
      for (const FlowPoint& fp : flow) {
        const Eigen::Vector3d X = kin.to_reference(fp.part, fp.local);
        if (X.z() <= 0.05) continue;
        const Eigen::Vector2d x = level.camera.project_camera_point(X, &Jp);
        if (!inside(level.image, x.x(), x.y())) continue;
        const double r = bilinear(level.image, x.x(), x.y()) - fp.brightness[static_cast<size_t>(l)];
        const Eigen::RowVector2d grad(bilinear(level.grad_x, x.x(), x.y()), bilinear(level.grad_y, x.x(), x.y()));
        const Eigen::Vector3d v = (grad * Jp).transpose();
        ne.add(make_row(blocks, fp.part, X, v), r,
               int_w * huber_weight(r / settings_.intensity_sigma, settings_.huber));
        residuals.push_back(std::abs(r));
      }
      int outline_rows = 0;
      if (silhouette) {
        // Model outline -> the mask's edge (the signed distance should be 0).
        std::vector<Eigen::Vector2d> projected;
        std::vector<std::pair<Eigen::Vector3d, Part>> points;
        for (const OutlinePoint& op : outline) {
          const Eigen::Vector3d X = kin.to_reference(op.part, op.local);
          if (X.z() <= 0.05) continue;
          const Eigen::Vector2d x = work_camera_.project_camera_point(X, &Jp);
          if (!inside(field.distance, x.x(), x.y())) continue;
          const double r = bilinear(field.distance, x.x(), x.y());
          const Eigen::RowVector2d grad(bilinear(field.grad_x, x.x(), x.y()), bilinear(field.grad_y, x.x(), x.y()));
          ne.add(make_row(blocks, op.part, X, (grad * Jp).transpose()), r,
                 sil_w * huber_weight(r / settings_.silhouette_sigma, settings_.huber));
          projected.push_back(x);
          points.emplace_back(X, op.part);
          ++outline_rows;
        }
        // The mask's edge -> the nearest model outline point, for mask the
        // model does not reach yet (a limb the outline term alone would let go).
        for (const Eigen::Vector2d& c : settings_.mask_to_model ? field.contour : std::vector<Eigen::Vector2d>{}) {
          int best = -1;
          double best_d2 = std::numeric_limits<double>::infinity();
          for (size_t i = 0; i < projected.size(); ++i) {
            const double d2 = (projected[i] - c).squaredNorm();
            if (d2 < best_d2) {
              best_d2 = d2;
              best = static_cast<int>(i);
            }
          }
          // Edges within 3 px of the outline are matched already.
          if (best < 0 || best_d2 < 9.0) continue;
          const Eigen::Vector2d e = projected[static_cast<size_t>(best)] - c;
          const double r = e.norm();
          const auto& [X, part] = points[static_cast<size_t>(best)];
          work_camera_.project_camera_point(X, &Jp);
          const Eigen::RowVector2d u = (e / r).transpose();
          ne.add(make_row(blocks, part, X, (u * Jp).transpose()), r,
                 sil_w * huber_weight(r / settings_.silhouette_sigma, settings_.huber));
        }
      }
      if (l == 0) {
        step.flow_points = static_cast<int>(residuals.size());
        step.outline_points = outline_rows;
      }
      if (std::getenv("KGM_DEBUG")) {
        double sr = 0; int n = 0; double sa = 0;
        for (const OutlinePoint& op : outline) {
          const Eigen::Vector3d X = kin.to_reference(op.part, op.local);
          const Eigen::Vector2d x = work_camera_.project_camera_point(X);
          if (!inside(field.distance, x.x(), x.y())) continue;
          const double r = bilinear(field.distance, x.x(), x.y()); sr += r; sa += std::abs(r); ++n;
        }
        fprintf(stderr, "level %d it %d outline %d mean r %.3f mean|r| %.3f |g| %.3g\n", l, it, n, sr / std::max(n, 1), sa / std::max(n, 1), ne.g.norm());
      }
      Eigen::MatrixXd H = ne.H;
      H.diagonal() += prior;
      const Eigen::VectorXd rhs = -ne.g - prior.cwiseProduct(s - start);
      const Eigen::VectorXd delta = H.ldlt().solve(rhs);
      if (!delta.allFinite()) break;
      if (std::getenv("KGM_DEBUG")) {
        Eigen::VectorXd lin = Eigen::VectorXd::Zero(1);
        fprintf(stderr, "   delta pos %.4f rot %.4f joints max %.4f  g.delta %.3g dHd %.3g\n", delta.head<3>().norm(), delta.segment<3>(3).norm(), delta.tail(kParams - 6).cwiseAbs().maxCoeff(), ne.g.dot(delta), delta.dot(ne.H * delta));
      }
      BodyPose next = pose_from_vector(s + delta);
      next.root_rotation = wrap_rotation(next.root_rotation);
      s = pose_to_vector(clamp_to_limits(next));
      if (delta.norm() < 1e-5) break;
    }
  }
  velocity_ = s - previous;
  pose_ = pose_from_vector(s);
  step.pose = pose_;
  step.flow_residual = median_of(residuals);
  step.iou = silhouette_iou(pose_, frame);
  previous_ = current;
  return step;
}

std::vector<BodyPose> smooth_pose_track(const std::vector<BodyPose>& track, double sigma) {
  if (!(sigma > 0.0) || track.size() < 3) return track;
  const int radius = std::max(1, static_cast<int>(std::ceil(3.0 * sigma)));
  const int n = static_cast<int>(track.size());
  std::vector<BodyPose> out(track.size());
  for (int i = 0; i < n; ++i) {
    const Eigen::Quaterniond centre(rotation_from_vector(track[static_cast<size_t>(i)].root_rotation));
    Eigen::Vector4d q = Eigen::Vector4d::Zero();
    Eigen::Vector3d position = Eigen::Vector3d::Zero();
    std::array<Eigen::Vector3d, kPartCount> joints;
    joints.fill(Eigen::Vector3d::Zero());
    double total = 0.0;
    for (int k = std::max(0, i - radius); k <= std::min(n - 1, i + radius); ++k) {
      const double w = std::exp(-0.5 * (k - i) * (k - i) / (sigma * sigma));
      const BodyPose& p = track[static_cast<size_t>(k)];
      Eigen::Quaterniond r(rotation_from_vector(p.root_rotation));
      if (r.dot(centre) < 0) r.coeffs() *= -1.0;  // the same rotation, on the centre's side
      q += w * r.coeffs();
      position += w * p.root_position;
      for (int j = 1; j < kPartCount; ++j) joints[static_cast<size_t>(j)] += w * p.joint_rotation[static_cast<size_t>(j)];
      total += w;
    }
    BodyPose& o = out[static_cast<size_t>(i)];
    Eigen::Quaterniond mean;
    mean.coeffs() = q / q.norm();
    o.root_rotation = vector_from_rotation(mean.toRotationMatrix());
    o.root_position = position / total;
    for (int j = 1; j < kPartCount; ++j) o.joint_rotation[static_cast<size_t>(j)] = joints[static_cast<size_t>(j)] / total;
    o = clamp_to_limits(o);
  }
  return out;
}

}  // namespace kagemusha
