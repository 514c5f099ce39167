#include "kagemusha/initialise/silhouette_database.h"

#include <algorithm>
#include <random>
#include <cmath>
#include <cstring>
#include <numeric>

#include <Eigen/Eigenvalues>
#include <nlohmann/json.hpp>
#include <opencv2/core/utility.hpp>
#include <opencv2/imgproc.hpp>

#include "kagemusha/model/rasterizer.h"
#include "kagemusha/util/atomic_file.h"
#include "kagemusha/util/errors.h"

namespace kagemusha {
namespace {

constexpr double kPi = 3.14159265358979323846;
constexpr char kMagic[8] = {'K', 'G', 'M', 'S', 'D', 'B', '0', '1'};
constexpr int kPooled = 16;  // the coarse index works on the descriptor pooled to 16x16
constexpr int kPooledLength = kPooled * kPooled;
// Virtual camera of the database renders.
constexpr int kRenderSize = 256;
constexpr double kRenderFocal = 380.0;

// ---------------------------------------------------------------- pose set

// A reproducible uniform generator: std:: distributions differ between
// standard libraries, the raw mt19937 sequence does not.
class Random {
 public:
  explicit Random(uint32_t seed) : engine_(seed) {}
  double uniform(double lo, double hi) { return lo + (hi - lo) * (engine_() / 4294967296.0); }
  double jitter(double sigma) { return uniform(-sigma, sigma) * 1.7320508; }  // uniform, std sigma
  int pick(int n) { return static_cast<int>(engine_() % static_cast<uint32_t>(n)); }
  bool chance(double p) { return uniform(0, 1) < p; }

 private:
  std::mt19937 engine_;
};

enum Family { kStand, kWalk, kRun, kArms, kBend, kSit, kKneel, kCrouch, kLunge, kFamilyCount };
constexpr std::array<const char*, kFamilyCount> kFamilyNames = {"standing", "walking", "running",  "arms",
                                                                "bending",  "sitting", "kneeling", "crouching",
                                                                "lunging"};
// Share of the pose set per family (walking and running phases get more).
constexpr std::array<double, kFamilyCount> kFamilyWeight = {1.0, 2.0, 1.5, 2.0, 1.0, 1.0, 1.0, 1.0, 0.8};

Eigen::Vector3d& J(BodyPose& pose, Part p) { return pose.joint_rotation[index(p)]; }

// An arm (left or right: `side` = +1 left, -1 right) in one of several typical
// positions: hanging, forward, raised, sideways, on the hip, or anywhere.
void random_arm(BodyPose& pose, Random& rng, bool left) {
  const double side = left ? 1.0 : -1.0;
  const Part upper = left ? Part::kLeftUpperArm : Part::kRightUpperArm;
  const Part fore = left ? Part::kLeftForearm : Part::kRightForearm;
  Eigen::Vector3d u(0, 0, 0);
  double elbow = -rng.uniform(0.0, 0.4);
  switch (rng.pick(7)) {
    case 0: u = {rng.jitter(0.2), 0, side * rng.uniform(0.05, 0.3)}; break;                 // hanging
    case 1: u = {-rng.uniform(1.2, 1.8), 0, side * rng.uniform(-0.2, 0.3)}; break;          // forward
    case 2: u = {-rng.uniform(2.5, 3.0), 0, side * rng.uniform(0.0, 0.4)}; break;           // raised
    case 3: u = {rng.jitter(0.2), 0, side * rng.uniform(1.3, 1.8)}; break;                  // sideways
    case 4: u = {-rng.uniform(0.6, 1.1), 0, side * rng.uniform(0.6, 1.2)}; break;           // forward-side
    case 5: u = {rng.jitter(0.15), 0, side * rng.uniform(0.4, 0.8)}; elbow = -rng.uniform(1.2, 1.9); break;  // hip
    default: u = {-rng.uniform(-0.8, 2.8), 0, side * rng.uniform(-0.3, 2.6)}; elbow = -rng.uniform(0, 2.2); break;
  }
  u.y() = rng.jitter(0.3);
  J(pose, upper) = u;
  J(pose, fore) = {elbow, 0, 0};
}

void walk_legs(BodyPose& pose, double phase, double stride, double knee_swing) {
  const double s = std::sin(phase);
  J(pose, Part::kLeftThigh) = {-stride * s, 0, 0.03};
  J(pose, Part::kRightThigh) = {stride * s, 0, -0.03};
  // The knee folds most while the leg swings forward (phase where the thigh
  // is moving forward).
  J(pose, Part::kLeftShin) = {0.08 + knee_swing * std::max(0.0, std::cos(phase - 0.3)), 0, 0};
  J(pose, Part::kRightShin) = {0.08 + knee_swing * std::max(0.0, -std::cos(phase - 0.3)), 0, 0};
  J(pose, Part::kLeftFoot) = {0.25 * s, 0, 0};
  J(pose, Part::kRightFoot) = {-0.25 * s, 0, 0};
}

BodyPose family_pose(int family, Random& rng) {
  BodyPose pose;
  double lean = rng.jitter(0.05);
  switch (family) {
    case kStand:
      J(pose, Part::kLeftUpperArm) = {rng.jitter(0.15), 0, rng.uniform(0.05, 0.35)};
      J(pose, Part::kRightUpperArm) = {rng.jitter(0.15), 0, -rng.uniform(0.05, 0.35)};
      J(pose, Part::kLeftForearm) = {-rng.uniform(0, 0.5), 0, 0};
      J(pose, Part::kRightForearm) = {-rng.uniform(0, 0.5), 0, 0};
      J(pose, Part::kLeftThigh) = {rng.jitter(0.05), 0, rng.uniform(0.0, 0.2)};
      J(pose, Part::kRightThigh) = {rng.jitter(0.05), 0, -rng.uniform(0.0, 0.2)};
      break;
    case kWalk:
    case kRun: {
      const bool run = family == kRun;
      const double phase = rng.uniform(0, 2 * kPi);
      walk_legs(pose, phase, run ? rng.uniform(0.6, 0.9) : rng.uniform(0.3, 0.5),
                run ? rng.uniform(1.2, 1.9) : rng.uniform(0.4, 0.8));
      const double swing = run ? rng.uniform(0.5, 0.9) : rng.uniform(0.2, 0.45);
      J(pose, Part::kLeftUpperArm) = {swing * std::sin(phase), 0, 0.08};
      J(pose, Part::kRightUpperArm) = {-swing * std::sin(phase), 0, -0.08};
      const double elbow = run ? -rng.uniform(1.2, 1.8) : -rng.uniform(0.1, 0.5);
      J(pose, Part::kLeftForearm) = {elbow, 0, 0};
      J(pose, Part::kRightForearm) = {elbow, 0, 0};
      lean = run ? rng.uniform(0.05, 0.3) : rng.uniform(0.0, 0.1);
      break;
    }
    case kArms:
      random_arm(pose, rng, true);
      random_arm(pose, rng, false);
      J(pose, Part::kLeftThigh) = {rng.jitter(0.1), 0, rng.uniform(0.0, 0.3)};
      J(pose, Part::kRightThigh) = {rng.jitter(0.1), 0, -rng.uniform(0.0, 0.3)};
      break;
    case kBend: {
      lean = rng.uniform(0.4, 1.5);
      const double hip = -lean * rng.uniform(0.8, 1.0);
      J(pose, Part::kLeftThigh) = {hip, 0, 0.05};
      J(pose, Part::kRightThigh) = {hip, 0, -0.05};
      J(pose, Part::kLeftShin) = {rng.uniform(0, 0.4), 0, 0};
      J(pose, Part::kRightShin) = {rng.uniform(0, 0.4), 0, 0};
      const double arm = -lean * rng.uniform(0.5, 1.3);
      J(pose, Part::kLeftUpperArm) = {arm, 0, 0.1};
      J(pose, Part::kRightUpperArm) = {arm + rng.jitter(0.3), 0, -0.1};
      break;
    }
    case kSit: {
      lean = rng.uniform(-0.1, 0.35);
      const double hip = -rng.uniform(1.3, 1.75);
      J(pose, Part::kLeftThigh) = {hip, rng.jitter(0.1), rng.uniform(0, 0.25)};
      J(pose, Part::kRightThigh) = {hip + rng.jitter(0.1), rng.jitter(0.1), -rng.uniform(0, 0.25)};
      J(pose, Part::kLeftShin) = {rng.uniform(1.2, 1.8), 0, 0};
      J(pose, Part::kRightShin) = {rng.uniform(1.2, 1.8), 0, 0};
      if (rng.chance(0.5)) {
        random_arm(pose, rng, true);
        random_arm(pose, rng, false);
      } else {
        J(pose, Part::kLeftUpperArm) = {-rng.uniform(0.2, 0.8), 0, 0.1};
        J(pose, Part::kRightUpperArm) = {-rng.uniform(0.2, 0.8), 0, -0.1};
        J(pose, Part::kLeftForearm) = {-rng.uniform(0.7, 1.4), 0, 0};
        J(pose, Part::kRightForearm) = {-rng.uniform(0.7, 1.4), 0, 0};
      }
      break;
    }
    case kKneel: {
      lean = rng.uniform(-0.05, 0.3);
      const bool both = rng.chance(0.4);
      const bool left_down = rng.chance(0.5);
      const Part down_thigh = left_down ? Part::kLeftThigh : Part::kRightThigh;
      const Part down_shin = left_down ? Part::kLeftShin : Part::kRightShin;
      const Part up_thigh = left_down ? Part::kRightThigh : Part::kLeftThigh;
      const Part up_shin = left_down ? Part::kRightShin : Part::kLeftShin;
      J(pose, down_thigh) = {rng.jitter(0.15), 0, 0};
      J(pose, down_shin) = {rng.uniform(1.4, 1.7), 0, 0};
      if (both) {
        J(pose, up_thigh) = J(pose, down_thigh) + Eigen::Vector3d(rng.jitter(0.1), 0, 0);
        J(pose, up_shin) = {rng.uniform(1.4, 2.4), 0, 0};
      } else {
        J(pose, up_thigh) = {-rng.uniform(1.3, 1.7), 0, 0};
        J(pose, up_shin) = {rng.uniform(1.3, 1.7), 0, 0};
      }
      random_arm(pose, rng, true);
      random_arm(pose, rng, false);
      break;
    }
    case kCrouch: {
      lean = rng.uniform(0.3, 0.9);
      const double hip = -rng.uniform(1.8, 2.35);
      J(pose, Part::kLeftThigh) = {hip, 0, rng.uniform(0.1, 0.4)};
      J(pose, Part::kRightThigh) = {hip + rng.jitter(0.1), 0, -rng.uniform(0.1, 0.4)};
      J(pose, Part::kLeftShin) = {rng.uniform(2.0, 2.6), 0, 0};
      J(pose, Part::kRightShin) = {rng.uniform(2.0, 2.6), 0, 0};
      J(pose, Part::kLeftFoot) = {-0.4, 0, 0};
      J(pose, Part::kRightFoot) = {-0.4, 0, 0};
      J(pose, Part::kLeftUpperArm) = {-rng.uniform(0.3, 1.5), 0, 0.15};
      J(pose, Part::kRightUpperArm) = {-rng.uniform(0.3, 1.5), 0, -0.15};
      J(pose, Part::kLeftForearm) = {-rng.uniform(0.2, 1.2), 0, 0};
      J(pose, Part::kRightForearm) = {-rng.uniform(0.2, 1.2), 0, 0};
      break;
    }
    case kLunge: {
      lean = rng.uniform(0.0, 0.4);
      const double sign = rng.chance(0.5) ? 1.0 : -1.0;
      J(pose, Part::kLeftThigh) = {-sign * rng.uniform(0.6, 1.3), 0, 0.05};
      J(pose, Part::kRightThigh) = {sign * rng.uniform(0.3, 0.6), 0, -0.05};
      J(pose, Part::kLeftShin) = {rng.uniform(0.2, 1.4), 0, 0};
      J(pose, Part::kRightShin) = {rng.uniform(0.2, 1.4), 0, 0};
      random_arm(pose, rng, true);
      random_arm(pose, rng, false);
      break;
    }
    default:
      break;
  }
  // Every joint gets a little jitter so nearby poses differ.
  for (int i = 1; i < kPartCount; ++i) {
    const JointLimits& l = joint_limits(static_cast<Part>(i));
    for (int c = 0; c < 3; ++c)
      if (l.upper[c] > l.lower[c]) pose.joint_rotation[i][c] += rng.jitter(0.06);
  }
  J(pose, Part::kHead) += Eigen::Vector3d(rng.jitter(0.15), rng.jitter(0.3), rng.jitter(0.1));
  // Lean = the torso tipped forward about the body's x axis, plus a little sway.
  pose.root_rotation = Eigen::Vector3d(lean, rng.jitter(0.05), rng.jitter(0.05));
  return clamp_to_limits(pose);
}

CameraModel render_camera() {
  CameraModel c;
  c.name = "database";
  c.width = c.height = kRenderSize;
  c.K << kRenderFocal, 0, (kRenderSize - 1) / 2.0, 0, kRenderFocal, (kRenderSize - 1) / 2.0, 0, 0, 1;
  return c;
}

DatabaseEntry render_entry(const BodyShape& shape, const BodyPose& body_pose, const DatabaseSpec& spec,
                           double yaw, double elevation, uint8_t* descriptor_out) {
  DatabaseEntry e;
  e.view.yaw = static_cast<float>(yaw);
  e.view.elevation = static_cast<float>(elevation);
  e.pose = body_pose;
  e.pose.root_rotation =
      vector_from_rotation(view_rotation(yaw, elevation) * rotation_from_vector(body_pose.root_rotation));
  e.pose.root_position = Eigen::Vector3d(0, 0, spec.camera_distance);
  const Kinematics kin = forward_kinematics(shape, e.pose);
  const CameraModel camera = render_camera();
  const ModelImage image = render_model(shape, kin, camera, false);
  const NormalisedSilhouette norm = normalise_silhouette(image.mask());
  const auto descriptor = silhouette_descriptor(norm.mask);
  std::memcpy(descriptor_out, descriptor.data(), kDescLength);
  const Eigen::Vector2d pelvis = norm.to_normalised(camera.project_camera_point(e.pose.root_position));
  e.pelvis_normalised[0] = static_cast<float>(pelvis.x());
  e.pelvis_normalised[1] = static_cast<float>(pelvis.y());
  e.extent_m = static_cast<float>(std::max(norm.box.width, norm.box.height) * spec.camera_distance / kRenderFocal);
  for (int i = 0; i < kPartCount; ++i) {
    const ProjectedPart& pp = image.parts[i];
    PartRegion2D& r = e.parts[i];
    const Eigen::Vector2d a = norm.to_normalised(pp.joint_px), b = norm.to_normalised(pp.end_px);
    r.joint[0] = static_cast<float>(a.x());
    r.joint[1] = static_cast<float>(a.y());
    r.end[0] = static_cast<float>(b.x());
    r.end[1] = static_cast<float>(b.y());
    const double length_px = std::max(1.0, (pp.end_px - pp.joint_px).norm());
    r.half_width = static_cast<float>(0.5 * pp.area_px / length_px * norm.scale);
    r.visible = pp.area_px > 0 ? static_cast<float>(pp.visible_px / pp.area_px) : 0.f;
  }
  return e;
}

// ---------------------------------------------------------------- file I/O

class Writer {
 public:
  template <typename T>
  void put(const T& value) {
    const char* p = reinterpret_cast<const char*>(&value);
    bytes_.append(p, sizeof(T));
  }
  void put_bytes(const void* data, size_t n) { bytes_.append(static_cast<const char*>(data), n); }
  const std::string& bytes() const { return bytes_; }

 private:
  std::string bytes_;
};

class Reader {
 public:
  Reader(const std::string& bytes, std::string origin) : bytes_(bytes), origin_(std::move(origin)) {}
  template <typename T>
  T get() {
    T value;
    get_bytes(&value, sizeof(T));
    return value;
  }
  void get_bytes(void* out, size_t n) {
    if (position_ + n > bytes_.size())
      throw FormatError(origin_, "", "file is truncated (rebuild it with ./kagemusha build-db)");
    std::memcpy(out, bytes_.data() + position_, n);
    position_ += n;
  }
  bool at_end() const { return position_ == bytes_.size(); }

 private:
  const std::string& bytes_;
  std::string origin_;
  size_t position_ = 0;
};

nlohmann::json spec_to_json(const DatabaseSpec& s) {
  return {{"poses", s.poses},  {"yaws", s.yaws},
          {"elevations_deg", s.elevations_deg}, {"seed", s.seed},
          {"camera_distance", s.camera_distance}, {"body_height", s.body_height}};
}

void put_vector3(Writer& w, const Eigen::Vector3d& v) {
  for (int c = 0; c < 3; ++c) w.put(static_cast<float>(v[c]));
}

Eigen::Vector3d get_vector3(Reader& r) {
  Eigen::Vector3d v;
  for (int c = 0; c < 3; ++c) v[c] = r.get<float>();
  return v;
}

void pool_descriptor(const uint8_t* descriptor, float* pooled) {
  const int f = kDescSize / kPooled;
  for (int y = 0; y < kPooled; ++y)
    for (int x = 0; x < kPooled; ++x) {
      int sum = 0;
      for (int dy = 0; dy < f; ++dy)
        for (int dx = 0; dx < f; ++dx) sum += descriptor[(y * f + dy) * kDescSize + x * f + dx];
      pooled[y * kPooled + x] = static_cast<float>(sum) / (f * f);
    }
}

int sad(const uint8_t* a, const uint8_t* b) {
  // Written so the compiler vectorises it (psadbw-style); 1024 bytes.
  int total = 0;
  for (int i = 0; i < kDescLength; ++i) total += std::abs(static_cast<int>(a[i]) - static_cast<int>(b[i]));
  return total;
}

double sad_to_pixels(int s) { return s / (8.0 * kDescLength); }

}  // namespace

// ---------------------------------------------------------------- views

Eigen::Matrix3d view_rotation(double yaw, double elevation) {
  // Body -> virtual camera: the body turned by yaw about its up axis, flipped
  // into camera axes (y down; facing the camera = body z toward -z), then
  // tipped by the camera's elevation (camera above, looking down).
  const Eigen::Matrix3d flip = Eigen::Vector3d(1, -1, -1).asDiagonal();
  return Eigen::AngleAxisd(elevation, Eigen::Vector3d::UnitX()).toRotationMatrix() * flip *
         Eigen::AngleAxisd(yaw, Eigen::Vector3d::UnitY()).toRotationMatrix();
}

Eigen::Matrix3d DatabaseEntry::body_rotation() const {
  return view_rotation(view.yaw, view.elevation).transpose() * rotation_from_vector(pose.root_rotation);
}

// ---------------------------------------------------------------- normalising

Eigen::Vector2d NormalisedSilhouette::to_normalised(const Eigen::Vector2d& p) const {
  const Eigen::Vector2d centre(box.x + box.width / 2.0, box.y + box.height / 2.0);
  return (p - centre) * scale + Eigen::Vector2d::Constant(kNormSize / 2.0);
}

Eigen::Vector2d NormalisedSilhouette::to_source(const Eigen::Vector2d& n) const {
  const Eigen::Vector2d centre(box.x + box.width / 2.0, box.y + box.height / 2.0);
  return (n - Eigen::Vector2d::Constant(kNormSize / 2.0)) / scale + centre;
}

NormalisedSilhouette normalise_silhouette(const cv::Mat& mask) {
  if (mask.empty() || mask.type() != CV_8U) throw InputError("silhouette must be a non-empty 8-bit mask");
  const cv::Rect box = cv::boundingRect(mask);
  if (box.area() == 0) throw InputError("silhouette is empty: no person pixels in the mask");
  NormalisedSilhouette n;
  // Pixel centres are at integers, so the box spans [x - 0.5, x + w - 0.5].
  n.box = cv::Rect2d(box.x - 0.5, box.y - 0.5, box.width, box.height);
  n.scale = kNormFill * kNormSize / std::max(box.width, box.height);
  // Map source pixels into the normalised square; area averaging keeps thin
  // limbs when shrinking.
  cv::Mat crop = mask(box), resized, coverage;
  const int w = std::max(1, static_cast<int>(std::lround(box.width * n.scale)));
  const int h = std::max(1, static_cast<int>(std::lround(box.height * n.scale)));
  cv::resize(crop, resized, cv::Size(w, h), 0, 0, cv::INTER_AREA);
  coverage = cv::Mat::zeros(kNormSize, kNormSize, CV_8U);
  const Eigen::Vector2d top_left = n.to_normalised(Eigen::Vector2d(box.x - 0.5, box.y - 0.5));
  const int x0 = std::clamp(static_cast<int>(std::lround(top_left.x())), 0, kNormSize - w);
  const int y0 = std::clamp(static_cast<int>(std::lround(top_left.y())), 0, kNormSize - h);
  resized.copyTo(coverage(cv::Rect(x0, y0, w, h)));
  cv::threshold(coverage, n.mask, 127, 255, cv::THRESH_BINARY);
  return n;
}

std::array<uint8_t, kDescLength> silhouette_descriptor(const cv::Mat& normalised_mask) {
  CV_Assert(normalised_mask.rows == kNormSize && normalised_mask.cols == kNormSize);
  cv::Mat inside, outside, inverted;
  cv::distanceTransform(normalised_mask, inside, cv::DIST_L2, cv::DIST_MASK_PRECISE);
  cv::bitwise_not(normalised_mask, inverted);
  cv::distanceTransform(inverted, outside, cv::DIST_L2, cv::DIST_MASK_PRECISE);
  cv::Mat signed_distance = inside - outside;  // > 0 inside the person
  cv::min(signed_distance, kDescTruncate, signed_distance);
  cv::max(signed_distance, -kDescTruncate, signed_distance);
  cv::Mat pooled;
  cv::resize(signed_distance, pooled, cv::Size(kDescSize, kDescSize), 0, 0, cv::INTER_AREA);
  std::array<uint8_t, kDescLength> d{};
  for (int y = 0; y < kDescSize; ++y)
    for (int x = 0; x < kDescSize; ++x)
      d[y * kDescSize + x] = cv::saturate_cast<uint8_t>(128.0 + 8.0 * pooled.at<float>(y, x));
  return d;
}

// ---------------------------------------------------------------- pose set

const char* pose_family_name(int family) {
  if (family < 0 || family >= kFamilyCount) return "unknown";
  return kFamilyNames[family];
}
int pose_family_count() { return kFamilyCount; }

std::vector<std::pair<int, BodyPose>> make_pose_set(int count, uint32_t seed) {
  if (count < 1) throw InputError("the pose set needs at least one pose");
  const double total = std::accumulate(kFamilyWeight.begin(), kFamilyWeight.end(), 0.0);
  std::vector<std::pair<int, BodyPose>> poses;
  poses.reserve(static_cast<size_t>(count));
  Random rng(seed);
  // Families interleaved by weight, so any prefix of the set covers them all.
  std::array<double, kFamilyCount> credit{};
  while (static_cast<int>(poses.size()) < count) {
    for (int f = 0; f < kFamilyCount && static_cast<int>(poses.size()) < count; ++f) {
      credit[f] += kFamilyWeight[f] / total * kFamilyCount;
      while (credit[f] >= 1.0 && static_cast<int>(poses.size()) < count) {
        credit[f] -= 1.0;
        poses.emplace_back(f, family_pose(f, rng));
      }
    }
  }
  return poses;
}

// ---------------------------------------------------------------- database

SilhouetteDatabase SilhouetteDatabase::build(const DatabaseSpec& spec, const Progress& progress) {
  if (spec.poses < 1 || spec.yaws < 1 || spec.elevations_deg.empty())
    throw InputError("database spec needs at least one pose, yaw and elevation");
  SilhouetteDatabase db;
  db.spec_ = spec;
  db.shape_ = BodyShape::standard_adult(spec.body_height);
  const auto poses = make_pose_set(spec.poses, spec.seed);
  const size_t views = static_cast<size_t>(spec.yaws) * spec.elevations_deg.size();
  const size_t n = poses.size() * views;
  db.entries_.resize(n);
  db.descriptors_.resize(n * kDescLength);
  // Rendered in chunks so progress is reported from the calling thread only
  // (callbacks may reach Python); each entry depends on its index alone, so the
  // result does not depend on the thread count.
  const size_t chunk = std::max<size_t>(256, n / 50);
  for (size_t begin = 0; begin < n; begin += chunk) {
    const size_t end = std::min(n, begin + chunk);
    cv::parallel_for_(cv::Range(static_cast<int>(begin), static_cast<int>(end)), [&](const cv::Range& range) {
      for (int i = range.start; i < range.end; ++i) {
        const size_t pose_index = static_cast<size_t>(i) / views;
        const size_t v = static_cast<size_t>(i) % views;
        const double yaw = 2 * kPi * static_cast<double>(v % spec.yaws) / spec.yaws;
        const double elevation = spec.elevations_deg[v / spec.yaws] * kPi / 180.0;
        DatabaseEntry e = render_entry(db.shape_, poses[pose_index].second, spec, yaw, elevation,
                                       db.descriptors_.data() + static_cast<size_t>(i) * kDescLength);
        e.pose_id = static_cast<uint32_t>(pose_index);
        e.family = static_cast<uint16_t>(poses[pose_index].first);
        db.entries_[static_cast<size_t>(i)] = e;
      }
    });
    if (progress) progress(0.9 * static_cast<double>(end) / static_cast<double>(n));
  }
  if (progress) progress(0.9);
  db.build_index();
  if (progress) progress(1.0);
  return db;
}

void SilhouetteDatabase::build_index() {
  const size_t n = entries_.size();
  // PCA over (a deterministic sample of) the pooled descriptors.
  const size_t step = std::max<size_t>(1, n / 8000);
  std::vector<float> pooled(kPooledLength);
  Eigen::VectorXd mean = Eigen::VectorXd::Zero(kPooledLength);
  Eigen::MatrixXd scatter = Eigen::MatrixXd::Zero(kPooledLength, kPooledLength);
  size_t samples = 0;
  for (size_t i = 0; i < n; i += step) {
    pool_descriptor(descriptors_.data() + i * kDescLength, pooled.data());
    const Eigen::VectorXd x = Eigen::Map<Eigen::VectorXf>(pooled.data(), kPooledLength).cast<double>();
    mean += x;
    scatter += x * x.transpose();
    ++samples;
  }
  mean /= static_cast<double>(samples);
  const Eigen::MatrixXd covariance = scatter / static_cast<double>(samples) - mean * mean.transpose();
  const Eigen::SelfAdjointEigenSolver<Eigen::MatrixXd> solver(covariance);
  // Eigenvalues ascend: the last kCoarseDims vectors are the principal ones.
  pca_mean_.assign(kPooledLength, 0.f);
  pca_basis_.assign(static_cast<size_t>(kCoarseDims) * kPooledLength, 0.f);
  for (int j = 0; j < kPooledLength; ++j) pca_mean_[j] = static_cast<float>(mean[j]);
  for (int k = 0; k < kCoarseDims; ++k) {
    Eigen::VectorXd v = solver.eigenvectors().col(kPooledLength - 1 - k);
    // Fix the sign so the basis (and the file) is reproducible.
    int largest = 0;
    v.cwiseAbs().maxCoeff(&largest);
    if (v[largest] < 0) v = -v;
    for (int j = 0; j < kPooledLength; ++j) pca_basis_[static_cast<size_t>(k) * kPooledLength + j] = static_cast<float>(v[j]);
  }
  codes_.resize(n * kCoarseDims);
  for (size_t i = 0; i < n; ++i) {
    const auto code = coarse_code(descriptors_.data() + i * kDescLength);
    std::copy(code.begin(), code.end(), codes_.begin() + static_cast<std::ptrdiff_t>(i * kCoarseDims));
  }
}

std::array<float, kCoarseDims> SilhouetteDatabase::coarse_code(const uint8_t* descriptor) const {
  std::array<float, kPooledLength> pooled{};
  pool_descriptor(descriptor, pooled.data());
  std::array<float, kCoarseDims> code{};
  for (int k = 0; k < kCoarseDims; ++k) {
    const float* basis = pca_basis_.data() + static_cast<size_t>(k) * kPooledLength;
    float s = 0.f;
    for (int j = 0; j < kPooledLength; ++j) s += basis[j] * (pooled[j] - pca_mean_[j]);
    code[k] = s;
  }
  return code;
}

std::vector<DatabaseMatch> SilhouetteDatabase::query(const std::array<uint8_t, kDescLength>& descriptor, int k,
                                                     int shortlist) const {
  const size_t n = entries_.size();
  if (n == 0) throw InputError("the silhouette database is empty");
  k = std::max(1, std::min<int>(k, static_cast<int>(n)));
  if (shortlist <= 0) shortlist = std::max(k, std::max(200, static_cast<int>(n / 50)));
  shortlist = std::min<int>(shortlist, static_cast<int>(n));
  const auto code = coarse_code(descriptor.data());
  std::vector<std::pair<float, uint32_t>> coarse(n);
  for (size_t i = 0; i < n; ++i) {
    const float* c = codes_.data() + i * kCoarseDims;
    float d = 0.f;
    for (int j = 0; j < kCoarseDims; ++j) {
      const float e = c[j] - code[j];
      d += e * e;
    }
    coarse[i] = {d, static_cast<uint32_t>(i)};
  }
  std::nth_element(coarse.begin(), coarse.begin() + (shortlist - 1), coarse.end());
  std::vector<DatabaseMatch> matches;
  matches.reserve(static_cast<size_t>(shortlist));
  for (int i = 0; i < shortlist; ++i) {
    const uint32_t e = coarse[static_cast<size_t>(i)].second;
    matches.push_back({static_cast<int>(e), sad_to_pixels(sad(descriptor.data(), descriptors_.data() + size_t(e) * kDescLength))});
  }
  std::partial_sort(matches.begin(), matches.begin() + k, matches.end(), [](const DatabaseMatch& a, const DatabaseMatch& b) {
    return a.distance < b.distance || (a.distance == b.distance && a.entry < b.entry);
  });
  matches.resize(static_cast<size_t>(k));
  return matches;
}

std::vector<DatabaseMatch> SilhouetteDatabase::query_exhaustive(const std::array<uint8_t, kDescLength>& descriptor,
                                                                int k) const {
  std::vector<DatabaseMatch> matches(entries_.size());
  for (size_t i = 0; i < entries_.size(); ++i)
    matches[i] = {static_cast<int>(i), sad_to_pixels(sad(descriptor.data(), descriptors_.data() + i * kDescLength))};
  k = std::max(1, std::min<int>(k, static_cast<int>(matches.size())));
  std::partial_sort(matches.begin(), matches.begin() + k, matches.end(), [](const DatabaseMatch& a, const DatabaseMatch& b) {
    return a.distance < b.distance || (a.distance == b.distance && a.entry < b.entry);
  });
  matches.resize(static_cast<size_t>(k));
  return matches;
}

void SilhouetteDatabase::save(const std::filesystem::path& path) const {
  Writer w;
  w.put_bytes(kMagic, sizeof(kMagic));
  const std::string header = spec_to_json(spec_).dump();
  w.put(static_cast<uint32_t>(header.size()));
  w.put_bytes(header.data(), header.size());
  w.put(static_cast<uint32_t>(entries_.size()));
  for (const DatabaseEntry& e : entries_) {
    w.put(e.pose_id);
    w.put(e.family);
    w.put(e.view.yaw);
    w.put(e.view.elevation);
    put_vector3(w, e.pose.root_rotation);
    for (int i = 1; i < kPartCount; ++i) put_vector3(w, e.pose.joint_rotation[i]);
    w.put(e.pelvis_normalised[0]);
    w.put(e.pelvis_normalised[1]);
    w.put(e.extent_m);
    w.put_bytes(e.parts.data(), sizeof(PartRegion2D) * kPartCount);
  }
  w.put_bytes(descriptors_.data(), descriptors_.size());
  w.put_bytes(pca_mean_.data(), pca_mean_.size() * sizeof(float));
  w.put_bytes(pca_basis_.data(), pca_basis_.size() * sizeof(float));
  write_file_atomic(path, w.bytes());
}

SilhouetteDatabase SilhouetteDatabase::load(const std::filesystem::path& path) {
  const std::string bytes = read_file(path);
  const std::string origin = path.string();
  Reader r(bytes, origin);
  char magic[8];
  r.get_bytes(magic, sizeof(magic));
  if (std::memcmp(magic, kMagic, sizeof(kMagic)) != 0)
    throw FormatError(origin, "", "not a kagemusha silhouette database of this version (rebuild it with ./kagemusha build-db)");
  const uint32_t header_size = r.get<uint32_t>();
  std::string header(header_size, '\0');
  r.get_bytes(header.data(), header_size);
  SilhouetteDatabase db;
  try {
    const nlohmann::json j = nlohmann::json::parse(header);
    db.spec_.poses = j.at("poses").get<int>();
    db.spec_.yaws = j.at("yaws").get<int>();
    db.spec_.elevations_deg = j.at("elevations_deg").get<std::vector<double>>();
    db.spec_.seed = j.at("seed").get<uint32_t>();
    db.spec_.camera_distance = j.at("camera_distance").get<double>();
    db.spec_.body_height = j.at("body_height").get<double>();
  } catch (const nlohmann::json::exception& e) {
    throw FormatError(origin, "header", std::string("unreadable database header: ") + e.what());
  }
  db.shape_ = BodyShape::standard_adult(db.spec_.body_height);
  const uint32_t n = r.get<uint32_t>();
  db.entries_.resize(n);
  for (DatabaseEntry& e : db.entries_) {
    e.pose_id = r.get<uint32_t>();
    e.family = r.get<uint16_t>();
    e.view.yaw = r.get<float>();
    e.view.elevation = r.get<float>();
    e.pose.root_position = Eigen::Vector3d(0, 0, db.spec_.camera_distance);
    e.pose.root_rotation = get_vector3(r);
    for (int i = 1; i < kPartCount; ++i) e.pose.joint_rotation[i] = get_vector3(r);
    e.pelvis_normalised[0] = r.get<float>();
    e.pelvis_normalised[1] = r.get<float>();
    e.extent_m = r.get<float>();
    r.get_bytes(e.parts.data(), sizeof(PartRegion2D) * kPartCount);
  }
  db.descriptors_.resize(static_cast<size_t>(n) * kDescLength);
  r.get_bytes(db.descriptors_.data(), db.descriptors_.size());
  db.pca_mean_.resize(kPooledLength);
  db.pca_basis_.resize(static_cast<size_t>(kCoarseDims) * kPooledLength);
  r.get_bytes(db.pca_mean_.data(), db.pca_mean_.size() * sizeof(float));
  r.get_bytes(db.pca_basis_.data(), db.pca_basis_.size() * sizeof(float));
  if (!r.at_end()) throw FormatError(origin, "", "unexpected bytes after the database (rebuild it with ./kagemusha build-db)");
  db.codes_.resize(static_cast<size_t>(n) * kCoarseDims);
  for (size_t i = 0; i < n; ++i) {
    const auto code = db.coarse_code(db.descriptors_.data() + i * kDescLength);
    std::copy(code.begin(), code.end(), db.codes_.begin() + static_cast<std::ptrdiff_t>(i * kCoarseDims));
  }
  return db;
}

}  // namespace kagemusha
