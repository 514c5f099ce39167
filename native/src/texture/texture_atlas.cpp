#include "kagemusha/texture/texture_atlas.h"

#include <algorithm>
#include <cmath>

#include <opencv2/imgproc.hpp>
#include <opencv2/photo.hpp>

#include "kagemusha/model/rasterizer.h"
#include "kagemusha/util/errors.h"

namespace kagemusha {
namespace {

// Gradient magnitude of the frame's brightness (0..1 per pixel): how sharp the view is there.
cv::Mat gradient_magnitude(const cv::Mat& image) {
  cv::Mat grey, gx, gy, magnitude;
  cv::cvtColor(image, grey, cv::COLOR_BGR2GRAY);
  grey.convertTo(grey, CV_32F, 1.0 / 255.0);
  cv::Sobel(grey, gx, CV_32F, 1, 0, 3, 0.125);
  cv::Sobel(grey, gy, CV_32F, 0, 1, 3, 0.125);
  cv::magnitude(gx, gy, magnitude);
  return magnitude;
}

cv::Vec3f sample_bgr(const cv::Mat& image, float x, float y) {
  const int x0 = static_cast<int>(x), y0 = static_cast<int>(y);
  const float ax = x - x0, ay = y - y0;
  const cv::Vec3b p00 = image.at<cv::Vec3b>(y0, x0), p01 = image.at<cv::Vec3b>(y0, x0 + 1);
  const cv::Vec3b p10 = image.at<cv::Vec3b>(y0 + 1, x0), p11 = image.at<cv::Vec3b>(y0 + 1, x0 + 1);
  cv::Vec3f out;
  for (int k = 0; k < 3; ++k)
    out[k] = ((1 - ay) * ((1 - ax) * p00[k] + ax * p01[k]) + ay * ((1 - ax) * p10[k] + ax * p11[k])) / 255.0f;
  return out;
}

// The frame with the ring of pixels just outside the person's mask
// recoloured with the mean of their neighbours inside it, so a bilinear
// sample at the outline reads the person alone. Only the mask's bounding box
// (and one pixel round it) is touched.
cv::Mat person_colour_beyond_the_outline(const cv::Mat& image, const cv::Mat& mask) {
  const cv::Rect box = cv::boundingRect(mask);
  if (box.empty()) return image;
  const cv::Rect roi =
      cv::Rect(box.x - 1, box.y - 1, box.width + 2, box.height + 2) & cv::Rect(0, 0, image.cols, image.rows);
  cv::Mat inside, ring;
  cv::compare(mask(roi), 0, inside, cv::CMP_GT);
  cv::dilate(inside, ring, cv::getStructuringElement(cv::MORPH_RECT, {3, 3}));
  ring &= ~inside;
  cv::Mat colour, weight, sum, count;
  image(roi).convertTo(colour, CV_32FC3);
  colour.setTo(cv::Scalar::all(0), ~inside);
  inside.convertTo(weight, CV_32F, 1.0 / 255.0);
  cv::boxFilter(colour, sum, -1, {3, 3}, {-1, -1}, false);
  cv::boxFilter(weight, count, -1, {3, 3}, {-1, -1}, false);
  cv::Mat out = image.clone();
  for (int y = 0; y < roi.height; ++y)
    for (int x = 0; x < roi.width; ++x)
      if (ring.at<uint8_t>(y, x)) {
        const cv::Vec3f c = sum.at<cv::Vec3f>(y, x) / count.at<float>(y, x);
        out.at<cv::Vec3b>(roi.y + y, roi.x + x) = {cv::saturate_cast<uint8_t>(c[0]), cv::saturate_cast<uint8_t>(c[1]),
                                                   cv::saturate_cast<uint8_t>(c[2])};
      }
  return out;
}

}  // namespace

TextureAccumulator::TextureAccumulator(const BodyMesh& mesh, const TextureSettings& settings)
    : mesh_(mesh), settings_(settings) {
  if (settings.size < 64 || settings.size > 8192) throw InputError("texture: the atlas size must be 64 to 8192 texels");
  const int n = settings.size;
  triangle_of_texel_ = cv::Mat(n, n, CV_32S, cv::Scalar(-1));
  barycentric_ = cv::Mat(n, n, CV_32FC3, cv::Scalar::all(0));
  // Texel centres (x + 0.5, y + 0.5); UV v runs up, image rows down.
  for (size_t t = 0; t < mesh.triangles.size(); ++t) {
    std::array<Eigen::Vector2f, 3> uv;
    for (int c = 0; c < 3; ++c) uv[c] = {mesh.corner_uv[t][c].x() * n - 0.5f, (1.0f - mesh.corner_uv[t][c].y()) * n - 0.5f};
    const int x0 = std::max(0, static_cast<int>(std::floor(std::min({uv[0].x(), uv[1].x(), uv[2].x()}))));
    const int x1 = std::min(n - 1, static_cast<int>(std::ceil(std::max({uv[0].x(), uv[1].x(), uv[2].x()}))));
    const int y0 = std::max(0, static_cast<int>(std::floor(std::min({uv[0].y(), uv[1].y(), uv[2].y()}))));
    const int y1 = std::min(n - 1, static_cast<int>(std::ceil(std::max({uv[0].y(), uv[1].y(), uv[2].y()}))));
    for (int y = y0; y <= y1; ++y)
      for (int x = x0; x <= x1; ++x) {
        Eigen::Vector3f l;
        if (!triangle_barycentric({static_cast<float>(x), static_cast<float>(y)}, uv[0], uv[1], uv[2], l)) continue;
        if (l.minCoeff() < -1e-4f) continue;
        triangle_of_texel_.at<int>(y, x) = static_cast<int>(t);
        barycentric_.at<cv::Vec3f>(y, x) = {l[0], l[1], l[2]};
      }
  }
  sum_colour_ = cv::Mat(n, n, CV_32FC3, cv::Scalar::all(0));
  sum_weight_ = cv::Mat(n, n, CV_32F, cv::Scalar(0));
}

void TextureAccumulator::add_frame(const std::vector<Eigen::Vector3f>& positions,
                                   const std::vector<Eigen::Vector3f>& normals, const cv::Mat& image,
                                   const cv::Mat& mask, const CameraModel& camera) {
  add(sample_frame(positions, normals, image, mask, camera));
}

TextureSamples TextureAccumulator::sample_frame(const std::vector<Eigen::Vector3f>& positions,
                                                const std::vector<Eigen::Vector3f>& normals, const cv::Mat& image,
                                                const cv::Mat& mask, const CameraModel& camera) const {
  if (positions.size() != mesh_.positions.size() || normals.size() != positions.size())
    throw InputError("texture: the posed mesh does not match the body mesh");
  if (image.empty() || image.type() != CV_8UC3) throw InputError("texture: frames must be 8-bit BGR");
  const cv::Mat depth = render_mesh_depth(positions, mesh_.triangles, camera, image.size()).depth;
  // The sharpness too is read from the recoloured frame: at the outline the
  // step to the background would otherwise make the rim's samples count most.
  const cv::Mat pixels =
      settings_.person_beyond_outline && !mask.empty() ? person_colour_beyond_the_outline(image, mask) : image;
  const cv::Mat sharpness = settings_.sharpness_floor > 0 ? gradient_magnitude(pixels) : cv::Mat();
  const bool robust = !reference_.empty() && settings_.robust_scale > 0;
  const float inv_scale2 = robust ? static_cast<float>(1.0 / (settings_.robust_scale * settings_.robust_scale)) : 0.f;
  const bool use_room = !room_.empty() && settings_.room_scale > 0;
  if (use_room && room_.size() != image.size()) throw InputError("texture: the room is not the frame's size");
  const float room_scale2 = static_cast<float>(settings_.room_scale * settings_.room_scale);
  const int n = settings_.size;
  TextureSamples out{cv::Mat(n, n, CV_32FC3, cv::Scalar::all(0)), cv::Mat(n, n, CV_32F, cv::Scalar(0))};
  for (int y = 0; y < n; ++y)
    for (int x = 0; x < n; ++x) {
      const int t = triangle_of_texel_.at<int>(y, x);
      if (t < 0) continue;
      const cv::Vec3f l = barycentric_.at<cv::Vec3f>(y, x);
      const Eigen::Vector3i& tri = mesh_.triangles[static_cast<size_t>(t)];
      Eigen::Vector3f X = Eigen::Vector3f::Zero(), N = Eigen::Vector3f::Zero();
      for (int c = 0; c < 3; ++c) {
        X += l[c] * positions[tri[c]];
        N += l[c] * normals[tri[c]];
      }
      if (X.z() <= 0.05f) continue;
      const float facing = -N.normalized().dot(X.normalized());
      if (facing < settings_.min_facing) continue;
      const Eigen::Vector2f p = camera.project_camera_point(X.cast<double>()).cast<float>();
      if (!(p.x() >= 0 && p.y() >= 0 && p.x() < image.cols - 1 && p.y() < image.rows - 1)) continue;
      const int px = static_cast<int>(std::lround(p.x())), py = static_cast<int>(std::lround(p.y()));
      if (X.z() > depth.at<float>(py, px) + settings_.depth_tolerance) continue;  // hidden by a nearer surface
      if (!mask.empty() && mask.at<uint8_t>(py, px) == 0) continue;              // off the person
      const cv::Vec3f sample = sample_bgr(pixels, p.x(), p.y());
      float w = facing * facing;
      if (!sharpness.empty()) w *= static_cast<float>(settings_.sharpness_floor) + sharpness.at<float>(py, px);
      if (robust) {
        const cv::Vec3f d = sample - reference_.at<cv::Vec3f>(y, x);
        w /= 1.0f + d.dot(d) / 3.0f * inv_scale2;
      }
      if (use_room) {
        const cv::Vec3f d = sample - sample_bgr(room_, p.x(), p.y());
        const float r2 = d.dot(d) / 3.0f;
        w *= r2 / (r2 + room_scale2);
      }
      out.weighted_colour.at<cv::Vec3f>(y, x) = w * sample;
      out.weight.at<float>(y, x) = w;
    }
  return out;
}

void TextureAccumulator::add(const TextureSamples& samples) {
  if (samples.weight.size() != sum_weight_.size())
    throw InputError("texture: the samples are for an atlas of another size");
  sum_colour_ += samples.weighted_colour;
  sum_weight_ += samples.weight;
  ++frames_;
}

void TextureAccumulator::clear() {
  sum_colour_.setTo(cv::Scalar::all(0));
  sum_weight_.setTo(cv::Scalar(0));
  frames_ = 0;
}

void TextureAccumulator::set_reference(const cv::Mat& colour) {
  if (colour.size() != sum_colour_.size() || colour.type() != CV_32FC3)
    throw InputError("texture: the reference colour must be the atlas's size, CV_32FC3");
  reference_ = colour.clone();
}

void TextureAccumulator::set_room(const cv::Mat& room_bgr) {
  if (!room_bgr.empty() && room_bgr.type() != CV_8UC3) throw InputError("texture: the room must be 8-bit BGR");
  room_ = room_bgr.clone();
}

cv::Mat TextureAccumulator::colour() const {
  cv::Mat out(sum_colour_.size(), CV_32FC3, cv::Scalar::all(0));
  for (int y = 0; y < out.rows; ++y)
    for (int x = 0; x < out.cols; ++x) {
      const float w = sum_weight_.at<float>(y, x);
      if (w > 0) out.at<cv::Vec3f>(y, x) = sum_colour_.at<cv::Vec3f>(y, x) / w;
    }
  return out;
}

cv::Mat TextureAccumulator::colour_with_prior(const cv::Mat& prior, const cv::Mat& prior_weight) const {
  if (prior.size() != sum_colour_.size() || prior.type() != CV_32FC3 || prior_weight.size() != sum_colour_.size() ||
      prior_weight.type() != CV_32F)
    throw InputError("texture: the prior must be a CV_32FC3 colour and a CV_32F weight of the atlas's size");
  cv::Mat out(sum_colour_.size(), CV_32FC3);
  for (int y = 0; y < out.rows; ++y)
    for (int x = 0; x < out.cols; ++x) {
      const float p = std::max(prior_weight.at<float>(y, x), 1e-12f);
      out.at<cv::Vec3f>(y, x) = (sum_colour_.at<cv::Vec3f>(y, x) + p * prior.at<cv::Vec3f>(y, x)) /
                                (sum_weight_.at<float>(y, x) + p);
    }
  return out;
}

cv::Mat TextureAccumulator::confidence() const { return sum_weight_.clone(); }

cv::Mat TextureAccumulator::chart_mask() const {
  cv::Mat m;
  cv::compare(triangle_of_texel_, -1, m, cv::CMP_GT);
  return m;
}

cv::Mat fill_unseen(const cv::Mat& colour, const cv::Mat& confidence, const cv::Mat& chart_mask,
                    const BodyMeshSpec& spec) {
  const int n = colour.rows;
  cv::Mat out = colour.clone();
  cv::Mat known;
  cv::compare(confidence, 0.0, known, cv::CMP_GT);
  // Tile-local chart coordinates of a texel, and back (build_body_mesh's layout).
  const auto chart_u = [](double s) { return std::fmod(std::max(0.0, (s - 0.04) / 0.92 * 1.15), 1.0); };
  const auto tile_s = [](double u) { return 0.04 + 0.92 * (u / 1.15); };
  for (int i = 0; i < kPartCount; ++i) {
    const Part p = static_cast<Part>(i);
    const Eigen::Vector4f tile = atlas_tile(p, spec), twin = atlas_tile(mirror_of(p), spec);
    const int tx0 = static_cast<int>(tile[0] * n), tw = static_cast<int>(tile[2] * n);
    const int ty0 = static_cast<int>((1.0f - tile[1] - tile[3]) * n), th = static_cast<int>(tile[3] * n);
    const int mx0 = static_cast<int>(twin[0] * n), my0 = static_cast<int>((1.0f - twin[1] - twin[3]) * n);
    for (int y = ty0; y < ty0 + th; ++y)
      for (int x = tx0; x < tx0 + tw; ++x) {
        if (!chart_mask.at<uint8_t>(y, x) || known.at<uint8_t>(y, x)) continue;
        const double s = (x + 0.5 - tx0) / tw, u = chart_u(s);
        // (1) The left/right twin seen at the mirrored angle (x -> -x: u -> 1.5 - u),
        // (2) this part's own other side (the patent's point symmetry about the axis: u -> u + 0.5).
        struct Source {
          bool use;
          int x0, y0;
          double u;
        };
        const std::array<Source, 2> sources = {Source{mirror_of(p) != p, mx0, my0, std::fmod(1.5 - u, 1.0)},
                                               Source{true, tx0, ty0, std::fmod(u + 0.5, 1.0)}};
        for (const Source& src : sources) {
          if (!src.use) continue;
          const int sx = src.x0 + static_cast<int>(tile_s(src.u) * tw), sy = src.y0 + (y - ty0);
          if (sx < 0 || sx >= n || sy < 0 || sy >= n || !known.at<uint8_t>(sy, sx)) continue;
          out.at<cv::Vec3f>(y, x) = colour.at<cv::Vec3f>(sy, sx);
          break;
        }
      }
  }
  // (3) Everything still empty - unseen texels and the gutters between charts - from its
  // neighbours, tile by tile so no colour bleeds from one part into another.
  cv::Mat any(n, n, CV_8U, cv::Scalar(0));
  for (int y = 0; y < n; ++y)
    for (int x = 0; x < n; ++x) {
      const cv::Vec3f c = out.at<cv::Vec3f>(y, x);
      any.at<uint8_t>(y, x) = (known.at<uint8_t>(y, x) || c[0] + c[1] + c[2] > 0) ? 255 : 0;
    }
  cv::Mat bgr8;
  out.convertTo(bgr8, CV_8UC3, 255.0);
  for (int i = 0; i < kPartCount; ++i) {
    const Eigen::Vector4f tile = atlas_tile(static_cast<Part>(i), spec);
    const cv::Rect r(static_cast<int>(tile[0] * n), static_cast<int>((1.0f - tile[1] - tile[3]) * n),
                     static_cast<int>(tile[2] * n), static_cast<int>(tile[3] * n));
    cv::Mat hole;
    cv::bitwise_not(any(r), hole);
    const int holes = cv::countNonZero(hole);
    if (holes == 0 || holes == static_cast<int>(hole.total())) continue;
    cv::Mat patch;
    cv::inpaint(bgr8(r), hole, patch, 3, cv::INPAINT_TELEA);
    cv::Mat patch_f;
    patch.convertTo(patch_f, CV_32FC3, 1.0 / 255.0);
    patch_f.copyTo(out(r), hole);
  }
  return out;
}

}  // namespace kagemusha
