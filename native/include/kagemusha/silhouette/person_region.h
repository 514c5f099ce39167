#pragma once
// From a noisy binary foreground to the person: morphological clean-up, hole
// filling, and the choice of the connected components that belong to the one
// person being followed (others — a passer-by, a prop that moved — are dropped).
#include <optional>

#include <opencv2/core.hpp>

namespace kagemusha {

struct RegionParams {
  int open_radius = 1;               // removes speckle noise (pixels at working resolution)
  int close_radius = 3;              // bridges small gaps inside the body
  double min_person_fraction = 0.004;// smallest person, as a fraction of the frame area
  double attach_distance = 0.18;     // parts within this fraction of the main piece's size are kept
  double attach_min_area = 0.02;     // ... if at least this fraction of the person's area
  double second_person_ratio = 0.35; // another component this large (vs the person) is a second person
};

struct PersonSelection {
  cv::Mat mask;                  // CV_8U 0/255, only the person's components
  cv::Rect box;                  // bounding box of `mask` (empty when no person)
  double area = 0.0;             // pixels
  bool found = false;
  bool second_person = false;    // a separate person-sized region was seen and dropped
};

// A filled disc of `radius` pixels as a structuring element (2 radius + 1 across).
cv::Mat disc(int radius);

// The longer side of a mask's bounding box in pixels (0 when it is empty): the
// person's size on screen.
double mask_long_side(const cv::Mat& mask);

// Opening then closing with elliptical structuring elements.
cv::Mat clean_mask(const cv::Mat& binary, const RegionParams& params);

// Fill holes fully enclosed by foreground (the background flood-filled from the border).
void fill_holes(cv::Mat& mask);

// The connected pieces (8-connected) of `pieces` (CV_8U, 0 / non-zero) that have at least one
// pixel where `anchor` (CV_8U, same size) is non-zero, as 0/255.
cv::Mat pieces_touching(const cv::Mat& pieces, const cv::Mat& anchor);

// Choose the person among the connected components of `mask`. With
// `previous_box` the component that overlaps it most wins (temporal
// consistency); without, the largest one.
PersonSelection select_person(const cv::Mat& mask, const std::optional<cv::Rect>& previous_box,
                              const RegionParams& params);

}  // namespace kagemusha
