#pragma once
// A second opinion on a segmented person from a network trained on people.
//
// The quality mode's outline comes from ISNet, a salient-object network: it
// draws edges well but misses what it does not find salient — a bare back
// seen from behind, a head under a cap, an arm against a pale wall
// (docs/segmenter.md). BlazePose's landmark network has a person-segmentation
// head, trained on people, that misses less of the body, but its outline is
// coarse (256 x 256 over a square 1.25 times the person) and it is wrong in
// places too. So it only adds, and only where the two disagree over a whole
// region, not along the edge: a region it calls person that the mask lacks
// and touches is added where it is thick (holds a disc of `min_radius`
// pixels, and within two radii of such a disc's centre); the slivers along the
// outline, where the two place the edge a few pixels apart, stay as the mask
// has them. (Taking out what it is sure is not the person was tried: it drops
// a treadmill piece the mask took in, but also real shoulders and heads where
// the network itself misses them — docs/silhouettes.md.)
#include <opencv2/core.hpp>

namespace kagemusha {

struct PersonCheck {
  cv::Mat mask;          // CV_8U 0/255, the corrected mask (holes the addition closed filled)
  int added_pixels = 0;  // person pixels the mask lacked
};

// The logit above which the network calls a pixel person (its logits span about -75..+25).
constexpr float kPersonLogit = 0.0f;

// `mask`: CV_8U (0 / non-zero), `person_logits`: CV_32F of the same size (the network's
// logits; outside its crop, very negative). Added regions must touch the mask.
PersonCheck check_person(const cv::Mat& mask, const cv::Mat& person_logits, int min_radius);

// The disc radius for a person whose box has this longer side: 1.5 % of it, at least 2 px
// (a forearm is about 4 % of the body's height across, so it is thick; a cable is not).
int person_check_radius(int box_long_side);

}  // namespace kagemusha
