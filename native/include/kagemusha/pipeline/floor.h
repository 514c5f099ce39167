#pragma once
// The person's true size from the floor. One camera cannot tell a small near
// person from a large far one; a calibrated world has its floor at z = 0, and
// scaling the whole placed body about the camera centre keeps its image, so
// the scale that puts the lowest point of the body on the floor gives its size.
#include <optional>

#include "kagemusha/acquire/camera.h"
#include "kagemusha/model/body_model.h"

namespace kagemusha {

// The scale about `camera`'s centre that puts the lowest point of the feet
// and shins on the floor; none when the camera is not above the body.
std::optional<double> floor_scale(const BodyShape& shape, const BodyPose& camera_pose, const CameraModel& camera);

}  // namespace kagemusha
