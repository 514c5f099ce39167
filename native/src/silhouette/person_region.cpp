#include "kagemusha/silhouette/person_region.h"

#include <algorithm>
#include <cmath>
#include <vector>

#include <opencv2/imgproc.hpp>

namespace kagemusha {

cv::Mat disc(int radius) {
  return cv::getStructuringElement(cv::MORPH_ELLIPSE, cv::Size(2 * radius + 1, 2 * radius + 1));
}

double mask_long_side(const cv::Mat& mask) {
  const cv::Rect box = cv::boundingRect(mask);
  return std::max(box.width, box.height);
}

namespace {

struct Component {
  int label = 0;
  cv::Rect box;
  double area = 0;
};

double gap_between(const cv::Rect& a, const cv::Rect& b) {
  const int dx = std::max({0, a.x - (b.x + b.width), b.x - (a.x + a.width)});
  const int dy = std::max({0, a.y - (b.y + b.height), b.y - (a.y + a.height)});
  return std::hypot(dx, dy);
}

// Favour the component that continues the previous frame's person; size breaks ties.
double continuity_score(const Component& c, const std::optional<cv::Rect>& previous) {
  if (!previous || previous->empty()) return c.area;
  const double overlap = (c.box & *previous).area();
  return overlap * 10.0 + c.area;
}

}  // namespace

cv::Mat clean_mask(const cv::Mat& binary, const RegionParams& params) {
  cv::Mat out;
  if (params.open_radius > 0)
    cv::morphologyEx(binary, out, cv::MORPH_OPEN, disc(params.open_radius));
  else
    out = binary.clone();
  if (params.close_radius > 0) cv::morphologyEx(out, out, cv::MORPH_CLOSE, disc(params.close_radius));
  return out;
}

void fill_holes(cv::Mat& mask) {
  // Flood the background from a one-pixel frame around the image; whatever
  // background it cannot reach is a hole.
  cv::Mat padded;
  cv::copyMakeBorder(mask, padded, 1, 1, 1, 1, cv::BORDER_CONSTANT, cv::Scalar(0));
  cv::floodFill(padded, cv::Point(0, 0), cv::Scalar(128));
  cv::Mat holes = padded(cv::Rect(1, 1, mask.cols, mask.rows)) == 0;
  mask.setTo(255, holes);
}

PersonSelection select_person(const cv::Mat& mask, const std::optional<cv::Rect>& previous_box,
                              const RegionParams& params) {
  PersonSelection result;
  result.mask = cv::Mat::zeros(mask.size(), CV_8U);
  cv::Mat labels, stats, centroids;
  const int n = cv::connectedComponentsWithStats(mask, labels, stats, centroids, 8, CV_32S);
  const double min_area = params.min_person_fraction * mask.total();
  std::vector<Component> components;
  for (int i = 1; i < n; ++i) {
    Component c{i,
                {stats.at<int>(i, cv::CC_STAT_LEFT), stats.at<int>(i, cv::CC_STAT_TOP),
                 stats.at<int>(i, cv::CC_STAT_WIDTH), stats.at<int>(i, cv::CC_STAT_HEIGHT)},
                static_cast<double>(stats.at<int>(i, cv::CC_STAT_AREA))};
    components.push_back(c);
  }
  auto best = std::max_element(components.begin(), components.end(), [&](const auto& a, const auto& b) {
    return continuity_score(a, previous_box) < continuity_score(b, previous_box);
  });
  if (best == components.end()) return result;

  // Pieces are attached by their distance to the main piece, relative to the
  // main piece's own size. Neither the reach nor the size grows with what is
  // attached, nor with last frame's box (which holds last frame's
  // attachments): otherwise a stray blob would widen the reach frame after
  // frame until a bystander is swallowed.
  const cv::Rect reach = best->box;
  const double body_size = std::max(best->box.height, best->box.width);
  std::vector<bool> kept(components.size(), false);
  kept[static_cast<size_t>(best - components.begin())] = true;
  cv::Rect box = best->box;
  double area = best->area;
  // Add every sizeable piece within reach of the person. The reach does not
  // grow with what is added, so a chain of blobs cannot walk off across the
  // floor.
  const double attach_px = params.attach_distance * body_size;
  const double seed_area = area;
  for (size_t i = 0; i < components.size(); ++i) {
    if (kept[i]) continue;
    const Component& c = components[i];
    if (gap_between(c.box, reach) <= attach_px && c.area >= params.attach_min_area * seed_area) {
      kept[i] = true;
      box |= c.box;
      area += c.area;
    }
  }
  if (area < min_area) return result;
  for (size_t i = 0; i < components.size(); ++i) {
    if (kept[i]) {
      result.mask.setTo(255, labels == components[i].label);
    } else if (components[i].area >= params.second_person_ratio * area && components[i].area >= min_area) {
      result.second_person = true;
    }
  }
  result.box = box;
  result.area = area;
  result.found = true;
  return result;
}

cv::Mat pieces_touching(const cv::Mat& pieces, const cv::Mat& anchor) {
  cv::Mat labels;
  const int n = cv::connectedComponents(pieces, labels, 8, CV_32S);
  std::vector<uchar> keep(static_cast<size_t>(n), 0);
  for (int y = 0; y < labels.rows; ++y) {
    const int* l = labels.ptr<int>(y);
    const uchar* a = anchor.ptr<uchar>(y);
    for (int x = 0; x < labels.cols; ++x)
      if (l[x] > 0 && a[x]) keep[static_cast<size_t>(l[x])] = 1;
  }
  cv::Mat out = cv::Mat::zeros(pieces.size(), CV_8U);
  for (int y = 0; y < labels.rows; ++y) {
    const int* l = labels.ptr<int>(y);
    uchar* o = out.ptr<uchar>(y);
    for (int x = 0; x < labels.cols; ++x)
      if (l[x] > 0 && keep[static_cast<size_t>(l[x])]) o[x] = 255;
  }
  return out;
}

}  // namespace kagemusha
