#pragma once
// The learned models kagemusha can use (the segmenter, the keypoint network):
// where an installed one is found, and loading one into OpenCV's dnn module
// with errors that say what to run.
#include <filesystem>
#include <optional>
#include <string>

#include <opencv2/dnn.hpp>

namespace kagemusha {

// `$<env_var>` when set (empty: none, the model explicitly disabled), else
// ${KAGEMUSHA_CACHE:-~/.cache/kagemusha}/models/<file_name> if it exists.
std::optional<std::filesystem::path> installed_model(const char* env_var, const std::string& file_name);

// The ONNX model at `path`, run on the CPU by OpenCV's own backend. `what`
// names it in errors ("keypoint model"), `setup` is the tool that makes it.
// Throws FileError (missing) or FormatError (OpenCV cannot load it).
cv::dnn::Net load_onnx_model(const std::filesystem::path& path, const std::string& what, const std::string& setup);

}  // namespace kagemusha
