#include <gtest/gtest.h>

#include <fstream>

#include <opencv2/imgproc.hpp>
#include <opencv2/videoio.hpp>

#include "kagemusha/acquire/decoded_frame_reader.h"
#include "kagemusha/acquire/reference_frame_sampler.h"
#include "kagemusha/acquire/video_source.h"
#include "kagemusha/pipeline/silhouette_job.h"
#include "kagemusha/util/errors.h"
#include "test_helpers.h"

using namespace kagemusha;
namespace fs = std::filesystem;

namespace {

// A short clip whose frames carry their own index as a grey level.
fs::path write_counting_video(const fs::path& dir, int frames, cv::Size size = {160, 120}) {
  const fs::path path = dir / "counting.avi";
  cv::VideoWriter writer(path.string(), cv::CAP_FFMPEG, cv::VideoWriter::fourcc('M', 'J', 'P', 'G'), 25.0, size);
  EXPECT_TRUE(writer.isOpened());
  for (int i = 0; i < frames; ++i) writer.write(cv::Mat(size, CV_8UC3, cv::Scalar::all(i * 8)));
  return path;
}

}  // namespace

TEST(FrameRange, ParsesAndResolves) {
  EXPECT_EQ(FrameRange::parse("3:10").begin, 3);
  EXPECT_EQ(FrameRange::parse("3:10").end, 10);
  EXPECT_EQ(FrameRange::parse(":5").begin, 0);
  EXPECT_EQ(FrameRange::parse("5:").resolved(20).end, 20);
  EXPECT_THROW(FrameRange::parse("5"), InputError);
  EXPECT_THROW(FrameRange::parse("a:b"), InputError);
  EXPECT_THROW(FrameRange::parse("0:30").resolved(20), InputError);
  EXPECT_THROW(FrameRange::parse("10:5").resolved(20), InputError);
}

TEST(VideoSource, StreamsEveryFrameInOrder) {
  kagemusha::testing::TempDir dir("video");
  const fs::path path = write_counting_video(dir.path(), 20);
  VideoSource video(path);
  EXPECT_EQ(video.info().frame_count, 20);
  EXPECT_EQ(video.info().width, 160);
  EXPECT_EQ(video.info().height, 120);
  EXPECT_NEAR(video.info().fps, 25.0, 1e-6);
  cv::Mat frame;
  int n = 0;
  while (video.read(frame)) {
    EXPECT_NEAR(cv::mean(frame)[0], n * 8, 3.0) << "frame " << n;
    ++n;
  }
  EXPECT_EQ(n, 20);
  video.seek(12);
  ASSERT_TRUE(video.read(frame));
  EXPECT_NEAR(cv::mean(frame)[0], 12 * 8, 3.0);
}

TEST(VideoSource, ClearErrorsForBadFiles) {
  kagemusha::testing::TempDir dir("badvideo");
  EXPECT_THROW(VideoSource(dir.path() / "missing.mp4"), FileError);
  EXPECT_THROW(VideoSource(dir.path()), FileError);
  std::ofstream(dir.path() / "empty.mp4").close();
  EXPECT_THROW(VideoSource(dir.path() / "empty.mp4"), VideoError);
  std::ofstream(dir.path() / "notes.mp4") << "this is a text file, not a video\n";
  try {
    VideoSource v(dir.path() / "notes.mp4");
    FAIL() << "a text file opened as a video";
  } catch (const VideoError& e) {
    EXPECT_NE(std::string(e.what()).find("notes.mp4"), std::string::npos);
  }
}

TEST(VideoSource, DetectsATruncatedFile) {
  kagemusha::testing::TempDir dir("truncated");
  const fs::path full = write_counting_video(dir.path(), 60, {320, 240});
  // Keep the header and the first third of the data: the container still
  // declares 60 frames.
  std::ifstream in(full, std::ios::binary);
  std::string bytes((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  const fs::path cut = dir.path() / "cut.avi";
  std::ofstream(cut, std::ios::binary) << bytes.substr(0, bytes.size() / 3);
  bool threw = false;
  int decoded = 0;
  try {
    VideoSource video(cut);
    cv::Mat frame;
    while (video.read(frame)) ++decoded;
  } catch (const VideoError& e) {
    threw = true;
    EXPECT_NE(std::string(e.what()).find("truncated"), std::string::npos) << e.what();
  }
  EXPECT_TRUE(threw) << "decoded " << decoded << " frames of a cut file without complaint";

  // The direct reader of the mask pass stops where the data stops, and the
  // silhouette stage says so and writes no take.
  if (auto reader = DecodedFrameReader::open(cut, FrameRange{0, 60})) {
    DecodedFrame frame;
    int read = 0;
    try {
      while (reader->next(frame)) ++read;
    } catch (const VideoError&) {
    }
    EXPECT_LT(read, 60);
  }
  SilhouetteJobOptions o;
  o.video = cut;
  o.output_take = dir.path() / "take";
  o.mode = "fast";
  try {
    run_silhouette_job(o, nullptr);
    FAIL() << "a cut file gave a take";
  } catch (const Error& e) {
    EXPECT_TRUE(std::string(e.what()).find("truncated") != std::string::npos ||
                std::string(e.what()).find("ended after") != std::string::npos)
        << e.what();
  }
  EXPECT_FALSE(fs::exists(o.output_take));
}

TEST(VideoSource, ReadsTheSharedFootage) {
  KAGEMUSHA_REQUIRE_SHARED_DATA();
  VideoSource video(kagemusha::testing::shared_data() / "videos" / "pose2sim_single_cam02.mp4");
  EXPECT_EQ(video.info().width, 1080);
  EXPECT_EQ(video.info().height, 1920);
  EXPECT_EQ(video.info().frame_count, 100);
  EXPECT_NEAR(video.info().fps, 60.0, 1e-6);
  EXPECT_EQ(video.info().codec, "vp09");
  EXPECT_EQ(video.info().rotation_degrees, 0);
}

TEST(ReferenceFrameSampler, ServesEveryPickInOrderWithTheReadersPixels) {
  kagemusha::testing::TempDir dir("sampler");
  const fs::path path = write_counting_video(dir.path(), 30);  // intra-only: every frame decodable
  VideoSource video(path);
  std::vector<cv::Mat> frames;
  for (cv::Mat f; video.read(f);) frames.push_back(f.clone());
  const std::vector<int> picks = {0, 3, 4, 17, 29};
  std::vector<size_t> served;
  ASSERT_TRUE(for_each_reference_frame(path, picks, [&](size_t k, const cv::Mat& frame) {
    served.push_back(k);
    ASSERT_EQ(frame.size(), frames[0].size());
    EXPECT_EQ(cv::norm(frame, frames[static_cast<size_t>(picks[k])], cv::NORM_INF), 0.0) << "pick " << k;
  }));
  EXPECT_EQ(served, (std::vector<size_t>{0, 1, 2, 3, 4}));
  // Picks past the end are simply not served.
  served.clear();
  ASSERT_TRUE(for_each_reference_frame(path, {10, 40}, [&](size_t k, const cv::Mat&) { served.push_back(k); }));
  EXPECT_EQ(served, (std::vector<size_t>{0}));
  EXPECT_FALSE(for_each_reference_frame(dir.path() / "missing.mp4", {0}, [](size_t, const cv::Mat&) {}));
  // Shrunk in the conversion: close to the reader's frame shrunk by area averaging.
  const cv::Size quarter(frames[0].cols / 4, frames[0].rows / 4);
  ASSERT_TRUE(for_each_reference_frame(
      path, {12}, [&](size_t, const cv::Mat& frame) {
        ASSERT_EQ(frame.size(), quarter);
        cv::Mat expected;
        cv::resize(frames[12], expected, quarter, 0, 0, cv::INTER_AREA);
        EXPECT_LT(cv::norm(frame, expected, cv::NORM_L1) / (frame.total() * 3), 2.0);
      },
      [&](size_t) { return quarter; }));
}

TEST(ReferenceFrameSampler, SkipsBFramesOfSharedFootageButMatchesTheReader) {
  KAGEMUSHA_REQUIRE_SHARED_DATA();
  const fs::path path = kagemusha::testing::shared_data() / "videos" / "pose2sim_single_cam01.mp4";  // H.264 with B-frames
  VideoSource video(path);
  std::vector<cv::Mat> frames;
  for (cv::Mat f; video.read(f);) frames.push_back(f.clone());
  std::vector<int> picks;
  for (int p = 0; p < 100; p += 9) picks.push_back(p);
  size_t served = 0;
  ASSERT_TRUE(for_each_reference_frame(path, picks, [&](size_t k, const cv::Mat& frame) {
    ++served;
    // The frame served is one at or a few after the pick, pixel for pixel the reader's.
    double best = 1e9;
    int at = -1;
    for (int i = picks[k]; i < std::min<int>(picks[k] + 4, static_cast<int>(frames.size())); ++i) {
      const double d = cv::norm(frame, frames[static_cast<size_t>(i)], cv::NORM_INF);
      if (d < best) best = d, at = i;
    }
    EXPECT_EQ(best, 0.0) << "pick " << picks[k] << " (nearest match frame " << at << ")";
  }));
  EXPECT_EQ(served, picks.size());
  // Shrunk to a quarter in the conversion: within 2 grey levels on average of the
  // reader's frame shrunk by area averaging (the frame served for pick 0 is frame 0).
  const cv::Size quarter(frames[0].cols / 4, frames[0].rows / 4);
  ASSERT_TRUE(for_each_reference_frame(
      path, {0}, [&](size_t, const cv::Mat& frame) {
        cv::Mat expected;
        cv::resize(frames[0], expected, quarter, 0, 0, cv::INTER_AREA);
        EXPECT_LT(cv::norm(frame, expected, cv::NORM_L1) / (frame.total() * 3), 2.0);
      },
      [&](size_t) { return quarter; }));
}

namespace {

// Every frame of `range` from the direct reader, whole and in parts, against
// VideoSource's frames `expected` (those of the range, in order).
void expect_reader_matches(const fs::path& path, FrameRange range, const std::vector<cv::Mat>& expected) {
  auto reader = DecodedFrameReader::open(path, range);
  ASSERT_TRUE(reader) << path;
  BgrConverter convert;
  DecodedFrame frame;
  size_t n = 0;
  cv::Mat whole, small;
  while (reader->next(frame)) {
    ASSERT_LT(n, expected.size());
    const cv::Mat& want = expected[n];
    ASSERT_EQ(frame.size(), want.size());
    convert.whole(frame, frame.size(), whole);
    EXPECT_EQ(cv::norm(whole, want, cv::NORM_INF), 0.0) << "frame " << range.begin + static_cast<int>(n);
    // Parts at odd places and sizes: the same pixels as the whole frame's.
    for (const cv::Rect r : {cv::Rect(0, 0, 1, 1), cv::Rect(3, 5, 17, 9), cv::Rect(want.cols / 3 + 1, want.rows / 4 + 1,
                                                                                    want.cols / 2, want.rows / 2 - 1),
                             cv::Rect(want.cols - 5, want.rows - 3, 5, 3)}) {
      const cv::Mat part = convert.region(frame, r);
      ASSERT_EQ(part.size(), r.size());
      EXPECT_EQ(cv::norm(part, want(r), cv::NORM_INF), 0.0) << "frame " << n << " region " << r;
    }
    // Shrunk in the conversion: close to the reader's frame shrunk by area averaging.
    const cv::Size quarter(want.cols / 4, want.rows / 4);
    convert.whole(frame, quarter, small);
    cv::Mat shrunk;
    cv::resize(want, shrunk, quarter, 0, 0, cv::INTER_AREA);
    EXPECT_LT(cv::norm(small, shrunk, cv::NORM_L1) / (small.total() * 3), 2.0);
    ++n;
  }
  EXPECT_EQ(n, expected.size());
  EXPECT_EQ(reader->frames_read(), static_cast<int>(expected.size()));
  EXPECT_THROW(convert.region(frame, cv::Rect(-1, 0, 4, 4)), InputError);
}

}  // namespace

TEST(DecodedFrameReader, GivesTheReadersPixelsWholeAndInParts) {
  kagemusha::testing::TempDir dir("decoded");
  const fs::path path = write_counting_video(dir.path(), 12, {162, 98});
  VideoSource video(path);
  std::vector<cv::Mat> frames;
  for (cv::Mat f; video.read(f);) frames.push_back(f.clone());
  expect_reader_matches(path, FrameRange{0, 12}, frames);
  expect_reader_matches(path, FrameRange{5, 9}, std::vector<cv::Mat>(frames.begin() + 5, frames.begin() + 9));
  EXPECT_FALSE(DecodedFrameReader::open(dir.path() / "missing.mp4", FrameRange{0, 1}));
}

TEST(DecodedFrameReader, MatchesTheReaderOnSharedFootageWithBFrames) {
  KAGEMUSHA_REQUIRE_SHARED_DATA();
  const fs::path path = kagemusha::testing::shared_data() / "videos" / "pose2sim_single_cam01.mp4";
  VideoSource video(path);
  std::vector<cv::Mat> frames;
  for (cv::Mat f; frames.size() < 24 && video.read(f);) frames.push_back(f.clone());
  expect_reader_matches(path, FrameRange{0, 24}, frames);
}
