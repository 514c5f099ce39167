// Texture accumulation on a synthetic frame with known colours: the body mesh
// posed in front of a camera, the "video" painted with the mesh's own part
// colours, so every texel seen must come back with its part's colour; the
// fill gives every chart texel a colour and mirrors the left/right twins.
#include <algorithm>
#include <numeric>
#include <vector>

#include <gtest/gtest.h>
#include <opencv2/imgproc.hpp>

#include "kagemusha/model/body_mesh.h"
#include "kagemusha/model/rasterizer.h"
#include "kagemusha/pipeline/texture_job.h"
#include "kagemusha/texture/room_plate.h"
#include "kagemusha/texture/texture_atlas.h"
#include "kagemusha/util/errors.h"

namespace kagemusha {
namespace {

cv::Vec3b part_colour(int part) { return {static_cast<uint8_t>(40 + 13 * part), static_cast<uint8_t>(200 - 11 * part), static_cast<uint8_t>(90 + 7 * part)}; }

// A standard adult 3.5 m in front of the camera, facing it (y up): the body
// mesh posed there and the model's own render of it (part labels, mask).
struct FacingBody {
  BodyShape shape = BodyShape::standard_adult(1.75);
  BodyMesh mesh = build_body_mesh(shape);
  CameraModel camera;
  std::vector<Eigen::Vector3f> positions, normals;
  ModelImage labels;

  FacingBody(int width, int height) : camera(CameraModel::default_guess(width, height)) {
    BodyPose pose = mesh.bind_pose;
    pose.root_position = Eigen::Vector3d(0.0, 0.1, 3.5);
    pose.root_rotation = Eigen::Vector3d(3.14159265358979, 0.0, 0.0);
    pose_body_mesh(shape, mesh, pose, positions, normals);
    labels = render_model(shape, forward_kinematics(shape, pose), camera, false);
  }
  // A frame of one colour all over.
  cv::Mat painted(const cv::Scalar& bgr) const { return cv::Mat(camera.height, camera.width, CV_8UC3, bgr); }
  // `image` taken as a frame of this scene: the body where the model shows it.
  void show(TextureAccumulator& atlas, const cv::Mat& image) const {
    atlas.add_frame(positions, normals, image, labels.mask(), camera);
  }
};

// Plain weighted-mean settings (no sharpness weights: the painted frames have no detail).
TextureSettings plain_settings(int size) {
  TextureSettings settings;
  settings.size = size;
  settings.sharpness_floor = 0;
  return settings;
}

// Distances (0..255 levels) of the seen texels' colours from `want` (BGR).
std::vector<double> errors_of_seen(const TextureAccumulator& atlas, const cv::Vec3f& want) {
  const cv::Mat c = atlas.colour(), w = atlas.confidence();
  std::vector<double> errors;
  for (int y = 0; y < c.rows; ++y)
    for (int x = 0; x < c.cols; ++x)
      if (w.at<float>(y, x) > 0) errors.push_back(cv::norm(c.at<cv::Vec3f>(y, x) * 255.0f - want));
  return errors;
}

double mean_error_of_seen(const TextureAccumulator& atlas, const cv::Vec3f& want) {
  const std::vector<double> errors = errors_of_seen(atlas, want);
  return std::accumulate(errors.begin(), errors.end(), 0.0) / std::max<size_t>(1, errors.size());
}

double worst_error_of_seen(const TextureAccumulator& atlas, const cv::Vec3f& want) {
  const std::vector<double> errors = errors_of_seen(atlas, want);
  return errors.empty() ? 0.0 : *std::max_element(errors.begin(), errors.end());
}

TEST(Texture, SeenTexelsTakeTheirPartsColourAndTheFillCoversTheCharts) {
  const FacingBody body(640, 480);
  // Paint each pixel with the colour of the part the model shows there.
  cv::Mat image(body.camera.height, body.camera.width, CV_8UC3, cv::Scalar(0, 0, 0));
  for (int y = 0; y < image.rows; ++y)
    for (int x = 0; x < image.cols; ++x)
      if (body.labels.labels.at<uint8_t>(y, x) != kNoPart)
        image.at<cv::Vec3b>(y, x) = part_colour(body.labels.labels.at<uint8_t>(y, x));
  TextureSettings settings;
  settings.size = 512;
  TextureAccumulator atlas(body.mesh, settings);
  body.show(atlas, image);
  const cv::Mat colour = atlas.colour(), confidence = atlas.confidence(), charts = atlas.chart_mask();

  // Texels of the torso's and the thighs' charts seen from the front have their part's colour.
  int checked = 0, right = 0;
  for (const Part p : {Part::kTorso, Part::kLeftThigh, Part::kRightThigh}) {
    const Eigen::Vector4f tile = atlas_tile(p);
    const cv::Rect r(static_cast<int>(tile[0] * 512), static_cast<int>((1 - tile[1] - tile[3]) * 512),
                     static_cast<int>(tile[2] * 512), static_cast<int>(tile[3] * 512));
    const cv::Vec3b want = part_colour(index(p));
    for (int y = r.y + r.height / 4; y < r.y + 3 * r.height / 4; ++y)
      for (int x = r.x; x < r.x + r.width; ++x) {
        if (confidence.at<float>(y, x) <= 0) continue;
        const cv::Vec3f c = colour.at<cv::Vec3f>(y, x) * 255.0f;
        ++checked;
        right += std::abs(c[0] - want[0]) + std::abs(c[1] - want[1]) + std::abs(c[2] - want[2]) < 24;
      }
  }
  ASSERT_GT(checked, 1000);
  EXPECT_GT(static_cast<double>(right) / checked, 0.9);
  // About half of the body faces the camera.
  cv::Mat seen;
  cv::compare(confidence, 0.0, seen, cv::CMP_GT);
  const double share = static_cast<double>(cv::countNonZero(seen)) / cv::countNonZero(charts);
  EXPECT_GT(share, 0.25);
  EXPECT_LT(share, 0.7);
  // The fill leaves no chart texel black.
  const cv::Mat filled = fill_unseen(colour, confidence, charts);
  int black = 0;
  for (int y = 0; y < 512; ++y)
    for (int x = 0; x < 512; ++x)
      if (charts.at<uint8_t>(y, x)) {
        const cv::Vec3f c = filled.at<cv::Vec3f>(y, x);
        black += c[0] + c[1] + c[2] < 1e-3f;
      }
  EXPECT_EQ(black, 0);
}

TEST(Texture, TheRobustPassKeepsAFewWrongFramesFromSmearingTheColour) {
  const FacingBody body(320, 240);
  // Eight frames show the person grey; two (a tracking slip onto the background) bright red.
  const cv::Mat right = body.painted({128, 128, 128}), wrong = body.painted({30, 30, 230});
  TextureSettings settings = plain_settings(256);
  TextureAccumulator plain(body.mesh, settings);
  for (int i = 0; i < 10; ++i) body.show(plain, i < 8 ? right : wrong);
  settings.robust_scale = 0.08;
  TextureAccumulator robust(body.mesh, settings);
  robust.set_reference(plain.colour());
  for (int i = 0; i < 10; ++i) body.show(robust, i < 8 ? right : wrong);
  const cv::Vec3f grey(128, 128, 128);
  const double plain_error = mean_error_of_seen(plain, grey), robust_error = mean_error_of_seen(robust, grey);
  EXPECT_GT(plain_error, 30.0);  // a fifth of the way to red
  EXPECT_LT(robust_error, 0.25 * plain_error) << plain_error << " vs " << robust_error;
  EXPECT_THROW(robust.set_reference(cv::Mat(10, 10, CV_32FC3)), InputError);
}

// A mask that reaches past the person: in three frames of ten the "person"
// seen is the room behind (a grey wall, known from the room plate); with the
// room set, those samples count for almost nothing, and the person's colour
// (a red shirt) comes back.
TEST(Texture, SamplesThatLookLikeTheRoomCountLess) {
  const FacingBody body(320, 240);
  const cv::Mat person = body.painted({40, 40, 200}), room = body.painted({150, 150, 150});
  TextureSettings settings = plain_settings(256);
  auto error_of = [&](double room_scale) {
    settings.room_scale = room_scale;
    TextureAccumulator atlas(body.mesh, settings);
    atlas.set_room(room);
    for (int i = 0; i < 10; ++i) body.show(atlas, i < 7 ? person : room);
    return mean_error_of_seen(atlas, cv::Vec3f(40, 40, 200));
  };
  const double off = error_of(0.0), on = error_of(0.1);
  EXPECT_GT(off, 40.0);  // three tenths of the way to grey
  EXPECT_LT(on, 2.0) << off << " vs " << on;
  TextureAccumulator atlas(body.mesh, settings);
  EXPECT_THROW(atlas.set_room(cv::Mat(10, 10, CV_32FC3)), InputError);
}

// The person (one colour) against a white wall: a sample at her outline is a
// bilinear mix of pixels on and off her. Read with the ring outside her mask
// recoloured from inside, no texel takes any of the wall; read as it is, the
// rim's texels do.
TEST(Texture, TheOutlinesTexelsHoldThePersonAlone) {
  const FacingBody body(320, 240);
  cv::Mat image = body.painted({255, 255, 255});
  body.painted({60, 90, 40}).copyTo(image, body.labels.mask());
  TextureSettings settings = plain_settings(256);
  settings.room_scale = 0;
  auto worst_of = [&](bool person_beyond_outline) {
    settings.person_beyond_outline = person_beyond_outline;
    TextureAccumulator atlas(body.mesh, settings);
    body.show(atlas, image);
    return worst_error_of_seen(atlas, cv::Vec3f(60, 90, 40));
  };
  const double as_it_is = worst_of(false), recoloured = worst_of(true);
  EXPECT_GT(as_it_is, 30.0);
  EXPECT_LT(recoloured, 1.0) << as_it_is;
}

// A per-frame texture: the person changes colour halfway through a clip; the
// atlas of a moment, gathered from the frames around it and leaning on the
// whole clip's (the mean of both colours), shows the colour of that moment
// where the window saw the texel and the clip's where it did not.
TEST(Texture, AMomentsTextureShowsThatMomentAndFallsBackOnTheClip) {
  const FacingBody body(320, 240);
  const cv::Mat grey = body.painted({128, 128, 128}), blue = body.painted({200, 60, 40});
  const TextureSettings settings = plain_settings(256);
  TextureAccumulator clip(body.mesh, settings), window(body.mesh, settings);
  std::vector<TextureSamples> frames;
  for (int i = 0; i < 10; ++i)
    frames.push_back(clip.sample_frame(body.positions, body.normals, i < 5 ? grey : blue, body.labels.mask(),
                                       body.camera));
  for (const TextureSamples& f : frames) clip.add(f);
  const cv::Mat clip_colour = clip.colour(), clip_weight = clip.confidence() / clip.frames();
  // The window around frame 1 sees frames 0..3 (grey).
  for (int i = 0; i <= 3; ++i) window.add(frames[i]);
  const cv::Mat moment = window.colour_with_prior(clip_colour, clip_weight);
  const cv::Mat seen = clip.confidence() > 0;
  double seen_error = 0, unseen_error = 0;
  int seen_n = 0, unseen_n = 0;
  for (int y = 0; y < 256; ++y)
    for (int x = 0; x < 256; ++x) {
      const cv::Vec3f got = moment.at<cv::Vec3f>(y, x) * 255.0f;
      if (seen.at<uint8_t>(y, x)) {
        // 4 frames of grey against one average frame of the clip's mean: 4/5 of the way to grey.
        const cv::Vec3f want = 0.8f * cv::Vec3f(128, 128, 128) + 0.2f * clip_colour.at<cv::Vec3f>(y, x) * 255.0f;
        seen_error += cv::norm(got - want), ++seen_n;
      } else {
        unseen_error += cv::norm(got - clip_colour.at<cv::Vec3f>(y, x) * 255.0f), ++unseen_n;
      }
    }
  ASSERT_GT(seen_n, 1000);
  ASSERT_GT(unseen_n, 1000);
  EXPECT_LT(seen_error / seen_n, 1.0);
  EXPECT_LT(unseen_error / unseen_n, 1e-3);
  // Sample-then-add is add_frame; clear() forgets.
  TextureAccumulator direct(body.mesh, settings);
  body.show(direct, grey);
  window.clear();
  EXPECT_EQ(window.frames(), 0);
  window.add(frames[0]);
  EXPECT_LT(cv::norm(window.colour(), direct.colour(), cv::NORM_INF), 1e-6);
  EXPECT_THROW(window.colour_with_prior(cv::Mat(8, 8, CV_32FC3), clip_weight), InputError);
}

// A moment's atlas grows with the person on screen, at two texels a pixel of
// her girth: the ground-truth walk at 640x360 (her mask's longer side 186 px)
// gets 1024, the same walk at 1920x1080 (557 px) 2048, the sizes their
// held-out frames scored best at short of the next; never below 512 nor
// above 2048.
TEST(Texture, AMomentsAtlasGrowsWithThePersonOnScreen) {
  EXPECT_EQ(frame_texture_size_for(100), 512);
  EXPECT_EQ(frame_texture_size_for(186), 1024);
  EXPECT_EQ(frame_texture_size_for(300), 2048);
  EXPECT_EQ(frame_texture_size_for(557), 2048);
  EXPECT_EQ(frame_texture_size_for(0), 512);
  EXPECT_EQ(frame_texture_size_for(20000), 2048);
}

TEST(Texture, RejectsMismatchedInput) {
  const BodyMesh mesh = build_body_mesh(BodyShape::standard_adult());
  TextureSettings tiny;
  tiny.size = 8;
  EXPECT_THROW(TextureAccumulator(mesh, tiny), InputError);
  TextureAccumulator atlas(mesh, TextureSettings{256});
  const cv::Mat image(100, 100, CV_8UC3, cv::Scalar::all(0));
  EXPECT_THROW(atlas.add_frame({}, {}, image, {}, CameraModel::default_guess(100, 100)), InputError);
}


// A room (noise, so any misplaced pixel shows) with a person walking across it
// who casts a shadow just outside her mask, and a post she stands behind in
// every frame: the plate is the room wherever she ever left, her shadow gone;
// the post's spot, never free, is counted and filled.
TEST(RoomPlate, TheMedianOfTheFreeFramesIsTheRoomWithoutThePerson) {
  cv::Mat room(120, 200, CV_8UC3);
  cv::randu(room, cv::Scalar::all(30), cv::Scalar::all(220));
  RoomPlateBuilder builder;
  const cv::Rect always(96, 20, 8, 60);  // she covers this in every frame
  for (int k = 0; k < 9; ++k) {
    cv::Mat frame = room.clone(), mask(room.size(), CV_8U, cv::Scalar(0));
    const cv::Rect person(10 + 18 * k, 20, 24, 80);
    frame(person).setTo(cv::Scalar(20, 40, 200));
    frame(always).setTo(cv::Scalar(20, 40, 200));
    cv::Mat shadow = frame(cv::Rect(person.x, person.br().y, person.width, 6));
    shadow *= 0.5;  // outside the mask: the margin keeps it out of the plate
    mask(person).setTo(255);
    mask(always).setTo(255);
    builder.add(frame, mask);
  }
  const RoomPlate plate = builder.build();
  EXPECT_EQ(plate.frames, 9);
  const double never = static_cast<double>(always.area()) / room.total();
  EXPECT_GT(plate.never_free_share, never);          // the margin grows the post's spot
  EXPECT_LT(plate.never_free_share, 4.0 * never);
  cv::Mat error;
  cv::absdiff(plate.image, room, error);
  cv::Mat seen(room.size(), CV_8U, cv::Scalar(255));
  seen(cv::Rect(always.x - 4, 0, always.width + 8, room.rows)).setTo(0);
  double worst = 0.0;
  std::vector<cv::Mat> channels;
  cv::split(error, channels);
  for (const cv::Mat& c : channels) {
    double channel_worst = 0.0;
    cv::minMaxLoc(c, nullptr, &channel_worst, nullptr, nullptr, seen);
    worst = std::max(worst, channel_worst);
  }
  EXPECT_LE(worst, 0.0);  // every pixel she left: exactly the room
  // The filled spot is a guess from around it, not her colour.
  const cv::Vec3b filled = plate.image.at<cv::Vec3b>(50, 100);
  EXPECT_LT(filled[2], 200);
}

TEST(RoomPlate, RefusesTooFewFramesAndMismatchedInput) {
  RoomPlateBuilder builder;
  const cv::Mat frame(40, 60, CV_8UC3, cv::Scalar::all(100)), mask(40, 60, CV_8U, cv::Scalar(0));
  builder.add(frame, mask);
  EXPECT_FALSE(builder.ready());
  EXPECT_THROW(builder.build(), InputError);
  EXPECT_THROW(builder.add(cv::Mat(41, 60, CV_8UC3), cv::Mat(41, 60, CV_8U)), InputError);
  EXPECT_THROW(builder.add(frame, cv::Mat(40, 61, CV_8U)), InputError);
  EXPECT_THROW(builder.add(cv::Mat(40, 60, CV_8UC1), mask), InputError);
}

}  // namespace
}  // namespace kagemusha
