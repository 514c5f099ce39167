#pragma once
// SHA-256 of files, so a take can name exactly which source video it came from.
#include <cstdint>
#include <filesystem>
#include <string>

namespace kagemusha {

// Hex digest of the whole file, streamed in blocks (videos can be gigabytes).
std::string sha256_file(const std::filesystem::path& path);

// Hex digest of a byte string.
std::string sha256_bytes(const std::string& bytes);

}  // namespace kagemusha
