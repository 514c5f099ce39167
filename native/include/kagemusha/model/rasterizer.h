#pragma once
// A small, fast silhouette rasteriser for the body model: every part's solid
// is convex, so its image is the convex hull of its projected surface samples;
// parts are painted far to near so each pixel carries the nearest part's
// label. Used to build the silhouette database (thousands of renders) and to
// lay the matched pose's part regions over a frame.
#include <array>
#include <vector>

#include <opencv2/core.hpp>

#include "kagemusha/acquire/camera.h"
#include "kagemusha/model/body_model.h"

namespace kagemusha {

inline constexpr uint8_t kNoPart = 255;

struct ProjectedPart {
  bool in_view = false;            // every sample in front of the camera
  Eigen::Vector2d joint_px{0, 0};  // bone start and end in the image
  Eigen::Vector2d end_px{0, 0};
  double depth = 0.0;              // mean camera depth of the bone, metres
  double area_px = 0.0;            // area of the part's whole hull
  double visible_px = 0.0;         // pixels where it is the nearest part
  std::vector<cv::Point2f> hull;   // the part's whole outline (convex), pixels
  // Share of the outline that lies outside every other part: where the part
  // itself forms the body's silhouette edge (and so can be seen in a mask).
  double exposed_outline = 0.0;
};

struct ModelImage {
  cv::Mat labels;  // CV_8U, part index or kNoPart
  std::array<ProjectedPart, kPartCount> parts{};
  cv::Mat mask() const;  // CV_8U 0/255
};

// Render the model posed by `kin` (reference-frame coordinates, as seen by
// `camera`: x_cam = R x + t) into an image of the camera's size.
// `measure_outlines` fills ProjectedPart::exposed_outline (costs a little).
ModelImage render_model(const BodyShape& shape, const Kinematics& kin, const CameraModel& camera,
                        bool measure_outlines = true);

// Barycentric coordinates of p in the triangle (a, b, c); false if it is degenerate.
bool triangle_barycentric(const Eigen::Vector2f& p, const Eigen::Vector2f& a, const Eigen::Vector2f& b,
                          const Eigen::Vector2f& c, Eigen::Vector3f& out);

// A triangle mesh seen by a camera: each vertex's pixel and depth, and the
// nearest surface's depth per pixel (infinity where the mesh is not), which
// gives the mesh's silhouette and what of it is visible. Vertices closer than
// 5 cm to the camera's plane are left out (their pixel is far off-image).
struct MeshImage {
  std::vector<Eigen::Vector2f> pixels;
  std::vector<float> depths;  // camera z, metres
  cv::Mat depth;              // CV_32F, `size`
  cv::Mat mask() const;       // CV_8U 0/255 where the mesh is
};

// `positions` in the camera's own frame (R = I, t = 0); `size` the image's.
MeshImage render_mesh_depth(const std::vector<Eigen::Vector3f>& positions, const std::vector<Eigen::Vector3i>& triangles,
                            const CameraModel& camera, cv::Size size);

// Intersection over union of two 0/non-zero masks of the same size.
double mask_iou(const cv::Mat& a, const cv::Mat& b);

}  // namespace kagemusha
