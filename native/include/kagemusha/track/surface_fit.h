#pragma once
// The person's own surface, fitted to the clip's silhouettes. The body mesh
// built from part solids (capsules, ellipsoids) misses wherever this person
// is fuller or slimmer - clothes, hair, the line of a shoulder - and every
// silhouette, texture and new view of the double pays for it. Given tracked
// poses and masks of many frames, every vertex moves along its normal so the
// posed mesh's outline agrees with the masks:
//  - in each frame, the vertices on the mesh's outer outline (the rim: normal
//    across the view ray, nothing of the mesh just beyond) look along the
//    outline's normal for the mask's edge; that distance, through the
//    projection, says how far the vertex should move;
//  - a vertex's moves from all frames are pooled by their median (a frame with
//    a limb mis-tracked is outvoted), and a smoothness term (the mesh's graph
//    Laplacian) carries them to the vertices never on an outline;
//  - a few rounds, as moving the surface changes its outline.
// Offsets are bounded, so a wrong mask cannot grow the body without limit.
#include <algorithm>
#include <functional>
#include <vector>

#include "kagemusha/acquire/camera.h"
#include "kagemusha/model/body_mesh.h"
#include "kagemusha/track/shape_refinement.h"

namespace kagemusha {

struct SurfaceFitSettings {
  int rounds = 3;
  double smoothness = 2.0;     // Laplacian weight; a vertex's measurements weigh at most 1
  double max_inward = 0.04;    // metres
  double max_outward = 0.10;   // metres (loose clothes, hair)
  double search_px = 24.0;     // how far along the outline's normal the mask's edge is looked for
  double rim_facing = 0.35;    // |cos(normal, view ray)| below which a vertex is on the rim
  int min_observations = 2;    // frames a vertex must be measured in for its median to count
};

struct SurfaceFit {
  BodyMesh mesh;               // the input mesh, vertices moved, normals renewed
  std::vector<float> offsets;  // metres along each vertex's bind-pose normal
  double iou_before = 0.0;     // pooled over the samples: the posed mesh's silhouettes against the masks
  double iou_after = 0.0;
  double measured_share = 0.0;  // vertices with a median of their own (the rest follow their neighbours)
  int frames = 0;               // samples fitted to
};

// `samples`' poses are in `camera`'s own frame (R = I, t = 0) and their masks
// at its size; samples whose person touches the image's edge still count (an
// outline's search that leaves the image is dropped).
SurfaceFit fit_surface_to_masks(const BodyShape& shape, const BodyMesh& mesh, const std::vector<ShapeSample>& samples,
                                const CameraModel& camera, const SurfaceFitSettings& settings = {});

// Per-frame surfaces. One surface for the whole clip cannot follow what
// changes from moment to moment: a sleeve that swings out, the trouser leg
// pressed against the shin in one step and loose in the next, a limb a few
// pixels off where the pose is. Each frame's own surface is the clip's fitted
// mesh fitted again to that frame's mask alone, within a few centimetres
// (a single mask says little, so the bounds are a few centimetres and every
// measurement counts), then smoothed over time so the surface does not flicker.
struct FrameSurfaceSettings {
  SurfaceFitSettings fit = per_frame_fit();
  // Gaussian over neighbouring frames, sigma in frames (0: none; negative:
  // the tracking stage's default, a thirtieth of a second: 2 frames at 60
  // fps). On the ground-truth walk at 60 fps, sigma 1 / 2 / 4 frames: held-out
  // mesh IoU 0.862 / 0.857 / 0.846, the surface's change between consecutive
  // frames 1.6 / 1.2 / 0.8 mm on average, 10.9 / 6.9 / 3.8 mm at the 99th
  // percentile (the flicker of the outline).
  double temporal_sigma = -1.0;
  double temporal_sigma_frames(double fps) const { return temporal_sigma >= 0 ? temporal_sigma : std::max(1.0, fps / 30.0); }

  // Ground-truth walk, held-out source-view frames rendered in Blender, PSNR
  // in the person's mask: smoothness 0.5 / 0.25 / 0.1 at +-3 cm 16.98 / 17.32
  // / 17.52 dB; 0.25 and 0.1 at +-4.5 cm 17.65 / 17.98; 0.25 at +-6 cm 17.80
  // (docs/body-mesh.md). The looser the fit, the more the outline follows each
  // mask's own noise: consecutive frames' surfaces differ by 9.2 mm at the 99th
  // percentile here, 6.9 at 0.5 and +-3 cm.
  // Two rounds, not three: the same held-out figure (17.99 dB) and source-view
  // fit (IoU 0.879 against 0.880) on the walk, 30 % less time on pose2sim.
  static SurfaceFitSettings per_frame_fit() {
    SurfaceFitSettings s;
    s.rounds = 2;
    s.smoothness = 0.1;
    s.max_inward = 0.045;
    s.max_outward = 0.045;
    s.min_observations = 1;  // one frame: one measurement per rim vertex
    return s;
  }

  // For the user's own mattes (`silhouettes --mattes`: a compositor's roto, a
  // keyer's output), which put the person's edge where it is: each frame's
  // surface follows its matte closely - +-8 cm, a sixth of the smoothness,
  // more of the outline's vertices counted as rim, a shorter search for the
  // edge, and smoothed over time by one frame only. What is loose above keeps
  // computed masks' noise out of the outline; a matte has little. On the
  // ground-truth walk (its exact mattes), held-out source-view frames in the
  // person's mask: over black 19.65 -> 22.1 dB, over the room 24.03 -> 25.3
  // (no smoothing over time: 23.0 / 25.0, but the surface then changes by
  // 35 mm between frames at the 99th percentile against 15; the sweep in
  // docs/body-mesh.md). On the shared recording's computed masks these
  // settings lose (held-out over the room 17.20 -> 17.03 dB).
  static FrameSurfaceSettings for_mattes() {
    FrameSurfaceSettings s;
    s.temporal_sigma = 1.0;
    s.fit.smoothness = 0.015;
    s.fit.max_inward = 0.08;
    s.fit.max_outward = 0.08;
    s.fit.rim_facing = 0.8;
    s.fit.search_px = 16.0;
    return s;
  }
};

// `settings.temporal_sigma` must be resolved (>= 0: temporal_sigma_frames).
// Frame i's sample comes from `sample_of(i)` (called from several threads,
// once per frame, so masks need not all be held at once); one with an empty
// mask has no surface of its own (offsets 0, left out of the temporal
// smoothing). Returns per frame the offsets (metres along `mesh`'s normals,
// on top of it) and the IoU the fits gained.
struct FrameSurfaces {
  std::vector<std::vector<float>> offsets;
  double iou_before = 0.0, iou_after = 0.0;  // mean over fitted frames, before the temporal smoothing
  int fitted = 0;
};
FrameSurfaces fit_frame_surfaces(const BodyShape& shape, const BodyMesh& mesh, size_t frames,
                                 const std::function<ShapeSample(size_t)>& sample_of, const CameraModel& camera,
                                 const FrameSurfaceSettings& settings = {},
                                 const std::function<void(size_t done)>& on_frame = nullptr);

// Offsets of consecutive frames smoothed over time (Gaussian, sigma in
// frames); frames flagged false in `fitted` neither count nor change.
void smooth_offsets_over_time(std::vector<std::vector<float>>& offsets, const std::vector<bool>& fitted, double sigma);

// The posed mesh's silhouette (CV_8U 0/255) at the camera's size.
// `offsets`, when given: one frame's surface (one per vertex, as FrameSurfaces).
cv::Mat body_mesh_silhouette(const BodyShape& shape, const BodyMesh& mesh, const BodyPose& pose,
                             const CameraModel& camera, const std::vector<float>* offsets = nullptr);

}  // namespace kagemusha
