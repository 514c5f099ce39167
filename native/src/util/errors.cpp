#include "kagemusha/util/errors.h"

namespace kagemusha {

FormatError::FormatError(const std::string& file, const std::string& field,
                         const std::string& problem)
    : Error(file + ": field '" + field + "': " + problem), field_(field), problem_(problem) {}

}  // namespace kagemusha
