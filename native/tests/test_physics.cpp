// Physics re-simulation (MuJoCo): the generated model against the body
// model's kinematics, tracking of synthetic references, the effect of loads
// and heavier parts, and input checks.
#include <cmath>
#include <random>

#include <gtest/gtest.h>

#include "kagemusha/model/body_model.h"
#include "kagemusha/motion/physics.h"
#include "kagemusha/util/errors.h"

namespace kagemusha {
namespace {

constexpr double kPi = 3.14159265358979323846;
constexpr double kFps = 30.0;

BodyPose random_pose(std::mt19937& rng) {
  std::uniform_real_distribution<double> u(-1.0, 1.0);
  BodyPose pose;
  pose.root_position = {u(rng), 1.0 + u(rng), u(rng)};
  pose.root_rotation = {2 * u(rng), 2 * u(rng), 2 * u(rng)};
  for (int i = 1; i < kPartCount; ++i) pose.joint_rotation[i] = {1.5 * u(rng), 1.5 * u(rng), 1.5 * u(rng)};
  return pose;
}

// The standard adult standing (y up, floor at y = 0 under the rest pose's
// soles) with hips, knees and ankles bent by `bend` so the feet stay flat
// where they were.
BodyPose standing(const BodyShape& shape, double bend) {
  BodyPose pose;
  const double thigh = shape.parts[index(Part::kLeftThigh)].length, shin = shape.parts[index(Part::kLeftShin)].length;
  const double straight = 0.53 * shape.height;
  pose.root_position = {0, straight - (thigh + shin) * (1 - std::cos(bend)), -(thigh - shin) * std::sin(bend)};
  for (Part p : {Part::kLeftThigh, Part::kRightThigh}) pose.joint_rotation[index(p)] = {-bend, 0, 0};
  for (Part p : {Part::kLeftShin, Part::kRightShin}) pose.joint_rotation[index(p)] = {2 * bend, 0, 0};
  for (Part p : {Part::kLeftFoot, Part::kRightFoot}) pose.joint_rotation[index(p)] = {-bend, 0, 0};
  return pose;
}

std::vector<BodyPose> hold(const BodyShape& shape, double bend, double seconds) {
  return std::vector<BodyPose>(static_cast<size_t>(seconds * kFps), standing(shape, bend));
}

// A slow squat: down to 30 degrees of hip flexion and back in 3 s.
std::vector<BodyPose> squat(const BodyShape& shape) {
  std::vector<BodyPose> out;
  for (int k = 0; k < 90; ++k) out.push_back(standing(shape, 0.26 * (1 - std::cos(2 * kPi * k / 90.0))));
  return out;
}

// Standing with the arms swinging back and forth once a second, elbows bending.
std::vector<BodyPose> arm_swing(const BodyShape& shape) {
  std::vector<BodyPose> out;
  for (int k = 0; k < 90; ++k) {
    const double s = std::sin(2 * kPi * k / kFps);
    BodyPose pose = standing(shape, 0.0);
    pose.joint_rotation[index(Part::kLeftUpperArm)] = {0.5 * s, 0, 0};
    pose.joint_rotation[index(Part::kRightUpperArm)] = {-0.5 * s, 0, 0};
    pose.joint_rotation[index(Part::kLeftForearm)] = {-0.4 - 0.3 * s, 0, 0};
    pose.joint_rotation[index(Part::kRightForearm)] = {-0.4 + 0.3 * s, 0, 0};
    out.push_back(pose);
  }
  return out;
}

double mean(const std::vector<double>& v) {
  double s = 0;
  for (double x : v) s += x;
  return s / static_cast<double>(v.size());
}

// Largest angle (radians) between a joint's rotations in two motions.
double largest_angle_gap(const std::vector<BodyPose>& a, const std::vector<BodyPose>& b, Part p) {
  double gap = 0;
  for (size_t k = 0; k < a.size(); ++k) {
    const Eigen::Matrix3d d = rotation_from_vector(a[k].joint_rotation[index(p)]).transpose() *
                              rotation_from_vector(b[k].joint_rotation[index(p)]);
    gap = std::max(gap, Eigen::AngleAxisd(d).angle());
  }
  return gap;
}

TEST(PhysicsModel, PoseRoundTripThroughMuJoCoMatchesForwardKinematics) {
  const BodyShape shape = BodyShape::standard_adult(1.75);
  std::mt19937 rng(7);
  for (int trial = 0; trial < 20; ++trial) {
    const BodyPose pose = random_pose(rng);
    const PhysicsKinematics k = physics_kinematics(shape, PhysicsSettings(), pose);
    const Kinematics fk = forward_kinematics(shape, pose);
    const auto expected = cmu_joints(shape, fk);
    const auto back = cmu_joints(shape, forward_kinematics(shape, k.pose));
    for (size_t j = 0; j < expected.size(); ++j) EXPECT_LT((back[j] - expected[j]).norm(), 1e-9) << "joint " << j;
    for (int i = 0; i < kPartCount; ++i) {
      EXPECT_LT((k.joint[i] - fk.parts[i].joint).norm(), 1e-9) << part_name(static_cast<Part>(i));
      EXPECT_LT((k.rotation[i] - fk.parts[i].rotation).norm(), 1e-9) << part_name(static_cast<Part>(i));
    }
  }
}

TEST(PhysicsModel, MassesFollowTheSegmentTableAndSettings) {
  const BodyShape shape = BodyShape::standard_adult(1.80);
  const auto masses = segment_masses(shape);
  double total = 0;
  for (double m : masses) total += m;
  EXPECT_NEAR(total, 22.0 * 1.80 * 1.80, 1e-9);  // BMI 22
  EXPECT_GT(masses[index(Part::kTorso)], 0.4 * total);
  EXPECT_DOUBLE_EQ(masses[index(Part::kLeftThigh)], masses[index(Part::kRightThigh)]);

  PhysicsSettings s;
  s.total_mass_kg = 80;
  s.part_mass_kg[Part::kLeftForearm] = 5.0;
  s.load_kg = 12;
  const auto parts = segment_inertias(shape, s);
  EXPECT_DOUBLE_EQ(parts[index(Part::kLeftForearm)].mass_kg, 5.0);
  EXPECT_NEAR(parts[index(Part::kRightForearm)].mass_kg, 0.0162 * 80, 1e-9);
  // MuJoCo's model weighs what the table and settings say, load included,
  // with its centre of mass where the segments put it.
  const BodyPose pose = standing(shape, 0.2);
  const PhysicsKinematics k = physics_kinematics(shape, s, pose);
  double expected_mass = s.load_kg;
  for (const auto& p : parts) expected_mass += p.mass_kg;
  EXPECT_NEAR(k.total_mass_kg, expected_mass, 1e-9);
  s.load_kg = 0;
  const PhysicsKinematics unloaded = physics_kinematics(shape, s, pose);
  const Kinematics fk = forward_kinematics(shape, pose);
  Eigen::Vector3d com = Eigen::Vector3d::Zero();
  double m = 0;
  for (int i = 0; i < kPartCount; ++i) {
    com += parts[i].mass_kg * fk.to_reference(static_cast<Part>(i), parts[i].com);
    m += parts[i].mass_kg;
  }
  EXPECT_LT((unloaded.centre_of_mass - com / m).norm(), 1e-9);
  // Inertia scaling multiplies the tensor.
  s.inertia_scale[Part::kHead] = 2.0;
  EXPECT_NEAR(segment_inertias(shape, s)[index(Part::kHead)].inertia(0, 0), 2.0 * parts[index(Part::kHead)].inertia(0, 0), 1e-12);
}

TEST(PhysicsSimulation, StandingIsHeldWithinMillimetres) {
  const BodyShape shape = BodyShape::standard_adult(1.70);
  const PhysicsResult r = simulate_motion(shape, hold(shape, 0.0, 2.0), kFps, PhysicsSettings());
  ASSERT_EQ(r.poses.size(), 60u);
  EXPECT_LT(r.mean_joint_error_m, 0.005);
  EXPECT_LT(r.max_joint_error_m, 0.01);
  EXPECT_NEAR(r.up.y(), 1.0, 1e-12);  // the standing torso's axis
  EXPECT_NEAR(r.floor_height, 0.0, 0.01);
  EXPECT_GT(mean(r.support), 0.99);
  EXPECT_NEAR(r.simulated_seconds, 59 / kFps, PhysicsSettings().timestep);
}

TEST(PhysicsSimulation, SquatAndArmSwingAreTracked) {
  const BodyShape shape = BodyShape::standard_adult(1.70);
  for (const auto& reference : {squat(shape), arm_swing(shape)}) {
    const PhysicsResult r = simulate_motion(shape, reference, kFps, PhysicsSettings());
    EXPECT_LT(r.mean_joint_error_m, 0.025);
    EXPECT_LT(r.max_joint_error_m, 0.05);
    // The legs carry the body: the assist holds up well under a tenth of it.
    EXPECT_LT(r.mean_assist_force_n, 0.1 * r.body_mass_kg * 9.81);
  }
}

TEST(PhysicsSimulation, AnyUpAndFloorWork) {
  // The same squat in a z-up world with the floor 0.3 m below the origin.
  const BodyShape shape = BodyShape::standard_adult(1.70);
  const Eigen::Matrix3d turn = Eigen::AngleAxisd(kPi / 2, Eigen::Vector3d::UnitX()).toRotationMatrix();
  std::vector<BodyPose> reference = squat(shape);
  for (BodyPose& p : reference) {
    p.root_position = turn * p.root_position - Eigen::Vector3d(0, 0, 0.3);
    p.root_rotation = vector_from_rotation(turn * rotation_from_vector(p.root_rotation));
  }
  const PhysicsResult r = simulate_motion(shape, reference, kFps, PhysicsSettings());
  EXPECT_LT((r.up - Eigen::Vector3d::UnitZ()).norm(), 1e-12);
  EXPECT_NEAR(r.floor_height, -0.3, 0.01);
  EXPECT_LT(r.mean_joint_error_m, 0.025);
}

TEST(PhysicsSimulation, LoadInTheHandsLeansTheTrunkBackAndLowersThePelvis) {
  const BodyShape shape = BodyShape::standard_adult(1.70);
  const auto reference = hold(shape, 0.25, 2.0);  // knees bent, so they can give
  const PhysicsResult free = simulate_motion(shape, reference, kFps, PhysicsSettings());
  PhysicsSettings loaded;
  loaded.load_kg = 20;
  const PhysicsResult carrying = simulate_motion(shape, reference, kFps, loaded);
  const double lean = mean(carrying.trunk_lean_rad) - mean(free.trunk_lean_rad);
  EXPECT_LT(lean, -5 * kPi / 180) << "a load held in front leans the trunk back";
  EXPECT_LT(mean(carrying.balance_pitch_rad), 0.0);
  EXPECT_NEAR(lean, mean(carrying.balance_pitch_rad), 2 * kPi / 180) << "the lean is the balance correction's";
  const double drop = mean(free.pelvis_height_m) - mean(carrying.pelvis_height_m);
  EXPECT_GT(drop, 0.0005) << "the knees and hips give under 20 kg";
  EXPECT_LT(drop, 0.05);
  EXPECT_DOUBLE_EQ(carrying.load_kg, 20.0);

  // A backpack leans the trunk forward instead.
  loaded.load_site = PhysicsSettings::LoadSite::kBack;
  const PhysicsResult backpack = simulate_motion(shape, reference, kFps, loaded);
  EXPECT_GT(mean(backpack.trunk_lean_rad) - mean(free.trunk_lean_rad), 5 * kPi / 180);
  EXPECT_GT(mean(free.pelvis_height_m) - mean(backpack.pelvis_height_m), 0.0005);
}

TEST(PhysicsSimulation, TheTrunksShareOfTheBalanceScalesTheLean) {
  const BodyShape shape = BodyShape::standard_adult(1.70);
  const auto reference = hold(shape, 0.25, 1.0);
  PhysicsSettings s;
  s.load_kg = 20;
  const auto pitch_with_share = [&](double share) {
    s.balance_share = share;
    return mean(simulate_motion(shape, reference, kFps, s).balance_pitch_rad);
  };
  const double none = pitch_with_share(0.0), half = pitch_with_share(0.5), all = pitch_with_share(1.0);
  EXPECT_NEAR(none, 0.0, 1e-9) << "share 0: the trunk does not lean";
  EXPECT_LT(all, half);
  EXPECT_LT(half, -2 * kPi / 180);
  EXPECT_NEAR(half / all, 0.5, 0.1) << "the lean is about proportional to the share";
  s.balance_share = 1.5;
  EXPECT_THROW(simulate_motion(shape, reference, kFps, s), InputError);
}

TEST(PhysicsSimulation, NothingChangedMeansNoBalanceCorrection) {
  const BodyShape shape = BodyShape::standard_adult(1.70);
  PhysicsSettings s;
  s.total_mass_kg = 90;  // a heavier person moves the same way
  const PhysicsResult r = simulate_motion(shape, squat(shape), kFps, s);
  for (double p : r.balance_pitch_rad) EXPECT_EQ(p, 0.0);
  EXPECT_LT(r.mean_joint_error_m, 0.025);
}

TEST(PhysicsSimulation, HeavierForearmsChangeTheArmMotion) {
  const BodyShape shape = BodyShape::standard_adult(1.70);
  const auto reference = arm_swing(shape);
  const PhysicsResult base = simulate_motion(shape, reference, kFps, PhysicsSettings());
  PhysicsSettings heavy;
  const double forearm = segment_masses(shape)[index(Part::kLeftForearm)];
  heavy.part_mass_kg[Part::kLeftForearm] = 4 * forearm;
  heavy.inertia_scale[Part::kLeftForearm] = 1.0;
  const PhysicsResult r = simulate_motion(shape, reference, kFps, heavy);
  EXPECT_DOUBLE_EQ(r.part_mass_kg[index(Part::kLeftForearm)], 4 * forearm);
  // The heavy forearm swings differently (its joints give under the weight
  // and inertia the nominal feed-forward does not know); the right arm's
  // joints do not, though the trunk sways to balance the heavy arm.
  const double elbow = largest_angle_gap(base.poses, r.poses, Part::kLeftForearm);
  const double shoulder = largest_angle_gap(base.poses, r.poses, Part::kLeftUpperArm);
  EXPECT_GT(elbow, 1.0 * kPi / 180);
  EXPECT_GT(shoulder, 0.3 * kPi / 180);
  EXPECT_GT(elbow, 10 * largest_angle_gap(base.poses, r.poses, Part::kRightForearm));
  EXPECT_GT(shoulder, 10 * largest_angle_gap(base.poses, r.poses, Part::kRightUpperArm));
  EXPECT_GT(r.mean_joint_error_m, base.mean_joint_error_m);
}

template <typename F>
void expect_input_error(F&& f, const std::string& mentions) {
  try {
    f();
    ADD_FAILURE() << "no InputError (expected one mentioning '" << mentions << "')";
  } catch (const InputError& e) {
    EXPECT_NE(std::string(e.what()).find(mentions), std::string::npos) << e.what();
  }
}

TEST(PhysicsSimulation, BadInputThrowsInputError) {
  const BodyShape shape = BodyShape::standard_adult(1.70);
  const auto reference = hold(shape, 0.0, 0.5);
  expect_input_error([&] { simulate_motion(shape, {}, kFps, PhysicsSettings()); }, "at least one reference pose");
  expect_input_error([&] { simulate_motion(shape, reference, 0.0, PhysicsSettings()); }, "fps");
  expect_input_error([&] { simulate_motion(shape, reference, -30.0, PhysicsSettings()); }, "fps");
  PhysicsSettings s;
  s.total_mass_kg = -70;
  expect_input_error([&] { simulate_motion(shape, reference, kFps, s); }, "total_mass_kg");
  s = PhysicsSettings();
  s.part_mass_kg[Part::kHead] = -1;
  expect_input_error([&] { simulate_motion(shape, reference, kFps, s); }, "part_mass_kg.head");
  s = PhysicsSettings();
  s.load_kg = -5;
  expect_input_error([&] { simulate_motion(shape, reference, kFps, s); }, "load_kg");
  s = PhysicsSettings();
  s.timestep = 0.1;
  expect_input_error([&] { simulate_motion(shape, reference, kFps, s); }, "timestep");
  auto broken = reference;
  broken[2].joint_rotation[3].x() = std::nan("");
  expect_input_error([&] { simulate_motion(shape, broken, kFps, PhysicsSettings()); }, "reference pose 2");
  expect_input_error([&] { segment_masses(shape, -1.0); }, "body mass");
}

TEST(PhysicsSettingsJson, ParsesKnownKeysAndNamesBadOnes) {
  const PhysicsSettings s = physics_settings_from_json(nlohmann::json{
      {"total_mass_kg", 70}, {"part_mass_kg", {{"left_forearm", 2.5}}}, {"inertia_scale", {{"head", 1.5}}},
      {"load_kg", 10}, {"load_site", "back"}, {"up", {0, 0, 1}}, {"floor_height", 0.1}, {"timestep", 0.001},
      {"gain_scale", 1.2}, {"root_assist", 0.5}, {"carry_pose", false}, {"balance", false}, {"friction", 0.8}});
  EXPECT_EQ(s.total_mass_kg, 70);
  EXPECT_EQ(s.part_mass_kg.at(Part::kLeftForearm), 2.5);
  EXPECT_EQ(s.inertia_scale.at(Part::kHead), 1.5);
  EXPECT_EQ(s.load_site, PhysicsSettings::LoadSite::kBack);
  EXPECT_EQ(s.up, Eigen::Vector3d(0, 0, 1));
  ASSERT_TRUE(s.floor_height.has_value());
  EXPECT_EQ(*s.floor_height, 0.1);
  EXPECT_FALSE(s.carry_pose);
  EXPECT_FALSE(s.balance);
  expect_input_error([] { physics_settings_from_json({{"mass", 70}}); }, "unknown physics setting 'mass'");
  expect_input_error([] { physics_settings_from_json({{"part_mass_kg", {{"tail", 1}}}}); }, "unknown body part 'tail'");
  expect_input_error([] { physics_settings_from_json({{"load_site", "head"}}); }, "load_site");
  expect_input_error([] { physics_settings_from_json({{"load_kg", "heavy"}}); }, "load_kg must be a number");
  expect_input_error([] { physics_settings_from_json({{"part_mass_kg", {{"head", -2}}}}); }, "part_mass_kg.head");
}

TEST(PhysicsSimulation, ProgressIsReportedAndCanCancel) {
  const BodyShape shape = BodyShape::standard_adult(1.70);
  const auto reference = hold(shape, 0.0, 1.0);
  double last = 0;
  int calls = 0;
  simulate_motion(shape, reference, kFps, PhysicsSettings(), [&](double f, const std::string&) {
    EXPECT_GE(f, last);
    last = f;
    ++calls;
    return true;
  });
  EXPECT_GT(calls, 10);
  EXPECT_DOUBLE_EQ(last, 1.0);
  EXPECT_THROW(simulate_motion(shape, reference, kFps, PhysicsSettings(), [](double f, const std::string&) { return f < 0.5; }),
               Cancelled);
}

}  // namespace
}  // namespace kagemusha
