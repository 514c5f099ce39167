#include "kagemusha/pipeline/floor.h"

#include <algorithm>
#include <limits>

#include "kagemusha/initialise/initial_pose.h"

namespace kagemusha {

std::optional<double> floor_scale(const BodyShape& shape, const BodyPose& camera_pose, const CameraModel& camera) {
  const Kinematics kin = forward_kinematics(shape, pose_camera_to_world(camera_pose, camera));
  double lowest = std::numeric_limits<double>::infinity();
  for (const Part p : {Part::kLeftFoot, Part::kRightFoot, Part::kLeftShin, Part::kRightShin})
    lowest = std::min({lowest, kin.parts[index(p)].joint.z(), kin.parts[index(p)].end.z()});
  const double camera_height = camera.centre_world().z();
  if (!(camera_height > 0.2) || !(lowest < camera_height - 0.2)) return std::nullopt;
  return camera_height / (camera_height - lowest);
}

}  // namespace kagemusha
