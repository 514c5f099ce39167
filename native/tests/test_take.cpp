#include <gtest/gtest.h>

#include <fstream>
#include <opencv2/imgcodecs.hpp>

#include "kagemusha/take/take_io.h"
#include "kagemusha/util/atomic_file.h"
#include "kagemusha/util/errors.h"
#include "test_helpers.h"

using namespace kagemusha;
namespace fs = std::filesystem;

namespace {

Take small_take(int frames) {
  Take t;
  t.software_version = "test";
  t.created_utc = utc_now_iso8601();
  t.source.path = "/videos/clip.mp4";
  t.source.sha256 = std::string(64, 'a');
  t.source.size_bytes = 1234;
  t.source.video.frame_count = 50;
  t.source.video.fps = 30;
  t.source.video.width = 64;
  t.source.video.height = 48;
  t.source.video.codec = "h264";
  t.frame_range = {10, 10 + frames};
  t.fps = 30;
  t.camera = CameraModel::default_guess(64, 48);
  for (int i = 0; i < frames; ++i) {
    TakeFrame f;
    f.index = 10 + i;
    f.mask = mask_relative_path(f.index);
    f.quality.person_found = true;
    f.quality.mask_area = 0.1;
    f.quality.mask_confidence = 0.9;
    if (i == 1) f.quality.flags.push_back("second_person");
    if (i == 2) f.pose = nlohmann::json{{"root_position", {0, 0, 3}}, {"root_rotation", {0, 0, 0}}};
    t.frames.push_back(f);
  }
  return t;
}

void write_masks(const Take& t, const fs::path& dir) {
  for (const auto& f : t.frames) {
    cv::Mat m(48, 64, CV_8U, cv::Scalar(0));
    m(cv::Rect(10, 5, 20, 30)).setTo(255);
    write_mask_png(dir / f.mask, m);
  }
}

}  // namespace

TEST(Take, RoundTripsThroughTheFolderFormat) {
  kagemusha::testing::TempDir dir("take");
  const Take t = small_take(4);
  write_take(dir.path() / "take", t, [&](const fs::path& staging) { write_masks(t, staging); });
  const Take back = read_take(dir.path() / "take");
  ASSERT_EQ(back.frames.size(), 4u);
  EXPECT_EQ(back.frame_range.begin, 10);
  EXPECT_EQ(back.frames[1].quality.flags.at(0), "second_person");
  ASSERT_TRUE(back.frames[2].pose.has_value());
  EXPECT_EQ((*back.frames[2].pose)["root_position"][2], 3);
  EXPECT_EQ(back.camera.source, "default_guess");
  const cv::Mat mask = read_mask_png(dir.path() / "take" / back.frames[0].mask);
  EXPECT_EQ(cv::countNonZero(mask), 20 * 30);
  EXPECT_TRUE(validate_take_folder(dir.path() / "take").empty());
}

// The mask PNGs are written by our own encoder: libpng (through OpenCV) must
// read every pixel back, at widths that are not a multiple of 8 and with
// values other than 255 counting as the person.
TEST(Take, MaskPngsReadBackPixelForPixel) {
  kagemusha::testing::TempDir dir("mask_png");
  cv::RNG rng(7);
  for (const cv::Size size : {cv::Size(1, 1), cv::Size(13, 7), cv::Size(1083, 61), cv::Size(1920, 1080)}) {
    cv::Mat noise(size, CV_8U);
    rng.fill(noise, cv::RNG::UNIFORM, 0, 256);
    cv::Mat mask = noise > 140;
    mask.setTo(7, noise == 200);  // any non-zero value is the person
    const fs::path path = dir.path() / ("m_" + std::to_string(size.width) + ".png");
    write_mask_png(path, mask);
    const cv::Mat raw = cv::imread(path.string(), cv::IMREAD_UNCHANGED);
    ASSERT_EQ(raw.size(), size);
    ASSERT_EQ(raw.type(), CV_8U);
    EXPECT_EQ(cv::countNonZero(raw != ((mask != 0) & 255)), 0) << size;
    EXPECT_EQ(cv::countNonZero(read_mask_png(path) != (mask != 0)), 0) << size;
  }
}

TEST(Take, ValidationNamesTheFieldAndTheProblem) {
  nlohmann::json j = take_to_json(small_take(2));
  j["frames"][1]["quality"].erase("mask_area");
  try {
    take_from_json(j, "take.json");
    FAIL();
  } catch (const FormatError& e) {
    EXPECT_EQ(e.field(), "frames[1].quality.mask_area");
  }
  j = take_to_json(small_take(2));
  j["format_version"] = 99;
  EXPECT_THROW(take_from_json(j, "take.json"), FormatError);
  j = take_to_json(small_take(2));
  j["frame_range"]["end"] = 13;
  EXPECT_THROW(take_from_json(j, "take.json"), FormatError);
  j = take_to_json(small_take(2));
  j["camera"]["K"] = {{1, 0}, {0, 1}};
  try {
    take_from_json(j, "take.json");
    FAIL();
  } catch (const FormatError& e) {
    EXPECT_EQ(e.field(), "camera.K");
  }
  // Poses and the body model are checked against their schema too.
  j = take_to_json(small_take(2));
  j["frames"][0]["pose"] = {{"root_position", {0, 0, 3}}, {"root_rotation", {0, 0, 0}}, {"joints", {{"wing", {0, 0, 0}}}}};
  try {
    take_from_json(j, "take.json");
    FAIL();
  } catch (const FormatError& e) {
    EXPECT_EQ(e.field(), "frames[0].pose");
    EXPECT_NE(std::string(e.what()).find("wing"), std::string::npos) << e.what();
  }
  j = take_to_json(small_take(2));
  j["body_model"] = {{"height", "tall"}};
  EXPECT_THROW(take_from_json(j, "take.json"), FormatError);
}

TEST(Take, MissingAndCorruptFilesAreReported) {
  kagemusha::testing::TempDir dir("take_bad");
  const Take t = small_take(3);
  write_take(dir.path() / "take", t, [&](const fs::path& staging) { write_masks(t, staging); });
  fs::remove(dir.path() / "take" / t.frames[2].mask);
  EXPECT_THROW(read_take(dir.path() / "take"), FormatError);
  std::ofstream(dir.path() / "take" / "take.json") << "{\"format\": \"kagemusha-take\", \"format_ver";
  const auto problems = validate_take_folder(dir.path() / "take");
  ASSERT_EQ(problems.size(), 1u);
  EXPECT_NE(problems[0].find("not valid JSON"), std::string::npos);
  EXPECT_THROW(read_take(dir.path() / "nothing_here"), FileError);
}

TEST(Take, AnInterruptedWriteLeavesThePreviousTakeIntact) {
  kagemusha::testing::TempDir dir("take_atomic");
  const Take first = small_take(3);
  write_take(dir.path() / "take", first, [&](const fs::path& s) { write_masks(first, s); });
  const Take second = small_take(5);
  EXPECT_THROW(write_take(dir.path() / "take", second,
                          [&](const fs::path& s) {
                            write_masks(second, s);
                            throw std::runtime_error("simulated crash half-way");
                          }),
               std::runtime_error);
  EXPECT_EQ(read_take(dir.path() / "take").frames.size(), 3u);
  // No staging folders are left behind.
  EXPECT_EQ(kagemusha::testing::entries_in(dir.path()), 1);
  write_take(dir.path() / "take", second, [&](const fs::path& s) { write_masks(second, s); });
  EXPECT_EQ(read_take(dir.path() / "take").frames.size(), 5u);
}

TEST(AtomicFile, ReplacesContentsWithoutTemporaries) {
  kagemusha::testing::TempDir dir("atomic");
  write_file_atomic(dir.path() / "a.txt", "one");
  write_file_atomic(dir.path() / "a.txt", "two");
  EXPECT_EQ(read_file(dir.path() / "a.txt"), "two");
  EXPECT_EQ(kagemusha::testing::entries_in(dir.path()), 1);
}
