#pragma once
// Claim 1's textures: every texel of the body mesh's atlas (docs/body-mesh.md)
// gathers the colour it shows in the frames where it is visible, weighted by
// how squarely the surface faces the camera there, and keeps the weight as
// its confidence. Texels never seen are filled afterwards (fill_unseen):
// first from the body's symmetry (left and right limbs share a chart layout),
// then from their neighbours (inpainting within each part's tile), so no seam
// shows where charts meet.
#include <vector>

#include <opencv2/core.hpp>

#include "kagemusha/acquire/camera.h"
#include "kagemusha/model/body_mesh.h"

namespace kagemusha {

struct TextureSettings {
  int size = 1024;             // atlas width = height, texels
  double min_facing = 0.25;    // cos of the steepest view accepted
  double depth_tolerance = 0.02;  // metres behind the nearest surface still counted as seen
  // Robust gathering: a second pass over the frames weighs every sample by
  // how well it agrees with the first pass's colour, w / (1 + (r / scale)^2)
  // (r: RMS colour difference, 0..1), which keeps samples a small tracking
  // error put on the wrong spot (background, another body part) from
  // smearing the texture. 0 (default) = one plain weighted-mean pass: on the
  // ground-truth walk the second pass (0.08) changed held-out PSNR by
  // -0.05 dB at twice the time, as the error there is misplacement of whole
  // limbs, not stray samples.
  double robust_scale = 0.0;
  // Sharper views count more: each sample's weight grows with the image
  // gradient there (plus this floor), so a texel takes its detail from the
  // frames where it is least blurred.
  double sharpness_floor = 0.05;  // <= 0: no sharpness weighting
  // With the room behind the person known (set_room): a sample that looks
  // like the room at its pixel is probably the room - a mask that reaches
  // past the person, a limb a little off - and counts the less, the closer it
  // is: w * r^2 / (r^2 + scale^2), r the RMS colour difference (0..1). <= 0: off.
  // The texture stage sets the room plate it makes (texture_job.h). On the
  // shared recording (cam01's masks take in bits of the room) cam02-04 10.27
  // -> 10.39 dB (bench/double; 0.06 / 0.12 / 0.2: 10.38 / 10.40 / 10.40); the
  // ground-truth walk's held-out frames, whose masks are exact, 19.68 -> 19.65
  // dB in the mask, 24.01 -> 24.03 over the room (docs/body-mesh.md).
  double room_scale = 0.1;
  // A sample at the outline is a bilinear mix of four pixels, some of them
  // off the person: those are read as the person's colour next to them
  // (the ring just outside the mask recoloured from inside), so the atlas's
  // rim holds the person alone and the render's own edge blending does not
  // mix the background in a second time. The ground-truth walk's held-out
  // frames in the mask over the room: at 640x360 25.36 -> 25.71 dB (per-frame
  // atlases of 1024; 25.14 -> 25.48 at 512), at 1920x1080 26.02 -> 26.13. The
  // person's own outermost pixels recoloured too (1 / 2 px, at 512) lose:
  // 25.34 / 24.18 (docs/body-mesh.md).
  bool person_beyond_outline = true;
};

// One frame's contribution to an atlas: per texel the weighted colour sum and
// the weight (CV_32FC3, CV_32F). Kept apart so a moving window of frames can
// be summed without gathering each frame again.
struct TextureSamples {
  cv::Mat weighted_colour;
  cv::Mat weight;
};

class TextureAccumulator {
 public:
  TextureAccumulator(const BodyMesh& mesh, const TextureSettings& settings = {});

  // One frame: the mesh posed in the camera's frame (pose_body_mesh with a
  // camera-frame pose), the frame (BGR 8-bit), its person mask (0/255, may
  // be empty) and the camera (its own frame: R = I, t = 0).
  void add_frame(const std::vector<Eigen::Vector3f>& positions, const std::vector<Eigen::Vector3f>& normals,
                 const cv::Mat& image, const cv::Mat& mask, const CameraModel& camera);

  // What add_frame would add for that frame, without adding it.
  TextureSamples sample_frame(const std::vector<Eigen::Vector3f>& positions,
                              const std::vector<Eigen::Vector3f>& normals, const cv::Mat& image, const cv::Mat& mask,
                              const CameraModel& camera) const;
  void add(const TextureSamples& samples);
  // Forget everything added so far (the chart layout stays).
  void clear();

  // Agreement with `colour` (a first pass's colour(), CV_32FC3) weighs the
  // samples from now on (see TextureSettings::robust_scale).
  void set_reference(const cv::Mat& colour);
  // The room without the person (CV_8UC3, the frames' size; see room_scale;
  // empty: none). Weighs the samples only while room_scale > 0.
  void set_room(const cv::Mat& room_bgr);

  cv::Mat colour() const;      // CV_32FC3, BGR in 0..1 (the frames' encoding); black where unseen
  cv::Mat confidence() const;  // CV_32F, the summed weights (0: never seen)
  cv::Mat chart_mask() const;  // CV_8U, 255 where a texel belongs to some triangle
  // The colour gathered so far leaning on `prior` (CV_32FC3, e.g. the whole
  // clip's filled atlas resized to this size) with `prior_weight` per texel
  // (CV_32F, in this accumulator's weight units): texels seen little or not at
  // all take the prior's colour. For a moment's texture: this accumulator over
  // a few frames around it, the prior the clip's atlas. CV_32FC3, BGR 0..1.
  cv::Mat colour_with_prior(const cv::Mat& prior, const cv::Mat& prior_weight) const;
  int frames() const { return frames_; }

 private:
  const BodyMesh& mesh_;
  TextureSettings settings_;
  cv::Mat triangle_of_texel_;  // CV_32S, -1 outside every chart
  cv::Mat barycentric_;        // CV_32FC3
  cv::Mat sum_colour_, sum_weight_;
  cv::Mat reference_;          // CV_32FC3 or empty
  cv::Mat room_;               // CV_8UC3 or empty
  int frames_ = 0;
};

// Fill texels never seen: mirrored from the left/right twin part's tile where
// that was seen, then inpainted within each tile; returns the filled colour.
cv::Mat fill_unseen(const cv::Mat& colour, const cv::Mat& confidence, const cv::Mat& chart_mask,
                    const BodyMeshSpec& spec = {});

}  // namespace kagemusha
