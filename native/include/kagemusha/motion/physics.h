#pragma once
// Physics re-simulation of a motion ("what if the person were heavier, or
// carried a load"): the body model becomes a MuJoCo multibody (one rigid body
// per part, segment masses from an anthropometric table, feet touching a floor
// plane) and a tracking controller drives it along a reference motion (captured
// or retargeted poses). With nothing changed the simulated motion reproduces
// the reference; with changed part masses or a load the physics bends it: the
// joints sag under the extra weight, a heavy forearm swings differently, and a
// balance correction leans the trunk so the loaded body keeps its centre of
// mass over the feet.
//
// Frames: the simulation runs in the reference's own frame (whatever "up" is
// there); gravity is -9.81 * up and the floor is a plane under the feet
// (normal `up` unless the reference shows a slightly sloped floor). Only the
// foot soles touch the floor; parts do not collide with each other.
#include <array>
#include <map>
#include <optional>
#include <string>
#include <vector>

#include <Eigen/Core>
#include <nlohmann/json.hpp>

#include "kagemusha/model/body_model.h"
#include "kagemusha/pipeline/progress.h"

namespace kagemusha {

// Mass properties of one part in its own frame (axes of the body frame at rest,
// origin at the part's joint).
struct SegmentInertia {
  double mass_kg = 0.0;
  Eigen::Vector3d com = Eigen::Vector3d::Zero();                  // centre of mass
  Eigen::Matrix3d inertia = Eigen::Matrix3d::Zero();              // about the com, kg m^2
};

// Body mass of a person of the given height at BMI 22 (22 * h^2 kg).
double default_body_mass(double height_m);
// Segment masses (kg) of a body of `total_mass_kg` (0: default_body_mass of
// the shape's height) from de Leva's (1996) segment mass fractions.
std::array<double, kPartCount> segment_masses(const BodyShape& shape, double total_mass_kg = 0.0);

struct PhysicsSettings {
  double total_mass_kg = 0.0;                  // 0: from height (BMI 22)
  std::map<Part, double> part_mass_kg;         // replace the table's mass of a part (kg)
  std::map<Part, double> inertia_scale;        // multiply a part's inertia tensor
  double load_kg = 0.0;                        // carried load (0: none)
  enum class LoadSite { kHands, kBack };
  LoadSite load_site = LoadSite::kHands;
  // With a load in the hands: hold it in front of the belly with both hands
  // (the reference's arms are replaced by a carrying posture). Off: the load
  // hangs from the hands wherever the reference puts them (two bags).
  bool carry_pose = true;
  // Lean the trunk so body + load keep the unloaded body's centre of mass
  // over the ground (see simulate_motion).
  bool balance = true;
  // How much of the load's shift of the centre of mass the trunk's lean takes
  // back (0..1). People also move their hips and shorten their steps; gait
  // studies of carried loads of this size report trunk leans of roughly half
  // what the trunk alone would need (5-10 degrees for 20-30 % of body weight),
  // so half is the default; the assist makes up the rest.
  double balance_share = 0.5;
  // Zero: the reference's mean torso axis, snapped onto the nearest
  // coordinate axis when within 25 degrees of it.
  Eigen::Vector3d up = Eigen::Vector3d::Zero();
  std::optional<double> floor_height;            // along `up`; none: from the reference's standing feet
  double timestep = 0.002;                       // seconds (500 Hz)
  double gain_scale = 1.0;                       // joint stiffness and damping factor
  double root_assist = 1.0;                      // residual wrench on the pelvis (0: none)
  double friction = 1.0;                         // foot-floor sliding friction

  void validate() const;  // throws InputError naming the bad setting
};

// Settings from their JSON/dict form (keys as the field names; part maps keyed
// by part name; load_site "hands" | "back"). Unknown keys, unknown parts and
// values of the wrong type throw InputError naming the key.
PhysicsSettings physics_settings_from_json(const nlohmann::json& j);
const std::vector<std::string>& physics_setting_names();

// Mass properties used by the simulation for each part: the segment table
// scaled to the body mass, with the settings' overrides applied.
std::array<SegmentInertia, kPartCount> segment_inertias(const BodyShape& shape, const PhysicsSettings& settings);

// Put `pose` into the generated MuJoCo model's generalised coordinates (a
// free joint for the torso, one ball-joint quaternion per other part, each the
// exact rotation of the pose's rotation vector), run MuJoCo's own kinematics
// and read back both the pose (from the coordinates) and where MuJoCo placed
// every part. Tests the model and the conversions against forward_kinematics.
struct PhysicsKinematics {
  BodyPose pose;                                        // read back from qpos
  std::array<Eigen::Vector3d, kPartCount> joint{};      // MuJoCo's body origins
  std::array<Eigen::Matrix3d, kPartCount> rotation{};   // MuJoCo's body frames
  Eigen::Vector3d centre_of_mass = Eigen::Vector3d::Zero();  // MuJoCo's, body + load
  double total_mass_kg = 0.0;                           // MuJoCo's, body + load
};
PhysicsKinematics physics_kinematics(const BodyShape& shape, const PhysicsSettings& settings, const BodyPose& pose);
// The generated MJCF model (for inspection; up and floor as given).
std::string physics_model_xml(const BodyShape& shape, const PhysicsSettings& settings, const Eigen::Vector3d& up,
                              double floor_height);

// Forward lean of the trunk (radians): angle of the torso's axis from `up` in
// the body's sagittal plane, positive when the chest is ahead of the pelvis.
double trunk_lean(const BodyShape& shape, const BodyPose& pose, const Eigen::Vector3d& up);

struct PhysicsResult {
  std::vector<BodyPose> poses;             // one per reference frame
  std::vector<double> joint_error_m;       // mean of the 14 CMU joints vs the reference, per frame
  double mean_joint_error_m = 0.0;
  double max_joint_error_m = 0.0;
  double mean_assist_force_n = 0.0;        // residual force on the pelvis, mean over steps
  double mean_assist_lift_n = 0.0;         // its mean along up: the weight it carried
  double mean_assist_torque_nm = 0.0;
  double max_assist_force_n = 0.0;
  double seconds = 0.0;                    // wall-clock time of the simulation
  double simulated_seconds = 0.0;
  int steps = 0;
  std::array<double, kPartCount> part_mass_kg{};
  double load_kg = 0.0;
  double body_mass_kg = 0.0;               // sum of the parts (without the load)
  Eigen::Vector3d up = Eigen::Vector3d::UnitY();  // gravity is -9.81 up
  // The floor plane x . floor_normal = floor_height. The normal is `up`
  // unless floor_height was not given and the reference's standing feet show
  // a floor sloped by up to 10 degrees (mocap floors often are by 1-2).
  double floor_height = 0.0;
  Eigen::Vector3d floor_normal = Eigen::Vector3d::UnitY();
  // Per frame diagnostics.
  std::vector<double> balance_pitch_rad;   // trunk pitch added to the reference (+ forward)
  std::vector<double> trunk_lean_rad;      // simulated (+ forward)
  std::vector<double> reference_trunk_lean_rad;
  std::vector<double> pelvis_height_m;     // simulated, above the floor
  std::vector<double> reference_pelvis_height_m;
  std::vector<double> support;             // 0..1: how much the reference stands on its feet
};

// Re-simulate `reference` (poses at `fps`) with the body of `shape` changed as
// `settings` say. The reference is first prepared: balance (settings.balance,
// when masses or load differ from the nominal body) pitches the trunk per
// frame about the pelvis, about the torso's left-right axis, so the
// horizontal centre of mass of body + load matches the unloaded reference
// body's; a load in the hands takes the carrying posture (carry_pose); feet
// near the floor are turned flat onto it (captured feet rarely are). Then per
// simulation step the controller follows the reference interpolated to that
// instant:
//  * every joint: a PD torque on the rotation error (stiffness scaled by the
//    weight the joint carries) plus feed-forward inverse dynamics of the
//    unloaded nominal body (gravity and the reference's accelerations), the
//    stance feet pushing with the force the body needs; torques limited to
//    human strength;
//  * the pelvis: a limited residual spring-damper wrench toward the reference
//    root ("assist", as residual forces in physics-based motion tracking), so
//    the body cannot fall.
// What the nominal feed-forward does not know (a load, heavier parts) the
// joints' finite stiffness and the physics turn into motion: knees and hips
// give, a heavy forearm swings differently.
// Throws InputError on bad input, Error when the simulation diverges, and
// Cancelled when `progress` asks to stop.
PhysicsResult simulate_motion(const BodyShape& shape, const std::vector<BodyPose>& reference, double fps,
                              const PhysicsSettings& settings, const ProgressCallback& progress = {});

}  // namespace kagemusha
