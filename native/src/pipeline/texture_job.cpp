#include "kagemusha/pipeline/texture_job.h"

#include <optional>
#include <cmath>

#include <ImfRgbaFile.h>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "kagemusha/acquire/video_source.h"
#include "kagemusha/initialise/initial_pose.h"
#include "kagemusha/pipeline/take_update.h"
#include "kagemusha/take/mesh_io.h"
#include "kagemusha/take/pose_json.h"
#include "kagemusha/take/take_io.h"
#include "kagemusha/util/atomic_file.h"
#include "kagemusha/util/errors.h"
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

}  // namespace

nlohmann::json TextureJobReport::to_json() const {
  return {{"frames_used", frames_used}, {"seen_share", seen_share}, {"seconds", seconds}};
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

TextureJobReport run_texture_job(const TextureJobOptions& o, const ProgressCallback& progress) {
  const auto t0 = Clock::now();
  if (o.stride < 1) throw InputError("texture: stride must be at least 1");
  Take take = read_take(o.take);
  if (!take.body_model || !take.body_model->contains("mesh"))
    throw InputError(o.take.string() + ": the take has no body mesh; run ./kagemusha track (or capture) first");
  const BodyShape shape = shape_from_json(*take.body_model, "body_model");
  const BodyMesh mesh = read_body_mesh(o.take / take.body_model->at("mesh").at("file").get<std::string>());
  const CameraModel camera = camera_frame_of(take.camera);
  TextureAccumulator first_pass(mesh, o.texture);

  std::vector<size_t> use;
  int tracked = 0;
  for (size_t i = 0; i < take.frames.size(); ++i) {
    const TakeFrame& f = take.frames[i];
    if (!f.pose || f.pose->value("source", "") != "flow") continue;
    const bool held_out = o.hold_out_every > 0 && tracked % o.hold_out_every == 0;
    if (!held_out && tracked % o.stride == 0) use.push_back(i);
    ++tracked;
  }
  if (use.empty()) throw InputError(o.take.string() + ": no tracked frame to take textures from; run ./kagemusha track first");

  VideoSource video(take.source.path);
  const bool robust = o.texture.robust_scale > 0;
  auto gather = [&](TextureAccumulator& into, double from, double span, const std::string& what) {
    cv::Mat image;
    std::vector<Eigen::Vector3f> positions, normals;
    for (size_t k = 0; k < use.size(); ++k) {
      const TakeFrame& f = take.frames[use[k]];
      report_progress(progress, from + span * static_cast<double>(k) / use.size(),
                      what + ", frame " + std::to_string(f.index));
      if (video.position() != f.index) video.seek(f.index);
      if (!video.read(image))
        throw VideoError(take.source.path + ": the video ends before frame " + std::to_string(f.index));
      const cv::Mat mask = f.mask.empty() ? cv::Mat() : read_mask_png(o.take / f.mask);
      const BodyPose pose = pose_world_to_camera(pose_from_json(*f.pose, "tracked pose"), take.camera);
      pose_body_mesh(shape, mesh, pose, positions, normals);
      into.add_frame(positions, normals, image, mask, camera);
    }
  };
  gather(first_pass, 0.0, robust ? 0.45 : 0.9, "texture");
  std::optional<TextureAccumulator> second_pass;
  if (robust) {
    // The same frames again, each sample weighed by its agreement with the first pass.
    second_pass.emplace(mesh, o.texture);
    second_pass->set_reference(first_pass.colour());
    gather(*second_pass, 0.45, 0.45, "texture (robust pass)");
  }
  const TextureAccumulator& atlas = second_pass ? *second_pass : first_pass;
  const cv::Mat confidence = atlas.confidence(), charts = atlas.chart_mask();
  const cv::Mat filled = fill_unseen(atlas.colour(), confidence, charts);

  TextureJobReport rep;
  rep.frames_used = atlas.frames();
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

  take.body_model.value()["texture"] = {{"exr", "texture.exr"}, {"png", "texture.png"},
                                        {"confidence", "texture_confidence.png"}, {"size", o.texture.size},
                                        {"colour_space", "linear Rec.709 (EXR), sRGB (PNG)"}};
  rep.seconds = seconds_since(t0);
  record_stage(take, "texture",
               {{"size", o.texture.size}, {"stride", o.stride}, {"hold_out_every", o.hold_out_every},
                {"min_facing", o.texture.min_facing}, {"robust_scale", o.texture.robust_scale},
                {"sharpness_floor", o.texture.sharpness_floor}},
               rep.seconds, rep.to_json());
  report_progress(progress, 0.95, "writing the textures");
  write_updated_take(o.take, o.output_take.empty() ? o.take : o.output_take, take, [&](const fs::path& staging) {
    write_texture_exr(staging / "texture.exr", linear);
    write_png(staging / "texture.png", preview);
    write_png(staging / "texture_confidence.png", confidence8);
  });
  report_progress(progress, 1.0, "texture done");
  return rep;
}

}  // namespace kagemusha
