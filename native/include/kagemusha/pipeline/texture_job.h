#pragma once
// The texture stage over a tracked take: the body mesh posed by every tracked
// frame gathers its atlas from the video (texture/texture_atlas), unseen
// texels are filled, and the take gains texture.exr (linear, half float),
// texture.png (sRGB preview) and texture_confidence.png.
#include <filesystem>

#include <nlohmann/json.hpp>

#include "kagemusha/pipeline/progress.h"
#include "kagemusha/texture/texture_atlas.h"

namespace kagemusha {

struct TextureJobOptions {
  std::filesystem::path take;
  std::filesystem::path output_take;  // "" = replace the input take
  TextureSettings texture;
  int stride = 1;                     // every Nth tracked frame
  int hold_out_every = 0;             // > 0: leave every Nth tracked frame out (for checking)
  // Per-frame textures (body_model.texture.frames, docs/take-format.md): for
  // every frame of the tracked range, the atlas gathered from the tracked
  // frames within +-frame_window of it, leaning on the whole clip's atlas by
  // frame_prior average frames' worth, so the folds and shading of the moment
  // show and a tracking error that persists for a few frames lands its colour
  // where the model is then. On the ground-truth walk's held-out frames:
  // 13.69 -> 14.85 dB in the person's mask, 16.54 -> 19.29 dB where render
  // and person overlap (bench/double). The nearer the frames, the better their
  // colours land: since 2026-12-23 +-2 frames and a quarter frame's worth of
  // the clip's atlas instead of +-5 and one (held-out, in the mask: over the
  // room 23.30 -> 24.01 dB, over black 19.36 -> 19.68; the inner part's error
  // 14.4 -> 12.0 grey levels; +-3 / +-1: 23.86 / 23.98; docs/body-mesh.md).
  int frame_window = 2;               // <= 0: no per-frame textures
  // Texels per side of each per-frame atlas; 0: from the person's size in the
  // frames (frame_texture_size_for). A moment's texture at the size of a
  // person 186 px tall (the ground-truth walk at 640x360) is too coarse for the
  // same walk at 1920x1080 (557 px): held-out frames over the room 25.33 /
  // 25.83 / 26.02 dB in the mask at 512 / 1024 / 2048 (docs/body-mesh.md).
  int frame_texture_size = 0;
  // Since 2026-12-24 (session 23) a twentieth of a frame's worth, down from a
  // quarter, and samples down to a facing of 0.1 (the clip's atlas keeps
  // 0.25): a moment's atlas is only the source camera's now (render films
  // other cameras with the clip's atlas), where the frames around know best.
  // The walk's held-out frames at 640x360 over the room 25.71 -> 25.99 dB
  // (prior 0.1 / 0.05 / 0: 25.88 / 25.93 / 25.96 at facing 0.25), the real
  // recording's cam01 17.11 -> 17.30 (docs/body-mesh.md).
  double frame_prior = 0.05;
  // The steepest view (cos) a per-frame atlas takes samples from (the clip's
  // atlas keeps texture.min_facing). < 0: texture.min_facing.
  double frame_min_facing = 0.1;
  int frame_jpeg_quality = 90;
  // The room without the person (texture/room_plate.h), from up to
  // room_plate_frames of the frames used, spread over the clip (fewer for
  // frames above 1080p: they are held until the end, ~256 MB at most): the
  // source view's backdrop for re-filming an edited motion.
  bool room_plate = true;
  int room_plate_frames = 16;
};

struct TextureJobReport {
  int frames_used = 0;
  int frame_textures = 0;             // per-frame atlases written
  double seen_share = 0.0;            // chart texels seen in at least one frame
  bool per_frame_surfaces = false;    // gathered on each frame's own surface (surface_frames.kgsurf)
  int room_plate_frames = 0;          // frames the room plate was made from (0: none made)
  double room_never_free_share = 0.0; // share of the plate the person never left (inpainted)
  double seconds = 0.0;
  nlohmann::json to_json() const;
};

TextureJobReport run_texture_job(const TextureJobOptions& options, const ProgressCallback& progress);

// The per-frame atlas size for a person whose mask's longer side is
// `person_pixels` long: the power of two at or above 5 times that, 512 to
// 2048 texels (512 up to 102 px, 1024 up to 204, 2048 beyond). A part's tile
// is a quarter of the atlas's side and must hold the unrolled girth of the
// torso, some 0.6 of the person's height; the atlas at 2.5 times the height
// holds it at one texel a pixel, and the colours are then resampled twice
// (frame to texel, texel to render), which blurs them: at twice that the
// ground-truth walk at 640x360 (186 px) gains 0.3 dB over the room.
int frame_texture_size_for(double person_pixels);

// EXR through OpenEXR itself (OpenCV's EXR writer is off by default): linear
// RGB from a BGR float image, written atomically.
void write_texture_exr(const std::filesystem::path& path, const cv::Mat& bgr_linear);

}  // namespace kagemusha
