#include <gtest/gtest.h>
#include <ImfArray.h>
#include <ImfRgbaFile.h>
#include <opencv2/imgcodecs.hpp>

#include <algorithm>
#include <random>

#include <opencv2/imgproc.hpp>
#include <opencv2/videoio.hpp>

#include "kagemusha/pipeline/silhouette_job.h"
#include "kagemusha/silhouette/contact_sheet.h"
#include "kagemusha/silhouette/matte_import.h"
#include "kagemusha/silhouette/person_check.h"
#include "kagemusha/silhouette/silhouette_extractor.h"
#include "kagemusha/take/take_io.h"
#include "kagemusha/util/errors.h"
#include "test_helpers.h"

using namespace kagemusha;
namespace fs = std::filesystem;

namespace {

// A textured room: smooth colour gradients plus fine noise, like a real wall.
cv::Mat textured_background(cv::Size size) {
  cv::Mat bg(size, CV_8UC3);
  std::mt19937 rng(7);
  std::uniform_int_distribution<int> noise(-6, 6);
  for (int y = 0; y < size.height; ++y)
    for (int x = 0; x < size.width; ++x)
      bg.at<cv::Vec3b>(y, x) = cv::Vec3b(cv::saturate_cast<uchar>(90 + x / 8 + noise(rng)),
                                         cv::saturate_cast<uchar>(120 + y / 6 + noise(rng)),
                                         cv::saturate_cast<uchar>(150 - x / 10 + noise(rng)));
  return bg;
}

// A crude person (head, torso, legs) at horizontal position `cx`, with a
// shadow on the floor beside the feet; returns the exact person mask.
cv::Mat draw_person(cv::Mat& frame, int cx, bool shadow) {
  const int h = frame.rows;
  cv::Mat mask = cv::Mat::zeros(frame.size(), CV_8U);
  cv::ellipse(mask, {cx, h / 5}, {h / 22, h / 18}, 0, 0, 360, 255, -1);
  cv::rectangle(mask, {cx - h / 12, h / 4}, {cx + h / 12, h / 2 + h / 10}, 255, -1);
  cv::rectangle(mask, {cx - h / 12, h / 2 + h / 10}, {cx - h / 50, h - h / 8}, 255, -1);
  cv::rectangle(mask, {cx + h / 50, h / 2 + h / 10}, {cx + h / 12, h - h / 8}, 255, -1);
  if (shadow) {
    cv::Mat shade = cv::Mat::zeros(frame.size(), CV_8U);
    cv::ellipse(shade, {cx + h / 6, h - h / 10}, {h / 5, h / 30}, 0, 0, 360, 255, -1);
    cv::Mat darker;
    frame.convertTo(darker, -1, 0.65, 0);  // a soft indoor shadow
    darker.copyTo(frame, shade & ~mask);
  }
  frame.setTo(cv::Scalar(40, 60, 200), mask);  // red top and trousers
  cv::Mat legs = mask.clone();
  legs(cv::Rect(0, 0, frame.cols, h / 2 + h / 10)).setTo(0);
  frame.setTo(cv::Scalar(120, 50, 30), legs);
  return mask;
}

fs::path write_video(const fs::path& path, const std::vector<cv::Mat>& frames) {
  cv::VideoWriter w(path.string(), cv::CAP_FFMPEG, cv::VideoWriter::fourcc('M', 'J', 'P', 'G'), 30,
                    frames.front().size());
  for (const auto& f : frames) w.write(f);
  return path;
}

SilhouetteJobOptions job_options(const fs::path& video, const fs::path& take) {
  SilhouetteJobOptions o;
  o.video = video;
  o.output_take = take;
  return o;
}

double iou(const cv::Mat& a, const cv::Mat& b) {
  const double inter = cv::countNonZero(a & b), uni = cv::countNonZero(a | b);
  return uni > 0 ? inter / uni : 1.0;
}

struct WalkClip {
  std::vector<cv::Mat> frames, masks;
  cv::Mat plate;
};

WalkClip walking_clip(cv::Size size, int n) {
  WalkClip clip;
  clip.plate = textured_background(size);
  for (int i = 0; i < n; ++i) {
    cv::Mat f = clip.plate.clone();
    const int cx = size.width / 10 + i * (size.width * 8 / 10) / (n - 1);
    clip.masks.push_back(draw_person(f, cx, true));
    clip.frames.push_back(f);
  }
  return clip;
}

}  // namespace

TEST(Silhouette, MedianBackgroundFindsAWalkingPersonAndIgnoresTheShadow) {
  const WalkClip clip = walking_clip({640, 360}, 25);
  SilhouetteExtractor extractor(BackgroundModel::from_median(clip.frames), SilhouetteParams{});
  double worst = 1.0;
  for (size_t i = 0; i < clip.frames.size(); ++i) {
    const SilhouetteResult r = extractor.process(clip.frames[i]);
    ASSERT_TRUE(r.found) << "frame " << i;
    EXPECT_FALSE(r.second_person);
    worst = std::min(worst, iou(r.mask, clip.masks[i]));
  }
  EXPECT_GT(worst, 0.93);
}

// The camera re-adjusting its white balance for two frames (every pixel's
// blue drops by a third, so no shadow test explains it): those frames are
// refused as a sudden change, not taken as a person the size of the frame,
// and the person is followed again right after them.
TEST(Silhouette, ASuddenChangeOfTheWholeSceneIsNoPerson) {
  const WalkClip clip = walking_clip({640, 360}, 25);
  SilhouetteExtractor extractor(BackgroundModel::from_median(clip.frames), SilhouetteParams{});
  for (size_t i = 0; i < clip.frames.size(); ++i) {
    cv::Mat frame = clip.frames[i];
    const bool changed = i == 10 || i == 11;
    if (changed) cv::multiply(clip.frames[i], cv::Scalar(0.66, 1.0, 1.0), frame);
    const SilhouetteResult r = extractor.process(frame);
    if (changed) {
      EXPECT_TRUE(r.sudden_change) << "frame " << i;
      EXPECT_FALSE(r.found) << "frame " << i;
      EXPECT_EQ(cv::countNonZero(r.mask), 0) << "frame " << i;
    } else {
      EXPECT_FALSE(r.sudden_change) << "frame " << i;
      ASSERT_TRUE(r.found) << "frame " << i;
      EXPECT_GT(iou(r.mask, clip.masks[i]), 0.9) << "frame " << i;
    }
  }
}

TEST(Background, MedianOfFewFullSizeFramesIsThePerPixelMedian) {
  // 7 noisy frames of odd size (the min/max network works on strips of rows).
  std::mt19937 rng(3);
  std::uniform_int_distribution<int> value(0, 255);
  std::vector<cv::Mat> frames(7, cv::Mat());
  for (auto& f : frames) {
    f.create(37, 23, CV_8UC3);
    for (int y = 0; y < f.rows; ++y)
      for (int x = 0; x < f.cols; ++x) f.at<cv::Vec3b>(y, x) = cv::Vec3b(value(rng), value(rng), value(rng));
  }
  const BackgroundModel noise = BackgroundModel::from_median(frames);
  const BackgroundModel model = BackgroundModel::from_median_with_noise(frames, noise);
  int wrong = 0;
  for (int y = 0; y < 37; ++y)
    for (int x = 0; x < 23; ++x)
      for (int c = 0; c < 3; ++c) {
        std::vector<int> v;
        for (const auto& f : frames) v.push_back(f.at<cv::Vec3b>(y, x)[c]);
        std::sort(v.begin(), v.end());
        wrong += model.colour().at<cv::Vec3f>(y, x)[c] != static_cast<float>(v[3]);
      }
  EXPECT_EQ(wrong, 0);
}

TEST(Background, MedianAndSpreadOfManyFramesArePerPixel) {
  // 31 frames (the sampler's count) and 12 (an even count: the upper median),
  // of small values so that the spread stays under the cap of 12 grey levels.
  for (const int count : {31, 12}) {
    std::mt19937 rng(static_cast<unsigned>(count));
    std::uniform_int_distribution<int> value(100, 110);
    std::vector<cv::Mat> frames(static_cast<size_t>(count), cv::Mat());
    for (auto& f : frames) {
      f.create(19, 29, CV_8UC3);
      for (int y = 0; y < f.rows; ++y)
        for (int x = 0; x < f.cols; ++x) f.at<cv::Vec3b>(y, x) = cv::Vec3b(value(rng), value(rng), value(rng));
    }
    const BackgroundModel model = BackgroundModel::from_median(frames);
    int wrong_median = 0, wrong_noise = 0;
    for (int y = 0; y < 19; ++y)
      for (int x = 0; x < 29; ++x) {
        int spread = 0;
        for (int c = 0; c < 3; ++c) {
          std::vector<int> v, d;
          for (const auto& f : frames) v.push_back(f.at<cv::Vec3b>(y, x)[c]);
          std::sort(v.begin(), v.end());
          const int median = v[static_cast<size_t>(count / 2)];
          for (const int x_i : v) d.push_back(std::abs(x_i - median));
          std::sort(d.begin(), d.end());
          spread = std::max(spread, d[static_cast<size_t>(count / 2)]);
          wrong_median += model.colour().at<cv::Vec3f>(y, x)[c] != static_cast<float>(median);
        }
        const float expected = std::min(12.0f, std::max(2.5f, 1.4826f * static_cast<float>(spread)));
        wrong_noise += std::abs(model.noise().at<float>(y, x) - expected) > 1e-4f;
      }
    EXPECT_EQ(wrong_median, 0) << count << " frames";
    EXPECT_EQ(wrong_noise, 0) << count << " frames";
  }
}

TEST(Silhouette, AFrameShrunkElsewhereGivesTheSameMask) {
  const WalkClip clip = walking_clip({960, 540}, 6);
  const BackgroundModel plate = BackgroundModel::from_plate({clip.plate});
  SilhouetteExtractor here(plate, SilhouetteParams{}), elsewhere(plate, SilhouetteParams{});
  for (size_t i = 0; i < clip.frames.size(); ++i) {
    const cv::Mat a = here.process(clip.frames[i]).mask;
    const cv::Mat b = elsewhere.process(clip.frames[i], elsewhere.shrink(clip.frames[i])).mask;
    EXPECT_EQ(cv::countNonZero(a != b), 0) << "frame " << i;
  }
  EXPECT_THROW(here.process(clip.frames[0], clip.frames[0]), InputError);  // not at the working size
}

TEST(Silhouette, CleanPlateGivesNearExactMasks) {
  const WalkClip clip = walking_clip({960, 540}, 8);
  SilhouetteExtractor extractor(BackgroundModel::from_plate({clip.plate}), SilhouetteParams{});
  for (size_t i = 0; i < clip.frames.size(); ++i) {
    const SilhouetteResult r = extractor.process(clip.frames[i]);
    EXPECT_GT(iou(r.mask, clip.masks[i]), 0.97) << "frame " << i;
  }
}

TEST(Silhouette, KeepsThePersonAndFlagsASecondOne) {
  cv::Mat mask = cv::Mat::zeros(300, 400, CV_8U);
  cv::rectangle(mask, {50, 50}, {100, 250}, 255, -1);    // the person
  cv::rectangle(mask, {52, 255}, {70, 270}, 255, -1);    // a foot split off by noise
  cv::rectangle(mask, {300, 80}, {340, 240}, 255, -1);   // somebody else
  cv::rectangle(mask, {200, 10}, {202, 12}, 255, -1);    // speckle
  const PersonSelection s = select_person(mask, std::nullopt, RegionParams{});
  ASSERT_TRUE(s.found);
  EXPECT_TRUE(s.second_person);
  EXPECT_EQ(s.mask.at<uchar>(260, 60), 255);   // foot kept
  EXPECT_EQ(s.mask.at<uchar>(150, 320), 0);    // other person dropped
  // With the previous box on the other person, temporal consistency follows them.
  const PersonSelection t = select_person(mask, cv::Rect(295, 75, 50, 170), RegionParams{});
  EXPECT_EQ(t.mask.at<uchar>(150, 320), 255);
  EXPECT_EQ(t.mask.at<uchar>(150, 75), 0);
}

TEST(Silhouette, FillsHolesButNotOpenBays) {
  cv::Mat m = cv::Mat::zeros(100, 100, CV_8U);
  cv::rectangle(m, {20, 20}, {80, 80}, 255, -1);
  cv::rectangle(m, {40, 40}, {50, 50}, 0, -1);   // enclosed hole
  cv::rectangle(m, {60, 0}, {70, 50}, 0, -1);    // bay open to the border
  fill_holes(m);
  EXPECT_EQ(m.at<uchar>(45, 45), 255);
  EXPECT_EQ(m.at<uchar>(30, 65), 0);
}

TEST(SilhouetteJob, WritesATakeWithOneMaskPerFrameAndAContactSheet) {
  kagemusha::testing::TempDir dir("job");
  const WalkClip clip = walking_clip({480, 270}, 30);
  const fs::path video = write_video(dir.path() / "walk.avi", clip.frames);
  SilhouetteJobOptions o = job_options(video, dir.path() / "take");
  o.frames = "5:25";
  std::vector<double> fractions;
  const SilhouetteJobReport r = run_silhouette_job(o, [&](double f, const std::string&) {
    fractions.push_back(f);
    return true;
  });
  EXPECT_EQ(r.frames, 20);
  EXPECT_EQ(r.mode_used, "fast");
  EXPECT_TRUE(std::is_sorted(fractions.begin(), fractions.end()));
  EXPECT_DOUBLE_EQ(fractions.back(), 1.0);
  const Take take = read_take(o.output_take);
  ASSERT_EQ(take.frames.size(), 20u);
  EXPECT_EQ(take.frames.front().index, 5);
  EXPECT_EQ(take.source.sha256.size(), 64u);
  ASSERT_NE(take.stage("silhouettes"), nullptr);
  EXPECT_TRUE(fs::exists(o.output_take / "contact_sheet.png"));
  double mean_iou = 0;
  for (const auto& f : take.frames) mean_iou += iou(read_mask_png(o.output_take / f.mask), clip.masks[f.index]);
  EXPECT_GT(mean_iou / 20, 0.9);
}

TEST(SilhouetteJob, CancellingLeavesNoTakeBehind) {
  kagemusha::testing::TempDir dir("cancel");
  const WalkClip clip = walking_clip({320, 180}, 12);
  const fs::path video = write_video(dir.path() / "walk.avi", clip.frames);
  SilhouetteJobOptions o = job_options(video, dir.path() / "take");
  EXPECT_THROW(run_silhouette_job(o, [](double f, const std::string&) { return f < 0.5; }), Cancelled);
  EXPECT_FALSE(fs::exists(o.output_take));
  EXPECT_EQ(kagemusha::testing::entries_in(dir.path()), 1);  // only the video
}

TEST(SilhouetteJob, SaysSoWhenThereIsNobody) {
  kagemusha::testing::TempDir dir("empty_scene");
  const cv::Mat plate = textured_background({320, 180});
  const fs::path video = write_video(dir.path() / "empty.avi", std::vector<cv::Mat>(12, plate));
  SilhouetteJobOptions o = job_options(video, dir.path() / "take");
  o.mode = "fast";
  try {
    run_silhouette_job(o, nullptr);
    FAIL() << "an empty scene produced a take";
  } catch (const InputError& e) {
    EXPECT_NE(std::string(e.what()).find("no person"), std::string::npos) << e.what();
  }
  EXPECT_FALSE(fs::exists(o.output_take));
}

TEST(ContactSheet, PicksSpreadFramesIncludingTheEnds) {
  const auto picks = contact_sheet_picks(100, 5);
  ASSERT_EQ(picks.size(), 5u);
  EXPECT_EQ(picks.front(), 0);
  EXPECT_EQ(picks.back(), 99);
  EXPECT_EQ(contact_sheet_picks(3, 10).size(), 3u);
}

TEST(MatteImport, ReadsExrAlphaAndPngSequences) {
  kagemusha::testing::TempDir dir("mattes");
  // EXR with alpha: coverage 0.7 inside a box, 0.3 elsewhere (threshold 0.5).
  const int w = 64, h = 48;
  {
    Imf::Array2D<Imf::Rgba> pixels(h, w);
    for (int y = 0; y < h; ++y)
      for (int x = 0; x < w; ++x) {
        const bool inside = x >= 10 && x < 30 && y >= 5 && y < 40;
        pixels[y][x] = Imf::Rgba(0.1f, 0.1f, 0.1f, inside ? 0.7f : 0.3f);
      }
    Imf::RgbaOutputFile out((dir.path() / "shot_0003.exr").c_str(), w, h, Imf::WRITE_RGBA);
    out.setFrameBuffer(&pixels[0][0], 1, w);
    out.writePixels(h);
  }
  const auto files = list_matte_files((dir.path() / "shot_%04d.exr").string(), 3, 1);
  ASSERT_EQ(files.size(), 1u);
  const cv::Mat m = read_matte(files[0], {w, h});
  EXPECT_EQ(cv::countNonZero(m), 20 * 35);
  EXPECT_THROW(read_matte(files[0], {w + 1, h}), InputError);
  EXPECT_THROW(list_matte_files((dir.path() / "shot_%04d.exr").string(), 3, 2), FileError);  // frame 4 missing
  // A folder of 16-bit grey PNGs, in name order.
  std::filesystem::create_directories(dir.path() / "png");
  for (int i = 0; i < 3; ++i) {
    cv::Mat grey(h, w, CV_16U, cv::Scalar(i == 1 ? 60000 : 1000));
    cv::imwrite((dir.path() / "png" / ("m" + std::to_string(i) + ".png")).string(), grey);
  }
  const auto pngs = list_matte_files((dir.path() / "png").string(), 0, 3);
  ASSERT_EQ(pngs.size(), 3u);
  EXPECT_EQ(cv::countNonZero(read_matte(pngs[1], {w, h})), w * h);
  EXPECT_EQ(cv::countNonZero(read_matte(pngs[0], {w, h})), 0);
}

namespace {

// A stick person: torso, head and two legs, as 0/255.
cv::Mat stick_person(cv::Size size) {
  cv::Mat m = cv::Mat::zeros(size, CV_8U);
  cv::ellipse(m, {200, 150}, {45, 80}, 0, 0, 360, 255, cv::FILLED);  // torso
  cv::circle(m, {200, 50}, 28, 255, cv::FILLED);                    // head
  cv::line(m, {180, 220}, {165, 380}, 255, 30);                     // legs
  cv::line(m, {220, 220}, {235, 380}, 255, 30);
  return m;
}

}  // namespace

TEST(PersonCheck, AddsAMissedTorsoAndLeavesTheOutlineAlone) {
  const cv::Size size(400, 400);
  const cv::Mat body = stick_person(size);
  // The person network's view: the body with an edge 3 px off (coarse), sure of the rest.
  cv::Mat coarse;
  cv::dilate(body, coarse, cv::getStructuringElement(cv::MORPH_ELLIPSE, {7, 7}));
  cv::Mat logits(size, CV_32F, cv::Scalar(-20.0f));
  logits.setTo(10.0f, coarse);
  // The salient-object mask: the legs only (the back not salient), and a mat beside the feet
  // it took in; the network also calls a patch of floor away from the mask person.
  cv::Mat mask = body.clone();
  mask.rowRange(0, 225).setTo(0);
  cv::rectangle(mask, cv::Rect(250, 340, 90, 50), 255, cv::FILLED);
  logits(cv::Rect(20, 20, 60, 60)).setTo(10.0f);
  ASSERT_LT(iou(mask, body), 0.5);

  const PersonCheck check = check_person(mask, logits, person_check_radius(380));
  EXPECT_GT(check.added_pixels, 15000);  // the torso and head
  // The torso comes back with the network's coarse edge; the legs keep the mask's own.
  cv::Mat without_mat = check.mask.clone();
  without_mat(cv::Rect(250, 340, 90, 50)).setTo(0);
  EXPECT_GT(iou(without_mat, body), 0.9);  // the torso's edge is the network's, 3 px out
  const cv::Rect legs(0, 240, 400, 90);    // above the mat
  EXPECT_EQ(cv::countNonZero(check.mask(legs) != body(legs)), 0);
  // What the mask took in stays (the check only adds); what does not touch the person is not added.
  EXPECT_GT(check.mask.at<uchar>(370, 320), 0);
  EXPECT_EQ(check.mask.at<uchar>(50, 50), 0);
}

TEST(PersonCheck, AgreesWithAGoodMaskAndRefusesMismatchedInput) {
  const cv::Size size(400, 400);
  const cv::Mat body = stick_person(size);
  cv::Mat coarse;
  cv::erode(body, coarse, cv::getStructuringElement(cv::MORPH_ELLIPSE, {5, 5}));  // the network 2 px inside
  cv::Mat logits(size, CV_32F, cv::Scalar(-20.0f));
  logits.setTo(10.0f, coarse);
  const PersonCheck check = check_person(body, logits, person_check_radius(380));
  EXPECT_EQ(check.added_pixels, 0);
  // The 2-px rim the network disowns stays: the check never takes away.
  EXPECT_EQ(cv::countNonZero(check.mask != body), 0);
  EXPECT_THROW(check_person(body, cv::Mat(200, 200, CV_32F, cv::Scalar(0.0f)), 6), InputError);
  EXPECT_THROW(check_person(body, logits, 0), InputError);
  EXPECT_EQ(person_check_radius(40), 2);
  EXPECT_EQ(person_check_radius(1000), 15);
}
