#include "kagemusha/pipeline/take_update.h"

#include <algorithm>

#include "kagemusha/take/take_io.h"
#include "kagemusha/version.h"

namespace kagemusha {
namespace fs = std::filesystem;
namespace {

// Copy everything of the old take but its manifest, Blender's derived files
// and the entries `skip` names into the staging folder (and but its masks when
// the new take's frames no longer come from the video).
void copy_take_payload(const fs::path& from, const fs::path& staging, bool with_masks,
                       const std::vector<std::string>& skip = {}) {
  for (const auto& entry : fs::directory_iterator(from)) {
    const std::string name = entry.path().filename().string();
    if (name == kTakeManifestName || name == "blender_cache") continue;
    if (std::find(skip.begin(), skip.end(), name) != skip.end()) continue;
    if (!with_masks && (name == "masks" || name == "contact_sheet.png")) continue;
    fs::copy(entry.path(), staging / entry.path().filename(),
             fs::copy_options::recursive | fs::copy_options::overwrite_existing);
  }
}

}  // namespace

void write_updated_take(const fs::path& source_dir, const fs::path& target_dir, const Take& take,
                        const std::vector<std::string>& not_carried,
                        const std::function<void(const fs::path&)>& extra_payload) {
  write_take(target_dir, take, [&](const fs::path& staging) {
    copy_take_payload(source_dir, staging, true, not_carried);
    if (extra_payload) extra_payload(staging);
  });
}

void write_derived_take(const fs::path& source_dir, const fs::path& target_dir, const Take& take) {
  const bool frames_use_masks =
      std::any_of(take.frames.begin(), take.frames.end(), [](const TakeFrame& f) { return !f.mask.empty(); });
  write_take(target_dir, take, [&](const fs::path& staging) { copy_take_payload(source_dir, staging, frames_use_masks); });
}

void add_flag(FrameQuality& q, const std::string& flag) {
  if (!has_flag(q, flag)) q.flags.push_back(flag);
}

void remove_flag(FrameQuality& q, const std::string& flag) {
  q.flags.erase(std::remove(q.flags.begin(), q.flags.end(), flag), q.flags.end());
}

bool has_flag(const FrameQuality& q, const std::string& flag) {
  return std::find(q.flags.begin(), q.flags.end(), flag) != q.flags.end();
}

void replace_stage(Take& take, const TakeStage& stage) {
  take.stages.erase(std::remove_if(take.stages.begin(), take.stages.end(),
                                   [&](const TakeStage& s) { return s.name == stage.name; }),
                    take.stages.end());
  take.stages.push_back(stage);
}

void record_stage(Take& take, const std::string& name, const nlohmann::json& settings, double seconds,
                  const nlohmann::json& summary) {
  TakeStage stage;
  stage.name = name;
  stage.software_version = kVersion;
  stage.settings = settings;
  stage.seconds = seconds;
  stage.finished_utc = utc_now_iso8601();
  stage.summary = summary;
  replace_stage(take, stage);
}

}  // namespace kagemusha
