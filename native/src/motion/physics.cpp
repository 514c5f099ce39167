#include "kagemusha/motion/physics.h"

#include <mujoco/mujoco.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstring>
#include <iomanip>
#include <memory>
#include <mutex>
#include <sstream>

#include <Eigen/Eigenvalues>

#include "kagemusha/util/errors.h"

namespace kagemusha {
namespace {

constexpr double kGravity = 9.81;
constexpr double kPi = 3.14159265358979323846;

// ---------------------------------------------------------------------------
// Segment table
// ---------------------------------------------------------------------------

// de Leva P. (1996), "Adjustments to Zatsiorsky-Seluyanov's segment inertia
// parameters", J. Biomechanics 29(9):1223-1230, Table 4, male: mass as a
// fraction of body mass; centre of mass as a fraction of the segment length
// from its proximal end (the cranial end for head and trunk); radii of
// gyration about the sagittal (left-right), transverse (front-back) and
// longitudinal axes as fractions of the segment length.
struct SegmentRow {
  double mass_fraction, com_fraction, r_sagittal, r_transverse, r_longitudinal;
};
constexpr SegmentRow kHeadRow{0.0694, 0.5002, 0.303, 0.315, 0.261};   // vertex - C7
constexpr SegmentRow kTrunkRow{0.4346, 0.5138, 0.328, 0.306, 0.169};  // C7 - mid-hip
constexpr SegmentRow kUpperArmRow{0.0271, 0.5772, 0.285, 0.269, 0.158};
constexpr SegmentRow kForearmRow{0.0162, 0.4574, 0.276, 0.265, 0.121};
constexpr SegmentRow kHandRow{0.0061, 0.7900, 0.628, 0.513, 0.401};   // wrist - 3rd knuckle
constexpr SegmentRow kThighRow{0.1416, 0.4095, 0.329, 0.329, 0.149};
constexpr SegmentRow kShankRow{0.0433, 0.4395, 0.251, 0.246, 0.102};
constexpr SegmentRow kFootRow{0.0137, 0.4415, 0.257, 0.245, 0.124};   // heel - toe tip
// de Leva's hand ends at the third knuckle (86 mm of a 1741 mm man, ~0.05 of
// stature); the model's hand bone runs on to the finger tips (0.095).
constexpr double kHandKnuckleFraction = 0.0495 / 0.095;

const SegmentRow& segment_row(Part p) {
  switch (p) {
    case Part::kTorso: return kTrunkRow;
    case Part::kHead: return kHeadRow;
    case Part::kLeftUpperArm: case Part::kRightUpperArm: return kUpperArmRow;
    case Part::kLeftForearm: case Part::kRightForearm: return kForearmRow;
    case Part::kLeftHand: case Part::kRightHand: return kHandRow;
    case Part::kLeftThigh: case Part::kRightThigh: return kThighRow;
    case Part::kLeftShin: case Part::kRightShin: return kShankRow;
    case Part::kLeftFoot: case Part::kRightFoot: return kFootRow;
  }
  return kTrunkRow;
}

bool is_foot(Part p) { return p == Part::kLeftFoot || p == Part::kRightFoot; }
bool is_leg(Part p) {
  return p == Part::kLeftThigh || p == Part::kRightThigh || p == Part::kLeftShin || p == Part::kRightShin || is_foot(p);
}
constexpr std::array<Part, 2> kFeet = {Part::kLeftFoot, Part::kRightFoot};

// The floor: the plane x . normal = height. Its normal is `up` unless the
// reference's feet show a slightly sloped floor.
struct FloorPlane {
  Eigen::Vector3d normal = Eigen::Vector3d::UnitY();
  double height = 0.0;
  double above(const Eigen::Vector3d& x) const { return x.dot(normal) - height; }
};

// ---------------------------------------------------------------------------
// Foot sole: the flat box the feet stand on
// ---------------------------------------------------------------------------

// The sole in the foot's frame: a flat rectangle at the lowest point of the
// foot's solid at rest, from heel to toe, as wide as the foot. Flat at rest so
// a standing foot rests on its whole sole rather than rolling on a capsule.
struct FootSole {
  double y = 0.0;          // sole plane, foot frame (below the ankle: negative)
  double heel_z = 0.0, toe_z = 0.0;
  double half_width = 0.0;
  static constexpr double kThickness = 0.03;

  std::array<Eigen::Vector3d, 4> corners() const {
    return {Eigen::Vector3d(half_width, y, heel_z), Eigen::Vector3d(-half_width, y, heel_z),
            Eigen::Vector3d(half_width, y, toe_z), Eigen::Vector3d(-half_width, y, toe_z)};
  }
  Eigen::Vector3d centre() const { return {0, y, 0.5 * (heel_z + toe_z)}; }
};

FootSole foot_sole(const BodyShape& shape, Part foot) {
  const int i = index(foot);
  FootSole sole;
  sole.y = 1e9;
  sole.heel_z = 1e9;
  sole.toe_z = -1e9;
  for (const Eigen::Vector3d& p : part_surface_samples(shape.parts[i], shape.rest_direction[i], 8, 16)) {
    sole.y = std::min(sole.y, p.y());
    sole.heel_z = std::min(sole.heel_z, p.z());
    sole.toe_z = std::max(sole.toe_z, p.z());
  }
  sole.half_width = shape.parts[i].radius_x;
  return sole;
}

// ---------------------------------------------------------------------------
// Mass properties
// ---------------------------------------------------------------------------

// Inertia of a segment from its radii of gyration: the longitudinal one about
// `axis`, the sagittal one about the body's left-right direction, the
// transverse one about the third axis.
Eigen::Matrix3d gyration_inertia(double mass, double length, const SegmentRow& row, const Eigen::Vector3d& axis) {
  Eigen::Vector3d across = Eigen::Vector3d::UnitX() - axis * axis.x();
  if (across.norm() < 1e-6) across = Eigen::Vector3d::UnitZ() - axis * axis.z();
  across.normalize();
  const Eigen::Vector3d third = axis.cross(across).normalized();
  const auto moment = [&](double r) { return mass * (r * length) * (r * length); };
  return moment(row.r_sagittal) * across * across.transpose() + moment(row.r_transverse) * third * third.transpose() +
         moment(row.r_longitudinal) * axis * axis.transpose();
}

SegmentInertia table_segment(const BodyShape& shape, Part p, double mass) {
  const int i = index(p);
  const SegmentRow& row = segment_row(p);
  const Eigen::Vector3d& d = shape.rest_direction[i];
  double length = shape.parts[i].length;
  SegmentInertia s;
  s.mass_kg = mass;
  if (is_foot(p)) {
    // de Leva's foot runs heel to toe tip: along the sole, not the ankle bone.
    const FootSole sole = foot_sole(shape, p);
    length = sole.toe_z - sole.heel_z;
    s.com = {0, 0.5 * sole.y, sole.heel_z + row.com_fraction * length};
    s.inertia = gyration_inertia(mass, length, row, Eigen::Vector3d::UnitZ());
    return s;
  }
  if (p == Part::kLeftHand || p == Part::kRightHand) length *= kHandKnuckleFraction;
  // Head and trunk are measured from their cranial end; their bones run up.
  const bool cranial = p == Part::kTorso || p == Part::kHead;
  s.com = d * ((cranial ? 1.0 - row.com_fraction : row.com_fraction) * length);
  s.inertia = gyration_inertia(mass, length, row, d);
  return s;
}

double body_mass_of(const BodyShape& shape, const PhysicsSettings& settings) {
  return settings.total_mass_kg > 0 ? settings.total_mass_kg : default_body_mass(shape.height);
}

// The unchanged body: the table scaled to the body mass, no overrides.
std::array<SegmentInertia, kPartCount> nominal_segments(const BodyShape& shape, const PhysicsSettings& settings) {
  const std::array<double, kPartCount> masses = segment_masses(shape, body_mass_of(shape, settings));
  std::array<SegmentInertia, kPartCount> out;
  for (int i = 0; i < kPartCount; ++i) out[i] = table_segment(shape, static_cast<Part>(i), masses[i]);
  return out;
}

// A load rigidly fixed to a part (half a box per hand, or a backpack).
struct AttachedLoad {
  Part part = Part::kTorso;
  SegmentInertia inertia;          // com in the part's frame
  Eigen::Vector3d half_size = Eigen::Vector3d::Zero();  // box, for the model's geometry
};

Eigen::Matrix3d box_inertia(double mass, const Eigen::Vector3d& half) {
  const Eigen::Vector3d s = 2 * half;
  return (mass / 12.0) * Eigen::Vector3d(s.y() * s.y() + s.z() * s.z(), s.x() * s.x() + s.z() * s.z(),
                                         s.x() * s.x() + s.y() * s.y()).asDiagonal().toDenseMatrix();
}

// Where the hands grip: the palm, a quarter of the way along the hand.
Eigen::Vector3d grip_point(const BodyShape& shape, Part hand) {
  const int i = index(hand);
  return shape.rest_direction[i] * (0.25 * shape.parts[i].length);
}

std::vector<AttachedLoad> attached_loads(const BodyShape& shape, const PhysicsSettings& settings) {
  std::vector<AttachedLoad> loads;
  if (settings.load_kg <= 0) return loads;
  const double H = shape.height;
  if (settings.load_site == PhysicsSettings::LoadSite::kHands) {
    // A box held between the hands: each hand carries half of it.
    const Eigen::Vector3d half(0.05 * H, 0.07 * H, 0.07 * H);
    for (Part hand : {Part::kLeftHand, Part::kRightHand}) {
      AttachedLoad l;
      l.part = hand;
      l.half_size = half;
      l.inertia.mass_kg = 0.5 * settings.load_kg;
      l.inertia.com = grip_point(shape, hand);
      l.inertia.inertia = box_inertia(l.inertia.mass_kg, half);
      loads.push_back(l);
    }
  } else {
    // A backpack against the upper back.
    const PartShape& torso = shape.parts[index(Part::kTorso)];
    const Eigen::Vector3d half(0.09 * H, 0.12 * H, 0.05 * H);
    AttachedLoad l;
    l.part = Part::kTorso;
    l.half_size = half;
    l.inertia.mass_kg = settings.load_kg;
    l.inertia.com = Eigen::Vector3d(0, 0.62 * torso.length, -(torso.radius_z + half.z()));
    l.inertia.inertia = box_inertia(l.inertia.mass_kg, half);
    loads.push_back(l);
  }
  return loads;
}

// Everything with mass: the parts and the loads fixed to them.
struct MassModel {
  std::array<SegmentInertia, kPartCount> parts;
  std::vector<AttachedLoad> loads;

  double total() const {
    double m = 0;
    for (const auto& p : parts) m += p.mass_kg;
    for (const auto& l : loads) m += l.inertia.mass_kg;
    return m;
  }
};

MassModel actual_masses(const BodyShape& shape, const PhysicsSettings& settings) {
  return {segment_inertias(shape, settings), attached_loads(shape, settings)};
}
MassModel nominal_masses(const BodyShape& shape, const PhysicsSettings& settings) {
  return {nominal_segments(shape, settings), {}};
}

Eigen::Vector3d centre_of_mass(const MassModel& masses, const Kinematics& kin) {
  Eigen::Vector3d sum = Eigen::Vector3d::Zero();
  double m = 0;
  for (int i = 0; i < kPartCount; ++i) {
    sum += masses.parts[i].mass_kg * kin.to_reference(static_cast<Part>(i), masses.parts[i].com);
    m += masses.parts[i].mass_kg;
  }
  for (const AttachedLoad& l : masses.loads) {
    sum += l.inertia.mass_kg * kin.to_reference(l.part, l.inertia.com);
    m += l.inertia.mass_kg;
  }
  return sum / m;
}

bool masses_are_nominal(const BodyShape& shape, const PhysicsSettings& settings) {
  if (settings.load_kg > 0) return false;
  const auto actual = segment_inertias(shape, settings), nominal = nominal_segments(shape, settings);
  for (int i = 0; i < kPartCount; ++i)
    if (actual[i].mass_kg != nominal[i].mass_kg || actual[i].inertia != nominal[i].inertia) return false;
  return true;
}

// ---------------------------------------------------------------------------
// Joint control parameters
// ---------------------------------------------------------------------------

bool in_subtree(Part p, Part root) {
  for (;; p = parent_of(p)) {
    if (p == root) return true;
    if (p == Part::kTorso) return false;
  }
}

// How the controller drives one joint. Stiffness is per axis in the child
// part's frame (x flexion, y twist, z abduction).
struct JointGains {
  Eigen::Vector3d stiffness = Eigen::Vector3d::Zero();  // N m / rad
  double damping = 0.0;                                  // N m s / rad
  double torque_limit = 0.0;                             // N m
};

// Stiffness per unit of carried weight x lever: a torque of the carried
// weight at its full lever bends the joint by 1/kStiffnessPerWeight rad, the
// part of gravity the nominal feed-forward does not cover (loads, heavier
// parts) shows as that much sag.
constexpr double kStiffnessPerWeight = 10.0;
// Axes a joint does not use (knee and elbow twist and abduction, wrist and
// ankle twist) are held stiffer: ligaments and bone, not muscle.
constexpr double kLockedAxisFactor = 3.0;
constexpr double kDampingRatio = 1.0;

// Rough peak joint torques of an adult man of 75 kg (N m; order of magnitude
// of isometric strength data, e.g. Anderson et al. 2007 for the legs), scaled
// with body mass.
double strength_nm(Part p) {
  switch (p) {
    case Part::kHead: return 50;
    case Part::kLeftUpperArm: case Part::kRightUpperArm: return 90;
    case Part::kLeftForearm: case Part::kRightForearm: return 70;
    case Part::kLeftHand: case Part::kRightHand: return 20;
    case Part::kLeftThigh: case Part::kRightThigh: return 220;
    case Part::kLeftShin: case Part::kRightShin: return 250;
    case Part::kLeftFoot: case Part::kRightFoot: return 180;
    case Part::kTorso: break;
  }
  return 0;
}

// Mass, centre of mass and inertia about the joint's left-right axis of
// everything hanging from joint `j` in the rest pose.
struct Subtree {
  double mass = 0.0;
  Eigen::Vector3d com = Eigen::Vector3d::Zero();
  double inertia = 0.0;
};

Subtree rest_subtree(const MassModel& masses, const Kinematics& rest, Part j) {
  Subtree s;
  const Eigen::Vector3d joint = rest.parts[index(j)].joint;
  const auto add = [&](Part part, const SegmentInertia& seg) {
    const Eigen::Vector3d c = rest.to_reference(part, seg.com);
    const Eigen::Vector3d r = c - joint;
    s.mass += seg.mass_kg;
    s.com += seg.mass_kg * c;
    s.inertia += seg.inertia(0, 0) + seg.mass_kg * (r.y() * r.y() + r.z() * r.z());
  };
  for (int i = 0; i < kPartCount; ++i)
    if (in_subtree(static_cast<Part>(i), j)) add(static_cast<Part>(i), masses.parts[i]);
  for (const AttachedLoad& l : masses.loads)
    if (in_subtree(l.part, j)) add(l.part, l.inertia);
  s.com /= s.mass;
  return s;
}

std::array<JointGains, kPartCount> joint_gains(const BodyShape& shape, const MassModel& masses,
                                               const PhysicsSettings& settings) {
  std::array<JointGains, kPartCount> gains{};
  const Kinematics rest = forward_kinematics(shape, BodyPose());
  const double body_mass = masses.total();
  double load_mass = 0.0;
  for (const AttachedLoad& l : masses.loads) load_mass += l.inertia.mass_kg;
  for (int i = 1; i < kPartCount; ++i) {
    const Part p = static_cast<Part>(i);
    const Subtree sub = rest_subtree(masses, rest, p);
    // Legs carry the body in stance: its own weight (their strength is tuned
    // to it, so a load makes them give), at a lever of 0.45 of the bone for
    // hips and knees and 0.15 of the foot for the ankles (~3 N m/rad per kg
    // of body mass, the order of ankle quasi-stiffness in walking; stiffer
    // ankles make the push-off launch the body). Head and arms carry what
    // hangs from them, a held load included, at its own lever.
    const double carried = is_leg(p) ? body_mass - load_mass : sub.mass;
    const double lever = is_leg(p) ? (is_foot(p) ? 0.15 : 0.45) * shape.parts[i].length
                                   : (sub.com - rest.parts[i].joint).norm();
    const double k = settings.gain_scale * kStiffnessPerWeight * carried * kGravity * std::max(lever, 0.02);
    const JointLimits& limits = joint_limits(p);
    JointGains& g = gains[i];
    for (int a = 0; a < 3; ++a)
      g.stiffness[a] = k * ((limits.lower[a] == 0 && limits.upper[a] == 0) ? kLockedAxisFactor : 1.0);
    g.damping = 2 * kDampingRatio * std::sqrt(k * sub.inertia);
    g.torque_limit = strength_nm(p) * std::max(body_mass - load_mass, 40.0) / 75.0;
  }
  return gains;
}

// ---------------------------------------------------------------------------
// MJCF model
// ---------------------------------------------------------------------------

std::string vec3(const Eigen::Vector3d& v) {
  std::ostringstream s;
  s << std::setprecision(17) << v.x() << ' ' << v.y() << ' ' << v.z();
  return s.str();
}

std::string num(double x) {
  std::ostringstream s;
  s << std::setprecision(17) << x;
  return s.str();
}

std::string inertial_xml(const SegmentInertia& s) {
  const Eigen::Matrix3d& I = s.inertia;
  std::ostringstream x;
  x << std::setprecision(17) << "<inertial pos=\"" << vec3(s.com) << "\" mass=\"" << s.mass_kg << "\" fullinertia=\""
    << I(0, 0) << ' ' << I(1, 1) << ' ' << I(2, 2) << ' ' << I(0, 1) << ' ' << I(0, 2) << ' ' << I(1, 2) << "\"/>";
  return x.str();
}

// The residual wrench on the pelvis: a spring-damper toward the reference
// root ("residual force" of physics-based motion tracking), limited to the
// body's weight and its weight at a metre's lever, so it catches a stumble
// (the controller has no balance strategy of its own) while the legs carry
// the body. Its angular damping is the free joint's own (implicit, so the
// light torso cannot make it ring); the controller adds the rest explicitly.
struct RootAssist {
  double position_gain = 0, velocity_gain = 0, force_limit = 0;
  double rotation_gain = 0, spin_gain = 0, torque_limit = 0;

  RootAssist(double body_mass, double scale) {
    const double omega = 2 * kPi * 1.5;  // rad/s
    const double reach = 0.4;             // radius of gyration of a standing body about the pelvis, m
    const double inertia = body_mass * reach * reach;
    position_gain = scale * 2 * body_mass * omega * omega;
    velocity_gain = scale * 4 * body_mass * omega;
    force_limit = scale * body_mass * kGravity;
    rotation_gain = scale * 4 * inertia * omega * omega;
    spin_gain = scale * 8 * inertia * omega;
    torque_limit = scale * body_mass * kGravity * 1.0;
  }
};

// Contact classes: only the foot soles touch the floor; body parts never
// collide with each other (a stable, simple model of a walking person).
constexpr const char* kNoContact = "contype=\"0\" conaffinity=\"0\"";
constexpr const char* kSoleContact = "contype=\"1\" conaffinity=\"0\"";
constexpr const char* kFloorContact = "contype=\"0\" conaffinity=\"1\"";
// Light armature keeps the small distal parts well conditioned at 500 Hz.
constexpr double kArmature = 0.001;

struct ModelSpec {
  const BodyShape& shape;
  const MassModel& masses;
  const std::array<JointGains, kPartCount>& gains;
  Eigen::Vector3d up;
  FloorPlane floor;
  double timestep;
  double friction;
  double root_damping;
};

void write_part_geometry(std::ostringstream& x, const ModelSpec& spec, Part p) {
  const int i = index(p);
  const PartShape& ps = spec.shape.parts[i];
  const double radius = 0.5 * (ps.radius_x + ps.radius_z) * 0.5 * (1 + ps.taper);
  x << "<geom name=\"" << part_name(p) << "\" type=\"capsule\" fromto=\"0 0 0 "
    << vec3(spec.shape.rest_direction[i] * ps.length) << "\" size=\"" << num(radius) << "\" " << kNoContact
    << " group=\"1\"/>\n";
  if (is_foot(p)) {
    const FootSole sole = foot_sole(spec.shape, p);
    const Eigen::Vector3d half(sole.half_width, 0.5 * FootSole::kThickness, 0.5 * (sole.toe_z - sole.heel_z));
    x << "<geom name=\"" << part_name(p) << "_sole\" type=\"box\" pos=\""
      << vec3(sole.centre() + Eigen::Vector3d(0, half.y(), 0)) << "\" size=\"" << vec3(half) << "\" " << kSoleContact
      << " condim=\"3\" friction=\"" << num(spec.friction) << " 0.005 0.0001\"/>\n";
  }
  for (size_t k = 0; k < spec.masses.loads.size(); ++k) {
    const AttachedLoad& l = spec.masses.loads[k];
    if (l.part != p) continue;
    x << "<body name=\"load" << k << "\" pos=\"" << vec3(l.inertia.com) << "\">\n"
      << "<inertial pos=\"0 0 0\" mass=\"" << num(l.inertia.mass_kg) << "\" diaginertia=\""
      << vec3(l.inertia.inertia.diagonal()) << "\"/>\n"
      << "<geom type=\"box\" size=\"" << vec3(l.half_size) << "\" " << kNoContact << " group=\"2\"/>\n</body>\n";
  }
}

void write_body(std::ostringstream& x, const ModelSpec& spec, Part p) {
  const int i = index(p);
  if (p == Part::kTorso) {
    x << "<body name=\"torso\" pos=\"0 0 0\">\n<joint name=\"root\" type=\"free\" damping=\"" << num(spec.root_damping)
      << "\"/>\n";
  } else {
    const JointGains& g = spec.gains[i];
    x << "<body name=\"" << part_name(p) << "\" pos=\"" << vec3(spec.shape.joint_offset[i]) << "\">\n"
      << "<joint name=\"" << part_name(p) << "\" type=\"ball\" damping=\"" << num(g.damping) << "\" armature=\""
      << num(kArmature) << "\"/>\n";
  }
  x << inertial_xml(spec.masses.parts[i]) << "\n";
  write_part_geometry(x, spec, p);
  for (int c = 1; c < kPartCount; ++c)
    if (parent_of(static_cast<Part>(c)) == p) write_body(x, spec, static_cast<Part>(c));
  x << "</body>\n";
}

std::string model_xml(const ModelSpec& spec) {
  std::ostringstream x;
  x << std::setprecision(17);
  // Euler integration: MuJoCo integrates joint damping implicitly there, which
  // keeps the stiff PD joints stable at the default 500 Hz.
  x << "<mujoco model=\"kagemusha_body\">\n"
    << "<compiler angle=\"radian\" inertiafromgeom=\"false\"/>\n"
    << "<option timestep=\"" << spec.timestep << "\" gravity=\"" << vec3(-kGravity * spec.up)
    << "\" integrator=\"Euler\" iterations=\"50\"/>\n"
    << "<size njmax=\"400\" nconmax=\"80\"/>\n"
    << "<worldbody>\n"
    << "<geom name=\"floor\" type=\"plane\" size=\"200 200 1\" pos=\"" << vec3(spec.floor.height * spec.floor.normal)
    << "\" zaxis=\"" << vec3(spec.floor.normal) << "\" " << kFloorContact << " condim=\"3\" friction=\"" << spec.friction
    << " 0.005 0.0001\"/>\n";
  write_body(x, spec, Part::kTorso);
  x << "</worldbody>\n</mujoco>\n";
  return x.str();
}

// ---------------------------------------------------------------------------
// MuJoCo model and data, owned
// ---------------------------------------------------------------------------

struct ModelDeleter {
  void operator()(mjModel* m) const { mj_deleteModel(m); }
};
struct DataDeleter {
  void operator()(mjData* d) const { mj_deleteData(d); }
};
struct VfsDeleter {
  void operator()(mjVFS* v) const {
    mj_deleteVFS(v);
    delete v;
  }
};

// The XML parser of MuJoCo 2.2 keeps global state (the last loaded model).
std::mutex& parser_mutex() {
  static std::mutex m;
  return m;
}

std::unique_ptr<mjModel, ModelDeleter> compile_model(const std::string& xml) {
  static const char* kName = "kagemusha_body.xml";
  // mjVFS holds 2000 file names of 1000 characters: too big for the stack.
  std::unique_ptr<mjVFS, VfsDeleter> vfs(new mjVFS);
  mj_defaultVFS(vfs.get());
  if (mj_makeEmptyFileVFS(vfs.get(), kName, static_cast<int>(xml.size())) != 0)
    throw Error("MuJoCo: could not make the in-memory model file");
  const int file = mj_findFileVFS(vfs.get(), kName);
  std::memcpy(vfs->filedata[file], xml.data(), xml.size());
  char error[1000] = "";
  mjModel* model = nullptr;
  {
    std::lock_guard<std::mutex> lock(parser_mutex());
    model = mj_loadXML(kName, vfs.get(), error, sizeof(error));
  }
  if (!model) throw Error(std::string("MuJoCo could not compile the body model: ") + error);
  return std::unique_ptr<mjModel, ModelDeleter>(model);
}

// Conversions between rotation vectors and MuJoCo quaternions (w, x, y, z).
Eigen::Quaterniond quaternion_from_vector(const Eigen::Vector3d& theta) {
  const double angle = theta.norm();
  if (angle < 1e-12) return Eigen::Quaterniond(1, 0.5 * theta.x(), 0.5 * theta.y(), 0.5 * theta.z()).normalized();
  return Eigen::Quaterniond(Eigen::AngleAxisd(angle, theta / angle));
}

Eigen::Vector3d vector_from_quaternion(const Eigen::Quaterniond& q) {
  return vector_from_rotation(q.normalized().toRotationMatrix());
}

// Rotation vector of a small relative rotation, taking the short way round.
Eigen::Vector3d quaternion_log(Eigen::Quaterniond q) {
  if (q.w() < 0) q.coeffs() = -q.coeffs();
  const double s = q.vec().norm();
  if (s < 1e-12) return 2 * q.vec();
  return q.vec() * (2 * std::atan2(s, q.w()) / s);
}

Eigen::Vector3d clamp_norm(const Eigen::Vector3d& v, double limit) {
  const double n = v.norm();
  return n > limit ? Eigen::Vector3d(v * (limit / n)) : v;
}

void put_quaternion(double* dst, const Eigen::Quaterniond& q) {
  dst[0] = q.w();
  dst[1] = q.x();
  dst[2] = q.y();
  dst[3] = q.z();
}
Eigen::Quaterniond get_quaternion(const double* src) { return Eigen::Quaterniond(src[0], src[1], src[2], src[3]); }

// One compiled body model with its state, and where each part's joint sits in
// MuJoCo's coordinate vectors (MJCF nesting orders them depth first, not in
// Part order).
class Simulation {
 public:
  explicit Simulation(const std::string& xml) : model_(compile_model(xml)), data_(mj_makeData(model_.get())) {
    if (!data_) throw Error("MuJoCo could not allocate the simulation state");
    for (int i = 0; i < kPartCount; ++i) {
      const Part p = static_cast<Part>(i);
      body_[i] = mj_name2id(model_.get(), mjOBJ_BODY, part_name(p));
      if (body_[i] < 0) throw Error(std::string("MuJoCo model lacks the body ") + part_name(p));
      const int joint = p == Part::kTorso ? mj_name2id(model_.get(), mjOBJ_JOINT, "root")
                                          : mj_name2id(model_.get(), mjOBJ_JOINT, part_name(p));
      qpos_[i] = model_->jnt_qposadr[joint];
      dof_[i] = model_->jnt_dofadr[joint];
    }
    for (int f = 0; f < 2; ++f) {
      sole_[f] = mj_name2id(model_.get(), mjOBJ_GEOM, (std::string(part_name(kFeet[f])) + "_sole").c_str());
      if (sole_[f] < 0) throw Error(std::string("MuJoCo model lacks the sole of ") + part_name(kFeet[f]));
    }
  }

  // A foot the reference has in the air does not touch the floor: captured
  // and retargeted swing feet often skim it by a centimetre, and a sole that
  // catches there holds the leg back (friction) however the hip pulls.
  void set_foot_contacts(const std::array<double, 2>& stance) {
    constexpr double kSwing = 0.05;
    for (int f = 0; f < 2; ++f) model_->geom_contype[sole_[f]] = stance[f] > kSwing ? 1 : 0;
  }

  mjModel* model() const { return model_.get(); }
  mjData* data() const { return data_.get(); }
  int body(Part p) const { return body_[index(p)]; }
  int qpos(Part p) const { return qpos_[index(p)]; }
  int dof(Part p) const { return dof_[index(p)]; }

  void set_pose(const BodyPose& pose) {
    double* q = data_->qpos;
    for (int k = 0; k < 3; ++k) q[k] = pose.root_position[k];
    put_quaternion(q + 3, quaternion_from_vector(pose.root_rotation));
    for (int i = 1; i < kPartCount; ++i)
      put_quaternion(q + qpos_[i], quaternion_from_vector(pose.joint_rotation[i]));
  }

  BodyPose pose() const {
    const double* q = data_->qpos;
    BodyPose pose;
    pose.root_position = Eigen::Vector3d(q[0], q[1], q[2]);
    pose.root_rotation = vector_from_quaternion(get_quaternion(q + 3));
    for (int i = 1; i < kPartCount; ++i) pose.joint_rotation[i] = vector_from_quaternion(get_quaternion(q + qpos_[i]));
    return pose;
  }

  Eigen::Vector3d body_position(int body) const { return Eigen::Map<const Eigen::Vector3d>(data_->xpos + 3 * body); }
  Eigen::Matrix3d body_rotation(int body) const {
    return Eigen::Map<const Eigen::Matrix<double, 3, 3, Eigen::RowMajor>>(data_->xmat + 9 * body);
  }

 private:
  std::unique_ptr<mjModel, ModelDeleter> model_;
  std::unique_ptr<mjData, DataDeleter> data_;
  std::array<int, kPartCount> body_{}, qpos_{}, dof_{};
  std::array<int, 2> sole_{};
};

std::string xml_for(const BodyShape& shape, const MassModel& masses, const PhysicsSettings& settings,
                    const Eigen::Vector3d& up, const FloorPlane& floor) {
  const std::array<JointGains, kPartCount> gains = joint_gains(shape, masses, settings);
  const double root_damping = RootAssist(masses.total(), settings.root_assist).spin_gain;
  return model_xml({shape, masses, gains, up, floor, settings.timestep, settings.friction, root_damping});
}

// ---------------------------------------------------------------------------
// Reference preparation
// ---------------------------------------------------------------------------

void validate_reference(const std::vector<BodyPose>& reference, double fps) {
  if (reference.empty()) throw InputError("physics simulation needs at least one reference pose (got none)");
  if (!(fps > 0) || !std::isfinite(fps)) throw InputError("physics simulation needs fps > 0 (got " + num(fps) + ")");
  for (size_t k = 0; k < reference.size(); ++k) {
    const Eigen::VectorXd v = pose_to_vector(reference[k]);
    if (!v.allFinite()) throw InputError("reference pose " + std::to_string(k) + " has a non-finite number");
  }
}

// The mean torso axis of the reference.
Eigen::Vector3d mean_torso_axis(const BodyShape& shape, const std::vector<BodyPose>& reference) {
  Eigen::Vector3d sum = Eigen::Vector3d::Zero();
  for (const BodyPose& pose : reference)
    sum += rotation_from_vector(pose.root_rotation) * shape.rest_direction[index(Part::kTorso)];
  if (sum.norm() < 1e-9) throw InputError("cannot tell which way is up from the reference; give settings.up");
  return sum.normalized();
}

// Up from the reference: the mean torso axis, snapped onto the nearest
// coordinate axis when it is within 25 degrees of one (calibrated takes are
// z-up, mocap is y-up; a walking person's trunk leans a few degrees, and
// gravity tilted by that lean would tip the simulated body).
Eigen::Vector3d estimate_up(const BodyShape& shape, const std::vector<BodyPose>& reference) {
  const Eigen::Vector3d axis = mean_torso_axis(shape, reference);
  Eigen::Index k = 0;
  axis.cwiseAbs().maxCoeff(&k);
  if (std::abs(axis[k]) < std::cos(25.0 * kPi / 180.0)) return axis;
  Eigen::Vector3d snapped = Eigen::Vector3d::Zero();
  snapped[k] = axis[k] > 0 ? 1.0 : -1.0;
  return snapped;
}

// The ankles of the reference and how fast they move over the floor. Feet
// are judged by their ankles, not their soles: captured and fitted motion
// knows where an ankle is far better than how the foot is turned.
struct AnkleTrack {
  std::vector<std::array<Eigen::Vector3d, 2>> position;
  std::vector<std::array<double, 2>> speed;  // horizontal, m/s
  std::array<double, 2> depth{};             // ankle above the sole at rest
};

AnkleTrack ankle_track(const BodyShape& shape, const std::vector<BodyPose>& reference, double fps,
                       const Eigen::Vector3d& up) {
  const size_t n = reference.size();
  AnkleTrack t;
  t.position.resize(n);
  t.speed.resize(n);
  for (int f = 0; f < 2; ++f) t.depth[f] = -foot_sole(shape, kFeet[f]).y;
  for (size_t k = 0; k < n; ++k) {
    const Kinematics kin = forward_kinematics(shape, reference[k]);
    for (int f = 0; f < 2; ++f) t.position[k][f] = kin.parts[index(kFeet[f])].joint;
  }
  const Eigen::Matrix3d horizontal = Eigen::Matrix3d::Identity() - up * up.transpose();
  for (size_t k = 0; k < n; ++k) {
    const size_t a = k > 0 ? k - 1 : k, b = k + 1 < n ? k + 1 : k;
    for (int f = 0; f < 2; ++f)
      t.speed[k][f] = b > a ? (horizontal * (t.position[b][f] - t.position[a][f])).norm() * fps / static_cast<double>(b - a) : 0.0;
  }
  return t;
}

// Where the reference stands: per frame the floor point under the lower
// ankle, when that ankle is hardly moving.
std::vector<Eigen::Vector3d> standing_points(const AnkleTrack& ankles, const Eigen::Vector3d& up) {
  std::vector<Eigen::Vector3d> points;
  for (size_t k = 0; k < ankles.position.size(); ++k) {
    const auto& p = ankles.position[k];
    const int f = p[0].dot(up) - ankles.depth[0] <= p[1].dot(up) - ankles.depth[1] ? 0 : 1;
    if (ankles.speed[k][f] < 0.3) points.push_back(p[f] - ankles.depth[f] * up);
  }
  return points;
}

double median(std::vector<double> v) {
  const size_t k = v.size() / 2;
  std::nth_element(v.begin(), v.begin() + static_cast<long>(k), v.end());
  return v[k];
}

double rms_above(const std::vector<Eigen::Vector3d>& points, const FloorPlane& plane) {
  double sum = 0;
  for (const auto& p : points) sum += plane.above(p) * plane.above(p);
  return std::sqrt(sum / static_cast<double>(std::max<size_t>(points.size(), 1)));
}

// A plane through the standing points (least squares, outliers dropped), when
// they spread enough over the floor to fix its tilt, it tilts less than 10
// degrees from `up`, and it explains the points clearly better than a level
// floor: mocap floors are often a degree or two off level, but noise in the
// ankles of a level floor should not tilt it.
std::optional<FloorPlane> fitted_floor(const std::vector<Eigen::Vector3d>& points, const Eigen::Vector3d& up) {
  if (points.size() < 6) return std::nullopt;
  std::vector<double> heights;
  for (const auto& p : points) heights.push_back(p.dot(up));
  const FloorPlane level{up, median(heights)};
  std::vector<Eigen::Vector3d> inliers = points;
  FloorPlane plane;
  for (int round = 0; round < 3; ++round) {
    if (inliers.size() < 6) return std::nullopt;
    Eigen::Vector3d mean = Eigen::Vector3d::Zero();
    for (const auto& p : inliers) mean += p;
    mean /= static_cast<double>(inliers.size());
    Eigen::Matrix3d cov = Eigen::Matrix3d::Zero();
    for (const auto& p : inliers) cov += (p - mean) * (p - mean).transpose();
    cov /= static_cast<double>(inliers.size());
    const Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> eig(cov);
    // Feet a stride apart one way and a step width the other.
    if (std::sqrt(eig.eigenvalues()[2]) < 0.2 || std::sqrt(eig.eigenvalues()[1]) < 0.03) return std::nullopt;
    plane.normal = eig.eigenvectors().col(0);
    if (plane.normal.dot(up) < 0) plane.normal = -plane.normal;
    if (plane.normal.dot(up) < std::cos(10.0 * kPi / 180.0)) return std::nullopt;
    plane.height = mean.dot(plane.normal);
    std::vector<Eigen::Vector3d> kept;
    for (const auto& p : points)
      if (std::abs(plane.above(p)) < 0.025) kept.push_back(p);
    inliers.swap(kept);
  }
  if (rms_above(inliers, plane) > 0.5 * rms_above(inliers, level)) return std::nullopt;
  return plane;
}

// The floor under the reference. Without standing points (a jump, a hop) a
// low percentile of the per-frame lowest ankle, so an ankle dipping in a few
// frames does not move it.
FloorPlane estimate_floor(const AnkleTrack& ankles, const Eigen::Vector3d& up) {
  const std::vector<Eigen::Vector3d> points = standing_points(ankles, up);
  if (const std::optional<FloorPlane> plane = fitted_floor(points, up)) return *plane;
  FloorPlane floor;
  floor.normal = up;
  std::vector<double> heights;
  for (const auto& p : points) heights.push_back(p.dot(up));
  if (!heights.empty()) {
    floor.height = median(heights);
    return floor;
  }
  for (const auto& p : ankles.position)
    heights.push_back(std::min(p[0].dot(up) - ankles.depth[0], p[1].dot(up) - ankles.depth[1]));
  const size_t k = static_cast<size_t>(0.1 * static_cast<double>(heights.size() - 1));
  std::nth_element(heights.begin(), heights.begin() + static_cast<long>(k), heights.end());
  floor.height = heights[k];
  return floor;
}

// The arms holding a box against the belly: upper arms hanging, elbows bent
// so the forearms point forward, hands in line under the box's sides.
BodyPose with_carrying_arms(BodyPose pose) {
  for (Part p : {Part::kLeftUpperArm, Part::kRightUpperArm}) pose.joint_rotation[index(p)] = {0, 0, 0};
  for (Part p : {Part::kLeftForearm, Part::kRightForearm}) pose.joint_rotation[index(p)] = {-1.55, 0, 0};
  for (Part p : {Part::kLeftHand, Part::kRightHand}) pose.joint_rotation[index(p)] = {0, 0, 0};
  return pose;
}

// The trunk pitched by `angle` about the pelvis, about the torso's own
// left-right axis (+ forward); the hips lie on that axis, so the thighs are
// turned back to keep the legs where they were.
BodyPose with_trunk_pitch(BodyPose pose, double angle) {
  const Eigen::Matrix3d pitch = Eigen::AngleAxisd(angle, Eigen::Vector3d::UnitX()).toRotationMatrix();
  pose.root_rotation = vector_from_rotation(rotation_from_vector(pose.root_rotation) * pitch);
  for (Part p : {Part::kLeftThigh, Part::kRightThigh}) {
    Eigen::Vector3d& theta = pose.joint_rotation[index(p)];
    theta = vector_from_rotation(pitch.transpose() * rotation_from_vector(theta));
  }
  return pose;
}

// Trunk pitch that brings the horizontal centre of mass of `masses` in `pose`
// onto `target` (1-D Gauss-Newton on the horizontal offset).
double balancing_pitch(const BodyShape& shape, const MassModel& masses, const BodyPose& pose,
                       const Eigen::Vector3d& target, const Eigen::Vector3d& up, double start) {
  const Eigen::Matrix3d horizontal = Eigen::Matrix3d::Identity() - up * up.transpose();
  const auto offset = [&](double angle) {
    return Eigen::Vector3d(horizontal * (centre_of_mass(masses, forward_kinematics(shape, with_trunk_pitch(pose, angle))) - target));
  };
  constexpr double kMaxPitch = 0.7, kStep = 1e-4;
  double angle = start;
  for (int iteration = 0; iteration < 6; ++iteration) {
    const Eigen::Vector3d r = offset(angle);
    const Eigen::Vector3d J = (offset(angle + kStep) - r) / kStep;
    if (J.squaredNorm() < 1e-12) break;
    const double step = -J.dot(r) / J.squaredNorm();
    angle = std::clamp(angle + step, -kMaxPitch, kMaxPitch);
    if (std::abs(step) < 1e-7) break;
  }
  return angle;
}

// How much each foot stands on the floor in a reference frame (0..1): its
// ankle near its standing height over the floor and hardly moving.
double ramp_down(double x, double full, double none) { return std::clamp((none - x) / (none - full), 0.0, 1.0); }

std::vector<std::array<double, 2>> stance_weights(const AnkleTrack& ankles, const FloorPlane& floor) {
  // Full stance up to 3 cm above standing height and 0.3 m/s, none from
  // 7 cm or 0.8 m/s.
  constexpr double kLiftFull = 0.03, kLiftNone = 0.07, kSpeedFull = 0.3, kSpeedNone = 0.8;
  std::vector<std::array<double, 2>> weights(ankles.position.size());
  for (size_t k = 0; k < weights.size(); ++k)
    for (int f = 0; f < 2; ++f) {
      const double lift = floor.above(ankles.position[k][f]) - ankles.depth[f];
      weights[k][f] = ramp_down(lift, kLiftFull, kLiftNone) * ramp_down(ankles.speed[k][f], kSpeedFull, kSpeedNone);
    }
  return weights;
}

// Feet of the reference made fit to stand on. Captured and fitted feet are
// rarely turned right, and a tilted sole stands on an edge or catches the
// floor with its toe, so a foot is turned toward flat on the floor (keeping
// its heading) by how near its ankle is to standing height, which changes
// smoothly through landing and push-off; and further, as far as needed, so
// its sole clears the floor while it is in the air.
double lowest_corner(const FootSole& sole, const Eigen::Vector3d& ankle, const Eigen::Matrix3d& rotation,
                     const FloorPlane& floor) {
  double low = 1e18;
  for (const Eigen::Vector3d& c : sole.corners()) low = std::min(low, floor.above(ankle + rotation * c));
  return low;
}

Eigen::Matrix3d flattened(const Eigen::Matrix3d& foot, double weight, const FloorPlane& floor) {
  if (weight <= 0) return foot;
  const Eigen::Quaterniond level = Eigen::Quaterniond::FromTwoVectors(foot.col(1), floor.normal);
  return Eigen::Quaterniond::Identity().slerp(weight, level) * foot;
}

std::vector<std::array<double, 2>> flat_weights(const AnkleTrack& ankles, const FloorPlane& floor) {
  constexpr double full = 0.02, none = 0.10;  // ankle above standing height, m
  std::vector<std::array<double, 2>> weights(ankles.position.size());
  for (size_t k = 0; k < weights.size(); ++k)
    for (int f = 0; f < 2; ++f)
      weights[k][f] = ramp_down(floor.above(ankles.position[k][f]) - ankles.depth[f], full, none);
  return weights;
}

BodyPose with_flat_feet(const BodyShape& shape, BodyPose pose, const std::array<double, 2>& flat,
                        const FloorPlane& floor) {
  const Kinematics kin = forward_kinematics(shape, pose);
  for (int f = 0; f < 2; ++f) {
    const PartFrame& foot = kin.parts[index(kFeet[f])];
    const FootSole sole = foot_sole(shape, kFeet[f]);
    // Clearance asked for: 1 cm in the air, none standing flat.
    const double clearance = 0.01 - 0.011 * flat[f];
    double w = flat[f];
    if (lowest_corner(sole, foot.joint, flattened(foot.rotation, w, floor), floor) < clearance) {
      double lo = w, hi = 1.0;  // bisect for the least turn that clears
      for (int i = 0; i < 20; ++i) {
        const double mid = 0.5 * (lo + hi);
        (lowest_corner(sole, foot.joint, flattened(foot.rotation, mid, floor), floor) < clearance ? lo : hi) = mid;
      }
      w = hi;
    }
    if (w <= 0) continue;
    pose.joint_rotation[index(kFeet[f])] =
        vector_from_rotation(foot.parent_rotation.transpose() * flattened(foot.rotation, w, floor));
  }
  return pose;
}

struct PreparedReference {
  std::vector<BodyPose> poses;                 // what the controller follows
  std::vector<double> pitch;                   // balance pitch added per frame
  std::vector<Eigen::Vector3d> com;            // centre of mass of body + load
  std::vector<std::array<double, 2>> stance;   // per foot
};

PreparedReference prepare_reference(const BodyShape& shape, const std::vector<BodyPose>& reference,
                                    const PhysicsSettings& settings, const MassModel& actual, const MassModel& nominal,
                                    const Eigen::Vector3d& up, const FloorPlane& floor,
                                    const std::vector<std::array<double, 2>>& stance,
                                    const std::vector<std::array<double, 2>>& flat, bool changed) {
  PreparedReference out;
  out.stance = stance;
  const bool carry = settings.carry_pose && settings.load_kg > 0 &&
                     settings.load_site == PhysicsSettings::LoadSite::kHands;
  const bool balance = settings.balance && changed;
  double pitch = 0.0;
  for (size_t k = 0; k < reference.size(); ++k) {
    const BodyPose& ref = reference[k];
    BodyPose pose = carry ? with_carrying_arms(ref) : ref;
    if (balance) {
      // Aim between where the unloaded body's centre of mass was and where the
      // load puts it without leaning: the trunk takes back balance_share of it.
      const Eigen::Vector3d unloaded = centre_of_mass(nominal, forward_kinematics(shape, ref));
      const Eigen::Vector3d loaded = centre_of_mass(actual, forward_kinematics(shape, pose));
      const Eigen::Vector3d target = loaded + settings.balance_share * (unloaded - loaded);
      pitch = balancing_pitch(shape, actual, pose, target, up, pitch);
      pose = with_trunk_pitch(pose, pitch);
    }
    out.poses.push_back(with_flat_feet(shape, pose, flat[k], floor));
    out.pitch.push_back(balance ? pitch : 0.0);
    out.com.push_back(centre_of_mass(actual, forward_kinematics(shape, out.poses.back())));
  }
  return out;
}

// ---------------------------------------------------------------------------
// The reference at simulation rate
// ---------------------------------------------------------------------------

// The reference at one instant: positions and velocities in MuJoCo's terms
// (root linear velocity in the world, angular velocities in each part's own
// frame as MuJoCo's free and ball joints have them).
struct ReferenceSample {
  Eigen::Vector3d root_position = Eigen::Vector3d::Zero();
  Eigen::Vector3d root_velocity = Eigen::Vector3d::Zero();
  std::array<Eigen::Quaterniond, kPartCount> rotation;   // [torso] = root, others = joint
  std::array<Eigen::Vector3d, kPartCount> angular_velocity;
  Eigen::Vector3d root_acceleration = Eigen::Vector3d::Zero();
  std::array<Eigen::Vector3d, kPartCount> angular_acceleration;
  std::array<double, 2> stance{};
  Eigen::Vector3d com = Eigen::Vector3d::Zero();  // of the real body + load

  ReferenceSample() {
    angular_velocity.fill(Eigen::Vector3d::Zero());
    angular_acceleration.fill(Eigen::Vector3d::Zero());
  }
};

class ReferenceTrack {
 public:
  ReferenceTrack(const PreparedReference& ref, double fps) : fps_(fps) {
    const size_t n = ref.poses.size();
    frames_.resize(n);
    for (size_t k = 0; k < n; ++k) {
      ReferenceSample& s = frames_[k];
      s.root_position = ref.poses[k].root_position;
      s.rotation[0] = quaternion_from_vector(ref.poses[k].root_rotation);
      for (int i = 1; i < kPartCount; ++i) s.rotation[i] = quaternion_from_vector(ref.poses[k].joint_rotation[i]);
      s.stance = ref.stance[k];
      s.com = ref.com[k];
    }
    for (size_t k = 0; k < n; ++k) set_velocities(k);
    for (size_t k = 0; k < n; ++k) set_accelerations(k);
  }

  ReferenceSample at(double t) const {
    const size_t n = frames_.size();
    if (n == 1) return frames_[0];
    const double u = std::clamp(t * fps_, 0.0, static_cast<double>(n - 1));
    const size_t k = std::min(static_cast<size_t>(u), n - 2);
    const double a = u - static_cast<double>(k);
    const ReferenceSample &s0 = frames_[k], &s1 = frames_[k + 1];
    ReferenceSample s;
    s.root_position = (1 - a) * s0.root_position + a * s1.root_position;
    s.root_velocity = (1 - a) * s0.root_velocity + a * s1.root_velocity;
    s.root_acceleration = (1 - a) * s0.root_acceleration + a * s1.root_acceleration;
    for (int i = 0; i < kPartCount; ++i) {
      s.rotation[i] = s0.rotation[i].slerp(a, s1.rotation[i]);
      s.angular_velocity[i] = (1 - a) * s0.angular_velocity[i] + a * s1.angular_velocity[i];
      s.angular_acceleration[i] = (1 - a) * s0.angular_acceleration[i] + a * s1.angular_acceleration[i];
    }
    for (int f = 0; f < 2; ++f) s.stance[f] = (1 - a) * s0.stance[f] + a * s1.stance[f];
    s.com = (1 - a) * s0.com + a * s1.com;
    return s;
  }

 private:
  // Central differences; the rotation change is taken in the earlier frame's
  // own axes, which is how MuJoCo's ball joints measure angular velocity.
  void set_velocities(size_t k) {
    const size_t n = frames_.size();
    ReferenceSample& s = frames_[k];
    const size_t a = k > 0 ? k - 1 : k, b = k + 1 < n ? k + 1 : k;
    if (b == a) {
      s.root_velocity.setZero();
      for (auto& w : s.angular_velocity) w.setZero();
      return;
    }
    const double rate = fps_ / static_cast<double>(b - a);
    s.root_velocity = (frames_[b].root_position - frames_[a].root_position) * rate;
    for (int i = 0; i < kPartCount; ++i)
      s.angular_velocity[i] = quaternion_log(frames_[a].rotation[i].conjugate() * frames_[b].rotation[i]) * rate;
  }

  // Central differences of the velocities (their frames turn little between
  // neighbouring frames).
  void set_accelerations(size_t k) {
    const size_t n = frames_.size();
    ReferenceSample& s = frames_[k];
    const size_t a = k > 0 ? k - 1 : k, b = k + 1 < n ? k + 1 : k;
    if (b == a) return;
    const double rate = fps_ / static_cast<double>(b - a);
    s.root_acceleration = (frames_[b].root_velocity - frames_[a].root_velocity) * rate;
    for (int i = 0; i < kPartCount; ++i)
      s.angular_acceleration[i] = (frames_[b].angular_velocity[i] - frames_[a].angular_velocity[i]) * rate;
  }

  double fps_;
  std::vector<ReferenceSample> frames_;
};

void put_sample(Simulation& sim, const ReferenceSample& s, bool with_velocity, bool with_acceleration = false) {
  mjData* d = sim.data();
  for (int k = 0; k < 3; ++k) d->qpos[k] = s.root_position[k];
  put_quaternion(d->qpos + 3, s.rotation[0]);
  for (int i = 1; i < kPartCount; ++i) put_quaternion(d->qpos + sim.qpos(static_cast<Part>(i)), s.rotation[i]);
  mju_zero(d->qvel, sim.model()->nv);
  if (!with_velocity) return;
  for (int k = 0; k < 3; ++k) {
    d->qvel[k] = s.root_velocity[k];
    d->qvel[3 + k] = s.angular_velocity[0][k];
  }
  for (int i = 1; i < kPartCount; ++i)
    for (int k = 0; k < 3; ++k) d->qvel[sim.dof(static_cast<Part>(i)) + k] = s.angular_velocity[i][k];
  if (!with_acceleration) return;
  for (int k = 0; k < 3; ++k) {
    d->qacc[k] = s.root_acceleration[k];
    d->qacc[3 + k] = s.angular_acceleration[0][k];
  }
  for (int i = 1; i < kPartCount; ++i)
    for (int k = 0; k < 3; ++k) d->qacc[sim.dof(static_cast<Part>(i)) + k] = s.angular_acceleration[i][k];
}

// ---------------------------------------------------------------------------
// Feed-forward: inverse dynamics of the nominal body, the feet in stance
// pushing on the floor
// ---------------------------------------------------------------------------

// Generalised forces that move the unloaded nominal body along the reference
// (inverse dynamics: M(q) qdd + C(q, qd) + g(q)) while the feet in stance
// push the body with the force it needs: tau = ID(q, qd, qdd) - J_c^T f_c,
// with f_c the stance feet's shares of that force (more to the foot nearer
// under the centre of mass), applied at the point of each sole under the
// centre of mass, pushing and inside the friction cone. Only the joint
// entries are used; the root's remaining imbalance is what the assist makes up.
class FeedForward {
 public:
  FeedForward(const std::string& nominal_xml, const BodyShape& shape, const Eigen::Vector3d& up, double friction)
      : sim_(nominal_xml), up_(up), friction_(friction), bias_(static_cast<size_t>(sim_.model()->nv)),
        jacobian_(static_cast<size_t>(3 * sim_.model()->nv)) {
    for (int f = 0; f < 2; ++f) sole_[f] = foot_sole(shape, kFeet[f]);
  }

  // Joint torques for the sample, nv entries in MuJoCo's dof order.
  const std::vector<double>& torques(const ReferenceSample& s) {
    mjModel* m = sim_.model();
    mjData* d = sim_.data();
    put_sample(sim_, s, true, true);
    mj_kinematics(m, d);
    mj_comPos(m, d);
    mj_comVel(m, d);
    mj_rne(m, d, 1, bias_.data());
    // The feet push where the real body's weight is (with its load), even
    // though the forces are the nominal body's.
    const Eigen::Vector3d& com = s.com;
    const Eigen::Vector3d needed = ground_force(Eigen::Vector3d(bias_[0], bias_[1], bias_[2]));
    const std::array<double, 2> share = weight_shares(s.stance, com);
    for (int f = 0; f < 2; ++f) {
      if (share[f] <= 0) continue;
      const Eigen::Vector3d point = support_point(f, com), force = share[f] * needed;
      mj_jac(m, d, jacobian_.data(), nullptr, point.data(), sim_.body(kFeet[f]));
      for (int v = 0; v < m->nv; ++v)
        for (int r = 0; r < 3; ++r) bias_[static_cast<size_t>(v)] -= jacobian_[static_cast<size_t>(r * m->nv + v)] * force[r];
    }
    return bias_;
  }

 private:
  // The force the whole body needs from the floor (the root's linear entries
  // of the inverse dynamics), as far as a floor can give it.
  Eigen::Vector3d ground_force(const Eigen::Vector3d& needed) const {
    const double normal = std::max(needed.dot(up_), 0.0);
    return normal * up_ + clamp_norm(needed - needed.dot(up_) * up_, friction_ * normal);
  }

  Eigen::Vector3d sole_point(int f, const Eigen::Vector3d& local) const {
    const int body = sim_.body(kFeet[f]);
    return sim_.body_position(body) + sim_.body_rotation(body) * local;
  }

  // The point of the sole nearest under the centre of mass.
  Eigen::Vector3d support_point(int f, const Eigen::Vector3d& com) const {
    const int body = sim_.body(kFeet[f]);
    Eigen::Vector3d local = sim_.body_rotation(body).transpose() * (com - sim_.body_position(body));
    local.x() = std::clamp(local.x(), -sole_[f].half_width, sole_[f].half_width);
    local.z() = std::clamp(local.z(), sole_[f].heel_z, sole_[f].toe_z);
    local.y() = sole_[f].y;
    return sole_point(f, local);
  }

  // Each stance foot's share, more to the one nearer under the centre of
  // mass; none in flight.
  std::array<double, 2> weight_shares(const std::array<double, 2>& stance, const Eigen::Vector3d& com) const {
    const double support = std::max(stance[0], stance[1]);
    if (support <= 0) return {0.0, 0.0};
    const Eigen::Matrix3d horizontal = Eigen::Matrix3d::Identity() - up_ * up_.transpose();
    const Eigen::Vector3d l = horizontal * sole_point(0, sole_[0].centre()), r = horizontal * sole_point(1, sole_[1].centre());
    const Eigen::Vector3d across = r - l;
    const double t = across.squaredNorm() > 1e-9 ? std::clamp((horizontal * com - l).dot(across) / across.squaredNorm(), 0.0, 1.0) : 0.5;
    constexpr double kEps = 0.02;
    const double wl = stance[0] * (1 - t + kEps), wr = stance[1] * (t + kEps);
    return {support * wl / (wl + wr), support * wr / (wl + wr)};
  }

  Simulation sim_;
  Eigen::Vector3d up_;
  double friction_;
  std::vector<double> bias_, jacobian_;
  std::array<FootSole, 2> sole_;
};

// ---------------------------------------------------------------------------
// Controller
// ---------------------------------------------------------------------------


class Controller {
 public:
  Controller(Simulation& sim, const std::array<JointGains, kPartCount>& gains, const RootAssist& assist,
             FeedForward& feed_forward)
      : sim_(sim), gains_(gains), assist_(assist), feed_forward_(feed_forward) {}

  void apply(const ReferenceSample& ref) {
    mjData* d = sim_.data();
    mju_zero(d->qfrc_applied, sim_.model()->nv);
    const std::vector<double>& ff = feed_forward_.torques(ref);
    for (int i = 1; i < kPartCount; ++i) drive_joint(static_cast<Part>(i), ref, ff);
    assist_root(ref);
  }

  const Eigen::Vector3d& last_force() const { return last_force_; }
  double last_torque() const { return last_torque_; }

 private:
  // PD on the rotation error in the part's own frame, limited to the joint's
  // strength. The damping toward zero velocity is the joint's own, integrated
  // implicitly by MuJoCo (stable for stiff light parts); adding damping x the
  // current velocity back here makes the limited total act on the velocity
  // error: net = clamp(ff + K e + D (w_ref - w)) - D (w_next - w).
  void drive_joint(Part p, const ReferenceSample& ref, const std::vector<double>& ff) {
    const int i = index(p);
    mjData* d = sim_.data();
    const Eigen::Quaterniond q = get_quaternion(d->qpos + sim_.qpos(p));
    const Eigen::Vector3d error = quaternion_log(q.conjugate() * ref.rotation[i]);
    const JointGains& g = gains_[i];
    const int dof = sim_.dof(p);
    const Eigen::Vector3d velocity(d->qvel[dof], d->qvel[dof + 1], d->qvel[dof + 2]);
    const Eigen::Vector3d feed(ff[static_cast<size_t>(dof)], ff[static_cast<size_t>(dof + 1)], ff[static_cast<size_t>(dof + 2)]);
    const Eigen::Vector3d wanted = feed + g.stiffness.cwiseProduct(error) + g.damping * (ref.angular_velocity[i] - velocity);
    const Eigen::Vector3d torque = clamp_norm(wanted, g.torque_limit) + g.damping * velocity;
    for (int k = 0; k < 3; ++k) d->qfrc_applied[dof + k] = torque[k];
  }

  // The wrench goes straight onto the free joint: force at the pelvis in the
  // world frame, torque in the torso's frame. The implicit joint damping
  // (spin_gain, on all six free-joint velocities) is added back as for the
  // joints, so the limited totals act on the velocity errors.
  void assist_root(const ReferenceSample& ref) {
    mjData* d = sim_.data();
    const Eigen::Vector3d p(d->qpos[0], d->qpos[1], d->qpos[2]), v(d->qvel[0], d->qvel[1], d->qvel[2]);
    const Eigen::Quaterniond q = get_quaternion(d->qpos + 3);
    const Eigen::Vector3d spin(d->qvel[3], d->qvel[4], d->qvel[5]);  // torso frame
    const Eigen::Vector3d turn = quaternion_log(q.conjugate() * ref.rotation[0]);  // torso frame
    const Eigen::Vector3d force = clamp_norm(
        assist_.position_gain * (ref.root_position - p) + assist_.velocity_gain * (ref.root_velocity - v), assist_.force_limit);
    const Eigen::Vector3d torque =
        clamp_norm(assist_.rotation_gain * turn + assist_.spin_gain * (ref.angular_velocity[0] - spin), assist_.torque_limit);
    for (int k = 0; k < 3; ++k) {
      d->qfrc_applied[k] = force[k] + assist_.spin_gain * v[k];
      d->qfrc_applied[3 + k] = torque[k] + assist_.spin_gain * spin[k];
    }
    last_force_ = force;
    last_torque_ = torque.norm();
  }

  Simulation& sim_;
  const std::array<JointGains, kPartCount>& gains_;
  RootAssist assist_;
  FeedForward& feed_forward_;
  Eigen::Vector3d last_force_ = Eigen::Vector3d::Zero();
  double last_torque_ = 0.0;
};

void check_state(const Simulation& sim, double t) {
  const mjData* d = sim.data();
  bool finite = true;
  for (int k = 0; k < sim.model()->nq; ++k) finite = finite && std::isfinite(d->qpos[k]);
  if (!finite || d->warning[mjWARN_BADQACC].number > 0 || d->warning[mjWARN_BADQPOS].number > 0 ||
      d->warning[mjWARN_BADQVEL].number > 0)
    throw Error("physics simulation diverged at t = " + num(t) +
                " s; try a smaller timestep or a lower gain_scale");
}

double mean_joint_error(const BodyShape& shape, const BodyPose& a, const BodyPose& b) {
  const std::vector<Eigen::Vector3d> ja = cmu_joints(shape, forward_kinematics(shape, a));
  const std::vector<Eigen::Vector3d> jb = cmu_joints(shape, forward_kinematics(shape, b));
  double sum = 0;
  for (size_t k = 0; k < ja.size(); ++k) sum += (ja[k] - jb[k]).norm();
  return sum / static_cast<double>(ja.size());
}

void fill_frame_diagnostics(PhysicsResult& r, const BodyShape& shape, const BodyPose& input, const BodyPose& simulated) {
  const double err = mean_joint_error(shape, simulated, input);
  r.joint_error_m.push_back(err);
  r.trunk_lean_rad.push_back(trunk_lean(shape, simulated, r.up));
  r.reference_trunk_lean_rad.push_back(trunk_lean(shape, input, r.up));
  const FloorPlane floor{r.floor_normal, r.floor_height};
  r.pelvis_height_m.push_back(floor.above(simulated.root_position));
  r.reference_pelvis_height_m.push_back(floor.above(input.root_position));
}

double mean_of(const std::vector<double>& v) {
  double s = 0;
  for (double x : v) s += x;
  return v.empty() ? 0.0 : s / static_cast<double>(v.size());
}

}  // namespace

// ---------------------------------------------------------------------------
// Public API
// ---------------------------------------------------------------------------

double default_body_mass(double height_m) { return 22.0 * height_m * height_m; }

std::array<double, kPartCount> segment_masses(const BodyShape& shape, double total_mass_kg) {
  if (!(total_mass_kg >= 0) || !std::isfinite(total_mass_kg))
    throw InputError("body mass must be a positive number of kg (or 0 for the default), got " + num(total_mass_kg));
  const double total = total_mass_kg > 0 ? total_mass_kg : default_body_mass(shape.height);
  std::array<double, kPartCount> m{};
  for (int i = 0; i < kPartCount; ++i) m[i] = segment_row(static_cast<Part>(i)).mass_fraction * total;
  return m;
}

void PhysicsSettings::validate() const {
  const auto require = [](bool ok, const std::string& message) {
    if (!ok) throw InputError("physics setting " + message);
  };
  require(std::isfinite(total_mass_kg) && total_mass_kg >= 0,
          "total_mass_kg must be >= 0 kg (0: from height), got " + num(total_mass_kg));
  for (const auto& [part, kg] : part_mass_kg)
    require(std::isfinite(kg) && kg > 0, std::string("part_mass_kg.") + part_name(part) + " must be > 0 kg, got " + num(kg));
  for (const auto& [part, f] : inertia_scale)
    require(std::isfinite(f) && f > 0, std::string("inertia_scale.") + part_name(part) + " must be > 0, got " + num(f));
  require(std::isfinite(load_kg) && load_kg >= 0, "load_kg must be >= 0 kg, got " + num(load_kg));
  require(up.allFinite(), "up must be 3 finite numbers");
  require(!floor_height || std::isfinite(*floor_height), "floor_height must be finite");
  require(std::isfinite(timestep) && timestep >= 1e-4 && timestep <= 0.01,
          "timestep must be between 0.0001 and 0.01 s, got " + num(timestep));
  require(std::isfinite(gain_scale) && gain_scale > 0 && gain_scale <= 20, "gain_scale must be in (0, 20], got " + num(gain_scale));
  require(std::isfinite(root_assist) && root_assist >= 0 && root_assist <= 20,
          "root_assist must be in [0, 20], got " + num(root_assist));
  require(std::isfinite(friction) && friction > 0 && friction <= 5, "friction must be in (0, 5], got " + num(friction));
  require(std::isfinite(balance_share) && balance_share >= 0 && balance_share <= 1,
          "balance_share must be in [0, 1], got " + num(balance_share));
}

const std::vector<std::string>& physics_setting_names() {
  static const std::vector<std::string> names = {
      "total_mass_kg", "part_mass_kg", "inertia_scale", "load_kg", "load_site", "carry_pose", "balance",
      "up",            "floor_height", "timestep",      "gain_scale", "root_assist", "friction", "balance_share"};
  return names;
}

namespace {

double number_setting(const nlohmann::json& v, const std::string& key) {
  if (!v.is_number()) throw InputError("physics setting " + key + " must be a number");
  return v.get<double>();
}

bool bool_setting(const nlohmann::json& v, const std::string& key) {
  if (!v.is_boolean()) throw InputError("physics setting " + key + " must be true or false");
  return v.get<bool>();
}

std::map<Part, double> part_map_setting(const nlohmann::json& v, const std::string& key) {
  if (!v.is_object()) throw InputError("physics setting " + key + " must map part names to numbers");
  std::map<Part, double> out;
  for (const auto& [name, value] : v.items()) {
    const Part p = [&] {
      try {
        return part_from_name(name);
      } catch (const InputError& e) {
        throw InputError("physics setting " + key + ": " + e.what());
      }
    }();
    out[p] = number_setting(value, key + "." + name);
  }
  return out;
}

}  // namespace

PhysicsSettings physics_settings_from_json(const nlohmann::json& j) {
  if (!j.is_null() && !j.is_object()) throw InputError("physics settings must be an object");
  PhysicsSettings s;
  if (j.is_null()) return s;
  const auto& names = physics_setting_names();
  for (const auto& [key, v] : j.items()) {
    if (std::find(names.begin(), names.end(), key) == names.end()) {
      std::string known;
      for (const auto& n : names) known += (known.empty() ? "" : ", ") + n;
      throw InputError("unknown physics setting '" + key + "' (known: " + known + ")");
    }
    if (key == "total_mass_kg") s.total_mass_kg = number_setting(v, key);
    else if (key == "part_mass_kg") s.part_mass_kg = part_map_setting(v, key);
    else if (key == "inertia_scale") s.inertia_scale = part_map_setting(v, key);
    else if (key == "load_kg") s.load_kg = number_setting(v, key);
    else if (key == "carry_pose") s.carry_pose = bool_setting(v, key);
    else if (key == "balance") s.balance = bool_setting(v, key);
    else if (key == "balance_share") s.balance_share = number_setting(v, key);
    else if (key == "timestep") s.timestep = number_setting(v, key);
    else if (key == "gain_scale") s.gain_scale = number_setting(v, key);
    else if (key == "root_assist") s.root_assist = number_setting(v, key);
    else if (key == "friction") s.friction = number_setting(v, key);
    else if (key == "floor_height") {
      if (!v.is_null()) s.floor_height = number_setting(v, key);
    } else if (key == "load_site") {
      const std::string site = v.is_string() ? v.get<std::string>() : "";
      if (site == "hands") s.load_site = PhysicsSettings::LoadSite::kHands;
      else if (site == "back") s.load_site = PhysicsSettings::LoadSite::kBack;
      else throw InputError("physics setting load_site must be \"hands\" or \"back\"");
    } else if (key == "up") {
      if (!v.is_array() || v.size() != 3) throw InputError("physics setting up must be a list of 3 numbers");
      for (int k = 0; k < 3; ++k) s.up[k] = number_setting(v[static_cast<size_t>(k)], "up");
    }
  }
  s.validate();
  return s;
}

std::array<SegmentInertia, kPartCount> segment_inertias(const BodyShape& shape, const PhysicsSettings& settings) {
  settings.validate();
  std::array<SegmentInertia, kPartCount> parts = nominal_segments(shape, settings);
  for (const auto& [part, kg] : settings.part_mass_kg) {
    SegmentInertia& s = parts[index(part)];
    s.inertia *= kg / s.mass_kg;  // same radii of gyration
    s.mass_kg = kg;
  }
  for (const auto& [part, factor] : settings.inertia_scale) parts[index(part)].inertia *= factor;
  return parts;
}

std::string physics_model_xml(const BodyShape& shape, const PhysicsSettings& settings, const Eigen::Vector3d& up,
                              double floor_height) {
  shape.validate();
  if (!(up.norm() > 1e-9)) throw InputError("physics model needs a non-zero up direction");
  return xml_for(shape, actual_masses(shape, settings), settings, up.normalized(), {up.normalized(), floor_height});
}

PhysicsKinematics physics_kinematics(const BodyShape& shape, const PhysicsSettings& settings, const BodyPose& pose) {
  const Eigen::Vector3d up = settings.up.norm() > 1e-9 ? Eigen::Vector3d(settings.up.normalized()) : Eigen::Vector3d::UnitY();
  Simulation sim(physics_model_xml(shape, settings, up, settings.floor_height.value_or(0.0)));
  sim.set_pose(pose);
  mj_kinematics(sim.model(), sim.data());
  mj_comPos(sim.model(), sim.data());
  PhysicsKinematics k;
  k.pose = sim.pose();
  for (int i = 0; i < kPartCount; ++i) {
    k.joint[i] = sim.body_position(sim.body(static_cast<Part>(i)));
    k.rotation[i] = sim.body_rotation(sim.body(static_cast<Part>(i)));
  }
  k.centre_of_mass = Eigen::Map<const Eigen::Vector3d>(sim.data()->subtree_com + 3 * sim.body(Part::kTorso));
  for (int b = 1; b < sim.model()->nbody; ++b) k.total_mass_kg += sim.model()->body_mass[b];
  return k;
}

double trunk_lean(const BodyShape& shape, const BodyPose& pose, const Eigen::Vector3d& up) {
  const Eigen::Matrix3d R = rotation_from_vector(pose.root_rotation);
  const Eigen::Vector3d axis = R * shape.rest_direction[index(Part::kTorso)];
  Eigen::Vector3d forward = R * Eigen::Vector3d::UnitZ();
  forward -= forward.dot(up) * up;
  if (forward.norm() < 1e-9) return 0.0;
  forward.normalize();
  return std::atan2(axis.dot(forward), axis.dot(up));
}

PhysicsResult simulate_motion(const BodyShape& shape, const std::vector<BodyPose>& reference, double fps,
                              const PhysicsSettings& settings, const ProgressCallback& progress) {
  const auto start = std::chrono::steady_clock::now();
  shape.validate();
  settings.validate();
  validate_reference(reference, fps);

  PhysicsResult r;
  r.up = settings.up.norm() > 1e-9 ? Eigen::Vector3d(settings.up.normalized()) : estimate_up(shape, reference);
  const AnkleTrack ankles = ankle_track(shape, reference, fps, r.up);
  const FloorPlane floor = settings.floor_height ? FloorPlane{r.up, *settings.floor_height} : estimate_floor(ankles, r.up);
  r.floor_height = floor.height;
  r.floor_normal = floor.normal;

  const MassModel actual = actual_masses(shape, settings), nominal = nominal_masses(shape, settings);
  for (int i = 0; i < kPartCount; ++i) r.part_mass_kg[i] = actual.parts[i].mass_kg;
  r.load_kg = settings.load_kg;
  r.body_mass_kg = actual.total() - settings.load_kg;

  const bool changed = !masses_are_nominal(shape, settings);
  const PreparedReference prepared = prepare_reference(shape, reference, settings, actual, nominal, r.up, floor,
                                                       stance_weights(ankles, floor), flat_weights(ankles, floor), changed);
  r.balance_pitch_rad = prepared.pitch;
  for (const auto& s : prepared.stance) r.support.push_back(std::max(s[0], s[1]));
  report_progress(progress, 0.02, "physics: model built");

  const std::array<JointGains, kPartCount> gains = joint_gains(shape, actual, settings);
  const RootAssist assist(actual.total(), settings.root_assist);
  Simulation sim(model_xml({shape, actual, gains, r.up, floor, settings.timestep, settings.friction, assist.spin_gain}));
  // The feed-forward model: the same body with the table's masses and no load.
  FeedForward feed_forward(model_xml({shape, nominal, joint_gains(shape, nominal, settings), r.up, floor,
                                      settings.timestep, settings.friction, 0.0}),
                           shape, r.up, settings.friction);
  const ReferenceTrack track(prepared, fps);
  Controller controller(sim, gains, assist, feed_forward);

  put_sample(sim, track.at(0.0), true);
  mj_forward(sim.model(), sim.data());

  const double dt = settings.timestep;
  const size_t n = reference.size();
  const long total_steps = std::lround(static_cast<double>(n - 1) / fps / dt);
  double force_sum = 0, torque_sum = 0, lift_sum = 0;
  size_t frame = 0;
  for (long step = 0;; ++step) {
    const double t = static_cast<double>(step) * dt;
    while (frame < n && std::lround(static_cast<double>(frame) / fps / dt) <= step) {
      r.poses.push_back(sim.pose());
      fill_frame_diagnostics(r, shape, reference[frame], r.poses.back());
      ++frame;
      report_progress(progress, 0.02 + 0.98 * static_cast<double>(frame) / static_cast<double>(n), "physics: simulating");
    }
    if (step >= total_steps) break;
    const ReferenceSample sample = track.at(t);
    sim.set_foot_contacts(sample.stance);
    controller.apply(sample);
    mj_step(sim.model(), sim.data());
    check_state(sim, t);
    force_sum += controller.last_force().norm();
    lift_sum += controller.last_force().dot(r.up);
    torque_sum += controller.last_torque();
    r.max_assist_force_n = std::max(r.max_assist_force_n, controller.last_force().norm());
  }
  r.steps = static_cast<int>(total_steps);
  r.simulated_seconds = static_cast<double>(total_steps) * dt;
  r.mean_assist_force_n = total_steps > 0 ? force_sum / static_cast<double>(total_steps) : 0.0;
  r.mean_assist_torque_nm = total_steps > 0 ? torque_sum / static_cast<double>(total_steps) : 0.0;
  r.mean_assist_lift_n = total_steps > 0 ? lift_sum / static_cast<double>(total_steps) : 0.0;
  r.mean_joint_error_m = mean_of(r.joint_error_m);
  r.max_joint_error_m = *std::max_element(r.joint_error_m.begin(), r.joint_error_m.end());
  r.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  return r;
}

}  // namespace kagemusha
