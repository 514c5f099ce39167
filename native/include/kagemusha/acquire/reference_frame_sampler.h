#pragma once
// Frames spread over a clip, read fast, for statistics such as a temporal
// median background. Decoding every frame to reach evenly spaced ones costs
// nearly a full decode of the clip; this reader asks FFmpeg's decoder (the one
// OpenCV's video reader uses) to skip the frames no other frame refers to
// (most B-frames of H.264), and to decode on all cores. The frames it returns
// are the first decoded frame at or after each requested position, converted
// to BGR exactly as OpenCV's reader converts them.
#include <filesystem>
#include <functional>
#include <vector>

#include <opencv2/core.hpp>

namespace kagemusha {

// Calls `use(k, frame)` for each of `picks` (frame numbers, ascending) that
// the clip reaches, in order, with the nearest decodable frame at or after it.
// Returns false, having called nothing, when this reader cannot serve the
// file (rotated video, unusual layout): read it with VideoSource instead.
// Throws VideoError when decoding fails part-way.
// `size_for(k)`, if given, is the size pick k is wanted at: the conversion
// then also shrinks it (area averaging), which at a quarter of 1080p costs a
// fraction of converting the full frame; empty = the frame's own size.
bool for_each_reference_frame(const std::filesystem::path& video, const std::vector<int>& picks,
                              const std::function<void(size_t, const cv::Mat&)>& use,
                              const std::function<cv::Size(size_t)>& size_for = nullptr);

}  // namespace kagemusha
