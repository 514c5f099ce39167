#include "kagemusha/initialise/centre_lines.h"

#include <algorithm>
#include <cmath>
#include <vector>

#include <Eigen/Eigenvalues>
#include <opencv2/imgproc.hpp>

namespace kagemusha {
namespace {

// Fraction of the way along the axis taken as the segment's ends: robust to
// stray pixels, yet close to the extent of a uniformly filled bar.
constexpr double kEndPercentile = 0.03;

struct Moments {
  std::vector<Eigen::Vector2d> points;
  int region_pixels = 0;
};

}  // namespace

cv::Mat nearest_part_labels(const cv::Mat& labels, double reach_px) {
  // Distance transform with per-pixel labels: every pixel learns its nearest
  // model pixel, whose part it then takes (within `reach_px`).
  cv::Mat background;
  cv::compare(labels, kNoPart, background, cv::CMP_EQ);
  cv::Mat distance, nearest;
  cv::distanceTransform(background, distance, nearest, cv::DIST_L2, cv::DIST_MASK_5, cv::DIST_LABEL_PIXEL);
  // Label k (1-based) is the k-th zero pixel of `background` in row-major order.
  std::vector<uint8_t> part_of_label(1, kNoPart);
  for (int r = 0; r < labels.rows; ++r) {
    const uint8_t* l = labels.ptr<uint8_t>(r);
    for (int c = 0; c < labels.cols; ++c)
      if (l[c] != kNoPart) part_of_label.push_back(l[c]);
  }
  cv::Mat owner(labels.size(), CV_8U);
  for (int r = 0; r < labels.rows; ++r) {
    const int* n = nearest.ptr<int>(r);
    const float* d = distance.ptr<float>(r);
    uint8_t* o = owner.ptr<uint8_t>(r);
    for (int c = 0; c < labels.cols; ++c) {
      const size_t k = static_cast<size_t>(std::max(0, n[c]));
      o[c] = (d[c] <= reach_px && k < part_of_label.size()) ? part_of_label[k] : kNoPart;
    }
  }
  return owner;
}

std::array<CentreLine, kPartCount> centre_lines(const cv::Mat& mask, const ModelImage& model,
                                                const CentreLineSettings& settings) {
  CV_Assert(mask.size() == model.labels.size() && mask.type() == CV_8U);
  // Each part's region is its whole projected hull, whatever lies in front of
  // it: when the model is right the person's pixels inside it are the whole
  // part and their axis is unbiased. Person pixels outside the model are
  // given to the nearest part, so a part the model placed a little off is
  // pulled toward the limb.
  const cv::Mat owner = nearest_part_labels(model.labels, settings.reach_px);
  std::array<Moments, kPartCount> parts;
  cv::Mat hull_mask(mask.size(), CV_8U, cv::Scalar(0));
  for (int i = 0; i < kPartCount; ++i) {
    const ProjectedPart& pp = model.parts[i];
    if (!pp.in_view || pp.hull.size() < 3) continue;
    std::vector<cv::Point> poly;
    for (const cv::Point2f& q : pp.hull) poly.emplace_back(cvRound(q.x * 16), cvRound(q.y * 16));
    const cv::Rect box = cv::boundingRect(pp.hull) & cv::Rect(0, 0, mask.cols, mask.rows);
    if (box.area() == 0) continue;
    hull_mask(box).setTo(0);
    cv::fillConvexPoly(hull_mask, poly, cv::Scalar(255), cv::LINE_8, 4);
    for (int r = box.y; r < box.y + box.height; ++r) {
      const uint8_t* h = hull_mask.ptr<uint8_t>(r);
      const uint8_t* m = mask.ptr<uint8_t>(r);
      for (int c = box.x; c < box.x + box.width; ++c) {
        if (!h[c]) continue;
        ++parts[i].region_pixels;
        if (m[c]) parts[i].points.emplace_back(c, r);
      }
    }
  }
  for (int r = 0; r < mask.rows; ++r) {
    const uint8_t* m = mask.ptr<uint8_t>(r);
    const uint8_t* l = model.labels.ptr<uint8_t>(r);
    const uint8_t* o = owner.ptr<uint8_t>(r);
    for (int c = 0; c < mask.cols; ++c)
      if (m[c] && l[c] == kNoPart && o[c] != kNoPart) parts[o[c]].points.emplace_back(c, r);
  }
  std::array<CentreLine, kPartCount> lines{};
  for (int i = 0; i < kPartCount; ++i) {
    const ProjectedPart& pp = model.parts[i];
    const Moments& mo = parts[i];
    // Only the part's own stretch of the silhouette's edge says where it is; a
    // forearm in front of the torso or behind it has none.
    const double visible_share = pp.exposed_outline;
    const int n = static_cast<int>(mo.points.size());
    if (!pp.in_view || visible_share < settings.min_visible_share || n < settings.min_pixels) continue;
    Eigen::Vector2d mean = Eigen::Vector2d::Zero();
    for (const auto& p : mo.points) mean += p;
    mean /= n;
    Eigen::Matrix2d cov = Eigen::Matrix2d::Zero();
    for (const auto& p : mo.points) cov += (p - mean) * (p - mean).transpose();
    cov /= n;
    const Eigen::SelfAdjointEigenSolver<Eigen::Matrix2d> eig(cov);
    Eigen::Vector2d axis = eig.eigenvectors().col(1);
    // Orient the axis from the joint toward the far end of the model's bone.
    if (axis.dot(pp.end_px - pp.joint_px) < 0) axis = -axis;
    std::vector<double> along(static_cast<size_t>(n));
    for (int k = 0; k < n; ++k) along[static_cast<size_t>(k)] = (mo.points[static_cast<size_t>(k)] - mean).dot(axis);
    const auto at = [&](double q) {
      const size_t idx = static_cast<size_t>(std::clamp(q * (n - 1), 0.0, double(n - 1)));
      std::nth_element(along.begin(), along.begin() + static_cast<std::ptrdiff_t>(idx), along.end());
      return along[idx];
    };
    const double lo = at(kEndPercentile), hi = at(1.0 - kEndPercentile);
    CentreLine& line = lines[i];
    line.start = mean + axis * lo;
    line.end = mean + axis * hi;
    line.pixels = n;
    // Confidence: the region is filled by the person, mostly unoccluded, and
    // the pixels form an elongated bar (a blob has no reliable axis).
    const double fill = static_cast<double>(n) / std::max(1, mo.region_pixels);
    const double l1 = eig.eigenvalues()[1], l0 = std::max(0.0, eig.eigenvalues()[0]);
    const double elongation = l1 > 0 ? 1.0 - std::sqrt(l0 / l1) : 0.0;
    line.confidence = std::clamp(fill * std::min(1.0, visible_share / 0.7) * (0.3 + 0.7 * elongation), 0.0, 1.0);
    line.valid = hi - lo > 2.0;
  }
  return lines;
}

bool segments_overlap(const Eigen::Vector2d& a0, const Eigen::Vector2d& a1, const Eigen::Vector2d& b0,
                      const Eigen::Vector2d& b1) {
  const auto foot_inside = [](const Eigen::Vector2d& p, const Eigen::Vector2d& s0, const Eigen::Vector2d& s1) {
    const Eigen::Vector2d d = s1 - s0;
    const double len2 = d.squaredNorm();
    if (len2 < 1e-12) return false;
    const double t = (p - s0).dot(d) / len2;
    return t >= 0.0 && t <= 1.0;
  };
  return foot_inside(a0, b0, b1) || foot_inside(a1, b0, b1) || foot_inside(b0, a0, a1) || foot_inside(b1, a0, a1);
}

}  // namespace kagemusha
