#pragma once
// Shared by the stages that rewrite an existing take (initial pose, tracking):
// the new manifest is written with the old take's files carried over, through
// write_take's staging folder, so the old take stays intact until the new one
// is whole - also when writing over the take itself.
#include <filesystem>
#include <functional>
#include <string>
#include <vector>

#include "kagemusha/take/take.h"

namespace kagemusha {

// `extra_payload(staging)` may write further files of the new take; the old
// take's entries named in `not_carried` (what the stage makes anew) are not
// copied. Blender's derived files (blender_cache/) never are: the importer
// rebuilds them.
void write_updated_take(const std::filesystem::path& source_dir, const std::filesystem::path& target_dir,
                        const Take& take, const std::vector<std::string>& not_carried = {},
                        const std::function<void(const std::filesystem::path&)>& extra_payload = {});

// A new take made from another one (an edited, retargeted or re-simulated
// motion): the person's files (mesh, textures) are carried over, the masks
// only when the new frames still reference them.
void write_derived_take(const std::filesystem::path& source_dir, const std::filesystem::path& target_dir,
                        const Take& take);

void add_flag(FrameQuality& quality, const std::string& flag);
void remove_flag(FrameQuality& quality, const std::string& flag);
bool has_flag(const FrameQuality& quality, const std::string& flag);

// Replace (or add) the stage of the same name.
void replace_stage(Take& take, const TakeStage& stage);

// Record a stage that has just finished (this software's version, now), replacing an earlier run.
void record_stage(Take& take, const std::string& name, const nlohmann::json& settings, double seconds,
                  const nlohmann::json& summary);

}  // namespace kagemusha
