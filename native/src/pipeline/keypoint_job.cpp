#include "kagemusha/pipeline/keypoint_job.h"

#include <opencv2/imgproc.hpp>

#include "kagemusha/acquire/video_source.h"
#include "kagemusha/keypoints/keypoint_detector.h"
#include "kagemusha/pipeline/take_update.h"
#include "kagemusha/take/take_io.h"
#include "kagemusha/util/errors.h"
#include "kagemusha/util/hash.h"
#include "kagemusha/util/statistics.h"
#include "kagemusha/util/timing.h"

namespace kagemusha {
namespace fs = std::filesystem;

nlohmann::json KeypointJobReport::to_json() const {
  return {{"frames", frames}, {"presence_median", presence_median}, {"seconds", seconds}};
}

KeypointJobReport run_keypoint_job(const KeypointJobOptions& o, const ProgressCallback& progress) {
  const auto t0 = Clock::now();
  const KeypointDetector detector(o.model);
  Take take = read_take(o.take);
  std::vector<size_t> with_mask;
  for (size_t i = 0; i < take.frames.size(); ++i)
    if (!take.frames[i].mask.empty()) with_mask.push_back(i);
  if (with_mask.empty())
    throw InputError(o.take.string() + ": no frame has a person mask; run ./kagemusha silhouettes first");

  VideoSource video(take.source.path);
  cv::Mat image;
  std::vector<double> presence;
  for (size_t k = 0; k < with_mask.size(); ++k) {
    TakeFrame& f = take.frames[with_mask[k]];
    report_progress(progress, 0.95 * static_cast<double>(k) / with_mask.size(), "keypoints, frame " + std::to_string(f.index));
    if (video.position() != f.index) video.seek(f.index);
    if (!video.read(image)) throw VideoError(take.source.path + ": the video ends before frame " + std::to_string(f.index));
    const cv::Rect box = cv::boundingRect(read_mask_png(o.take / f.mask));
    if (box.area() == 0) continue;
    f.keypoints = detector.detect(image, box);
    presence.push_back(f.keypoints->presence);
  }
  KeypointJobReport rep;
  rep.frames = static_cast<int>(presence.size());
  rep.presence_median = presence.empty() ? 0.0 : median(presence);
  rep.seconds = seconds_since(t0);
  record_stage(take, "keypoints", {{"model", o.model.filename().string()}, {"model_sha256", sha256_file(o.model)}},
               rep.seconds, rep.to_json());
  report_progress(progress, 0.97, "writing the take");
  write_updated_take(o.take, o.output_take.empty() ? o.take : o.output_take, take);
  report_progress(progress, 1.0, "keypoints done");
  return rep;
}

}  // namespace kagemusha
