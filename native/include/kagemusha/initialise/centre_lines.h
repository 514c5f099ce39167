#pragma once
// Centre lines (patent: "the principal axis of the silhouette inside each
// part's region"): the matched pose's parts are laid over the frame, and the
// person's pixels inside each part's visible region give a 2D segment.
#include <array>

#include <Eigen/Core>
#include <opencv2/core.hpp>

#include "kagemusha/model/rasterizer.h"

namespace kagemusha {

struct CentreLine {
  bool valid = false;
  Eigen::Vector2d start{0, 0};  // end nearer the part's joint, image pixels
  Eigen::Vector2d end{0, 0};
  double confidence = 0.0;       // 0..1
  int pixels = 0;                // person pixels the line was fitted to
};

struct CentreLineSettings {
  // A part must form at least this share of its outline on the body's
  // silhouette edge (a forearm in front of or behind the torso forms none) ...
  double min_visible_share = 0.3;
  // ... and this many person pixels in its region.
  int min_pixels = 12;
  // Person pixels up to this far outside the model join the nearest part.
  double reach_px = 12.0;
};

// Each pixel's nearest part of the rendered model (kNoPart beyond reach_px).
cv::Mat nearest_part_labels(const cv::Mat& labels, double reach_px);

// `mask` and `model` must have the same size.
std::array<CentreLine, kPartCount> centre_lines(const cv::Mat& mask, const ModelImage& model,
                                                const CentreLineSettings& settings = {});

// The patent's 2D overlap test: some endpoint of one segment projects inside
// the other segment (its foot lies between the other's endpoints).
bool segments_overlap(const Eigen::Vector2d& a0, const Eigen::Vector2d& a1, const Eigen::Vector2d& b0,
                      const Eigen::Vector2d& b1);

}  // namespace kagemusha
