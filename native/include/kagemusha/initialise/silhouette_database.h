#pragma once
// The patent's stored database of body-model silhouettes, each with the pose
// parameters that made it. A query silhouette is normalised for position and
// scale, described by a truncated signed distance map (so small misalignments
// cost little, like a chamfer distance), matched first on a PCA code (the
// coarse index) and then re-ranked on the full map.
#include <array>
#include <cstdint>
#include <filesystem>
#include <functional>
#include <string>
#include <vector>

#include <opencv2/core.hpp>

#include "kagemusha/model/body_model.h"

namespace kagemusha {

// Normalised frame: the silhouette's bounding box centred in a kNormSize
// square, its longer side scaled to kNormFill of it.
inline constexpr int kNormSize = 64;
inline constexpr double kNormFill = 0.9;
// Descriptor: the signed distance map pooled to kDescSize^2, int8 in pixels of
// the normalised frame times 8, truncated at +-kDescTruncate pixels.
inline constexpr int kDescSize = 32;
inline constexpr int kDescLength = kDescSize * kDescSize;
inline constexpr double kDescTruncate = 8.0;
inline constexpr int kCoarseDims = 32;

struct NormalisedSilhouette {
  cv::Mat mask;              // kNormSize^2 CV_8U 0/255
  cv::Rect2d box;            // the silhouette's box in the source image (pixels)
  double scale = 0.0;        // normalised pixels per source pixel
  // Source pixel -> normalised pixel: n = (p - box_centre) * scale + kNormSize/2.
  Eigen::Vector2d to_normalised(const Eigen::Vector2d& p) const;
  Eigen::Vector2d to_source(const Eigen::Vector2d& n) const;
};

// Throws InputError when the mask is empty.
NormalisedSilhouette normalise_silhouette(const cv::Mat& mask);
std::array<uint8_t, kDescLength> silhouette_descriptor(const cv::Mat& normalised_mask);

// One part's 2D region in the normalised frame: its bone from joint to end
// and the half-width of its hull across the bone; visible = share of the
// part's pixels not covered by nearer parts.
struct PartRegion2D {
  float joint[2] = {0, 0};
  float end[2] = {0, 0};
  float half_width = 0;
  float visible = 0;
};

// The view a database silhouette was rendered from: the body turned by yaw
// about its up axis (0 = facing the camera) and seen from `elevation` above.
struct DatabaseView {
  float yaw = 0;
  float elevation = 0;
};

struct DatabaseEntry {
  uint32_t pose_id = 0;            // index into the pose set (same pose, other views)
  uint16_t family = 0;             // pose family (see pose_family_name)
  DatabaseView view;
  BodyPose pose;                   // joints; root rotation = body -> virtual camera
  // Pelvis position in the normalised frame and the box's longer side in
  // metres at the pelvis depth: together they place the pose in a real camera.
  float pelvis_normalised[2] = {0, 0};
  float extent_m = 0;
  std::array<PartRegion2D, kPartCount> parts{};

  // The pose's own lean and sway (body -> upright body frame), without the view.
  Eigen::Matrix3d body_rotation() const;
};

// Body -> virtual camera rotation of a view (yaw 0: facing the camera).
Eigen::Matrix3d view_rotation(double yaw, double elevation);

struct DatabaseSpec {
  int poses = 400;              // pose set size; entries = poses x yaws x elevations
  int yaws = 24;                // yaw sweep, 360/yaws apart
  std::vector<double> elevations_deg = {0.0, 15.0, 30.0};
  uint32_t seed = 1;
  double camera_distance = 4.0;  // metres, virtual camera to pelvis
  double body_height = 1.70;
};

const char* pose_family_name(int family);
int pose_family_count();
// The pose set: walking, running, standing arm poses, bending, sitting,
// kneeling, crouching..., with seeded jitter. Reproducible from the seed.
std::vector<std::pair<int, BodyPose>> make_pose_set(int count, uint32_t seed);

struct DatabaseMatch {
  int entry = -1;
  double distance = 0.0;  // mean absolute difference of the distance maps, normalised pixels
};

class SilhouetteDatabase {
 public:
  using Progress = std::function<void(double fraction)>;
  static SilhouetteDatabase build(const DatabaseSpec& spec, const Progress& progress = {});
  static SilhouetteDatabase load(const std::filesystem::path& path);
  void save(const std::filesystem::path& path) const;  // atomic

  size_t size() const { return entries_.size(); }
  const DatabaseEntry& entry(size_t i) const { return entries_.at(i); }
  const DatabaseSpec& spec() const { return spec_; }
  const BodyShape& shape() const { return shape_; }

  // Best k entries for a normalised query; `shortlist` entries are kept by the
  // coarse index before exact re-ranking (0: a size-dependent default).
  std::vector<DatabaseMatch> query(const std::array<uint8_t, kDescLength>& descriptor, int k,
                                   int shortlist = 0) const;
  // Exhaustive exact ranking, for checking the coarse index.
  std::vector<DatabaseMatch> query_exhaustive(const std::array<uint8_t, kDescLength>& descriptor, int k) const;

 private:
  void build_index();
  std::array<float, kCoarseDims> coarse_code(const uint8_t* descriptor) const;

  DatabaseSpec spec_;
  BodyShape shape_;
  std::vector<DatabaseEntry> entries_;
  std::vector<uint8_t> descriptors_;  // entries x kDescLength
  // Coarse index: PCA of the descriptor pooled to 16x16 (256 dims) down to
  // kCoarseDims, fitted when the database is built and stored with it.
  std::vector<float> pca_mean_;        // 256
  std::vector<float> pca_basis_;       // kCoarseDims x 256
  std::vector<float> codes_;           // entries x kCoarseDims
};

}  // namespace kagemusha
