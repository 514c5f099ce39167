#include "kagemusha/silhouette/contact_sheet.h"

#include <algorithm>
#include <cmath>

#include <opencv2/imgproc.hpp>

namespace kagemusha {
namespace {

cv::Mat render_tile(const ContactSheetTile& tile, int tile_height) {
  const double s = static_cast<double>(tile_height) / tile.frame.rows;
  const cv::Size size(std::max(1, static_cast<int>(std::lround(tile.frame.cols * s))), tile_height);
  cv::Mat out;
  cv::resize(tile.frame, out, size, 0, 0, cv::INTER_AREA);
  if (!tile.mask.empty()) {
    cv::Mat m;
    cv::resize(tile.mask, m, size, 0, 0, cv::INTER_NEAREST);
    cv::Mat tint(size, CV_8UC3, cv::Scalar(40, 40, 255));
    cv::Mat blended;
    cv::addWeighted(out, 0.55, tint, 0.45, 0, blended);
    blended.copyTo(out, m);
    std::vector<std::vector<cv::Point>> contours;
    cv::findContours(m, contours, cv::RETR_EXTERNAL, cv::CHAIN_APPROX_SIMPLE);
    cv::drawContours(out, contours, -1, cv::Scalar(0, 255, 255), 1, cv::LINE_AA);
  }
  const double font = std::max(0.35, tile_height / 600.0);
  cv::putText(out, tile.label, {6, static_cast<int>(18 * font / 0.5)}, cv::FONT_HERSHEY_SIMPLEX, font,
              cv::Scalar(0, 0, 0), 3, cv::LINE_AA);
  cv::putText(out, tile.label, {6, static_cast<int>(18 * font / 0.5)}, cv::FONT_HERSHEY_SIMPLEX, font,
              cv::Scalar(255, 255, 255), 1, cv::LINE_AA);
  return out;
}

}  // namespace

std::vector<int> contact_sheet_picks(int count, int tiles) {
  std::vector<int> picks;
  if (count <= 0 || tiles <= 0) return picks;
  if (tiles >= count) {
    for (int i = 0; i < count; ++i) picks.push_back(i);
    return picks;
  }
  for (int i = 0; i < tiles; ++i)
    picks.push_back(static_cast<int>(std::lround(i * (count - 1) / static_cast<double>(tiles - 1))));
  return picks;
}

cv::Mat make_contact_sheet(const std::vector<ContactSheetTile>& tiles, int columns, int tile_height) {
  if (tiles.empty()) return {};
  std::vector<cv::Mat> rendered;
  int tile_width = 0;
  for (const auto& t : tiles) {
    rendered.push_back(render_tile(t, tile_height));
    tile_width = std::max(tile_width, rendered.back().cols);
  }
  columns = std::max(1, std::min(columns, static_cast<int>(tiles.size())));
  const int rows = (static_cast<int>(tiles.size()) + columns - 1) / columns;
  const int gap = 4;
  cv::Mat sheet(rows * (tile_height + gap) + gap, columns * (tile_width + gap) + gap, CV_8UC3, cv::Scalar(32, 32, 32));
  for (size_t i = 0; i < rendered.size(); ++i) {
    const int r = static_cast<int>(i) / columns, c = static_cast<int>(i) % columns;
    rendered[i].copyTo(sheet(cv::Rect(gap + c * (tile_width + gap), gap + r * (tile_height + gap), rendered[i].cols,
                                      rendered[i].rows)));
  }
  return sheet;
}

}  // namespace kagemusha
