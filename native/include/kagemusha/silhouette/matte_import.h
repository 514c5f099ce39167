#pragma once
// The user's own mattes (from a keyer, a roto artist or another segmenter) as a
// PNG or EXR image sequence, one file per frame, used instead of the automatic
// silhouettes.
#include <filesystem>
#include <string>
#include <vector>

#include <opencv2/core.hpp>

namespace kagemusha {

// The image files of a matte sequence: a folder (every .png/.exr in name
// order) or a printf pattern such as "mattes/shot_%04d.png". Throws FileError
// when nothing matches.
std::vector<std::filesystem::path> list_matte_files(const std::string& folder_or_pattern, int first_frame,
                                                    int frame_count);

// One matte as CV_8U 0/255 at `size`: alpha if the file has it, else its
// brightness, thresholded at 0.5. Throws InputError if the size differs.
cv::Mat read_matte(const std::filesystem::path& path, cv::Size expected_size);

}  // namespace kagemusha
