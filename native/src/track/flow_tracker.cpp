#include "kagemusha/track/flow_tracker.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <optional>

#include <Eigen/Cholesky>
#include <opencv2/imgproc.hpp>

#include "kagemusha/initialise/initial_pose.h"
#include "kagemusha/keypoints/body_keypoints.h"
#include "kagemusha/model/joint_fit.h"
#include "kagemusha/model/pose_prior.h"
#include "kagemusha/model/rasterizer.h"
#include "kagemusha/util/errors.h"
#include "kagemusha/util/statistics.h"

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

// Huber cost of a residual already divided by its sigma (what huber_weight reweights).
double huber_cost(double normalised, double threshold) {
  const double a = std::abs(normalised);
  return a <= threshold ? 0.5 * a * a : threshold * a - 0.5 * threshold * threshold;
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
      // The root turns in its own frame (apply_pose_step): no right Jacobian.
      b.links[i].push_back({root ? 3 : joint_parameter_offset(a), f.joint,
                            root ? f.rotation : Eigen::Matrix3d(f.rotation * right_jacobian(theta))});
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
  void add_dense(const std::array<double, kParams>& row, double residual, double weight) {
    const Eigen::Map<const Eigen::Matrix<double, kParams, 1>> v(row.data());
    H.noalias() += weight * v * v.transpose();
    g += weight * residual * v;
  }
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

// Indices into cmu_joints() of the hips (LeftUpLeg, RightUpLeg).
constexpr size_t kLeftHip = 8, kRightHip = 11;

std::vector<Eigen::Vector3d> hip_relative_joints(const BodyShape& shape, const BodyPose& pose) {
  std::vector<Eigen::Vector3d> joints = cmu_joints(shape, forward_kinematics(shape, pose));
  const Eigen::Vector3d hips = 0.5 * (joints[kLeftHip] + joints[kRightHip]);
  for (Eigen::Vector3d& j : joints) j -= hips;
  return joints;
}

cv::Mat eroded_mask(const cv::Mat& mask) {
  if (mask.empty()) return {};
  cv::Mat out;
  cv::erode(mask, out, cv::getStructuringElement(cv::MORPH_ELLIPSE, cv::Size(5, 5)));
  return out;
}


// A pyramid level as the objective sees it (the tracker owns the images).
struct LevelView {
  const cv::Mat* image;
  const cv::Mat* grad_x;
  const cv::Mat* grad_y;
  const CameraModel* camera;
};

// A surface point whose brightness in the previous frame is known, per level.
struct FlowPoint {
  Part part;
  Eigen::Vector3d local;          // part frame
  std::vector<float> brightness;  // the previous frame's value, per level
};

// A point on the rim of the model's silhouette, with its outward normal.
struct OutlinePoint {
  Part part;
  Eigen::Vector3d local, normal;  // part frame
};

// Points chosen on the previous frame, where the pose is known: facing the
// camera, not hidden by a nearer part (the rasteriser's depth order), and well
// inside the previous frame's mask (a model point on the background would tie
// the limb to the static scene).
std::vector<FlowPoint> select_flow_points(const BodyShape& shape, const std::vector<SurfacePoint>& surface,
                                          const BodyPose& pose, const CameraModel& camera,
                                          const std::vector<LevelView>& previous, const cv::Mat& previous_mask) {
  const Kinematics kin = forward_kinematics(shape, pose);
  const ModelImage labels = render_model(shape, kin, camera, false);
  std::vector<FlowPoint> flow;
  for (const SurfacePoint& s : surface) {
    const PartFrame& f = kin.parts[index(s.part)];
    const Eigen::Vector3d X = f.joint + f.rotation * s.local;
    if (X.z() <= 0.05) continue;
    const Eigen::Vector2d x = camera.project_camera_point(X);
    if (!inside(*previous[0].image, x.x(), x.y())) continue;
    const int row = static_cast<int>(std::lround(x.y())), col = static_cast<int>(std::lround(x.x()));
    if (!previous_mask.empty() && previous_mask.at<uint8_t>(row, col) == 0) continue;
    const double facing = -(f.rotation * s.normal).dot(X.normalized());
    if (labels.labels.at<uint8_t>(row, col) != index(s.part) || facing <= 0.15) continue;
    FlowPoint fp{s.part, s.local, std::vector<float>(previous.size())};
    bool ok = true;
    for (size_t l = 0; l < previous.size() && ok; ++l) {
      const Eigen::Vector2d xl = previous[l].camera->project_camera_point(X);
      ok = inside(*previous[l].image, xl.x(), xl.y());
      if (ok) fp.brightness[l] = bilinear(*previous[l].image, xl.x(), xl.y());
    }
    if (ok) flow.push_back(std::move(fp));
  }
  return flow;
}

// The outline at `pose`: rim samples (nearly edge-on to the view) on the
// model silhouette's edge, not hidden by a nearer part.
std::vector<OutlinePoint> select_outline(const BodyShape& shape, const std::vector<SurfacePoint>& surface,
                                         const BodyPose& pose, const CameraModel& camera) {
  const Kinematics kin = forward_kinematics(shape, pose);
  const ModelImage image = render_model(shape, kin, camera, false);
  cv::Mat inside_model;
  cv::distanceTransform(image.mask(), inside_model, cv::DIST_L2, 3);
  std::vector<OutlinePoint> outline;
  for (const SurfacePoint& sp : surface) {
    const PartFrame& f = kin.parts[index(sp.part)];
    const Eigen::Vector3d X = f.joint + f.rotation * sp.local;
    if (X.z() <= 0.05) continue;
    const Eigen::Vector2d x = camera.project_camera_point(X);
    if (!inside(inside_model, x.x(), x.y())) continue;
    const double facing = -(f.rotation * sp.normal).dot(X.normalized());
    if (std::abs(facing) >= 0.25) continue;
    const int row = static_cast<int>(std::lround(x.y())), col = static_cast<int>(std::lround(x.x()));
    const uint8_t label = image.labels.at<uint8_t>(row, col);
    if ((label == index(sp.part) || label == kNoPart) && inside_model.at<float>(row, col) <= 2.0f)
      outline.push_back({sp.part, sp.local, sp.normal});
  }
  return outline;
}

// The robust cost of one frame's fit (Huber on every residual over its
// sigma, plus the prior on the change from the start pose) and its
// linearisation, rows weighted by the Huber weights (iteratively reweighted
// least squares). Terms: brightness constancy, the silhouette both ways, the
// frame's detection.
class FrameObjective {
 public:
  struct Stats {
    int flow_rows = 0, outline_rows = 0;
    std::vector<double> flow_residuals;
  };

  FrameObjective(const BodyShape& shape, const TrackerSettings& settings, const CameraModel& camera,
                 const std::vector<LevelView>& levels, const BodyPose& start)
      : shape_(shape), cfg_(settings), camera_(camera), levels_(levels), start_(start), prior_(damping(settings)) {}

  std::vector<FlowPoint> flow;
  std::vector<OutlinePoint> outline;
  Stats stats;  // of the last evaluation with a system

  void set_mask(const cv::Mat& mask) {
    field_ = mask_field(mask);
    silhouette_ = true;
  }

  // Kept only when it agrees with the start pose well enough to be the same
  // configuration (a front/back flip is not).
  void set_detection(const BodyPose& detection, double confidence) {
    if (articulation_distance(shape_, detection, start_) > cfg_.detection_gate) return;
    detected_ = hip_relative_joints(shape_, detection);
    detection_weight_ = std::clamp(confidence, 0.2, 1.0);
  }
  bool uses_detection() const { return !detected_.empty(); }

  // The limb joints' keypoints the network believes in view.
  void set_keypoints(const BodyKeypoints& keypoints) {
    keypoints_.clear();
    for (const LimbKeypoint& limb : limb_keypoints(keypoints, cfg_.keypoint_min_visibility))
      keypoints_.push_back({limb.joint, keypoints.pixel[static_cast<size_t>(limb.point)],
                            keypoints.visibility[static_cast<size_t>(limb.point)]});
  }
  int keypoint_count() const { return static_cast<int>(keypoints_.size()); }

  // The limb joints' 3D guesses about the hips, scaled to the start pose's
  // size (the network's metres are a standard person's).
  void set_world_keypoints(const BodyKeypoints& keypoints) {
    world_.clear();
    if (!keypoints.has_world) return;
    const std::vector<Eigen::Vector3d> model = hip_relative_joints(shape_, start_);
    double model_size = 0.0, guess_size = 0.0;
    std::vector<std::pair<int, Eigen::Vector3d>> guesses;
    for (const LimbKeypoint& limb : limb_keypoints(keypoints, 0.0)) {  // hidden joints too: depth is the point
      const Eigen::Vector3d g = world_about_hips(keypoints, limb.point);
      guesses.push_back({limb.joint, g});
      model_size += model[static_cast<size_t>(limb.joint)].norm();
      guess_size += g.norm();
    }
    if (guess_size < 1e-6) return;
    const double scale = model_size / guess_size;
    for (auto& [j, g] : guesses) world_.push_back({j, scale * g});
  }

  const Eigen::VectorXd& prior() const { return prior_; }
  const BodyPose& start() const { return start_; }

  double evaluate(const BodyPose& pose, int level, NormalEquations* ne) {
    const Kinematics kin = forward_kinematics(shape_, pose);
    Accumulator acc{ne, ne ? chain_blocks(pose, kin) : ChainBlocks{}, 0.5 * prior_.dot(pose_difference(pose, start_).cwiseAbs2())};
    if (ne) stats = Stats{};
    add_flow(kin, level, acc);
    add_detection(kin, acc);
    if (cfg_.keypoint_weight > 0) add_keypoints(kin, acc);
    if (cfg_.world_keypoint_weight > 0) add_world_keypoints(kin, acc);
    if (silhouette_) add_silhouette(kin, acc);
    if (cfg_.pose_prior_weight > 0) add_pose_prior(pose, acc);
    return acc.cost;
  }

 private:
  struct Accumulator {
    NormalEquations* ne;
    ChainBlocks blocks;
    double cost;
    void add(Part part, const Eigen::Vector3d& X, const Eigen::Vector3d& direction, double r, double sigma,
             double threshold, double weight) {
      const double u = std::abs(r / sigma);
      cost += weight * huber_cost(u, threshold);
      if (ne) ne->add(make_row(blocks, part, X, direction), r, weight / (sigma * sigma) * huber_weight(u, threshold));
    }
  };

  // Brightness constancy: I_t(x(s)) - I_{t-1}(x0), one row per point.
  void add_flow(const Kinematics& kin, int l, Accumulator& acc) {
    const LevelView& level = levels_[static_cast<size_t>(l)];
    Eigen::Matrix<double, 2, 3> Jp;
    for (const FlowPoint& fp : flow) {
      const Eigen::Vector3d X = kin.to_reference(fp.part, fp.local);
      if (X.z() <= 0.05) continue;
      const Eigen::Vector2d x = level.camera->project_camera_point(X, &Jp);
      if (!inside(*level.image, x.x(), x.y())) continue;
      const double r = bilinear(*level.image, x.x(), x.y()) - fp.brightness[static_cast<size_t>(l)];
      const Eigen::RowVector2d grad(bilinear(*level.grad_x, x.x(), x.y()), bilinear(*level.grad_y, x.x(), x.y()));
      acc.add(fp.part, X, (grad * Jp).transpose(), r, cfg_.intensity_sigma, cfg_.huber, 1.0);
      if (acc.ne) {
        stats.flow_residuals.push_back(std::abs(r));
        ++stats.flow_rows;
      }
    }
  }

  // The angles one view leaves open, drawn towards those people take.
  void add_pose_prior(const BodyPose& pose, Accumulator& acc) const {
    const PosePriorTerm term = pose_prior_term(pose, acc.ne != nullptr);
    acc.cost += cfg_.pose_prior_weight * term.cost;
    if (!acc.ne) return;
    acc.ne->H += cfg_.pose_prior_weight * term.hessian;
    acc.ne->g += cfg_.pose_prior_weight * term.gradient;
  }

  // The detection: 14 joints minus the hips' midpoint, each axis one row.
  void add_detection(const Kinematics& kin, Accumulator& acc) {
    if (detected_.empty()) return;
    const std::vector<Eigen::Vector3d> joints = cmu_joints(shape_, kin);
    const Eigen::Vector3d hips = 0.5 * (joints[kLeftHip] + joints[kRightHip]);
    const double sigma = cfg_.detection_sigma;
    for (size_t j = 0; j < joints.size(); ++j)
      add_hip_relative(joints, static_cast<int>(j), (joints[j] - hips) - detected_[j], sigma, detection_weight_, acc);
  }

  // One joint's offset from the hips' midpoint against a target offset
  // (residual r), each axis one Huber row: d(joint - hips) is the joint's
  // row minus the mean of the hips' rows.
  void add_hip_relative(const std::vector<Eigen::Vector3d>& joints, int j, const Eigen::Vector3d& r, double sigma,
                        double weight, Accumulator& acc) const {
    for (int axis = 0; axis < 3; ++axis) {
      const double u = std::abs(r[axis] / sigma);
      acc.cost += weight * huber_cost(u, cfg_.huber);
      if (!acc.ne) continue;
      const Eigen::Vector3d e = Eigen::Vector3d::Unit(axis);
      std::array<double, kParams> dense{};
      const auto accumulate = [&](const SparseRow& row, double factor) {
        for (int k = 0; k < row.count; ++k) dense[static_cast<size_t>(row.column[k])] += factor * row.value[k];
      };
      accumulate(make_row(acc.blocks, part_carrying_cmu_joint(j), joints[static_cast<size_t>(j)], e), 1.0);
      accumulate(make_row(acc.blocks, Part::kTorso, joints[kLeftHip], e), -0.5);
      accumulate(make_row(acc.blocks, Part::kTorso, joints[kRightHip], e), -0.5);
      acc.ne->add_dense(dense, r[axis], weight / (sigma * sigma) * huber_weight(u, cfg_.huber));
    }
  }

  // Keypoints: each joint's projection minus its keypoint, one row per axis.
  void add_keypoints(const Kinematics& kin, Accumulator& acc) {
    if (keypoints_.empty()) return;
    const std::vector<Eigen::Vector3d> joints = cmu_joints(shape_, kin);
    Eigen::Matrix<double, 2, 3> Jp;
    for (const Keypoint& k : keypoints_) {
      const Eigen::Vector3d& X = joints[static_cast<size_t>(k.joint)];
      if (X.z() <= 0.05) continue;
      const Eigen::Vector2d r = camera_.project_camera_point(X, &Jp) - k.pixel;
      const Part part = part_carrying_cmu_joint(k.joint);
      for (int axis = 0; axis < 2; ++axis)
        acc.add(part, X, Jp.row(axis).transpose(), r[axis], cfg_.keypoint_sigma, cfg_.huber,
                cfg_.keypoint_weight * k.weight);
    }
  }

  // The 3D guesses: each limb joint minus the hips' midpoint, one row per axis.
  void add_world_keypoints(const Kinematics& kin, Accumulator& acc) {
    if (world_.empty()) return;
    const std::vector<Eigen::Vector3d> joints = cmu_joints(shape_, kin);
    const Eigen::Vector3d hips = 0.5 * (joints[kLeftHip] + joints[kRightHip]);
    for (const auto& [j, target] : world_)
      add_hip_relative(joints, j, (joints[static_cast<size_t>(j)] - hips) - target, cfg_.world_keypoint_sigma,
                       cfg_.world_keypoint_weight, acc);
  }

  // (1) Model outline -> the mask's edge (the signed distance should be 0);
  // each outline point carries its outward image normal, so a point is only
  // pulled to an edge that faces the same way. (2) The mask's edge -> the
  // nearest outline point facing the same way, for mask the model does not
  // reach yet (a limb in full swing).
  void add_silhouette(const Kinematics& kin, Accumulator& acc) {
    struct Projected {
      Eigen::Vector2d x, normal;
      Eigen::Vector3d X;
      Part part;
    };
    std::vector<Projected> projected;
    Eigen::Matrix<double, 2, 3> Jp;
    for (const OutlinePoint& op : outline) {
      const PartFrame& f = kin.parts[index(op.part)];
      const Eigen::Vector3d X = f.joint + f.rotation * op.local;
      if (X.z() <= 0.05) continue;
      const Eigen::Vector2d x = camera_.project_camera_point(X, &Jp);
      if (!inside(field_.distance, x.x(), x.y())) continue;
      const Eigen::Vector2d n2 = Jp * (f.rotation * op.normal);
      if (n2.norm() < 1e-9) continue;
      projected.push_back({x, n2.normalized(), X, op.part});
      const double r = bilinear(field_.distance, x.x(), x.y());
      const Eigen::RowVector2d grad(bilinear(field_.grad_x, x.x(), x.y()), bilinear(field_.grad_y, x.x(), x.y()));
      // Deep inside the mask with the nearest edge behind it: the outline
      // lies over another part of the person, which says nothing here.
      if (r < -2.0 && grad.dot(projected.back().normal) < 0.0) continue;
      acc.add(op.part, X, (grad * Jp).transpose(), r, cfg_.silhouette_sigma, cfg_.huber, cfg_.silhouette_weight);
      if (acc.ne) ++stats.outline_rows;
    }
    if (!cfg_.mask_to_model) return;
    const double reach = cfg_.silhouette_reach / cfg_.silhouette_sigma;
    for (const Eigen::Vector2d& c : field_.contour) {
      Eigen::Vector2d nc(bilinear(field_.grad_x, c.x(), c.y()), bilinear(field_.grad_y, c.x(), c.y()));
      if (nc.norm() < 1e-6) continue;
      nc.normalize();
      const Projected* best = nullptr;
      double best_d2 = std::numeric_limits<double>::infinity();
      for (const Projected& p : projected) {
        const double d2 = (p.x - c).squaredNorm();
        if (p.normal.dot(nc) >= 0.3 && d2 < best_d2) {
          best_d2 = d2;
          best = &p;
        }
      }
      if (!best || best_d2 < 9.0) continue;  // within 3 px: matched already
      const Eigen::Vector2d e = best->x - c;
      const double r = e.norm();
      camera_.project_camera_point(best->X, &Jp);
      acc.add(best->part, best->X, ((e / r).transpose() * Jp).transpose(), r, cfg_.silhouette_sigma, reach,
              cfg_.silhouette_weight);
    }
  }

  const BodyShape& shape_;
  const TrackerSettings& cfg_;
  const CameraModel& camera_;
  const std::vector<LevelView>& levels_;
  BodyPose start_;
  Eigen::VectorXd prior_;
  MaskField field_;
  bool silhouette_ = false;
  std::vector<Eigen::Vector3d> detected_;
  double detection_weight_ = 1.0;
  struct Keypoint {
    int joint;              // into cmu_joints()
    Eigen::Vector2d pixel;  // working scale
    double weight;          // the network's visibility
  };
  std::vector<Keypoint> keypoints_;
  std::vector<std::pair<int, Eigen::Vector3d>> world_;  // cmu joint, target about the hips (metres)
};

// One damped Gauss-Newton step on `level`, accepted only if the cost falls;
// else shorter ones (the silhouette's correspondences make the cost far from
// quadratic). None when no step helps.
std::optional<BodyPose> gauss_newton_step(FrameObjective& objective, const BodyPose& pose, int level) {
  NormalEquations ne;
  const double cost = objective.evaluate(pose, level, &ne);
  Eigen::MatrixXd H = ne.H;
  H.diagonal() += objective.prior();
  const Eigen::VectorXd rhs = -ne.g - objective.prior().cwiseProduct(pose_difference(pose, objective.start()));
  Eigen::VectorXd delta = H.ldlt().solve(rhs);
  if (!delta.allFinite()) return std::nullopt;
  for (int tries = 0; tries < 4; ++tries, delta *= 0.5) {
    const BodyPose trial = clamp_to_limits(apply_pose_step(pose, delta));
    if (objective.evaluate(trial, level, nullptr) < cost) return trial;
  }
  return std::nullopt;
}

}  // namespace

double articulation_distance(const BodyShape& shape, const BodyPose& a, const BodyPose& b) {
  const std::vector<Eigen::Vector3d> ja = hip_relative_joints(shape, a), jb = hip_relative_joints(shape, b);
  double mean = 0.0;
  for (size_t j = 0; j < ja.size(); ++j) mean += (ja[j] - jb[j]).norm() / ja.size();
  return mean;
}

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
  camera_width_ = camera.width;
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
  previous_mask_ = eroded_mask(frame.mask);
  started_ = true;
}

BodyKeypoints FlowTracker::prepare_keypoints(const BodyKeypoints& keypoints) const {
  return scaled_keypoints(keypoints, static_cast<double>(work_camera_.width) / camera_width_);
}

double FlowTracker::silhouette_iou(const BodyPose& pose, const TrackerFrame& frame) const {
  if (frame.mask.empty()) return 0.0;
  const ModelImage img = render_model(shape_, forward_kinematics(shape_, pose), work_camera_, false);
  return mask_iou(img.mask(), frame.mask);
}

TrackStep FlowTracker::track(const TrackerFrame& frame, const BodyPose* detection, double detection_confidence) {
  if (!started_) throw InputError("tracking: reset() the tracker on a first frame before track()");
  if (frame.grey.size() != cv::Size(work_camera_.width, work_camera_.height))
    throw InputError("tracking: frame not prepared for this tracker (use FlowTracker::prepare)");
  const std::vector<Level> current = build_pyramid(frame.grey);
  const TrackerSettings& cfg = settings_;
  const int levels = cfg.pyramid_levels;
  std::vector<LevelView> previous_views, current_views;
  for (const Level& l : previous_) previous_views.push_back({&l.image, &l.grad_x, &l.grad_y, &l.camera});
  for (const Level& l : current) current_views.push_back({&l.image, &l.grad_x, &l.grad_y, &l.camera});

  const std::vector<SurfacePoint> surface = model_surface(shape_, cfg);
  // Start from (and hold the prior at) the pose moved on by part of the last
  // frame's change (settings.predict, 0 by default).
  const BodyPose start_pose = clamp_to_limits(apply_pose_step(pose_, cfg.predict * velocity_));
  const bool silhouette = cfg.use_silhouette && !frame.mask.empty() && cv::countNonZero(frame.mask) > 0;

  FrameObjective objective(shape_, cfg, work_camera_, current_views, start_pose);
  objective.flow = select_flow_points(shape_, surface, pose_, work_camera_, previous_views, previous_mask_);
  if (silhouette) objective.set_mask(frame.mask);
  if (detection) objective.set_detection(*detection, detection_confidence);
  if (frame.keypoints && cfg.keypoint_weight > 0) objective.set_keypoints(*frame.keypoints);
  if (frame.keypoints && cfg.world_keypoint_weight > 0) objective.set_world_keypoints(*frame.keypoints);

  TrackStep step;
  step.detection_used = objective.uses_detection();
  step.keypoint_points = objective.keypoint_count();
  BodyPose pose = start_pose;
  for (int l = levels - 1; l >= 0; --l) {
    for (int it = 0; it < cfg.iterations_per_level; ++it) {
      if (silhouette && (cfg.reselect_outline || (l == levels - 1 && it == 0)))
        objective.outline = select_outline(shape_, surface, pose, work_camera_);
      const std::optional<BodyPose> next = gauss_newton_step(objective, pose, l);
      if (l == 0) {
        step.flow_points = objective.stats.flow_rows;
        step.outline_points = objective.stats.outline_rows;
      }
      if (!next) break;
      const double moved = pose_difference(*next, pose).norm();
      pose = *next;
      if (moved < 1e-5) break;
    }
  }
  if (silhouette && cfg.limb_search) pose = search_limbs(pose, frame.mask);
  velocity_ = pose_difference(pose, pose_);
  pose_ = pose;
  step.pose = pose_;
  step.flow_residual = median(objective.stats.flow_residuals);
  step.iou = silhouette_iou(pose_, frame);
  previous_ = current;
  previous_mask_ = eroded_mask(frame.mask);
  return step;
}

// Render-and-compare over the limbs: gradients only see a little way, and a
// limb in full swing (an arm thrown out, a leg lifted fast) can leave the
// model's limb behind, inside the body's silhouette, where nothing pulls it.
// Each limb is turned about the viewing ray through its joint (the motion a
// single view sees best) and towards / away from the camera; a turn is kept
// when the whole silhouette agrees better with the mask.
BodyPose FlowTracker::search_limbs(const BodyPose& start, const cv::Mat& mask) const {
  const auto iou_of = [&](const BodyPose& p) {
    return mask_iou(render_model(shape_, forward_kinematics(shape_, p), work_camera_, false).mask(), mask);
  };
  BodyPose best = start;
  double best_iou = iou_of(best);
  const Part limbs[] = {Part::kLeftUpperArm, Part::kRightUpperArm, Part::kLeftThigh, Part::kRightThigh,
                        Part::kLeftForearm,  Part::kRightForearm,  Part::kLeftShin,  Part::kRightShin};
  for (const Part p : limbs) {
    const Kinematics kin = forward_kinematics(shape_, best);
    const PartFrame& f = kin.parts[index(p)];
    const Eigen::Vector3d ray = f.joint.normalized();
    const Eigen::Vector3d bone = (f.end - f.joint).normalized();
    Eigen::Vector3d across = ray.cross(bone);  // turns the bone towards / away from the camera
    if (across.norm() < 1e-6) across = ray.unitOrthogonal();
    across.normalize();
    BodyPose chosen = best;
    for (const auto& [axis, angle] : std::initializer_list<std::pair<Eigen::Vector3d, double>>{
             {ray, 0.35}, {ray, -0.35}, {ray, 0.7}, {ray, -0.7}, {across, 0.5}, {across, -0.5}}) {
      // New part rotation = turn * old; the joint keeps the parent's frame.
      const Eigen::Matrix3d turn = Eigen::AngleAxisd(angle, axis).toRotationMatrix();
      const Eigen::Matrix3d local = f.parent_rotation.transpose() * turn * f.rotation;
      BodyPose trial = best;
      trial.joint_rotation[index(p)] = vector_from_rotation(local);
      trial = clamp_to_limits(trial);
      const double iou = iou_of(trial);
      if (iou > best_iou + 0.003) {
        best_iou = iou;
        chosen = trial;
      }
    }
    best = chosen;
  }
  return best;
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
