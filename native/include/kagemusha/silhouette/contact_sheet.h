#pragma once
// A grid of frames with their masks drawn over them (tinted inside, outlined),
// for a person to check a whole clip at a glance.
#include <string>
#include <vector>

#include <opencv2/core.hpp>

namespace kagemusha {

struct ContactSheetTile {
  cv::Mat frame;   // BGR 8-bit
  cv::Mat mask;    // CV_8U 0/255, same size as frame (may be empty)
  std::string label;
};

// Tiles are scaled to `tile_height` pixels and laid out `columns` wide.
cv::Mat make_contact_sheet(const std::vector<ContactSheetTile>& tiles, int columns, int tile_height);

// Which frames of [0, count) a sheet of `tiles` shows: evenly spread, first and last included.
std::vector<int> contact_sheet_picks(int count, int tiles);

}  // namespace kagemusha
