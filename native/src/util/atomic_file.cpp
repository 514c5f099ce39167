#include "kagemusha/util/atomic_file.h"

#include <fcntl.h>
#include <unistd.h>

#include <atomic>
#include <chrono>
#include <fstream>
#include <sstream>

#include "kagemusha/util/errors.h"

namespace fs = std::filesystem;

namespace kagemusha {

std::string unique_suffix() {
  static std::atomic<unsigned> counter{0};
  const auto now = std::chrono::steady_clock::now().time_since_epoch().count();
  std::ostringstream s;
  s << ".tmp-" << ::getpid() << "-" << now << "-" << counter++;
  return s.str();
}

namespace {

void fsync_path(const fs::path& path) {
  const int fd = ::open(path.c_str(), O_RDONLY);
  if (fd >= 0) {
    ::fsync(fd);
    ::close(fd);
  }
}

}  // namespace

void write_file_atomic(const fs::path& path, const std::string& contents) {
  const fs::path tmp = path.string() + unique_suffix();
  {
    std::ofstream out(tmp, std::ios::binary | std::ios::trunc);
    if (!out) throw FileError("cannot write '" + tmp.string() + "': check the folder exists and is writable");
    out.write(contents.data(), static_cast<std::streamsize>(contents.size()));
    out.flush();
    if (!out) {
      std::error_code ec;
      fs::remove(tmp, ec);
      throw FileError("writing '" + path.string() + "' failed (disk full?)");
    }
  }
  fsync_path(tmp);
  std::error_code ec;
  fs::rename(tmp, path, ec);
  if (ec) {
    fs::remove(tmp, ec);
    throw FileError("cannot move '" + tmp.string() + "' into place as '" + path.string() + "'");
  }
}

void replace_directory_atomic(const fs::path& target_dir,
                              const std::function<void(const fs::path&)>& fill) {
  const fs::path parent = target_dir.has_parent_path() ? target_dir.parent_path() : fs::path(".");
  if (!fs::is_directory(parent))
    throw FileError("output folder '" + parent.string() + "' does not exist: create it first");
  const fs::path staging = target_dir.string() + unique_suffix();
  fs::create_directories(staging);
  try {
    fill(staging);
  } catch (...) {
    std::error_code ec;
    fs::remove_all(staging, ec);
    throw;
  }
  // A directory cannot be renamed over a non-empty one, so the old take is moved
  // aside first; between the two renames a reader sees no take rather than half a
  // take, and the old one is still on disk under `retired`.
  std::error_code ec;
  const fs::path retired = target_dir.string() + ".old" + unique_suffix();
  const bool had_old = fs::exists(target_dir);
  if (had_old) {
    fs::rename(target_dir, retired, ec);
    if (ec) {
      fs::remove_all(staging, ec);
      throw FileError("cannot replace '" + target_dir.string() + "': " + ec.message());
    }
  }
  fs::rename(staging, target_dir, ec);
  if (ec) {
    if (had_old) fs::rename(retired, target_dir, ec);
    fs::remove_all(staging, ec);
    throw FileError("cannot move the new take into place at '" + target_dir.string() + "'");
  }
  if (had_old) fs::remove_all(retired, ec);
}

std::string read_file(const fs::path& path) {
  if (!fs::exists(path)) throw FileError("'" + path.string() + "' does not exist");
  std::ifstream in(path, std::ios::binary);
  if (!in) throw FileError("cannot read '" + path.string() + "': permission denied?");
  std::ostringstream s;
  s << in.rdbuf();
  return s.str();
}

}  // namespace kagemusha
