#pragma once
// Reading and writing the calibration JSON used by the project's shared data and
// ground-truth renders: {"cameras": [{name, image_size [w,h], K, dist, R, t}]}.
#include <filesystem>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "kagemusha/acquire/camera.h"
#include "kagemusha/util/json_fields.h"

namespace kagemusha {

// Parse calibration JSON text; `origin` names the file in error messages.
std::vector<CameraModel> parse_calibration(const std::string& json_text, const std::string& origin);

std::vector<CameraModel> read_calibration(const std::filesystem::path& path);

// The camera called `name`; throws InputError listing the names that exist.
CameraModel select_camera(const std::vector<CameraModel>& cameras, const std::string& name,
                          const std::string& origin);

std::string calibration_to_json(const std::vector<CameraModel>& cameras);

// One camera object {name, image_size, K, dist, R, t}, as in calibration files
// and the take manifest (which adds "source"). Calibration files carry 4, 5 or
// 8 distortion coefficients; the take always stores exactly 5.
enum class DistortionCoefficients { kOpenCvFile, kExactlyFive };
CameraModel camera_from_json(const JsonReader& node, DistortionCoefficients coefficients);
nlohmann::json camera_to_json(const CameraModel& camera);

}  // namespace kagemusha
