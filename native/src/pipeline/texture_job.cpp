#include "kagemusha/pipeline/texture_job.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <deque>
#include <optional>

#include <ImfRgbaFile.h>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "kagemusha/acquire/video_source.h"
#include "kagemusha/initialise/initial_pose.h"
#include "kagemusha/pipeline/take_update.h"
#include "kagemusha/silhouette/person_region.h"
#include "kagemusha/take/mesh_io.h"
#include "kagemusha/take/pose_json.h"
#include "kagemusha/take/take_io.h"
#include "kagemusha/texture/room_plate.h"
#include "kagemusha/util/atomic_file.h"
#include "kagemusha/util/errors.h"
#include "kagemusha/util/statistics.h"
#include "kagemusha/util/timing.h"

namespace kagemusha {
namespace fs = std::filesystem;
namespace {

float srgb_to_linear(float c) { return c <= 0.04045f ? c / 12.92f : std::pow((c + 0.055f) / 1.055f, 2.4f); }

void write_png(const fs::path& path, const cv::Mat& image) {
  std::vector<uchar> bytes;
  if (!cv::imencode(".png", image, bytes)) throw FileError("cannot encode " + path.string());
  write_file_atomic(path, std::string(bytes.begin(), bytes.end()));
}

// The posed mesh of one tracked frame, with that frame's image and mask.
struct FrameView {
  cv::Mat image, mask;
  std::vector<Eigen::Vector3f> positions, normals;
};

// The take's per-frame surfaces (surface_frames.kgsurf), when it has them:
// each frame's texture is gathered on the surface that frame has.
std::optional<FrameSurfaceOffsets> read_take_frame_surfaces(const Take& take, const fs::path& dir, const BodyMesh& mesh) {
  const nlohmann::json& record = take.body_model->at("mesh");
  if (!record.contains("frame_surfaces")) return std::nullopt;
  const fs::path path = dir / record.at("frame_surfaces").at("file").get<std::string>();
  FrameSurfaceOffsets s = read_frame_surfaces(path);
  if (!s.offsets.empty() && s.offsets.front().size() != mesh.positions.size())
    throw FormatError(path.string(), "",
                      "the per-frame surfaces are of another body mesh (" + std::to_string(s.offsets.front().size()) +
                          " vertices, the mesh has " + std::to_string(mesh.positions.size()) + "); track the take again");
  return s;
}

class FrameViews {
 public:
  FrameViews(const Take& take, const fs::path& take_dir, const BodyShape& shape, const BodyMesh& mesh)
      : take_(take), dir_(take_dir), shape_(shape), mesh_(mesh), video_(take.source.path),
        surfaces_(read_take_frame_surfaces(take, take_dir, mesh)) {}

  // The frame's image and its mask (empty without one), the mesh not posed:
  // all the room plate needs.
  void read_pixels(const TakeFrame& f, cv::Mat& image, cv::Mat& mask) {
    if (video_.position() != f.index) video_.seek(f.index);
    if (!video_.read(image))
      throw VideoError(take_.source.path + ": the video ends before frame " + std::to_string(f.index));
    mask = f.mask.empty() ? cv::Mat() : read_mask_png(dir_ / f.mask);
  }

  const FrameView& load(const TakeFrame& f) {
    read_pixels(f, view_.image, view_.mask);
    const BodyPose pose = pose_world_to_camera(pose_from_json(*f.pose, "tracked pose"), take_.camera);
    if (const std::vector<float>* offsets = surface_of(f.index))
      pose_body_mesh(shape_, mesh_, pose, *offsets, view_.positions, view_.normals);
    else
      pose_body_mesh(shape_, mesh_, pose, view_.positions, view_.normals);
    return view_;
  }
  bool per_frame_surfaces() const { return surfaces_.has_value(); }

 private:
  const std::vector<float>* surface_of(int frame) const {
    if (!surfaces_) return nullptr;
    const int k = frame - surfaces_->first_frame;
    return k >= 0 && k < static_cast<int>(surfaces_->offsets.size()) ? &surfaces_->offsets[static_cast<size_t>(k)]
                                                                      : nullptr;
  }

  const Take& take_;
  fs::path dir_;
  const BodyShape& shape_;
  const BodyMesh& mesh_;
  VideoSource video_;
  std::optional<FrameSurfaceOffsets> surfaces_;
  FrameView view_;
};

constexpr const char* kRoomPlateFile = "room_plate.png";
constexpr double kRoomPlateBytes = 256e6;   // memory the room plate's frames may hold
constexpr double kGuessedRoomWarning = 0.1;  // share of the room plate never seen that earns a warning
const std::string kRoomWarningPrefix = "texture: the person covers ";  // (a re-run replaces its own)

// Where per-frame texture `index` lives in the take (the manifest names the pattern, printf style).
constexpr const char* kFrameTexturePattern = "texture_frames/%06d.jpg";

std::string frame_texture_name(int index) {
  char name[32];
  std::snprintf(name, sizeof name, kFrameTexturePattern, index);
  return name;
}

// Per-frame textures (TextureJobOptions::frame_window) for every take frame
// from `first` to `last` (the tracked range: held-out frames get theirs from
// the frames around them), written into `dir`; returns how many. The window
// of sampled frames slides along, each frame sampled once.
int write_frame_textures(const TextureJobOptions& o, const Take& take, const std::vector<size_t>& use, int first,
                         int last, FrameViews& views, const BodyMesh& mesh, const CameraModel& camera,
                         const cv::Mat& clip_colour, const cv::Mat& clip_confidence, int clip_frames,
                         const cv::Mat& room, const fs::path& dir, const ProgressCallback& progress) {
  TextureSettings settings = o.texture;
  settings.size = o.frame_texture_size;
  if (o.frame_min_facing >= 0) settings.min_facing = o.frame_min_facing;
  TextureAccumulator window(mesh, settings);
  window.set_room(room);
  const cv::Size size(settings.size, settings.size);
  cv::Mat prior, prior_weight;
  cv::resize(clip_colour, prior, size, 0, 0, cv::INTER_AREA);
  cv::resize(clip_confidence, prior_weight, size, 0, 0, cv::INTER_AREA);
  prior_weight *= o.frame_prior / std::max(1, clip_frames);  // one average frame's weight, times frame_prior

  fs::create_directories(dir / "texture_frames");
  std::deque<std::pair<int, TextureSamples>> samples;
  size_t next = 0;
  int written = 0;
  for (const TakeFrame& record : take.frames) {
    const int f = record.index;
    if (f < first || f > last) continue;
    report_progress(progress, 0.5 + 0.45 * (f - first) / std::max(1, last - first + 1),
                    "per-frame textures, frame " + std::to_string(f));
    for (; next < use.size() && take.frames[use[next]].index <= f + o.frame_window; ++next) {
      const FrameView& v = views.load(take.frames[use[next]]);
      samples.emplace_back(take.frames[use[next]].index,
                           window.sample_frame(v.positions, v.normals, v.image, v.mask, camera));
    }
    while (!samples.empty() && samples.front().first < f - o.frame_window) samples.pop_front();
    window.clear();
    for (const auto& s : samples) window.add(s.second);
    cv::Mat bgr8;
    window.colour_with_prior(prior, prior_weight).convertTo(bgr8, CV_8UC3, 255.0);
    std::vector<uchar> bytes;
    if (!cv::imencode(".jpg", bgr8, bytes, {cv::IMWRITE_JPEG_QUALITY, o.frame_jpeg_quality}))
      throw FileError("cannot encode a per-frame texture");
    write_file_atomic(dir / frame_texture_name(f), std::string(bytes.begin(), bytes.end()));
    ++written;
  }
  return written;
}

// Every how many used frames the room plate takes one (0: no plate). It holds
// them until the end: at most ~256 MB of them (16 at 1080p, 7 at 4K, never
// fewer than 5 unless fewer are asked for).
size_t room_plate_step(const TextureJobOptions& o, const CameraModel& camera, size_t used) {
  if (!o.room_plate) return 0;
  if (o.room_plate_frames < 1) throw InputError("texture: the room plate needs at least one frame");
  const double frame_bytes = 4.0 * camera.width * camera.height;  // BGR + mask
  const size_t frames = static_cast<size_t>(std::clamp(static_cast<int>(kRoomPlateBytes / frame_bytes),
                                                       std::min(5, o.room_plate_frames), o.room_plate_frames));
  return std::max<size_t>(1, (used + frames - 1) / frames);
}

}  // namespace

nlohmann::json TextureJobReport::to_json() const {
  return {{"frames_used", frames_used}, {"frame_textures", frame_textures}, {"seen_share", seen_share},
          {"per_frame_surfaces", per_frame_surfaces}, {"room_plate_frames", room_plate_frames},
          {"room_never_free_share", room_never_free_share}, {"seconds", seconds}};
}

void write_texture_exr(const fs::path& path, const cv::Mat& bgr_linear) {
  const int w = bgr_linear.cols, h = bgr_linear.rows;
  std::vector<Imf::Rgba> pixels(static_cast<size_t>(w) * h);
  for (int y = 0; y < h; ++y)
    for (int x = 0; x < w; ++x) {
      const cv::Vec3f c = bgr_linear.at<cv::Vec3f>(y, x);
      pixels[static_cast<size_t>(y) * w + x] = Imf::Rgba(c[2], c[1], c[0], 1.0f);
    }
  const fs::path tmp = path.string() + ".tmp.exr";
  try {
    Imf::RgbaOutputFile file(tmp.c_str(), w, h, Imf::WRITE_RGBA);
    file.setFrameBuffer(pixels.data(), 1, static_cast<size_t>(w));
    file.writePixels(h);
  } catch (const std::exception& e) {
    fs::remove(tmp);
    throw FileError("cannot write " + path.string() + ": " + e.what());
  }
  fs::rename(tmp, path);
}

int frame_texture_size_for(double person_pixels) {
  int size = 512;
  while (size < 2048 && size < 5.0 * person_pixels) size *= 2;
  return size;
}

namespace {

// The median over a few of `use`'s frames of the longer side of the mask's
// bounding box, in pixels (0 when none has a mask).
double person_pixels(const Take& take, const fs::path& dir, const std::vector<size_t>& use) {
  std::vector<double> sides;
  const size_t step = std::max<size_t>(1, use.size() / 15);
  for (size_t k = 0; k < use.size(); k += step) {
    const TakeFrame& f = take.frames[use[k]];
    if (f.mask.empty()) continue;
    const double side = mask_long_side(read_mask_png(dir / f.mask));
    if (side > 0) sides.push_back(side);
  }
  return median(sides);
}

}  // namespace

TextureJobReport run_texture_job(const TextureJobOptions& options, const ProgressCallback& progress) {
  const auto t0 = Clock::now();
  TextureJobOptions o = options;
  if (o.stride < 1) throw InputError("texture: stride must be at least 1");
  Take take = read_take(o.take);
  if (!take.body_model || !take.body_model->contains("mesh"))
    throw InputError(o.take.string() + ": the take has no body mesh; run ./kagemusha track (or capture) first");
  const BodyShape shape = shape_from_json(*take.body_model, "body_model");
  const BodyMesh mesh = read_body_mesh(o.take / take.body_model->at("mesh").at("file").get<std::string>());
  const CameraModel camera = camera_frame_of(take.camera);
  TextureAccumulator first_pass(mesh, o.texture);

  std::vector<size_t> use;
  int tracked = 0, first_tracked = 0, last_tracked = 0;
  for (size_t i = 0; i < take.frames.size(); ++i) {
    const TakeFrame& f = take.frames[i];
    if (!f.pose || f.pose->value("source", "") != "flow") continue;
    if (tracked == 0) first_tracked = f.index;
    last_tracked = f.index;
    const bool held_out = o.hold_out_every > 0 && tracked % o.hold_out_every == 0;
    if (!held_out && tracked % o.stride == 0) use.push_back(i);
    ++tracked;
  }
  if (use.empty()) throw InputError(o.take.string() + ": no tracked frame to take textures from; run ./kagemusha track first");

  const bool auto_frame_size = o.frame_texture_size == 0;
  if (o.frame_window > 0 && auto_frame_size)
    o.frame_texture_size = frame_texture_size_for(person_pixels(take, o.take, use));
  if (o.frame_window > 0 && (o.frame_texture_size < 64 || o.frame_texture_size > 8192))
    throw InputError("texture: the per-frame texture size must be 64 to 8192 texels (or 0: from the person's size)");
  if (o.frame_jpeg_quality < 1 || o.frame_jpeg_quality > 100) throw InputError("texture: JPEG quality is 1 to 100");

  FrameViews views(take, o.take, shape, mesh);
  const bool robust = o.texture.robust_scale > 0;
  const double clip_span = o.frame_window > 0 ? 0.5 : 0.9;
  // The room plate comes first, from a few frames spread over the clip: the
  // samples that look like it then count less (TextureSettings::room_scale).
  RoomPlateBuilder room;
  const size_t room_step = room_plate_step(o, take.camera, use.size());
  for (size_t k = 0; room_step > 0 && k < use.size(); k += room_step) {
    cv::Mat image, mask;
    views.read_pixels(take.frames[use[k]], image, mask);
    if (!mask.empty()) room.add(image, mask);
  }
  std::optional<RoomPlate> plate;
  if (room.ready()) plate = room.build();
  const cv::Mat room_image = plate ? plate->image : cv::Mat();  // empty: no room weight
  first_pass.set_room(room_image);
  auto gather = [&](TextureAccumulator& into, double from, double span, const std::string& what) {
    for (size_t k = 0; k < use.size(); ++k) {
      const TakeFrame& f = take.frames[use[k]];
      report_progress(progress, from + span * static_cast<double>(k) / use.size(),
                      what + ", frame " + std::to_string(f.index));
      const FrameView& v = views.load(f);
      into.add_frame(v.positions, v.normals, v.image, v.mask, camera);
    }
  };
  gather(first_pass, 0.0, robust ? clip_span / 2 : clip_span, "texture");
  std::optional<TextureAccumulator> second_pass;
  if (robust) {
    // The same frames again, each sample weighed by its agreement with the first pass.
    second_pass.emplace(mesh, o.texture);
    second_pass->set_reference(first_pass.colour());
    second_pass->set_room(room_image);
    gather(*second_pass, clip_span / 2, clip_span / 2, "texture (robust pass)");
  }
  const TextureAccumulator& atlas = second_pass ? *second_pass : first_pass;
  const cv::Mat confidence = atlas.confidence(), charts = atlas.chart_mask();
  const cv::Mat filled = fill_unseen(atlas.colour(), confidence, charts);

  TextureJobReport rep;
  rep.frames_used = atlas.frames();
  rep.per_frame_surfaces = views.per_frame_surfaces();
  cv::Mat seen;
  cv::compare(confidence, 0.0, seen, cv::CMP_GT);
  cv::bitwise_and(seen, charts, seen);
  rep.seen_share = static_cast<double>(cv::countNonZero(seen)) / std::max(1, cv::countNonZero(charts));

  cv::Mat linear(filled.size(), CV_32FC3), preview, confidence8;
  for (int y = 0; y < filled.rows; ++y)
    for (int x = 0; x < filled.cols; ++x) {
      const cv::Vec3f c = filled.at<cv::Vec3f>(y, x);
      linear.at<cv::Vec3f>(y, x) = {srgb_to_linear(c[0]), srgb_to_linear(c[1]), srgb_to_linear(c[2])};
    }
  filled.convertTo(preview, CV_8UC3, 255.0);
  double top = 0.0;
  cv::minMaxLoc(confidence, nullptr, &top);
  confidence.convertTo(confidence8, CV_8U, top > 0 ? 255.0 / top : 0.0);

  nlohmann::json texture = {{"exr", "texture.exr"}, {"png", "texture.png"},
                            {"confidence", "texture_confidence.png"}, {"size", o.texture.size},
                            {"colour_space", "linear Rec.709 (EXR), sRGB (PNG)"}};
  if (o.frame_window > 0) {
    texture["frames"] = {{"pattern", kFrameTexturePattern}, {"first", first_tracked},
                         {"last", last_tracked}, {"size", o.frame_texture_size},
                         {"window", o.frame_window}, {"prior_frames", o.frame_prior}, {"colour_space", "sRGB"}};
  }
  take.body_model.value()["texture"] = texture;

  // Too few frames with a mask give no room: the take then has none, and
  // rendering over it says so.
  take.room.reset();
  take.drop_warnings(kRoomWarningPrefix);
  if (plate) {
    rep.room_plate_frames = plate->frames;
    rep.room_never_free_share = plate->never_free_share;
    if (plate->never_free_share > kGuessedRoomWarning)
      take.warnings.push_back(kRoomWarningPrefix + std::to_string(std::lround(100 * plate->never_free_share)) +
                              " % of the room in every frame used; that part of the room plate is guessed");
    take.room = nlohmann::json{{"plate", kRoomPlateFile}, {"frames", plate->frames},
                               {"never_free_share", plate->never_free_share}};
  }

  // The per-frame textures go to a folder beside the target first (the stage's
  // record then holds their count and time) and move into the new take whole.
  const fs::path target = o.output_take.empty() ? o.take : o.output_take;
  const fs::path frames_dir =
      fs::absolute(target).parent_path() / ("." + target.filename().string() + ".frames" + unique_suffix());
  struct RemoveOnExit {
    fs::path dir;
    ~RemoveOnExit() {
      std::error_code ignored;
      fs::remove_all(dir, ignored);
    }
  } cleanup{frames_dir};
  if (o.frame_window > 0)
    rep.frame_textures = write_frame_textures(o, take, use, first_tracked, last_tracked, views, mesh, camera, filled,
                                              confidence, atlas.frames(), room_image, frames_dir, progress);
  rep.seconds = seconds_since(t0);
  record_stage(take, "texture",
               {{"size", o.texture.size}, {"stride", o.stride}, {"hold_out_every", o.hold_out_every},
                {"min_facing", o.texture.min_facing}, {"robust_scale", o.texture.robust_scale},
                {"sharpness_floor", o.texture.sharpness_floor}, {"room_scale", o.texture.room_scale},
                {"frame_window", o.frame_window},
                {"frame_texture_size", o.frame_texture_size}, {"frame_texture_size_auto", auto_frame_size},
                {"frame_prior", o.frame_prior}, {"frame_min_facing", o.frame_min_facing},
                {"room_plate", o.room_plate}, {"room_plate_frames", o.room_plate_frames}},
               rep.seconds, rep.to_json());
  report_progress(progress, 0.95, "writing the textures");
  // An earlier run's per-frame textures (perhaps of another range) are not carried over.
  write_updated_take(o.take, target, take, {"texture_frames", kRoomPlateFile}, [&](const fs::path& staging) {
    if (plate) write_png(staging / kRoomPlateFile, plate->image);
    if (o.frame_window > 0) fs::rename(frames_dir / "texture_frames", staging / "texture_frames");
    write_texture_exr(staging / "texture.exr", linear);
    write_png(staging / "texture.png", preview);
    write_png(staging / "texture_confidence.png", confidence8);
  });
  report_progress(progress, 1.0, "texture done");
  return rep;
}

}  // namespace kagemusha
