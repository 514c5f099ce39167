#include "kagemusha/model/rasterizer.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <numeric>
#include <vector>

#include <opencv2/imgproc.hpp>

namespace kagemusha {
namespace {

// Samples per part: enough for sub-pixel hulls at database resolution and
// within a pixel or two on a 1080p frame.
constexpr int kRings = 4;
constexpr int kPerRing = 16;

const std::array<std::vector<Eigen::Vector3d>, kPartCount>& samples_for(const BodyShape& shape) {
  // Samples depend only on the shape; cache the last shape per thread
  // because database builds render one shape thousands of times.
  thread_local BodyShape cached_shape;
  thread_local std::array<std::vector<Eigen::Vector3d>, kPartCount> cached;
  thread_local bool valid = false;
  bool same = valid && cached_shape.height == shape.height;
  for (int i = 0; same && i < kPartCount; ++i) {
    const PartShape& a = cached_shape.parts[i];
    const PartShape& b = shape.parts[i];
    same = a.length == b.length && a.radius_x == b.radius_x && a.radius_z == b.radius_z && a.taper == b.taper &&
           a.cap_start == b.cap_start && a.cap_end == b.cap_end &&
           cached_shape.rest_direction[i] == shape.rest_direction[i];
  }
  if (!same) {
    for (int i = 0; i < kPartCount; ++i)
      cached[i] = part_surface_samples(shape.parts[i], shape.rest_direction[i], kRings, kPerRing);
    cached_shape = shape;
    valid = true;
  }
  return cached;
}

// Walk each part's outline in about 1-pixel steps and count the steps that
// fall outside all other parts' hulls.
void measure_exposed_outlines(ModelImage& image) {
  for (int i = 0; i < kPartCount; ++i) {
    ProjectedPart& pp = image.parts[i];
    if (!pp.in_view || pp.hull.size() < 3) continue;
    int total = 0, exposed = 0;
    for (size_t k = 0; k < pp.hull.size(); ++k) {
      const cv::Point2f a = pp.hull[k], b = pp.hull[(k + 1) % pp.hull.size()];
      const int steps = std::max(1, static_cast<int>(std::ceil(cv::norm(b - a))));
      for (int s = 0; s < steps; ++s) {
        const cv::Point2f q = a + (b - a) * (static_cast<float>(s) / steps);
        bool inside_other = false;
        for (int j = 0; j < kPartCount && !inside_other; ++j) {
          const ProjectedPart& other = image.parts[j];
          if (j == i || !other.in_view || other.hull.size() < 3) continue;
          inside_other = cv::pointPolygonTest(other.hull, q, false) > 0;
        }
        ++total;
        exposed += !inside_other;
      }
    }
    pp.exposed_outline = total ? static_cast<double>(exposed) / total : 0.0;
  }
}

}  // namespace

cv::Mat ModelImage::mask() const {
  cv::Mat m;
  cv::compare(labels, kNoPart, m, cv::CMP_NE);
  return m;
}

ModelImage render_model(const BodyShape& shape, const Kinematics& kin, const CameraModel& camera,
                        bool measure_outlines) {
  ModelImage out;
  out.labels = cv::Mat(camera.height, camera.width, CV_8U, cv::Scalar(kNoPart));
  const auto& samples = samples_for(shape);
  std::array<std::vector<cv::Point>, kPartCount> hulls;
  std::vector<cv::Point> projected;
  constexpr int kSubpixel = 4;  // fillConvexPoly fractional bits
  for (int i = 0; i < kPartCount; ++i) {
    const PartFrame& f = kin.parts[i];
    ProjectedPart& pp = out.parts[i];
    projected.clear();
    pp.in_view = true;
    for (const Eigen::Vector3d& s : samples[i]) {
      const Eigen::Vector3d x = camera.R * (f.joint + f.rotation * s) + camera.t;
      if (x.z() < 0.05) {
        pp.in_view = false;
        break;
      }
      const Eigen::Vector2d uv = camera.project_camera_point(x);
      projected.emplace_back(static_cast<int>(std::lround(uv.x() * (1 << kSubpixel))),
                             static_cast<int>(std::lround(uv.y() * (1 << kSubpixel))));
    }
    const Eigen::Vector3d joint_cam = camera.R * f.joint + camera.t;
    const Eigen::Vector3d end_cam = camera.R * f.end + camera.t;
    pp.depth = 0.5 * (joint_cam.z() + end_cam.z());
    if (!pp.in_view) continue;
    pp.joint_px = camera.project_camera_point(joint_cam);
    pp.end_px = camera.project_camera_point(end_cam);
    cv::convexHull(projected, hulls[i]);
    pp.area_px = cv::contourArea(hulls[i]) / double(1 << (2 * kSubpixel));
  }
  std::array<int, kPartCount> order;
  std::iota(order.begin(), order.end(), 0);
  std::sort(order.begin(), order.end(), [&](int a, int b) { return out.parts[a].depth > out.parts[b].depth; });
  for (const int i : order)
    if (out.parts[i].in_view && hulls[i].size() >= 3)
      cv::fillConvexPoly(out.labels, hulls[i], cv::Scalar(i), cv::LINE_8, kSubpixel);
  // Visible pixels per part: one pass over the label image.
  std::array<int, 256> counts{};
  for (int r = 0; r < out.labels.rows; ++r) {
    const uint8_t* row = out.labels.ptr<uint8_t>(r);
    for (int c = 0; c < out.labels.cols; ++c) ++counts[row[c]];
  }
  for (int i = 0; i < kPartCount; ++i) {
    out.parts[i].visible_px = counts[i];
    for (const cv::Point& q : hulls[i])
      out.parts[i].hull.emplace_back(q.x / float(1 << kSubpixel), q.y / float(1 << kSubpixel));
  }
  if (measure_outlines) measure_exposed_outlines(out);
  return out;
}

bool triangle_barycentric(const Eigen::Vector2f& p, const Eigen::Vector2f& a, const Eigen::Vector2f& b,
                          const Eigen::Vector2f& c, Eigen::Vector3f& out) {
  const Eigen::Vector2f v0 = b - a, v1 = c - a, v2 = p - a;
  const float d = v0.x() * v1.y() - v1.x() * v0.y();
  if (std::abs(d) < 1e-12f) return false;
  const float l1 = (v2.x() * v1.y() - v1.x() * v2.y()) / d;
  const float l2 = (v0.x() * v2.y() - v2.x() * v0.y()) / d;
  out = {1.0f - l1 - l2, l1, l2};
  return true;
}

cv::Mat MeshImage::mask() const {
  cv::Mat m;
  cv::compare(depth, std::numeric_limits<float>::max(), m, cv::CMP_LT);
  return m;
}

MeshImage render_mesh_depth(const std::vector<Eigen::Vector3f>& positions, const std::vector<Eigen::Vector3i>& triangles,
                            const CameraModel& camera, cv::Size size) {
  MeshImage out;
  out.pixels.resize(positions.size());
  out.depths.resize(positions.size());
  for (size_t v = 0; v < positions.size(); ++v) {
    const bool in_front = positions[v].z() > 0.05f;
    out.depths[v] = in_front ? positions[v].z() : 0.0f;
    out.pixels[v] = in_front ? camera.project_camera_point(positions[v].cast<double>()).cast<float>()
                             : Eigen::Vector2f(-1e6f, -1e6f);
  }
  out.depth = cv::Mat(size, CV_32F, cv::Scalar(std::numeric_limits<float>::infinity()));
  for (const Eigen::Vector3i& t : triangles) {
    if (!(out.depths[t[0]] > 0 && out.depths[t[1]] > 0 && out.depths[t[2]] > 0)) continue;
    const Eigen::Vector2f &a = out.pixels[t[0]], &b = out.pixels[t[1]], &c = out.pixels[t[2]];
    const int x0 = std::max(0, static_cast<int>(std::floor(std::min({a.x(), b.x(), c.x()}))));
    const int x1 = std::min(size.width - 1, static_cast<int>(std::ceil(std::max({a.x(), b.x(), c.x()}))));
    const int y0 = std::max(0, static_cast<int>(std::floor(std::min({a.y(), b.y(), c.y()}))));
    const int y1 = std::min(size.height - 1, static_cast<int>(std::ceil(std::max({a.y(), b.y(), c.y()}))));
    for (int y = y0; y <= y1; ++y)
      for (int x = x0; x <= x1; ++x) {
        Eigen::Vector3f l;
        if (!triangle_barycentric({static_cast<float>(x), static_cast<float>(y)}, a, b, c, l)) continue;
        if (l.minCoeff() < -1e-4f) continue;
        const float z = l[0] * out.depths[t[0]] + l[1] * out.depths[t[1]] + l[2] * out.depths[t[2]];
        float& d = out.depth.at<float>(y, x);
        d = std::min(d, z);
      }
  }
  return out;
}

double mask_iou(const cv::Mat& a, const cv::Mat& b) {
  CV_Assert(a.size() == b.size() && a.type() == CV_8U && b.type() == CV_8U);
  long long inter = 0, uni = 0;
  for (int r = 0; r < a.rows; ++r) {
    const uint8_t* pa = a.ptr<uint8_t>(r);
    const uint8_t* pb = b.ptr<uint8_t>(r);
    for (int c = 0; c < a.cols; ++c) {
      const bool x = pa[c] != 0, y = pb[c] != 0;
      inter += x && y;
      uni += x || y;
    }
  }
  return uni == 0 ? 0.0 : static_cast<double>(inter) / static_cast<double>(uni);
}

}  // namespace kagemusha
