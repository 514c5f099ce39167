#include "kagemusha/silhouette/background_model.h"

#include <algorithm>

#include <opencv2/imgproc.hpp>

#include "kagemusha/util/errors.h"

namespace kagemusha {
namespace {

// Lowest noise the classifier assumes: compression and sensor noise never go
// below a couple of grey levels, and a zero sigma would make every pixel
// foreground.
constexpr float kNoiseFloor = 2.5f;

void check_samples(const std::vector<cv::Mat>& frames, const char* what) {
  if (frames.empty()) throw InputError(std::string(what) + ": no frames to build a background from");
  for (const auto& f : frames) {
    if (f.type() != CV_8UC3) throw InputError(std::string(what) + ": frames must be 8-bit BGR");
    if (f.size() != frames.front().size())
      throw InputError(std::string(what) + ": all frames must have the same size (clean plate vs video size?)");
  }
}

// Comparators of Batcher's odd-even merge sort for `n` values (built for the
// next power of two; those that reach past n are left out, as if the missing
// values were +infinity): 191 for 31 values, where a transposition network
// needs 465.
std::vector<std::pair<int, int>> sorting_network(int n) {
  int size = 1;
  while (size < n) size <<= 1;
  std::vector<std::pair<int, int>> comparators;
  for (int p = 1; p < size; p <<= 1)
    for (int k = p; k >= 1; k >>= 1)
      for (int j = k % p; j + k < size; j += 2 * k)
        for (int i = 0; i < std::min(k, size - j - k); ++i)
          if ((i + j) / (2 * p) == (i + j + k) / (2 * p) && i + j + k < n) comparators.emplace_back(i + j, i + j + k);
  return comparators;
}

// Sorts the same-sized 8-bit images `values` element by element with whole-
// image min/max operations (vectorised by OpenCV); `low`, `high` are scratch.
void sort_elementwise(std::vector<cv::Mat>& values, const std::vector<std::pair<int, int>>& network, cv::Mat& low,
                      cv::Mat& high) {
  for (const auto& [i, j] : network) {
    cv::min(values[static_cast<size_t>(i)], values[static_cast<size_t>(j)], low);
    cv::max(values[static_cast<size_t>(i)], values[static_cast<size_t>(j)], high);
    std::swap(values[static_cast<size_t>(i)], low);
    std::swap(values[static_cast<size_t>(j)], high);
  }
}

// Per-pixel, per-channel median of 8-bit frames (the upper median for an even
// count) and, if `mad` is given, the median absolute deviation from it (per
// pixel, the largest of the three channels'), a strip of rows at a time: the
// sorting network over whole strips is several times faster than a selection
// per pixel, and gives exactly its result.
cv::Mat median_colour(const std::vector<cv::Mat>& frames, cv::Mat* mad = nullptr) {
  const int rows = frames[0].rows, n = static_cast<int>(frames.size());
  const std::vector<std::pair<int, int>> network = sorting_network(n);
  cv::Mat median(frames[0].size(), CV_8UC3);
  if (mad) mad->create(frames[0].size(), CV_8U);
  constexpr int kStrip = 8;
  cv::parallel_for_(cv::Range(0, (rows + kStrip - 1) / kStrip), [&](const cv::Range& strips) {
    std::vector<cv::Mat> sorted(static_cast<size_t>(n));
    cv::Mat low, high;
    for (int s = strips.start; s < strips.end; ++s) {
      const cv::Range strip(s * kStrip, std::min(rows, (s + 1) * kStrip));
      for (int i = 0; i < n; ++i) frames[static_cast<size_t>(i)].rowRange(strip).copyTo(sorted[static_cast<size_t>(i)]);
      sort_elementwise(sorted, network, low, high);
      const cv::Mat middle = sorted[static_cast<size_t>(n / 2)].clone();
      middle.copyTo(median.rowRange(strip));
      if (!mad) continue;
      for (int i = 0; i < n; ++i) {
        cv::absdiff(frames[static_cast<size_t>(i)].rowRange(strip), middle, sorted[static_cast<size_t>(i)]);
      }
      sort_elementwise(sorted, network, low, high);
      const cv::Mat deviation = sorted[static_cast<size_t>(n / 2)].reshape(1, middle.rows * middle.cols);
      cv::Mat widest;
      cv::reduce(deviation, widest, 1, cv::REDUCE_MAX);
      widest.reshape(1, middle.rows).copyTo(mad->rowRange(strip));
    }
  });
  return median;
}

// Median (CV_32FC3) and median absolute deviation as a noise level in grey
// levels (CV_32F; the largest channel's, never below the floor).
void median_and_mad(const std::vector<cv::Mat>& frames, cv::Mat& median, cv::Mat& noise) {
  cv::Mat mad;
  median_colour(frames, &mad).convertTo(median, CV_32FC3);
  // 1.4826 turns a MAD into a Gaussian standard deviation.
  mad.convertTo(noise, CV_32F, 1.4826);
  cv::max(noise, kNoiseFloor, noise);
}

}  // namespace

BackgroundModel BackgroundModel::from_plate(const std::vector<cv::Mat>& plate_frames) {
  check_samples(plate_frames, "clean plate");
  BackgroundModel model;
  model.clean_plate_ = true;
  if (plate_frames.size() == 1) {
    plate_frames[0].convertTo(model.colour_, CV_32FC3);
    model.noise_ = cv::Mat(plate_frames[0].size(), CV_32F, cv::Scalar(kNoiseFloor));
  } else {
    median_and_mad(plate_frames, model.colour_, model.noise_);
  }
  return model;
}

BackgroundModel BackgroundModel::from_median(const std::vector<cv::Mat>& samples) {
  check_samples(samples, "background");
  if (samples.size() < 5)
    throw InputError("a median background needs at least 5 frames; give a clean plate for shorter clips");
  BackgroundModel model;
  median_and_mad(samples, model.colour_, model.noise_);
  // The MAD of frames with a moving person overstates noise where the person
  // passed; cap it so those pixels still detect the person next time.
  cv::min(model.noise_, 12.0, model.noise_);
  return model;
}

BackgroundModel BackgroundModel::from_median_with_noise(const std::vector<cv::Mat>& samples,
                                                       const BackgroundModel& noise_source) {
  check_samples(samples, "background");
  BackgroundModel model;
  median_colour(samples).convertTo(model.colour_, CV_32FC3);
  cv::resize(noise_source.noise(), model.noise_, samples[0].size(), 0, 0, cv::INTER_LINEAR);
  return model;
}

void BackgroundModel::adapt(const cv::Mat& frame, const cv::Mat& foreground, float rate) {
  if (rate <= 0.f) return;
  CV_Assert(frame.size() == colour_.size() && foreground.size() == colour_.size() && frame.type() == CV_8UC3);
  // One pass per row (this runs on every frame of the fast path).
  cv::parallel_for_(cv::Range(0, colour_.rows), [&](const cv::Range& rows) {
    for (int y = rows.start; y < rows.end; ++y) {
      const auto* in = frame.ptr<cv::Vec3b>(y);
      const uchar* person = foreground.ptr<uchar>(y);
      auto* bg = colour_.ptr<cv::Vec3f>(y);
      for (int x = 0; x < colour_.cols; ++x) {
        if (person[x]) continue;
        for (int c = 0; c < 3; ++c) bg[x][c] += rate * (static_cast<float>(in[x][c]) - bg[x][c]);
      }
    }
  });
}

BackgroundModel BackgroundModel::resized(cv::Size size) const {
  BackgroundModel out = *this;
  if (size == colour_.size()) {
    out.colour_ = colour_.clone();
    out.noise_ = noise_.clone();
    return out;
  }
  const int interpolation = size.width < colour_.cols ? cv::INTER_AREA : cv::INTER_LINEAR;
  cv::resize(colour_, out.colour_, size, 0, 0, interpolation);
  cv::resize(noise_, out.noise_, size, 0, 0, interpolation);
  return out;
}

}  // namespace kagemusha
