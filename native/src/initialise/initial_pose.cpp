#include "kagemusha/initialise/initial_pose.h"

#include <algorithm>
#include <limits>
#include <optional>
#include <cmath>

#include <Eigen/Cholesky>
#include <opencv2/imgproc.hpp>

#include "kagemusha/model/joint_fit.h"
#include "kagemusha/model/pose_prior.h"
#include "kagemusha/model/rasterizer.h"
#include "kagemusha/util/errors.h"
#include "kagemusha/util/timing.h"

namespace kagemusha {
namespace {

constexpr double kPi = 3.14159265358979323846;

cv::Rect mask_box(const cv::Mat& mask) { return cv::boundingRect(mask); }

double mean_focal(const CameraModel& c) { return 0.5 * (c.K(0, 0) + c.K(1, 1)); }

// Prior covariance of one part's state [r, d]: a wide rotation, and a
// translation that is tight for limbs (they hang from the refined parent's
// joint) and loose in depth for the torso (a silhouette says little about it).
Matrix6d prior_for(Part p, const InitialPoseSettings& s) {
  Matrix6d P = Matrix6d::Zero();
  const bool torso = p == Part::kTorso;
  const double r = torso ? s.rotation_sigma_torso : s.rotation_sigma_limb;
  P.diagonal().head<3>().setConstant(r * r);
  if (torso) {
    const double t = s.translation_sigma_torso;
    P.diagonal().tail<3>() << t * t, t * t, 16 * t * t;
  } else {
    P.diagonal().tail<3>().setConstant(s.translation_sigma_limb * s.translation_sigma_limb);
  }
  return P;
}

struct Candidate {
  BodyPose pose;
  ModelImage image;
  std::array<CentreLine, kPartCount> lines;
};

// Joints relative to the pelvis, in the camera frame: how two placed poses
// differ in body configuration, whatever their depth.
std::vector<Eigen::Vector3d> relative_joints(const BodyShape& shape, const BodyPose& pose) {
  std::vector<Eigen::Vector3d> j = cmu_joints(shape, forward_kinematics(shape, pose));
  for (auto& x : j) x -= pose.root_position;
  return j;
}

double mean_distance(const std::vector<Eigen::Vector3d>& a, const std::vector<Eigen::Vector3d>& b) {
  double s = 0;
  for (size_t i = 0; i < a.size(); ++i) s += (a[i] - b[i]).norm();
  return s / static_cast<double>(a.size());
}

using PartLines = std::array<CentreLine, kPartCount>;

// The bone line of each part between its keypoints (work-scale pixels; the
// head has none). Their confidence is the less visible end's visibility.
PartLines keypoint_part_lines(const BodyKeypoints& kp, double min_visibility) {
  enum : int { kLShoulder = 11, kRShoulder, kLElbow, kRElbow, kLWrist, kRWrist, kLPinky, kRPinky, kLIndex, kRIndex,
               kLHip = 23, kRHip, kLKnee, kRKnee, kLAnkle, kRAnkle, kLFootIndex = 31, kRFootIndex };
  const auto at = [&](int k) { return kp.pixel[static_cast<size_t>(k)]; };
  const auto vis = [&](int k) { return kp.visibility[static_cast<size_t>(k)]; };
  PartLines lines{};
  const auto set = [&](Part p, Eigen::Vector2d a, Eigen::Vector2d b, double v) {
    if (v < min_visibility || (b - a).norm() < 2.0) return;
    CentreLine& l = lines[static_cast<size_t>(index(p))];
    l.valid = true;
    l.start = a;
    l.end = b;
    l.confidence = v;
  };
  set(Part::kTorso, 0.5 * (at(kLHip) + at(kRHip)), 0.5 * (at(kLShoulder) + at(kRShoulder)),
      std::min({vis(kLHip), vis(kRHip), vis(kLShoulder), vis(kRShoulder)}));
  const std::array<std::array<int, 2>, 8> bones{{{kLShoulder, kLElbow}, {kRShoulder, kRElbow}, {kLHip, kLKnee},
                                                 {kRHip, kRKnee}, {kLElbow, kLWrist}, {kRElbow, kRWrist},
                                                 {kLKnee, kLAnkle}, {kRKnee, kRAnkle}}};
  const std::array<Part, 8> bone_parts{Part::kLeftUpperArm, Part::kRightUpperArm, Part::kLeftThigh, Part::kRightThigh,
                                       Part::kLeftForearm, Part::kRightForearm, Part::kLeftShin, Part::kRightShin};
  for (size_t k = 0; k < bones.size(); ++k)
    set(bone_parts[k], at(bones[k][0]), at(bones[k][1]), std::min(vis(bones[k][0]), vis(bones[k][1])));
  set(Part::kLeftHand, at(kLWrist), 0.5 * (at(kLIndex) + at(kLPinky)), std::min({vis(kLWrist), vis(kLIndex), vis(kLPinky)}));
  set(Part::kRightHand, at(kRWrist), 0.5 * (at(kRIndex) + at(kRPinky)), std::min({vis(kRWrist), vis(kRIndex), vis(kRPinky)}));
  set(Part::kLeftFoot, at(kLAnkle), at(kLFootIndex), std::min(vis(kLAnkle), vis(kLFootIndex)));
  set(Part::kRightFoot, at(kRAnkle), at(kRFootIndex), std::min(vis(kRAnkle), vis(kRFootIndex)));
  return lines;
}

struct ConsensusPick {
  int index = 0;
  double spread = 0.0;  // median joint distance of the candidates to the pick, metres
};

// Among candidates whose match distance is within `tolerance` of the best, take
// the medoid (closest on average to all others, weighted by match quality).
ConsensusPick pick_consensus(const std::vector<Candidate>& candidates, const std::vector<DatabaseMatch>& matches,
                             const BodyShape& shape, double tolerance, double prior_weight) {
  const size_t n = candidates.size();
  std::vector<std::vector<Eigen::Vector3d>> joints;
  for (const Candidate& c : candidates) joints.push_back(relative_joints(shape, c.pose));
  std::vector<double> weight(n);
  for (size_t i = 0; i < n; ++i) weight[i] = std::exp(-(matches[i].distance - matches[0].distance) / 0.05);
  ConsensusPick best;
  double best_cost = std::numeric_limits<double>::infinity();
  for (size_t i = 0; i < n; ++i) {
    if (matches[i].distance > matches[0].distance + tolerance) continue;
    double cost = prior_weight > 0 ? prior_weight * pose_prior_term(candidates[i].pose, false).cost : 0.0;
    for (size_t j = 0; j < n; ++j) cost += weight[j] * mean_distance(joints[i], joints[j]);
    if (cost < best_cost) {
      best_cost = cost;
      best.index = static_cast<int>(i);
    }
  }
  std::vector<double> d;
  for (size_t j = 0; j < n; ++j)
    if (static_cast<int>(j) != best.index) d.push_back(mean_distance(joints[static_cast<size_t>(best.index)], joints[j]));
  if (!d.empty()) {
    std::nth_element(d.begin(), d.begin() + static_cast<std::ptrdiff_t>(d.size() / 2), d.end());
    best.spread = d[d.size() / 2];
  }
  return best;
}

// One pass of the per-part EKF over the parts in order (parents first), each
// part's filter seeded by the pose its refined parents give it.
BodyPose ekf_pass(BodyPose pose, const std::vector<Candidate>& candidates, const BodyShape& shape,
                const CameraModel& work_camera, double scale, const InitialPoseSettings& settings,
                std::array<PartEstimate, kPartCount>& parts, const PartLines* keypoint_lines) {
  for (int i = 0; i < kPartCount; ++i) {
    const Part p = static_cast<Part>(i);
    const Kinematics kin = forward_kinematics(shape, pose);
    const PartFrame& f = kin.parts[i];
    const Eigen::Vector2d a = work_camera.project_camera_point(f.joint);
    const Eigen::Vector2d b = work_camera.project_camera_point(f.end);
    if (!a.allFinite() || !b.allFinite()) continue;
    // Candidate lines: this part's and its mirror's in every placed match
    // (left and right limbs are the usual confusion), kept if they overlap.
    std::vector<PlaneObservation> observations;
    std::vector<const CentreLine*> sources;
    const double depth = std::max(0.1, 0.5 * (f.joint.z() + f.end.z()));
    for (const Candidate& c : candidates)
      for (const Part q : {p, mirror_of(p)}) {
        const CentreLine& line = c.lines[index(q)];
        if (!line.valid || !segments_overlap(a, b, line.start, line.end)) continue;
        PlaneObservation o;
        o.normal = plane_normal(work_camera.pixel_ray(line.start), work_camera.pixel_ray(line.end));
        const double sigma_px = settings.pixel_sigma / (0.3 + 0.7 * line.confidence);
        o.sigma = sigma_px * depth / mean_focal(work_camera);
        observations.push_back(o);
        sources.push_back(&line);
        if (q == p && mirror_of(p) == p) break;
      }
    // The keypoints' bone line of this part (labelled: no mirror), one more
    // candidate through the same overlap test and gate.
    if (keypoint_lines) {
      const CentreLine& line = (*keypoint_lines)[static_cast<size_t>(i)];
      if (line.valid && segments_overlap(a, b, line.start, line.end)) {
        PlaneObservation o;
        o.normal = plane_normal(work_camera.pixel_ray(line.start), work_camera.pixel_ray(line.end));
        o.sigma = settings.pixel_sigma / (0.3 + 0.7 * line.confidence) * depth / mean_focal(work_camera);
        observations.push_back(o);
        sources.push_back(&line);
      }
    }
    PartEstimate& est = parts[i];
    est = PartEstimate{};
    est.candidate_lines = static_cast<int>(observations.size());
    if (observations.empty()) continue;
    PartEkfSettings ekf;
    ekf.prior_covariance = prior_for(p, settings);
    const PartEkfResult r = refine_part(f.joint, f.end, f.joint, observations, ekf);
    if (!r.updated) continue;
    const CentreLine& chosen = *sources[static_cast<size_t>(r.chosen)];
    est.observed = true;
    est.mahalanobis = r.mahalanobis[static_cast<size_t>(r.chosen)];
    est.confidence = chosen.confidence;
    est.line = chosen;
    est.line.start = chosen.start / scale;
    est.line.end = chosen.end / scale;
    if (p == Part::kTorso) {
      pose.root_rotation =
          vector_from_rotation(rotation_from_vector(r.state.head<3>()) * rotation_from_vector(pose.root_rotation));
      pose.root_position += r.state.tail<3>();
    } else {
      pose = aim_part(shape, pose, p, r.end - r.start);
    }
  }
  return pose;
}

double silhouette_iou(const BodyShape& shape, const BodyPose& pose, const CameraModel& camera, const cv::Mat& mask) {
  return mask_iou(render_model(shape, forward_kinematics(shape, pose), camera, false).mask(), mask);
}

Candidate candidate_for(const BodyPose& pose, const cv::Mat& work_mask, const BodyShape& shape,
                        const CameraModel& work_camera) {
  Candidate c;
  c.pose = pose;
  c.image = render_model(shape, forward_kinematics(shape, pose), work_camera);
  c.lines = centre_lines(work_mask, c.image);
  return c;
}

// The patent's single pass, repeated: after each pass the refined pose is
// rendered again and its own centre lines replace the first candidate's, so
// a part the match placed a little off is pulled the rest of the way.
BodyPose refine_by_ekf(BodyPose pose, std::vector<Candidate>& candidates, const cv::Mat& work_mask,
                       const BodyShape& shape, const CameraModel& work_camera, double scale,
                       const InitialPoseSettings& settings, std::array<PartEstimate, kPartCount>& parts,
                       const PartLines* keypoint_lines) {
  for (int pass = 0; pass < std::max(1, settings.ekf_passes); ++pass) {
    if (pass > 0) candidates.front() = candidate_for(pose, work_mask, shape, work_camera);
    pose = ekf_pass(pose, candidates, shape, work_camera, scale, settings, parts, keypoint_lines);
  }
  return pose;
}

// The best match that faces the other way from `out.refined`, placed and
// refined like the first. Which way an entry faces in the real camera is
// known before placing it (its view and body rotation on the person's ray),
// so only the one chosen is rendered.
void add_facing_alternative(InitialPose& out, const NormalisedSilhouette& query, const cv::Mat& work_mask,
                            const CameraModel& work_camera, const CameraModel& camera, const BodyShape& shape,
                            const SilhouetteDatabase& database, double scale, const InitialPoseSettings& settings,
                            const PartLines* keypoint_lines) {
  const Eigen::Vector3d up = world_up_in_camera(camera);
  const Eigen::Vector3d facing = horizontal_facing(out.refined, up);
  if (facing.isZero()) return;
  const Eigen::Vector3d ray =
      work_camera.pixel_ray(Eigen::Vector2d(query.box.x + 0.5 * query.box.width, query.box.y + 0.5 * query.box.height));
  const std::vector<DatabaseMatch> wider =
      database.query(silhouette_descriptor(query.mask), std::max(settings.alternative_search, settings.candidates));
  const double limit = out.match_distance + settings.alternative_tolerance;
  for (const DatabaseMatch& m : wider) {
    if (m.distance > limit) break;
    const DatabaseEntry& entry = database.entry(static_cast<size_t>(m.entry));
    BodyPose turned;
    turned.root_rotation = vector_from_rotation(view_on_ray(ray, up, entry.view.yaw) * entry.body_rotation());
    if (horizontal_facing(turned, up).dot(facing) >= 0.0) continue;
    std::vector<Candidate> candidates{
        candidate_for(place_entry(entry, query, work_mask, work_camera, shape, database, up), work_mask, shape, work_camera)};
    std::array<PartEstimate, kPartCount> parts{};
    const BodyPose placed = candidates.front().pose;
    out.alternative_matched = placed;
    out.alternative = settings.run_ekf ? refine_by_ekf(placed, candidates, work_mask, shape, work_camera, scale, settings,
                                                       parts, keypoint_lines)
                                       : placed;
    out.alternative_parts = parts;
    out.iou_alternative = silhouette_iou(shape, out.alternative, work_camera, work_mask);
    out.alternative_match_distance = m.distance;
    out.has_alternative = true;
    return;
  }
}

// One reading of the silhouette: a pose as placed and as refined, with what
// the frame's figures say of it.
struct Reading {
  BodyPose matched, refined;
  double iou = 0.0, match_distance = 0.0, keypoint_error = -1.0;
  bool twin = false;
  std::array<PartEstimate, kPartCount> parts{};
};

// The pose, its facing alternative and the depth-mirrored twin of each,
// refined alike; the one closest to the keypoints becomes `refined`, the
// closest that faces the other way the alternative.
void choose_by_keypoints(InitialPose& out, const BodyKeypoints& kp, const cv::Mat& work_mask,
                         const CameraModel& work_camera, const BodyShape& shape, double scale,
                         const InitialPoseSettings& settings, const PartLines* keypoint_lines,
                         const Eigen::Vector3d& up) {
  const double height_px = mask_box(work_mask).height;
  std::vector<Reading> readings;
  readings.push_back({out.matched, out.refined, out.iou_refined, out.match_distance, -1.0, false, out.parts});
  if (out.has_alternative)
    readings.push_back({out.alternative_matched, out.alternative, out.iou_alternative, out.alternative_match_distance,
                        -1.0, false, out.alternative_parts});
  const size_t originals = readings.size();
  for (size_t i = 0; i < originals; ++i) {
    Reading twin;
    twin.matched = depth_mirrored_twin(shape, readings[i].refined);
    std::vector<Candidate> candidates{candidate_for(twin.matched, work_mask, shape, work_camera)};
    twin.refined = settings.run_ekf
                       ? refine_by_ekf(twin.matched, candidates, work_mask, shape, work_camera, scale, settings,
                                       twin.parts, keypoint_lines)
                       : twin.matched;
    twin.iou = silhouette_iou(shape, twin.refined, work_camera, work_mask);
    twin.match_distance = readings[i].match_distance;
    twin.twin = true;
    readings.push_back(twin);
  }
  for (Reading& r : readings)
    r.keypoint_error = keypoint_error(shape, r.refined, work_camera, kp, height_px, settings.keypoint_min_visibility);
  for (const Reading& r : readings) out.reading_keypoint_errors.push_back(r.keypoint_error);
  if (readings.front().keypoint_error < 0) return;  // too few keypoints in view to judge
  // A twin must beat the database's own readings clearly: seen from the
  // front, the twin of the pose turned round faces the right way with the
  // right labels and differs only in depth (arms and legs forward or back),
  // which the keypoints cannot see either (walk cam4 of the ground truth:
  // 0.038 against 0.039, and 215 mm against 72).
  const auto better = [&](const Reading& a, const Reading& b) {
    return a.keypoint_error + (a.twin ? settings.keypoint_twin_margin : 0.0) <
           b.keypoint_error + (b.twin ? settings.keypoint_twin_margin : 0.0);
  };
  const auto best = std::min_element(readings.begin(), readings.end(), better);
  const Eigen::Vector3d facing = horizontal_facing(best->refined, up);
  const Reading* other = nullptr;
  for (const Reading& r : readings)
    if (horizontal_facing(r.refined, up).dot(facing) < 0 && (!other || better(r, *other))) other = &r;
  // Where no reading agrees with the keypoints (a pose the database does not
  // hold), they cannot say which reading is right: the silhouette's stays.
  if (best->keypoint_error > settings.keypoint_agreement) {
    out.keypoint_error = readings.front().keypoint_error;
    return;
  }
  Reading chosen = *best;
  if (settings.keypoint_fit) {
    // The reading fitted onto the keypoints, kept where the silhouette still agrees.
    const BodyPose fitted = fit_pose_to_keypoints(shape, chosen.refined, work_camera, kp, height_px,
                                                  settings.keypoint_min_visibility);
    const double iou = silhouette_iou(shape, fitted, work_camera, work_mask);
    const double error = keypoint_error(shape, fitted, work_camera, kp, height_px, settings.keypoint_min_visibility);
    if (error >= 0 && error < chosen.keypoint_error && iou >= chosen.iou - settings.keypoint_fit_iou_loss) {
      chosen.refined = fitted;
      chosen.iou = iou;
      chosen.keypoint_error = error;
    }
  }
  if (other) {
    out.has_alternative = true;
    out.alternative_matched = other->matched;
    out.alternative = other->refined;
    out.iou_alternative = other->iou;
    out.alternative_match_distance = other->match_distance;
    out.alternative_keypoint_error = other->keypoint_error;
    out.alternative_twin = other->twin;
    out.alternative_parts = other->parts;
  }
  out.matched = chosen.matched;
  out.refined = chosen.refined;
  out.iou_refined = chosen.iou;
  out.match_distance = chosen.match_distance;
  out.keypoint_error = chosen.keypoint_error;
  out.twin_chosen = chosen.twin;
  out.parts = chosen.parts;
}

}  // namespace

Eigen::Vector3d horizontal_facing(const BodyPose& pose, const Eigen::Vector3d& up) {
  const Eigen::Vector3d u = up.normalized();
  const Eigen::Vector3d forward = rotation_from_vector(pose.root_rotation) * Eigen::Vector3d::UnitZ();
  const Eigen::Vector3d flat = forward - forward.dot(u) * u;
  return flat.norm() < 1e-3 ? Eigen::Vector3d::Zero() : Eigen::Vector3d(flat.normalized());
}

BodyPose depth_mirrored_twin(const BodyShape& shape, const BodyPose& pose) {
  // cmu_joint_names() with left and right exchanged.
  static constexpr std::array<size_t, 14> mirror{0, 1, 5, 6, 7, 2, 3, 4, 11, 12, 13, 8, 9, 10};
  const std::vector<Eigen::Vector3d> joints = cmu_joints(shape, forward_kinematics(shape, pose));
  const Eigen::Vector3d hips = 0.5 * (joints[8] + joints[11]);
  const Eigen::Vector3d ray = hips.normalized();  // the camera centre is the origin
  std::vector<Eigen::Vector3d> reflected(joints.size());
  for (size_t j = 0; j < joints.size(); ++j)
    reflected[mirror[j]] = joints[j] - 2.0 * (joints[j] - hips).dot(ray) * ray;
  return fit_pose_to_joints(shape, reflected, &pose).pose;
}

double keypoint_error(const BodyShape& shape, const BodyPose& pose, const CameraModel& camera,
                      const BodyKeypoints& keypoints, double person_height_px, double min_visibility) {
  if (person_height_px <= 0) return -1.0;
  const std::vector<Eigen::Vector3d> joints = cmu_joints(shape, forward_kinematics(shape, pose));
  double sum = 0.0;
  int count = 0;
  for (const LimbKeypoint& limb : limb_keypoints(keypoints, min_visibility)) {
    const Eigen::Vector3d& X = joints[static_cast<size_t>(limb.joint)];
    if (X.z() <= 0.05) continue;
    const double d =
        (camera.project_camera_point(X) - keypoints.pixel[static_cast<size_t>(limb.point)]).norm() / person_height_px;
    sum += std::min(d, 0.25);  // a keypoint on the wrong limb costs no more than a lost one
    ++count;
  }
  return count >= 4 ? sum / count : -1.0;
}

BodyPose fit_pose_to_keypoints(const BodyShape& shape, const BodyPose& start, const CameraModel& camera,
                               const BodyKeypoints& keypoints, double person_height_px, double min_visibility,
                               int iterations) {
  if (person_height_px <= 0) return start;
  const double sigma = 0.02 * person_height_px, huber = 1.5;
  // Inverse variances of the change from the start: the placement and the
  // trunk barely, the limbs freely (each limb's bone length fixes how far it
  // reaches; which way along the ray it goes stays the start's).
  Eigen::VectorXd damping = Eigen::VectorXd::Constant(kPoseParameterCount, 1.0 / (0.6 * 0.6));
  damping.head<3>().setConstant(1.0 / (0.03 * 0.03));
  damping.segment<3>(3).setConstant(1.0 / (0.3 * 0.3));
  BodyPose pose = start;
  for (int it = 0; it < iterations; ++it) {
    const Kinematics kin = forward_kinematics(shape, pose);
    const std::vector<Eigen::Vector3d> joints = cmu_joints(shape, kin);
    Eigen::MatrixXd H = damping.asDiagonal();
    Eigen::VectorXd g = damping.cwiseProduct(pose_difference(pose, start));
    int used = 0;
    for (const LimbKeypoint& limb : limb_keypoints(keypoints, min_visibility)) {
      const Eigen::Vector3d& X = joints[static_cast<size_t>(limb.joint)];
      if (X.z() <= 0.05) continue;
      Eigen::Matrix<double, 2, 3> Jp;
      const Eigen::Vector2d r = camera.project_camera_point(X, &Jp) - keypoints.pixel[static_cast<size_t>(limb.point)];
      const Eigen::MatrixXd J = Jp * point_jacobian(pose, kin, part_carrying_cmu_joint(limb.joint), X, true);
      const double u = r.norm() / sigma;
      const double w = (u <= huber ? 1.0 : huber / u) / (sigma * sigma);
      H += w * J.transpose() * J;
      g += w * J.transpose() * r;
      ++used;
    }
    if (used < 4) return start;
    const Eigen::VectorXd delta = H.ldlt().solve(-g);
    if (!delta.allFinite()) break;
    pose = clamp_to_limits(apply_pose_step(pose, delta));
    if (delta.norm() < 1e-6) break;
  }
  return pose;
}

namespace {

// BlazePose's points for the CMU joints that have none of their own: the
// head's bone head (between the ears) and the neck's (between the shoulders).
constexpr int kLeftEar = 7, kRightEar = 8, kLeftShoulder = 11, kRightShoulder = 12;

Eigen::Vector3d joint_hips(const std::vector<Eigen::Vector3d>& joints) { return 0.5 * (joints[8] + joints[11]); }

}  // namespace

double world_keypoint_error(const BodyShape& shape, const BodyPose& pose, const BodyKeypoints& keypoints) {
  if (!keypoints.has_world) return -1.0;
  const std::vector<Eigen::Vector3d> joints = cmu_joints(shape, forward_kinematics(shape, pose));
  const Eigen::Vector3d hips = joint_hips(joints);
  std::vector<Eigen::Vector3d> model, guess;
  for (const LimbKeypoint& limb : limb_keypoints(keypoints, 0.0)) {  // every limb joint: depth is the point
    model.push_back(joints[static_cast<size_t>(limb.joint)] - hips);
    guess.push_back(world_about_hips(keypoints, limb.point));
  }
  double cross = 0.0, square = 0.0, reach = 0.0;
  for (size_t i = 0; i < model.size(); ++i) {
    cross += guess[i].dot(model[i]);
    square += guess[i].squaredNorm();
    reach += model[i].norm();
  }
  if (square < 1e-12 || reach < 1e-9) return -1.0;
  const double scale = cross / square;
  double distance = 0.0;
  for (size_t i = 0; i < model.size(); ++i) distance += (scale * guess[i] - model[i]).norm();
  return distance / reach;
}

BodyPose lift_pose_from_keypoints(const BodyShape& shape, const BodyPose& start, const BodyKeypoints& keypoints) {
  if (!keypoints.has_world) return start;
  const std::vector<Eigen::Vector3d> joints = cmu_joints(shape, forward_kinematics(shape, start));
  std::vector<Eigen::Vector3d> guess(joints.size());  // about the guess's hips
  for (const LimbKeypoint& limb : limb_keypoints(keypoints, 0.0))
    guess[static_cast<size_t>(limb.joint)] = world_about_hips(keypoints, limb.point);
  guess[0] = 0.5 * (world_about_hips(keypoints, kLeftEar) + world_about_hips(keypoints, kRightEar));
  guess[1] = 0.5 * (world_about_hips(keypoints, kLeftShoulder) + world_about_hips(keypoints, kRightShoulder));
  // The network's metres are an average person's: its bones are scaled to
  // this body's (upper and lower limbs, shoulder and hip width together).
  static constexpr std::array<std::array<size_t, 2>, 10> bones{
      {{2, 3}, {3, 4}, {5, 6}, {6, 7}, {8, 9}, {9, 10}, {11, 12}, {12, 13}, {2, 5}, {8, 11}}};
  double body = 0.0, network = 0.0;
  for (const auto& b : bones) {
    body += (joints[b[0]] - joints[b[1]]).norm();
    network += (guess[b[0]] - guess[b[1]]).norm();
  }
  if (network < 1e-6) return start;
  const double scale = body / network;
  const Eigen::Vector3d hips = joint_hips(joints);
  std::vector<Eigen::Vector3d> targets(joints.size());
  for (size_t j = 0; j < joints.size(); ++j) targets[j] = hips + scale * guess[j];
  JointFitOptions options;
  options.joint_weights.assign(joints.size(), 1.0);
  options.joint_weights[0] = options.joint_weights[1] = 0.3;  // ears and shoulders only approximate them
  return fit_pose_to_joints(shape, targets, &start, options).pose;
}

void attach_keypoint_pose(InitialPose& estimate, const BodyShape& shape, const BodyKeypoints& keypoints,
                          const InitialPoseSettings& settings) {
  estimate.world_error = world_keypoint_error(shape, estimate.refined, keypoints);
  estimate.has_keypoint_pose = false;
  constexpr double kMinPresence = 0.5;  // below it the crop may hold no person and the guess is noise
  if (!settings.keypoint_lift || keypoints.presence < kMinPresence || estimate.world_error < 0 ||
      estimate.world_error <= settings.keypoint_lift_threshold)
    return;
  estimate.keypoint_pose = lift_pose_from_keypoints(shape, estimate.refined, keypoints);
  estimate.has_keypoint_pose = true;
}

int resolve_facing(std::vector<InitialPose*>& estimates, const std::vector<int>& frames, const CameraModel& camera) {
  if (estimates.size() != frames.size()) throw InputError("resolve_facing: one frame number per estimate");
  const size_t n = estimates.size();
  if (n < 2) return 0;
  const Eigen::Vector3d up = world_up_in_camera(camera);
  // State 0: the refined pose, 1: the alternative (when there is one).
  auto facing_of = [&](size_t i, int s) {
    const InitialPose& e = *estimates[i];
    return horizontal_facing(s == 0 ? e.refined : e.alternative, up);
  };
  auto available = [&](size_t i, int s) { return s == 0 || estimates[i]->has_alternative; };
  // Cost of a state: how much worse its refined pose fits the silhouette
  // than the other state's (0.02 of IoU is one unit). The first estimate
  // was chosen by the database distance, before refinement, so the
  // alternative may fit better.
  auto fit_cost = [&](size_t i, int s) {
    const InitialPose& e = *estimates[i];
    if (!e.has_alternative) return 0.0;
    const double best = std::max(e.iou_refined, e.iou_alternative);
    double cost = (best - (s == 0 ? e.iou_refined : e.iou_alternative)) / 0.02;
    // Keypoints say which way the body faces (which shoulder is the left):
    // 0.01 person heights of mean joint distance is one unit, so a frame
    // turned round (0.1 or more) costs about as much as half a turn between
    // neighbouring frames.
    if (e.keypoint_error >= 0 && e.alternative_keypoint_error >= 0)
      cost += ((s == 0 ? e.keypoint_error : e.alternative_keypoint_error) -
               std::min(e.keypoint_error, e.alternative_keypoint_error)) / 0.01;
    return cost;
  };
  // Cost of turning between neighbouring estimates, in units of a quick
  // turn: 0.2 radians a frame (340 degrees a second at 30 fps, a pirouette)
  // costs 1. Half a circle between frames a tenth of a second apart costs
  // 27 (half an IoU of fit): it is nearly always a flip. The cap keeps a
  // long gap or a genuine spin from outweighing every frame's own fit.
  auto turn_cost = [&](size_t i, int a, size_t j, int b) {
    const Eigen::Vector3d fa = facing_of(i, a), fb = facing_of(j, b);
    if (fa.isZero() || fb.isZero()) return 0.0;
    const double angle = std::acos(std::clamp(fa.dot(fb), -1.0, 1.0));
    const double allowed = std::min(kPi, 0.2 * std::max(1, frames[j] - frames[i]));
    return std::min(40.0, std::pow(angle / allowed, 2.0));
  };
  constexpr double kInf = std::numeric_limits<double>::infinity();
  std::vector<std::array<double, 2>> cost(n);
  std::vector<std::array<int, 2>> from(n);
  for (int s = 0; s < 2; ++s) cost[0][s] = available(0, s) ? fit_cost(0, s) : kInf;
  for (size_t i = 1; i < n; ++i)
    for (int s = 0; s < 2; ++s) {
      cost[i][s] = kInf;
      if (!available(i, s)) continue;
      for (int r = 0; r < 2; ++r) {
        if (cost[i - 1][r] == kInf) continue;
        const double c = cost[i - 1][r] + turn_cost(i - 1, r, i, s) + fit_cost(i, s);
        if (c < cost[i][s]) {
          cost[i][s] = c;
          from[i][s] = r;
        }
      }
    }
  int state = cost[n - 1][1] < cost[n - 1][0] ? 1 : 0;
  int swapped = 0;
  for (size_t k = n; k-- > 0;) {
    InitialPose& e = *estimates[k];
    if (state == 1) {
      std::swap(e.refined, e.alternative);
      std::swap(e.matched, e.alternative_matched);
      std::swap(e.iou_refined, e.iou_alternative);
      std::swap(e.match_distance, e.alternative_match_distance);
      std::swap(e.keypoint_error, e.alternative_keypoint_error);
      std::swap(e.twin_chosen, e.alternative_twin);
      std::swap(e.parts, e.alternative_parts);
      e.facing_swapped = !e.facing_swapped;
      ++swapped;
    }
    if (k > 0) state = from[k][state];
  }
  return swapped;
}

double frame_confidence(const InitialPose& r) {
  // A silhouette cut by the frame's edge matches the database's whole bodies
  // only by accident.
  if (r.truncated) return 0.0;
  // Calibrated on the Blender ground truth (docs/initial-pose.md): below 0.30
  // normalised pixels of match distance and 0.10 m of candidate spread the
  // estimate is usually right; past 0.55 px or 0.20 m it rarely is.
  const double silhouette = std::clamp(r.iou_refined / 0.8, 0.0, 1.0);
  const double match = std::clamp((0.55 - r.match_distance) / 0.25, 0.0, 1.0);
  const double agreement = std::clamp((0.20 - r.spread_m) / 0.10, 0.0, 1.0);
  return silhouette * match * agreement;
}

CameraModel camera_frame_of(const CameraModel& camera) {
  CameraModel c = camera;
  c.R.setIdentity();
  c.t.setZero();
  return c;
}

BodyPose pose_camera_to_world(const BodyPose& pose, const CameraModel& camera) {
  BodyPose w = pose;
  w.root_position = camera.R.transpose() * (pose.root_position - camera.t);
  w.root_rotation = vector_from_rotation(camera.R.transpose() * rotation_from_vector(pose.root_rotation));
  return w;
}

BodyPose pose_world_to_camera(const BodyPose& pose, const CameraModel& camera) {
  BodyPose c = pose;
  c.root_position = camera.R * pose.root_position + camera.t;
  c.root_rotation = vector_from_rotation(camera.R * rotation_from_vector(pose.root_rotation));
  return c;
}

Eigen::Vector3d world_up_in_camera(const CameraModel& camera) {
  // Calibrations (the shared recording, the ground truth) have z up; without
  // one the world is the camera frame and the camera is taken to be level.
  return camera.source == "calibration" ? Eigen::Vector3d(camera.R * Eigen::Vector3d::UnitZ())
                                        : Eigen::Vector3d(0, -1, 0);
}

Eigen::Matrix3d view_on_ray(const Eigen::Vector3d& ray, const Eigen::Vector3d& up, double yaw) {
  // A virtual camera looking along `ray` with the world's up in its y-z plane:
  // in it the body is seen exactly as the database saw it, at the real
  // elevation (so a view from above is not mistaken for a torso leaning).
  const Eigen::Vector3d z = ray.normalized();
  Eigen::Vector3d down = -(up - up.dot(z) * z);
  if (down.norm() < 1e-6) down = Eigen::Vector3d::UnitY() - z * z.y();
  const Eigen::Vector3d y = down.normalized();
  const Eigen::Vector3d x = y.cross(z);
  Eigen::Matrix3d frame;
  frame << x, y, z;
  const double elevation = std::asin(std::clamp(-up.normalized().dot(z), -1.0, 1.0));
  return frame * view_rotation(yaw, elevation);
}

BodyPose place_entry(const DatabaseEntry& entry, const NormalisedSilhouette& query, const cv::Mat& mask,
                     const CameraModel& camera, const BodyShape& shape, const SilhouetteDatabase& database,
                     const Eigen::Vector3d& up) {
  const double size_ratio = shape.height / database.shape().height;
  const double extent_px = std::max(query.box.width, query.box.height);
  double depth = mean_focal(camera) * entry.extent_m * size_ratio / extent_px;
  const Eigen::Vector2d pelvis_px =
      query.to_source(Eigen::Vector2d(entry.pelvis_normalised[0], entry.pelvis_normalised[1]));
  Eigen::Vector3d ray = camera.pixel_ray(pelvis_px);
  BodyPose pose = entry.pose;
  pose.root_rotation = vector_from_rotation(view_on_ray(ray, up, entry.view.yaw) * entry.body_rotation());
  pose.root_position = ray * (depth / ray.z());
  const CameraModel frame_camera = camera_frame_of(camera);
  const cv::Rect target = mask_box(mask);
  const Eigen::Vector2d target_centre(target.x + target.width / 2.0, target.y + target.height / 2.0);
  // Render and compare: match the box's size (depth) and centre (ray).
  for (int it = 0; it < 3; ++it) {
    const ModelImage image = render_model(shape, forward_kinematics(shape, pose), frame_camera, false);
    const cv::Rect box = mask_box(image.mask());
    if (box.area() == 0) break;
    const double ratio = double(std::max(box.width, box.height)) / std::max(target.width, target.height);
    depth *= ratio;
    const Eigen::Vector2d centre(box.x + box.width / 2.0, box.y + box.height / 2.0);
    const Eigen::Vector2d root_px = camera.project_camera_point(pose.root_position);
    ray = camera.pixel_ray(root_px + (target_centre - centre) * ratio);
    pose.root_position = ray * (depth / ray.z());
  }
  return pose;
}

BodyPose aim_part(const BodyShape& shape, const BodyPose& pose, Part p, const Eigen::Vector3d& direction) {
  if (p == Part::kTorso) throw InputError("aim_part: the torso is placed by the root, not aimed");
  const JointLimits& limits = joint_limits(p);
  // Components that turn the bone: flexion (x) and abduction (z); twist about
  // the bone changes nothing here and keeps the matched value.
  std::vector<int> free;
  for (int c : {0, 2})
    if (limits.upper[c] > limits.lower[c]) free.push_back(c);
  BodyPose out = pose;
  if (free.empty()) return out;
  const Kinematics kin = forward_kinematics(shape, pose);
  const Eigen::Matrix3d parent = kin.parts[index(parent_of(p))].rotation;
  const Eigen::Vector3d rest = shape.rest_direction[index(p)];
  const Eigen::Vector3d target = direction.normalized();
  Eigen::Vector3d theta = pose.joint_rotation[index(p)];
  const auto residual = [&](const Eigen::Vector3d& th) { return Eigen::Vector3d(parent * rotation_from_vector(th) * rest - target); };
  const int n = static_cast<int>(free.size());
  for (int it = 0; it < 12; ++it) {
    const Eigen::Vector3d r = residual(theta);
    Eigen::MatrixXd J(3, n);
    for (int k = 0; k < n; ++k) {
      Eigen::Vector3d step = theta;
      step[free[static_cast<size_t>(k)]] += 1e-6;
      J.col(k) = (residual(step) - r) / 1e-6;
    }
    const Eigen::MatrixXd A = J.transpose() * J + 1e-6 * Eigen::MatrixXd::Identity(n, n);
    const Eigen::VectorXd delta = A.ldlt().solve(-J.transpose() * r);
    for (int k = 0; k < n; ++k) theta[free[static_cast<size_t>(k)]] += delta[k];
    theta = theta.cwiseMax(limits.lower).cwiseMin(limits.upper);
    if (delta.norm() < 1e-7) break;
  }
  out.joint_rotation[index(p)] = theta;
  return out;
}

InitialPose estimate_initial_pose(const cv::Mat& mask, const CameraModel& camera, const BodyShape& shape,
                                  const SilhouetteDatabase& database, const InitialPoseSettings& settings,
                                  const BodyKeypoints* keypoints) {
  if (mask.empty() || mask.type() != CV_8U) throw InputError("initial pose needs an 8-bit person mask");
  if (mask.cols != camera.width || mask.rows != camera.height)
    throw InputError("mask is " + std::to_string(mask.cols) + "x" + std::to_string(mask.rows) + " but camera '" +
                     camera.name + "' is " + std::to_string(camera.width) + "x" + std::to_string(camera.height));
  const auto t0 = Clock::now();
  // Work at a moderate size: the database is 64 px across, the centre lines
  // need a few pixels per limb width, more only costs time.
  const cv::Rect person = mask_box(mask);
  if (person.area() == 0) throw InputError("initial pose: the mask has no person pixels");
  const double scale = settings.work_person_size > 0
                           ? std::min(1.0, double(settings.work_person_size) / std::max(person.width, person.height))
                           : 1.0;
  const CameraModel work_camera = camera_frame_of(scale < 1.0 ? camera.scaled(scale) : camera);
  cv::Mat work_mask;
  if (scale < 1.0) {
    cv::resize(mask, work_mask, cv::Size(work_camera.width, work_camera.height), 0, 0, cv::INTER_AREA);
    cv::threshold(work_mask, work_mask, 127, 255, cv::THRESH_BINARY);
  } else {
    cv::compare(mask, 0, work_mask, cv::CMP_GT);
  }
  if (cv::countNonZero(work_mask) == 0) throw InputError("initial pose: the mask has no person pixels");

  InitialPose out;
  out.truncated = person.x <= 1 || person.y <= 1 || person.x + person.width >= mask.cols - 1 ||
                  person.y + person.height >= mask.rows - 1;
  const NormalisedSilhouette query = normalise_silhouette(work_mask);
  out.matches = database.query(silhouette_descriptor(query.mask), settings.candidates);

  std::vector<Candidate> candidates;
  for (const DatabaseMatch& m : out.matches) {
    Candidate c;
    c.pose = place_entry(database.entry(static_cast<size_t>(m.entry)), query, work_mask, work_camera, shape, database,
                         world_up_in_camera(camera));
    c.image = render_model(shape, forward_kinematics(shape, c.pose), work_camera);
    c.lines = centre_lines(work_mask, c.image);
    candidates.push_back(std::move(c));
  }
  // Agreement among the best matches: silhouettes that several different
  // poses explain equally well (front/back, which leg is forward) give a
  // large spread, and such frames are not fit for initialising.
  const ConsensusPick pick = pick_consensus(candidates, out.matches, shape, settings.consensus_tolerance, settings.prior_weight);
  if (pick.index != 0) std::swap(candidates.front(), candidates[static_cast<size_t>(pick.index)]);
  out.entry = out.matches[static_cast<size_t>(pick.index)].entry;
  out.family = database.entry(static_cast<size_t>(out.entry)).family;
  out.match_distance = out.matches[static_cast<size_t>(pick.index)].distance;
  out.spread_m = pick.spread;
  out.matched = candidates.front().pose;
  out.iou_matched = mask_iou(candidates.front().image.mask(), work_mask);
  out.seconds_match = seconds_since(t0);

  const auto t1 = Clock::now();
  // The keypoints at the working scale, and the bone lines they give the EKF.
  std::optional<BodyKeypoints> work_keypoints;
  std::optional<PartLines> keypoint_lines;
  if (keypoints && settings.use_keypoints) {
    // The working mask's scale (never enlarged: at 1 the keypoints stay as they are).
    work_keypoints = scale < 1.0 ? scaled_keypoints(*keypoints, scale) : *keypoints;
    if (settings.keypoint_lines) keypoint_lines = keypoint_part_lines(*work_keypoints, settings.keypoint_min_visibility);
  }
  const PartLines* lines = keypoint_lines ? &*keypoint_lines : nullptr;
  const BodyPose pose = settings.run_ekf ? refine_by_ekf(out.matched, candidates, work_mask, shape, work_camera, scale,
                                                         settings, out.parts, lines)
                                         : out.matched;
  out.refined = pose;
  out.iou_refined = silhouette_iou(shape, pose, work_camera, work_mask);
  out.seconds_ekf = seconds_since(t1);
  if (settings.facing_alternative)
    add_facing_alternative(out, query, work_mask, work_camera, camera, shape, database, scale, settings, lines);
  if (work_keypoints)
    choose_by_keypoints(out, *work_keypoints, work_mask, work_camera, shape, scale, settings, lines,
                        world_up_in_camera(camera));
  out.confidence = frame_confidence(out);
  return out;
}

}  // namespace kagemusha
