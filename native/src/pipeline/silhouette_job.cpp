#include "kagemusha/pipeline/silhouette_job.h"
#include "kagemusha/util/timing.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <condition_variable>
#include <deque>
#include <functional>
#include <map>
#include <memory>
#include <mutex>
#include <thread>

#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "kagemusha/acquire/decoded_frame_reader.h"
#include "kagemusha/acquire/reference_frame_sampler.h"
#include "kagemusha/acquire/video_source.h"
#include "kagemusha/keypoints/keypoint_detector.h"
#include "kagemusha/silhouette/contact_sheet.h"
#include "kagemusha/silhouette/matte_import.h"
#include "kagemusha/silhouette/person_check.h"
#include "kagemusha/silhouette/segmenter.h"
#include "kagemusha/take/take_io.h"
#include "kagemusha/util/atomic_file.h"
#include "kagemusha/util/errors.h"
#include "kagemusha/util/hash.h"
#include "kagemusha/version.h"

namespace fs = std::filesystem;

namespace kagemusha {
namespace {


// Frames the mask pass may decode ahead while the background is still being
// sampled on the other core: about 192 MB of them (at 1080p 55 kept as
// decoded, 31 as BGR), never fewer than 4.
size_t lookahead_depth(double frame_bytes) {
  return static_cast<size_t>(std::clamp(192.0 * 1024 * 1024 / std::max(1.0, frame_bytes), 4.0, 64.0));
}

// Decodes frames on its own thread into a short queue, so decoding and mask
// extraction overlap on two cores. `prepare`, if given, also runs on that
// thread for every frame (e.g. shrinking it to the working size), which
// moves per-frame work off the thread that extracts the masks.
class FrameProducer {
 public:
  using Prepare = std::function<cv::Mat(const cv::Mat&)>;
  FrameProducer(VideoSource& video, FrameRange range, Prepare prepare = nullptr, size_t depth = 4)
      : video_(&video), range_(range), prepare_(std::move(prepare)), depth_(std::max<size_t>(1, depth)) {
    video_->seek(range_.begin);
    thread_ = std::thread([this] { run(); });
  }
  // The fast path's frames: kept as decoded (YUV 4:2:0, half the bytes of
  // BGR; see DecodedFrameReader) with their working-size image made on this
  // thread, and next() handing out no full frame; or, for a file the direct
  // reader cannot serve (rotated video; KAGEMUSHA_NO_FAST_SAMPLER=1),
  // VideoSource's BGR frames. The file is opened on the producer's thread,
  // so the caller goes on at once. About 192 MB of frames are kept ahead.
  FrameProducer(fs::path path, FrameRange range, cv::Size frame_size, cv::Size work)
      : path_(std::move(path)), frame_size_(frame_size), work_(work), range_(range) {
    thread_ = std::thread([this] { run(); });
  }
  ~FrameProducer() {
    {
      std::lock_guard<std::mutex> lock(mutex_);
      stop_ = true;
    }
    changed_.notify_all();
    thread_.join();
  }
  // Next frame in order (and what `prepare` made of it); false at the end.
  // Rethrows a decoding error.
  bool next(cv::Mat& frame, cv::Mat* prepared = nullptr, DecodedFrame* decoded = nullptr) {
    std::unique_lock<std::mutex> lock(mutex_);
    changed_.wait(lock, [this] { return !queue_.empty() || done_; });
    if (queue_.empty()) {
      if (error_) std::rethrow_exception(error_);
      return false;
    }
    frame = std::move(queue_.front().frame);
    if (prepared) *prepared = std::move(queue_.front().prepared);
    if (decoded) *decoded = std::move(queue_.front().decoded);
    queue_.pop_front();
    changed_.notify_all();
    return true;
  }
  // Hands a frame the caller is done with back for the next decode to fill:
  // a fresh 1080p buffer per frame costs page faults and zeroing in the
  // kernel (about a tenth of the fast mode's time, when it still read BGR
  // frames; the full-frame loop of the other modes uses it now). Taken only
  // when nothing else still refers to its pixels.
  void recycle(cv::Mat&& frame) {
    if (!frame.u || frame.u->refcount != 1 || !frame.isContinuous()) return;
    std::lock_guard<std::mutex> lock(mutex_);
    if (spare_.size() < 2) spare_.push_back(std::move(frame));
  }

 private:
  struct Item {
    cv::Mat frame, prepared;
    DecodedFrame decoded;
  };
  bool read(Item& item) {
    if (reader_) {
      if (!reader_->next(item.decoded)) return false;
      converter_.whole(item.decoded, work_, item.prepared);
      return true;
    }
    if (!video_->read(item.frame)) return false;
    if (prepare_) item.prepared = prepare_(item.frame);
    return true;
  }
  // The fast path's reader, chosen on this thread (see the constructor);
  // what it sets is used on this thread only.
  void open_fast_path() {
    const double working_bytes = 3.0 * work_.area();
    if (!std::getenv("KAGEMUSHA_NO_FAST_SAMPLER")) reader_ = DecodedFrameReader::open(path_, range_);
    if (reader_) {
      depth_ = lookahead_depth(1.5 * frame_size_.area() + working_bytes);
      return;
    }
    own_video_.emplace(path_);
    own_video_->seek(range_.begin);
    video_ = &*own_video_;
    const cv::Size work = work_;
    prepare_ = [work](const cv::Mat& f) { return to_working_size(f, work); };
    depth_ = lookahead_depth(3.0 * frame_size_.area() + working_bytes);
  }
  void run() {
    try {
      if (!path_.empty()) open_fast_path();
      for (int i = range_.begin; i < range_.end; ++i) {
        Item item;
        {
          std::lock_guard<std::mutex> lock(mutex_);
          if (!spare_.empty()) {
            item.frame = std::move(spare_.back());
            spare_.pop_back();
          }
        }
        if (!read(item)) break;
        std::unique_lock<std::mutex> lock(mutex_);
        changed_.wait(lock, [this] { return queue_.size() < depth_ || stop_; });
        if (stop_) return;
        queue_.push_back(std::move(item));
        changed_.notify_all();
      }
    } catch (...) {
      std::lock_guard<std::mutex> lock(mutex_);
      error_ = std::current_exception();
    }
    std::lock_guard<std::mutex> lock(mutex_);
    done_ = true;
    changed_.notify_all();
  }

  fs::path path_;  // the fast path's file (see open_fast_path)
  cv::Size frame_size_;
  std::optional<VideoSource> own_video_;
  VideoSource* video_ = nullptr;
  std::unique_ptr<DecodedFrameReader> reader_;
  BgrConverter converter_;  // the decoding thread's
  cv::Size work_;
  FrameRange range_;
  Prepare prepare_;
  size_t depth_ = 4;
  std::thread thread_;
  std::mutex mutex_;
  std::condition_variable changed_;
  std::deque<Item> queue_;
  std::vector<cv::Mat> spare_;  // frames handed back by the caller
  bool done_ = false, stop_ = false;
  std::exception_ptr error_;
};

// Makes and writes mask PNGs on its own thread, so the extraction thread goes
// on with the next frame: a job may be just the mask to encode, or the whole
// full-resolution half of the extraction (SilhouetteExtractor::outline).
// Errors surface on the next write() or at finish().
class MaskWriter {
 public:
  // Returns the mask to write; runs on the writer's thread with its converter.
  using MaskJob = std::function<cv::Mat(BgrConverter&)>;
  MaskWriter() : thread_([this] { run(); }) {}
  ~MaskWriter() {
    {
      std::lock_guard<std::mutex> lock(mutex_);
      closing_ = true;
    }
    changed_.notify_all();
    thread_.join();
  }
  void write(fs::path path, cv::Mat mask) {
    write(std::move(path), [mask](BgrConverter&) { return mask; });
  }
  void write(fs::path path, MaskJob job) {
    std::unique_lock<std::mutex> lock(mutex_);
    changed_.wait(lock, [this] { return queue_.size() < kDepth || error_; });
    if (error_) std::rethrow_exception(error_);
    queue_.push_back({std::move(path), std::move(job)});
    changed_.notify_all();
  }
  // Waits until every queued mask is on disk; rethrows the first error.
  void finish() {
    std::unique_lock<std::mutex> lock(mutex_);
    changed_.wait(lock, [this] { return (queue_.empty() && !busy_) || error_; });
    if (error_) std::rethrow_exception(error_);
  }

 private:
  void run() {
    std::unique_lock<std::mutex> lock(mutex_);
    for (;;) {
      changed_.wait(lock, [this] { return !queue_.empty() || closing_; });
      if (queue_.empty()) return;
      auto [path, job] = std::move(queue_.front());
      queue_.pop_front();
      busy_ = true;
      lock.unlock();
      std::exception_ptr failure;
      try {
        write_mask_png(path, job(converter_));
      } catch (...) {
        failure = std::current_exception();
      }
      lock.lock();
      busy_ = false;
      if (failure && !error_) error_ = failure;
      changed_.notify_all();
    }
  }

  static constexpr size_t kDepth = 8;
  std::mutex mutex_;
  std::condition_variable changed_;
  std::deque<std::pair<fs::path, MaskJob>> queue_;
  BgrConverter converter_;  // this thread's
  bool busy_ = false, closing_ = false;
  std::exception_ptr error_;
  std::thread thread_;  // last: starts after the members it uses exist
};

// Settings for locating the person quickly on single frames (mode decision,
// key frames): no boundary refinement, no background adaptation between them.
SilhouetteParams probe_params(const SilhouetteParams& params) {
  SilhouetteParams probe = params;
  probe.refine_boundary = false;
  probe.adapt_rate = 0;
  return probe;
}

bool is_image_file(const fs::path& p) {
  std::string e = p.extension().string();
  std::transform(e.begin(), e.end(), e.begin(), [](unsigned char c) { return static_cast<char>(std::tolower(c)); });
  return e == ".png" || e == ".jpg" || e == ".jpeg" || e == ".tif" || e == ".tiff" || e == ".bmp" || e == ".exr";
}

// Call `use(k, frame)` for the k-th of `picks` (offsets into `range`, in
// order), decoding in one sequential pass: seeking in long-GOP video costs more
// than decoding through, and frames in between are only grabbed, not converted.
void for_each_pick(VideoSource& video, FrameRange range, const std::vector<int>& picks,
                   const std::function<void(size_t, const cv::Mat&)>& use) {
  video.seek(range.begin);
  size_t next = 0;
  cv::Mat frame;
  for (int i = 0; i < range.size() && next < picks.size(); ++i) {
    if (i != picks[next]) {
      if (!video.skip()) break;
      continue;
    }
    if (!video.read(frame)) break;
    use(next++, frame);
  }
}

// Frames spread evenly over `range`, full size.
std::vector<cv::Mat> sample_frames(VideoSource& video, FrameRange range, int wanted) {
  std::vector<cv::Mat> samples;
  for_each_pick(video, range, contact_sheet_picks(range.size(), std::max(1, wanted)),
                [&](size_t, const cv::Mat& frame) { samples.push_back(frame.clone()); });
  return samples;
}

std::vector<cv::Mat> load_clean_plate(const fs::path& path, cv::Size frame_size, int max_frames) {
  if (!fs::exists(path)) throw FileError("clean plate '" + path.string() + "' does not exist");
  std::vector<cv::Mat> frames;
  if (is_image_file(path)) {
    cv::Mat plate = cv::imread(path.string(), cv::IMREAD_COLOR);
    if (plate.empty()) throw FormatError(path.string(), "", "clean plate is not a readable image");
    frames.push_back(plate);
  } else {
    VideoSource plate_video(path);
    frames = sample_frames(plate_video, FrameRange{0, plate_video.info().frame_count}, max_frames);
  }
  if (frames[0].size() != frame_size)
    throw InputError("clean plate '" + path.string() + "' is " + std::to_string(frames[0].cols) + "x" +
                     std::to_string(frames[0].rows) + " but the video is " + std::to_string(frame_size.width) + "x" +
                     std::to_string(frame_size.height) + ": it must come from the same camera and resolution");
  return frames;
}

// Samples for the temporal median at two resolutions: every sample at the
// working size (what classifies pixels), a few at full size (only the
// boundary band and the mode decision read them). Memory stays small even for
// 8K footage, and the median of a 1080p clip takes a fraction of a second.
struct BackgroundSamples {
  std::vector<cv::Mat> working;
  std::vector<cv::Mat> full;
};

// The samples come from the fast reference-frame reader where it can serve
// the file (a median needs frames spread over the clip, not exact ones), else
// from a sequential pass of the video reader.
BackgroundSamples sample_background(VideoSource& video, FrameRange range, int wanted, cv::Size work, int full_wanted) {
  const std::vector<int> picks = contact_sheet_picks(range.size(), std::max(1, wanted));
  const std::vector<int> full_picks = contact_sheet_picks(static_cast<int>(picks.size()), full_wanted);
  BackgroundSamples samples;
  auto full_pick = [&](size_t k) {
    return std::binary_search(full_picks.begin(), full_picks.end(), static_cast<int>(k));
  };
  auto keep = [&](size_t k, const cv::Mat& frame) {
    if (frame.size() == work && !full_pick(k)) {  // came shrunk already
      samples.working.push_back(frame.clone());
      return;
    }
    samples.working.push_back(to_working_size(frame, work).clone());
    if (full_pick(k)) samples.full.push_back(frame.clone());
  };
  std::vector<int> source_picks;
  for (int p : picks) source_picks.push_back(range.begin + p);
  const cv::Size frame_size(video.info().width, video.info().height);
  auto size_for = [&](size_t k) { return full_pick(k) ? frame_size : work; };
  if (!std::getenv("KAGEMUSHA_NO_FAST_SAMPLER") &&
      for_each_reference_frame(fs::path(video.info().path), source_picks, keep, size_for) &&
      samples.working.size() >= std::min<size_t>(picks.size(), 5) && !samples.full.empty())
    return samples;
  samples = BackgroundSamples{};
  for_each_pick(video, range, picks, keep);
  return samples;
}

struct MedianBackgrounds {
  BackgroundModel full;
  BackgroundModel working;
};

MedianBackgrounds median_backgrounds(const BackgroundSamples& samples) {
  BackgroundModel working = BackgroundModel::from_median(samples.working);
  return {BackgroundModel::from_median_with_noise(samples.full, working), working};
}

struct ModeDecision {
  std::string mode;
  std::string reason;
};

// A temporal median only works if the person leaves every pixel for more than
// half the clip. Run the fast path over the samples and measure how far the
// person travels relative to their own size: someone who stays on one spot
// (lunging, dancing in place) needs colour propagation instead.
ModeDecision decide_mode(const std::vector<cv::Mat>& samples, const BackgroundModel& background,
                         const BackgroundModel& working, const SilhouetteParams& params) {
  SilhouetteExtractor probe(background, working, probe_params(params));
  std::vector<cv::Rect> boxes;
  for (const auto& f : samples) {
    probe.reset_track();
    const SilhouetteResult r = probe.process(f);
    if (r.found) boxes.push_back(r.box);
  }
  if (boxes.size() < samples.size() / 3) return {"propagate", "the median background finds a person in too few frames"};
  std::vector<double> widths, cxs;
  for (const auto& b : boxes) {
    widths.push_back(b.width);
    cxs.push_back(b.x + b.width / 2.0);
  }
  std::nth_element(widths.begin(), widths.begin() + static_cast<long>(widths.size() / 2), widths.end());
  const double width = widths[widths.size() / 2];
  const auto [lo, hi] = std::minmax_element(cxs.begin(), cxs.end());
  const double travel = (*hi - *lo) / std::max(1.0, width);
  if (travel < 2.0)
    return {"propagate", "the person travels only " + std::to_string(travel).substr(0, 4) +
                             " body widths, so the median background holds part of them"};
  return {"fast", "the person travels " + std::to_string(travel).substr(0, 4) + " body widths"};
}

// Colour propagation as two passes. Pass 1 follows the person with GrabCut;
// its masks say, for every sampled frame, which pixels certainly show the
// background, so pass 2 can rebuild a person-free background ("completed
// plate") and subtract it like a clean plate. Pixels the person never left in
// any sample keep the pass-1 answer.
class PropagationPlanner {
 public:
  PropagationPlanner(const BackgroundModel& median, const SilhouetteParams& params) : extractor_(median, params) {}

  cv::Mat pass_one(const cv::Mat& frame) {
    SilhouetteResult r = extractor_.process_propagated(frame, cv::Mat());
    cv::Mat small;
    cv::resize(r.mask, small, extractor_.working_background().size(), 0, 0, cv::INTER_AREA);
    return small >= 128;
  }

  const BackgroundModel& working_background() const { return extractor_.working_background(); }

 private:
  SilhouetteExtractor extractor_;
};

BackgroundModel complete_background(const std::vector<cv::Mat>& small_frames, const std::vector<cv::Mat>& person_masks,
                                    const BackgroundModel& median_small, cv::Mat& known, int margin = 3) {
  const cv::Size size = median_small.size();
  cv::Mat colour = median_small.colour().clone();
  known = cv::Mat::zeros(size, CV_8U);
  std::vector<cv::Mat> clear(small_frames.size());
  const cv::Mat grow = cv::getStructuringElement(cv::MORPH_ELLIPSE, {2 * margin + 1, 2 * margin + 1});
  for (size_t i = 0; i < small_frames.size(); ++i) {
    cv::Mat grown;
    cv::dilate(person_masks[i], grown, grow);
    clear[i] = grown == 0;
  }
  // Where the person stood in most key frames the median shows the person,
  // so a sample that merely matches the median there is a body part the
  // segmenter missed, not background: only samples that differ from the
  // median count. Elsewhere the median is background and samples must agree
  // with one another.
  cv::Mat coverage = cv::Mat::zeros(size, CV_32F);
  for (const auto& m : person_masks) cv::add(coverage, cv::Scalar(1.0f / person_masks.size()), coverage, m);
  constexpr float kAgreement = 18.0f * 1.732f;      // colour distance (3 channels)
  constexpr float kDiffersFromMedian = 24.0f * 1.732f;
  cv::parallel_for_(cv::Range(0, size.height), [&](const cv::Range& rows) {
    std::vector<cv::Vec3f> values;
    for (int y = rows.start; y < rows.end; ++y) {
      for (int x = 0; x < size.width; ++x) {
        const cv::Vec3f median = median_small.colour().at<cv::Vec3f>(y, x);
        const bool median_is_person = coverage.at<float>(y, x) >= 0.4f;
        values.clear();
        for (size_t i = 0; i < small_frames.size(); ++i) {
          if (!clear[i].at<uchar>(y, x)) continue;
          const cv::Vec3f v(small_frames[i].at<cv::Vec3b>(y, x));
          if (median_is_person && cv::norm(v - median) < kDiffersFromMedian) continue;
          values.push_back(v);
        }
        if (values.empty()) continue;
        int best_votes = 0;
        cv::Vec3f best_sum;
        for (const auto& v : values) {
          int votes = 0;
          cv::Vec3f sum(0, 0, 0);
          for (const auto& w : values) {
            if (cv::norm(v - w) < kAgreement) {
              ++votes;
              sum += w;
            }
          }
          if (votes > best_votes) {
            best_votes = votes;
            best_sum = sum;
          }
        }
        colour.at<cv::Vec3f>(y, x) = best_sum / static_cast<float>(best_votes);
        known.at<uchar>(y, x) = 255;
      }
    }
  });
  cv::Mat plate;
  colour.convertTo(plate, CV_8UC3);
  BackgroundModel completed = BackgroundModel::from_plate({plate});
  return completed;
}

// Key frames for the segmenter: where the fast path (median background, so
// contaminated but roughly placed) says the person is, a square crop around
// them, and the segmenter's person mask, kept to the pieces near the person.
struct KeyFrame {
  int offset = 0;  // frame number within the range
  cv::Mat frame;
  cv::Mat person;  // CV_8U 0/255, full resolution
};

std::vector<KeyFrame> segment_key_frames(VideoSource& video, FrameRange range, const BackgroundModel& median,
                                         const SilhouetteParams& params, Segmenter& segmenter, int count,
                                         const ProgressCallback& progress, double base, double span) {
  SilhouetteExtractor probe(median, probe_params(params));
  const std::vector<int> picks = contact_sheet_picks(range.size(), count);

  // Where the person is, roughly: the fast path on a median that holds part
  // of them finds only what moves (an arm, a leg), so take the union over all
  // key frames, which spans the whole body of someone who stays on one spot.
  std::vector<KeyFrame> keys;
  cv::Rect reach;
  for_each_pick(video, range, picks, [&](size_t k, const cv::Mat& frame) {
    probe.reset_track();
    const SilhouetteResult located = probe.process(frame);
    if (located.found) reach = reach.empty() ? located.box : (reach | located.box);
    keys.push_back({picks[k], frame.clone(), cv::Mat()});
  });
  if (reach.empty()) return {};

  const cv::Rect crop = square_around(reach, keys.front().frame.size(), 1.15);
  std::vector<KeyFrame> segmented;
  for (size_t k = 0; k < keys.size(); ++k) {
    const cv::Mat probability = segmenter.probability(keys[k].frame, crop);
    // A low threshold: a key frame that calls a faint body part background
    // would teach the body's colour as background, so lean towards "person".
    cv::Mat person = probability > 0.15f;
    RegionParams region = params.region;
    region.open_radius = 2;
    region.close_radius = 4;
    region.attach_distance = 0.05;  // the crop is wide: keep bystanders and furniture out
    PersonSelection chosen = select_person(clean_mask(person, region), reach, region);
    report_progress(progress, base + span * static_cast<double>(k + 1) / keys.size(),
           "learning the background behind the person, key frame " + std::to_string(k + 1) + "/" +
               std::to_string(keys.size()));
    if (!chosen.found) continue;
    fill_holes(chosen.mask);
    keys[k].person = chosen.mask;
    segmented.push_back(std::move(keys[k]));
  }
  return segmented;
}

cv::Mat body_hull(const cv::Mat& mask) {
  std::vector<cv::Point> points;
  cv::findNonZero(mask, points);
  cv::Mat hull_mask = cv::Mat::zeros(mask.size(), CV_8U);
  if (points.size() < 3) return hull_mask;
  std::vector<cv::Point> hull;
  cv::convexHull(points, hull);
  cv::fillConvexPoly(hull_mask, hull, cv::Scalar(255));
  return hull_mask;
}

// Mode "quality": the subtraction result says where the person is (and who is
// the person, not a prop or a bystander); the segmenter, run on a square crop
// around them, draws the outline, which it places far better than a
// pixel-wise colour test (mixed edge pixels, body parts coloured like the
// background). Only the segmenter's pieces that touch the subtraction's
// person count.
//
// Against the user's clean plate the two are fused per pixel, within a
// quarter of the person's size of the subtraction's box, as evidence added in
// log-odds: the segmenter's log(p / (1 - p)) plus half the background test's
// margin over its threshold (score - 1, clipped to +-3), person where the sum
// is positive. A sure segmenter (p = 0.95: log-odds 2.9) thus outvotes a
// background test that is itself only just sure, an unsure one (p near 0.5)
// leaves the decision to the test; and what the subtraction is very sure of
// (twice its threshold, inside its cleaned person) stays person. On the
// synthetic renders (bench/silhouettes: 2 clips x 4 cameras, frames 0:20)
// this fusion scores mean IoU 0.973 where a hard switch (the segmenter decides
// outside 0.2-0.8, the test inside) scored 0.969; weights 0.3-0.7 give the
// same within 0.0003.
//
// A median or completed background may still hold a ghost of the person - the subtraction
// then finds only part of them, and its colour test is wrong around them -
// so there the segmenter alone decides (p >= 0.5) over its whole square.
//
// The square covers the subtraction's box and last frame's outline; when the
// outline still runs into the square's edge (the subtraction found only the
// upper body, say), the segmenter runs once more on a square around it.
constexpr float kPlateWeight = 0.5f;  // log-odds per unit of background-test margin (see above)

cv::Mat segmenter_outline(Segmenter& segmenter, const cv::Mat& frame, const BackgroundModel& background,
                          bool clean_plate, const ForegroundParams& params, const SilhouetteResult& r,
                          const cv::Rect& crop) {
  const cv::Mat probability = segmenter.probability(frame, crop);
  cv::Rect region = crop;
  cv::Mat score;
  if (clean_plate) {
    const int margin = std::max(r.box.width, r.box.height) / 4;
    region = (r.box + cv::Size(2 * margin, 2 * margin) - cv::Point(margin, margin)) & crop;
    score = foreground_score(frame, background, params, region);
  }
  cv::Mat person = cv::Mat::zeros(frame.size(), CV_8U);
  for (int y = region.y; y < region.y + region.height; ++y) {
    const float* p = probability.ptr<float>(y);
    const float* s = clean_plate ? score.ptr<float>(y) : nullptr;
    const uchar* subtracted = r.mask.ptr<uchar>(y);
    uchar* out = person.ptr<uchar>(y);
    for (int x = region.x; x < region.x + region.width; ++x) {
      bool on = p[x] >= 0.5f;
      if (clean_plate) {
        const float q = std::clamp(p[x], 1e-4f, 1.0f - 1e-4f);
        const float evidence = std::log(q / (1.0f - q)) + kPlateWeight * std::clamp(s[x] - 1.0f, -3.0f, 3.0f);
        on = evidence > 0.0f || (subtracted[x] && s[x] > 2.0f);
      }
      out[x] = on ? 255 : 0;
    }
  }
  return pieces_touching(person, r.mask);
}

bool touches_inner_edge(const cv::Rect& box, const cv::Rect& crop, cv::Size frame) {
  const int e = 2;
  return (box.x <= crop.x + e && crop.x > 0) || (box.y <= crop.y + e && crop.y > 0) ||
         (box.br().x >= crop.br().x - e && crop.br().x < frame.width) ||
         (box.br().y >= crop.br().y - e && crop.br().y < frame.height);
}

void outline_with_segmenter(Segmenter& segmenter, const cv::Mat& frame, const BackgroundModel& background,
                            bool clean_plate, const ForegroundParams& params, cv::Rect& last_outline,
                            SilhouetteResult& r) {
  if (!r.found || r.box.empty()) return;
  // The segmenter outlines best when the person fills its input: a square 1.2x their longer side.
  const cv::Rect covered = last_outline.empty() ? r.box : (r.box | last_outline);
  cv::Rect crop = square_around(covered, frame.size(), 1.2);
  cv::Mat outlined = segmenter_outline(segmenter, frame, background, clean_plate, params, r, crop);
  if (cv::countNonZero(outlined) == 0) return;  // the segmenter saw no one there: keep the subtraction's answer
  cv::Rect box = cv::boundingRect(outlined);
  if (touches_inner_edge(box, crop, frame.size())) {
    const cv::Rect wider = square_around(box | r.box, frame.size(), 1.2);
    if (wider != crop) {
      cv::Mat again = segmenter_outline(segmenter, frame, background, clean_plate, params, r, wider);
      if (cv::countNonZero(again) > 0) {
        outlined = again;
        box = cv::boundingRect(outlined);
      }
    }
  }
  last_outline = box;
  r.mask = outlined;
  r.box = box;
  r.area_fraction = cv::countNonZero(outlined) / static_cast<double>(outlined.total());
}

// Mode quality's second opinion (silhouette/person_check.h): the keypoint network's person
// segmentation, on the square it would take for the keypoints around this outline, last
// frame's and the subtraction's person (so a frame whose outline lost the upper body still
// shows the network all of it). Returns whether it changed the mask by more than 0.5 %.
bool check_with_person_network(const KeypointDetector& network, const cv::Mat& frame, const cv::Rect& last_outline,
                               const cv::Rect& subtracted_box, SilhouetteResult& r) {
  if (!r.found || r.box.empty()) return false;
  const cv::Rect around = (r.box | subtracted_box | last_outline) & cv::Rect(0, 0, frame.cols, frame.rows);
  const cv::Mat logits = network.person_logits(frame, around);
  if (logits.empty()) return false;  // the network sees no person there: no opinion
  const PersonCheck check = check_person(r.mask, logits, person_check_radius(std::max(around.width, around.height)));
  if (check.added_pixels == 0) return false;
  const int before = std::max(1, cv::countNonZero(r.mask));
  r.mask = check.mask;
  r.box = cv::boundingRect(r.mask);
  r.area_fraction = cv::countNonZero(r.mask) / static_cast<double>(r.mask.total());
  return check.added_pixels > 0.005 * before;
}

// A contact-sheet tile kept small: the sheet shows frames 270 px high, so
// there is no need to hold a dozen full-resolution frames until the end.
ContactSheetTile sheet_tile(const cv::Mat& frame, const cv::Mat& mask, std::string label) {
  constexpr int kKeptHeight = 540;
  if (frame.rows <= kKeptHeight) return {frame.clone(), mask.clone(), std::move(label)};
  const double s = static_cast<double>(kKeptHeight) / frame.rows;
  const cv::Size size(std::max(1, static_cast<int>(std::lround(frame.cols * s))), kKeptHeight);
  ContactSheetTile tile{cv::Mat(), cv::Mat(), std::move(label)};
  cv::resize(frame, tile.frame, size, 0, 0, cv::INTER_AREA);
  cv::resize(mask, tile.mask, size, 0, 0, cv::INTER_NEAREST);
  return tile;
}

FrameQuality quality_of(const SilhouetteResult& r) {
  FrameQuality q;
  q.person_found = r.found;
  q.mask_area = r.area_fraction;
  q.mask_confidence = r.confidence;
  if (!r.found) q.flags.push_back("no_person");
  if (r.sudden_change) q.flags.push_back("sudden_change");
  if (r.second_person) q.flags.push_back("second_person");
  return q;
}

nlohmann::json settings_json(const SilhouetteJobOptions& o, const std::string& mode_used, bool person_checked) {
  return {{"mode_requested", o.mode},
          {"mode_used", mode_used},
          {"clean_plate", o.clean_plate.string()},
          {"mattes", o.mattes},
          {"key_frames", o.key_frames},
          {"person_check", person_checked},
          {"median_samples", o.median_samples},
          {"work_long_side", o.params.work_long_side},
          {"threshold_sigmas", o.params.foreground.threshold_sigmas},
          {"min_difference", o.params.foreground.min_difference},
          {"refine_boundary", o.params.refine_boundary},
          {"adapt_rate", o.params.adapt_rate}};
}

Take new_take(const SilhouetteJobOptions& o, VideoSource& video, FrameRange range) {
  Take take;
  take.software_version = kVersion;
  take.created_utc = utc_now_iso8601();
  take.source.path = fs::absolute(o.video).string();
  take.source.sha256 = sha256_file(o.video);
  take.source.size_bytes = static_cast<long long>(fs::file_size(o.video));
  take.source.video = video.info();
  take.frame_range = range;
  take.fps = video.info().fps;
  if (o.camera) {
    take.camera = *o.camera;
    if (take.camera.width != video.info().width || take.camera.height != video.info().height)
      throw InputError("camera '" + take.camera.name + "' is calibrated for " + std::to_string(take.camera.width) +
                       "x" + std::to_string(take.camera.height) + " but the video is " +
                       std::to_string(video.info().width) + "x" + std::to_string(video.info().height));
  } else {
    take.camera = CameraModel::default_guess(video.info().width, video.info().height);
  }
  return take;
}

}  // namespace

nlohmann::json SilhouetteJobReport::to_json() const {
  return {{"frames", frames},
          {"mode_used", mode_used},
          {"background", background},
          {"seconds", seconds},
          {"frames_per_second", frames_per_second},
          {"frames_without_person", frames_without_person},
          {"frames_with_second_person", frames_with_second_person},
          {"mean_mask_area", mean_mask_area},
          {"person_check", person_check},
          {"frames_corrected_by_person_network", frames_corrected_by_person_network},
          {"warnings", warnings}};
}

// The fast path's mask pass as a pipeline: this thread follows the person at
// the working size, frame after frame (each frame depends on the one
// before); the writer's thread makes each located frame's full-resolution
// mask (SilhouetteExtractor::outline), its contact-sheet tile and its PNG;
// the decoding thread runs ahead of both. Returns each frame's result
// without its mask (that is on disk) and adds the tiles to `sheet`.
std::vector<SilhouetteResult> pipelined_mask_pass(SilhouetteExtractor& extractor, FrameProducer& producer,
                                                  FrameRange range, const fs::path& staging,
                                                  const std::vector<int>& sheet_picks,
                                                  std::vector<ContactSheetTile>& sheet,
                                                  const ProgressCallback& progress) {
  std::vector<SilhouetteResult> results(static_cast<size_t>(range.size()));
  std::vector<ContactSheetTile> tiles(sheet_picks.size());
  const SilhouetteExtractor& outliner = extractor;  // the writer's thread uses only outline(), a const member
  MaskWriter writer;
  cv::Mat frame, working;
  DecodedFrame decoded;
  size_t next_sheet = 0;
  int i = 0;
  for (; i < range.size() && producer.next(frame, &working, &decoded); ++i) {
    SilhouetteExtractor::LocatedPerson located = extractor.locate(working);
    const int tile = next_sheet < sheet_picks.size() && sheet_picks[next_sheet] == i ? static_cast<int>(next_sheet++) : -1;
    const int index = range.begin + i;
    writer.write(staging / mask_relative_path(index),
                 [&outliner, &results, &tiles, located, frame, decoded, i, tile, index](BgrConverter& converter) mutable {
                   cv::Mat full = frame;
                   const auto region = [&](const cv::Rect& r) {
                     return decoded.empty() ? full(r) : converter.region(decoded, r);
                   };
                   outliner.outline(region, located);
                   if (tile >= 0) {
                     if (!decoded.empty()) converter.whole(decoded, decoded.size(), full);
                     tiles[static_cast<size_t>(tile)] = sheet_tile(full, located.result.mask, "frame " + std::to_string(index));
                   }
                   const cv::Mat mask = located.result.mask;
                   located.result.mask.release();
                   results[static_cast<size_t>(i)] = located.result;
                   return mask;
                 });
    report_progress(progress, 0.05 + 0.92 * (i + 1) / range.size(),
                    "masks: frame " + std::to_string(i + 1) + "/" + std::to_string(range.size()));
  }
  writer.finish();
  results.resize(static_cast<size_t>(i));
  for (size_t k = 0; k < next_sheet; ++k) sheet.push_back(std::move(tiles[k]));
  return results;
}

SilhouetteJobReport run_silhouette_job(const SilhouetteJobOptions& o, const ProgressCallback& progress) {
  const auto start = Clock::now();
  if (o.output_take.empty()) throw InputError("no output take folder given (-o TAKE)");
  if (o.mode != "auto" && o.mode != "fast" && o.mode != "segment" && o.mode != "propagate" && o.mode != "quality")
    throw InputError("mode '" + o.mode + "' is unknown: use auto, fast, segment, propagate or quality");
  const std::optional<fs::path> model =
      o.segmenter_model.empty() ? Segmenter::default_model() : std::optional<fs::path>(o.segmenter_model);
  if ((o.mode == "segment" || o.mode == "quality") && !model)
    throw InputError("mode '" + o.mode + "' needs the optional segmenter model: run tools/setup_isnet.py once "
                     "(or set KAGEMUSHA_SEGMENTER_MODEL)");
  if ((o.mode == "segment" || o.mode == "quality") && !fs::is_regular_file(*model))
    throw FileError("segmenter model '" + model->string() + "' not found: run tools/setup_isnet.py once, or give "
                    "the path of the converted ISNet model");
  // Quality: the background is chosen as in auto, then the segmenter draws every frame's outline.
  const bool outline_every_frame = o.mode == "quality";
  std::optional<Segmenter> segmenter;  // loaded when first needed (it takes a while)
  auto loaded_segmenter = [&]() -> Segmenter& {
    if (!segmenter) segmenter.emplace(*model, 1024);
    return *segmenter;
  };
  VideoSource video(o.video);
  const FrameRange range = (o.frames.empty() ? FrameRange{} : FrameRange::parse(o.frames)).resolved(video.info().frame_count);
  const cv::Size frame_size(video.info().width, video.info().height);
  Take take = new_take(o, video, range);
  SilhouetteJobReport rep;
  // Quality mode checks its outline with the keypoint network's person segmentation, where installed.
  std::optional<KeypointDetector> person_network;
  if (outline_every_frame && o.person_check) {
    const std::optional<fs::path> keypoint_model =
        o.keypoint_model.empty() ? KeypointDetector::default_model() : std::optional<fs::path>(o.keypoint_model);
    if (keypoint_model && fs::is_regular_file(*keypoint_model)) person_network.emplace(*keypoint_model);
    if (person_network && !person_network->has_person_segmentation()) {
      person_network.reset();
      rep.warnings.push_back("the keypoint model has no person segmentation to check the outlines with: run "
                             "tools/setup_keypoints.py once more");
    } else if (!person_network) {
      rep.warnings.push_back("outlines not checked against a person segmentation: the keypoint model is not "
                             "installed (tools/setup_keypoints.py)");
    }
  }
  rep.person_check = person_network.has_value();
  report_progress(progress, 0.0, "reading " + o.video.filename().string());

  // While the background is sampled (a decode on one core), the other core
  // already decodes the first frames of the mask pass, shrunk to the working
  // size, into a bounded buffer; the fast path takes them over.
  const cv::Size work = working_size(frame_size, o.params.work_long_side);
  const FrameProducer::Prepare shrink_frame = [work](const cv::Mat& f) { return to_working_size(f, work); };
  std::unique_ptr<FrameProducer> ahead;
  if (o.mattes.empty() && o.clean_plate.empty() && (o.mode == "fast" || o.mode == "auto"))
    ahead = std::make_unique<FrameProducer>(o.video, range, frame_size, work);

  // Background, or the user's mattes.
  std::optional<BackgroundModel> background;
  std::optional<BackgroundModel> working_median;  // set while `background` is the plain median
  std::vector<fs::path> matte_files;
  BackgroundSamples samples;
  if (!o.mattes.empty()) {
    matte_files = list_matte_files(o.mattes, range.begin, range.size());
    rep.mode_used = "mattes";
    rep.background = "none";
  } else if (!o.clean_plate.empty()) {
    background = BackgroundModel::from_plate(load_clean_plate(o.clean_plate, frame_size, o.median_samples));
    rep.background = "clean_plate";
    rep.mode_used = "fast";
  } else {
    report_progress(progress, 0.01, "sampling frames for the background");
    auto t0 = Clock::now();
    samples = sample_background(video, range, std::min(o.median_samples, range.size()),
                                working_size(frame_size, o.params.work_long_side), 9);
    auto t1 = Clock::now();
    MedianBackgrounds medians = median_backgrounds(samples);
    background = medians.full;
    working_median = medians.working;
    if (std::getenv("KAGEMUSHA_TIMING")) fprintf(stderr, "sample %.3f median %.3f\n", std::chrono::duration<double>(t1-t0).count(), seconds_since(t1));
    rep.background = "median";
    rep.mode_used = (o.mode == "auto" || outline_every_frame) ? "" : o.mode;
  }
  if (background && rep.mode_used.empty()) {
    ModeDecision d = decide_mode(samples.full, *background, *working_median, o.params);
    if (d.mode == "propagate" && model) {
      d.mode = "segment";
    } else if (d.mode == "propagate") {
      rep.warnings.push_back("masks of people who stay on one spot are much better with the optional segmenter: "
                             "run tools/setup_isnet.py once, or give a clean plate");
    }
    rep.mode_used = d.mode;
    rep.warnings.push_back("mode " + d.mode + ": " + d.reason);
  } else if (background && !o.clean_plate.empty() && (o.mode == "propagate" || o.mode == "segment")) {
    rep.mode_used = "fast";
    rep.warnings.push_back("a clean plate makes mode " + o.mode + " unnecessary; used fast");
  }

  if (rep.mode_used != "fast") ahead.reset();  // another route decodes on its own; free the buffer now

  // A person who never leaves their spot: learn the background behind them
  // from a few segmented key frames, then subtract it like a clean plate.
  cv::Mat never_seen_background;
  std::map<int, cv::Mat> segmented;  // key frames' own segmenter masks, by offset in the range
  if (rep.mode_used == "segment") {
    const std::vector<KeyFrame> keys = segment_key_frames(video, range, *background, o.params, loaded_segmenter(),
                                                          o.key_frames, progress, 0.03, 0.5);
    if (keys.size() < 2) throw InputError("the segmenter found the person in fewer than 2 key frames; is there one person in view?");
    std::vector<cv::Mat> frames, masks;
    double height = 0;
    for (const auto& k : keys) {
      segmented[k.offset] = k.person;
      frames.push_back(k.frame);
      masks.push_back(k.person);
      height = std::max(height, static_cast<double>(cv::boundingRect(k.person).height));
    }
    cv::Mat known;
    background = complete_background(frames, masks, *background, known, std::max(3, static_cast<int>(height * 0.02)));
    never_seen_background = known == 0;
    if (const char* debug = std::getenv("KAGEMUSHA_DEBUG_DIR")) {
      // Developer aid: what the key frames taught us.
      cv::Mat plate;
      background->colour().convertTo(plate, CV_8UC3);
      cv::imwrite((fs::path(debug) / "completed_background.png").string(), plate);
      cv::imwrite((fs::path(debug) / "never_seen.png").string(), never_seen_background);
      for (size_t k = 0; k < keys.size(); ++k) {
        cv::Mat overlay = keys[k].frame.clone();
        overlay.setTo(cv::Scalar(0, 0, 255), keys[k].person);
        cv::imwrite((fs::path(debug) / ("key_" + std::to_string(k) + ".jpg")).string(), overlay);
      }
    }
    rep.background = "completed_from_" + std::to_string(keys.size()) + "_key_frames";
  }

  // Colour propagation needs its first pass and a completed background.
  std::vector<cv::Mat> pass_one_masks;
  cv::Mat pass_one_only;  // working resolution: pixels only pass one can decide
  if (rep.mode_used == "propagate") {
    PropagationPlanner planner(*background, o.params);
    std::vector<cv::Mat> small_frames, small_masks;
    const std::vector<int> picks = contact_sheet_picks(range.size(), std::min(range.size(), 60));
    FrameProducer producer(video, range);
    cv::Mat frame;
    size_t next_pick = 0;
    for (int i = 0; producer.next(frame); ++i) {
      cv::Mat mask = planner.pass_one(frame);
      if (next_pick < picks.size() && picks[next_pick] == i) {
        cv::Mat small;
        cv::resize(frame, small, mask.size(), 0, 0, cv::INTER_AREA);
        small_frames.push_back(small);
        small_masks.push_back(mask);
        ++next_pick;
      }
      pass_one_masks.push_back(mask);
      report_progress(progress, 0.05 + 0.45 * (i + 1) / range.size(), "following the person, frame " + std::to_string(i + 1) + "/" + std::to_string(range.size()));
    }
    cv::Mat known;
    const BackgroundModel completed = complete_background(small_frames, small_masks, planner.working_background(), known);
    pass_one_only = known == 0;
    background = completed.resized(frame_size);
  }

  // Main pass: one mask per frame into the staging take.
  std::vector<ContactSheetTile> sheet;
  const std::vector<int> sheet_picks = contact_sheet_picks(range.size(), o.contact_sheet_tiles);
  size_t next_sheet = 0;
  double area_sum = 0;
  double process_s = 0, write_s = 0;
  auto write_payload = [&](const fs::path& staging) {
    if (std::getenv("KAGEMUSHA_TIMING")) fprintf(stderr, "loop-start %.3f\n", seconds_since(start));
    std::optional<SilhouetteExtractor> extractor;
    SilhouetteParams params = o.params;
    if (background && working_median && rep.mode_used == "fast")
      extractor.emplace(*background, *working_median, params);
    else if (background)
      extractor.emplace(*background, params);
    std::unique_ptr<FrameProducer> producer = std::move(ahead);
    const bool fast_path = matte_files.empty() && rep.mode_used == "fast" && !outline_every_frame;
    if (!producer && fast_path) producer = std::make_unique<FrameProducer>(o.video, range, frame_size, work);
    if (!producer) producer = std::make_unique<FrameProducer>(video, range, extractor ? shrink_frame : nullptr);
    // One frame's bookkeeping, once its mask is made.
    auto record = [&](int i, const SilhouetteResult& r) {
      TakeFrame tf;
      tf.index = range.begin + i;
      tf.mask = mask_relative_path(tf.index);
      tf.quality = quality_of(r);
      take.frames.push_back(tf);
      rep.frames_without_person += r.found ? 0 : 1;
      rep.frames_with_second_person += r.second_person ? 1 : 0;
      area_sum += r.area_fraction;
    };
    if (fast_path) {
      const std::vector<SilhouetteResult> results =
          pipelined_mask_pass(*extractor, *producer, range, staging, sheet_picks, sheet, progress);
      for (size_t i = 0; i < results.size(); ++i) record(static_cast<int>(i), results[i]);
    } else {
      MaskWriter writer;
      cv::Rect last_outline;  // mode quality: the previous frame's outline
      cv::Mat frame, working_frame;
      for (int i = 0; producer->next(frame, &working_frame); ++i) {
        SilhouetteResult r;
        if (!matte_files.empty()) {
          r.mask = read_matte(matte_files[static_cast<size_t>(i)], frame_size);
          r.area_fraction = cv::countNonZero(r.mask) / static_cast<double>(r.mask.total());
          r.found = r.area_fraction > 0;
          r.confidence = 1.0;
        } else {
          auto tp = Clock::now();
          r = extractor->process(frame, working_frame);
          process_s += seconds_since(tp);
          bool grown = false;
          if (const auto key = segmented.find(i); key != segmented.end() && r.found) {
            // On a key frame the segmenter's own answer is known too: its pieces
            // that overlap the subtraction result recover body parts the
            // completed background still holds; pieces elsewhere (a bystander,
            // a table) stay out.
            r.mask |= pieces_touching(key->second, r.mask);
            fill_holes(r.mask);
            grown = true;
          }
          if (!never_seen_background.empty() && r.found) {
            // Pixels no key frame ever showed as background were covered the
            // whole time: by the person's trunk, or by a prop the segmenter also
            // calls salient. Only what lies inside the outline of the body found
            // in this frame (its convex hull) is taken as the person.
            r.mask |= never_seen_background & body_hull(r.mask);
            fill_holes(r.mask);
            grown = true;
          }
          if (!pass_one_masks.empty()) {
            // Where no sample ever showed the background, trust the first pass.
            cv::Mat fill = pass_one_masks[static_cast<size_t>(i)] & pass_one_only;
            if (cv::countNonZero(fill) > 0) {
              cv::Mat up;
              cv::resize(fill, up, frame_size, 0, 0, cv::INTER_LINEAR);
              r.mask |= up >= 128;
              fill_holes(r.mask);
              r.found = true;
              grown = true;
            }
          }
          if (grown) r.area_fraction = cv::countNonZero(r.mask) / static_cast<double>(r.mask.total());
          if (outline_every_frame) {
            const cv::Rect subtracted_box = r.box, previous_outline = last_outline;
            outline_with_segmenter(loaded_segmenter(), frame, *background, !o.clean_plate.empty(),
                                   o.params.foreground, last_outline, r);
            if (person_network &&
                check_with_person_network(*person_network, frame, previous_outline, subtracted_box, r)) {
              ++rep.frames_corrected_by_person_network;
              last_outline = r.box;
            }
          }
        }
        const int index = range.begin + i;
        auto tw = Clock::now();
        writer.write(staging / mask_relative_path(index), r.mask);
        write_s += seconds_since(tw);
        record(i, r);
        if (next_sheet < sheet_picks.size() && sheet_picks[next_sheet] == i) {
          sheet.push_back(sheet_tile(frame, r.mask, "frame " + std::to_string(index)));
          ++next_sheet;
        }
        const double base = (rep.mode_used == "propagate" || rep.mode_used == "segment") ? 0.5 : 0.05;
        const std::string what = outline_every_frame ? "masks (segmenter on every frame, seconds each): frame "
                                                     : "masks: frame ";
        report_progress(progress, base + (0.97 - base) * (i + 1) / range.size(),
               what + std::to_string(i + 1) + "/" + std::to_string(range.size()));
        producer->recycle(std::move(frame));
      }
      writer.finish();
    }
    if (std::getenv("KAGEMUSHA_TIMING")) fprintf(stderr, "process %.3f write %.3f loop-end %.3f\n", process_s, write_s, seconds_since(start));
    if (static_cast<int>(take.frames.size()) != range.size())
      throw VideoError("'" + o.video.string() + "' ended after " + std::to_string(take.frames.size()) +
                       " of the requested " + std::to_string(range.size()) + " frames");
    rep.frames = static_cast<int>(take.frames.size());
    if (outline_every_frame) rep.mode_used = "quality";
    rep.mean_mask_area = area_sum / std::max(1, rep.frames);
    if (rep.frames_without_person > rep.frames / 2)
      throw InputError("no person found in " + std::to_string(rep.frames_without_person) + " of " +
                       std::to_string(rep.frames) +
                       " frames: is the camera static and the person in view? A clean plate (--clean-plate) helps");
    if (rep.frames_with_second_person > rep.frames / 4)
      rep.warnings.push_back("a second person-sized region was seen in " + std::to_string(rep.frames_with_second_person) +
                             " frames; only the main person is kept");
    const cv::Mat contact = make_contact_sheet(sheet, 6, 270);
    if (!cv::imwrite((staging / "contact_sheet.png").string(), contact))
      throw FileError("cannot write the contact sheet");
    rep.seconds = seconds_since(start);
    rep.frames_per_second = rep.frames / std::max(1e-9, rep.seconds);
    TakeStage stage;
    stage.name = "silhouettes";
    stage.software_version = kVersion;
    stage.settings = settings_json(o, rep.mode_used, rep.person_check);
    stage.seconds = rep.seconds;
    stage.finished_utc = utc_now_iso8601();
    stage.summary = rep.to_json();
    take.stages.push_back(stage);
    take.warnings = rep.warnings;
    const nlohmann::json manifest = take_to_json(take);
    take_from_json(manifest, (o.output_take / kTakeManifestName).string());  // never write what we cannot read back
    write_file_atomic(staging / kTakeManifestName, manifest.dump(1) + "\n");
  };
  replace_directory_atomic(o.output_take, write_payload);
  if (std::getenv("KAGEMUSHA_TIMING")) fprintf(stderr, "all %.3f\n", seconds_since(start));
  report_progress(progress, 1.0, "done: " + std::to_string(rep.frames) + " masks");
  return rep;
}

void write_take_contact_sheet(const fs::path& take_dir, const fs::path& png_path, int tiles) {
  const Take take = read_take(take_dir);
  VideoSource video(take.source.path);
  std::vector<ContactSheetTile> sheet;
  const std::vector<int> picks = contact_sheet_picks(static_cast<int>(take.frames.size()), tiles);
  for (int pick : picks) {
    const TakeFrame& f = take.frames[static_cast<size_t>(pick)];
    video.seek(f.index);
    cv::Mat frame;
    if (!video.read(frame)) throw VideoError("cannot read frame " + std::to_string(f.index) + " of the source video");
    cv::Mat mask = f.mask.empty() ? cv::Mat() : read_mask_png(take_dir / f.mask);
    sheet.push_back({frame, mask, "frame " + std::to_string(f.index)});
  }
  const std::string tmp = png_path.string() + ".tmp.png";
  if (!cv::imwrite(tmp, make_contact_sheet(sheet, 6, 270))) throw FileError("cannot write '" + png_path.string() + "'");
  fs::rename(tmp, png_path);
}

}  // namespace kagemusha
