#pragma once
// Shared helpers for the GoogleTest suite.
#include <cstdlib>
#include <filesystem>
#include <string>

#include <gtest/gtest.h>

namespace kagemusha::testing {

// ../shared/data next to the repository (or $KAGEMUSHA_SHARED_DATA).
inline std::filesystem::path shared_data() {
  if (const char* env = std::getenv("KAGEMUSHA_SHARED_DATA")) return env;
  return std::filesystem::path(KAGEMUSHA_SOURCE_DIR) / ".." / "shared" / "data";
}

// Tests that read the shared footage fail under CI (where it must be present)
// and skip elsewhere when it is missing.
#define KAGEMUSHA_REQUIRE_SHARED_DATA()                                                      \
  do {                                                                                       \
    if (!std::filesystem::exists(::kagemusha::testing::shared_data())) {                     \
      const char* ci = std::getenv("CI");                                                    \
      if (ci && std::string(ci) == "true") FAIL() << "shared data missing under CI";         \
      GTEST_SKIP() << "shared data not found at " << ::kagemusha::testing::shared_data();    \
    }                                                                                        \
  } while (0)

// How many files and folders `dir` holds (to check nothing was left behind).
inline int entries_in(const std::filesystem::path& dir) {
  int n = 0;
  for ([[maybe_unused]] const auto& e : std::filesystem::directory_iterator(dir)) ++n;
  return n;
}

// A fresh empty folder under the system temp dir, removed by the destructor.
class TempDir {
 public:
  explicit TempDir(const std::string& tag) {
    path_ = std::filesystem::temp_directory_path() /
            ("kagemusha_" + tag + "_" + std::to_string(::testing::UnitTest::GetInstance()->random_seed()) + "_" +
             std::to_string(reinterpret_cast<uintptr_t>(this)));
    std::filesystem::remove_all(path_);
    std::filesystem::create_directories(path_);
  }
  ~TempDir() {
    std::error_code ec;
    std::filesystem::remove_all(path_, ec);
  }
  const std::filesystem::path& path() const { return path_; }

 private:
  std::filesystem::path path_;
};

}  // namespace kagemusha::testing
