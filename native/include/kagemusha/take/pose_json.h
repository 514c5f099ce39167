#pragma once
// JSON forms of the body model's shape and pose, as the take format stores
// them (docs/take-format.md: "body_model" and "frames[i].pose").
#include <string>

#include <nlohmann/json.hpp>

#include "kagemusha/keypoints/body_keypoints.h"
#include "kagemusha/model/body_model.h"

namespace kagemusha {

// {"root_position": [x,y,z], "root_rotation": [rx,ry,rz], "joints": {"head": [..], ...}}
nlohmann::json pose_to_json(const BodyPose& pose);
BodyPose pose_from_json(const nlohmann::json& j, const std::string& origin);

// {"height": H, "parts": {"torso": {"length", "radius_x", "radius_z", "taper"}, ...}}
nlohmann::json shape_to_json(const BodyShape& shape);
// Starts from the standard adult of the stored height, then applies the
// stored part dimensions (so joint offsets follow the torso and limb lengths).
BodyShape shape_from_json(const nlohmann::json& j, const std::string& origin);

// {"presence": p, "points": [[x, y, visibility] x 33]} in full-frame pixels
// ("frames[i].keypoints"; the points in keypoint_names() order).
nlohmann::json keypoints_to_json(const BodyKeypoints& keypoints);
BodyKeypoints keypoints_from_json(const nlohmann::json& j, const std::string& origin);

}  // namespace kagemusha
