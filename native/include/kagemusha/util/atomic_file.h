#pragma once
// Writes that never leave a half-written file or folder behind: everything is
// written under a temporary name next to the target, then renamed into place
// (rename(2) is atomic within one file system).
#include <filesystem>
#include <functional>
#include <string>

namespace kagemusha {

// Write `contents` to `path` atomically (temp file, fsync, rename).
void write_file_atomic(const std::filesystem::path& path, const std::string& contents);

// Fill a fresh staging folder with `fill(staging_dir)` and then swap it in as
// `target_dir`. If `fill` throws, the staging folder is removed and any previous
// `target_dir` is left exactly as it was.
void replace_directory_atomic(const std::filesystem::path& target_dir,
                              const std::function<void(const std::filesystem::path&)>& fill);

// ".tmp-PID-TIME-N": a name suffix unique within this process and unlikely
// to collide across processes, for temporary files and folders.
std::string unique_suffix();

// Read a whole file; throws FileError naming the path if it cannot.
std::string read_file(const std::filesystem::path& path);

}  // namespace kagemusha
