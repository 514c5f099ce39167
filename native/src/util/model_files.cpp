#include "kagemusha/util/model_files.h"

#include <cstdlib>

#include "kagemusha/util/errors.h"

namespace fs = std::filesystem;

namespace kagemusha {

std::optional<fs::path> installed_model(const char* env_var, const std::string& file_name) {
  if (const char* env = std::getenv(env_var)) {
    if (std::string(env).empty()) return std::nullopt;  // explicitly disabled
    return fs::path(env);
  }
  fs::path cache;
  if (const char* c = std::getenv("KAGEMUSHA_CACHE"))
    cache = c;
  else if (const char* home = std::getenv("HOME"))
    cache = fs::path(home) / ".cache" / "kagemusha";
  else
    return std::nullopt;
  const fs::path model = cache / "models" / file_name;
  if (fs::exists(model)) return model;
  return std::nullopt;
}

cv::dnn::Net load_onnx_model(const fs::path& path, const std::string& what, const std::string& setup) {
  if (!fs::exists(path)) throw FileError(what + " '" + path.string() + "' does not exist; run " + setup);
  cv::dnn::Net net;
  try {
    net = cv::dnn::readNetFromONNX(path.string());
  } catch (const cv::Exception& e) {
    throw FormatError(path.string(), "", std::string("OpenCV cannot load this ONNX model: ") + e.what());
  }
  net.setPreferableBackend(cv::dnn::DNN_BACKEND_OPENCV);
  net.setPreferableTarget(cv::dnn::DNN_TARGET_CPU);
  return net;
}

}  // namespace kagemusha
