#pragma once
// Error types of the kagemusha core. Every message says what is wrong and, where
// it can, what the user should do; the Python layer maps each type to a Python
// exception class so scripts can catch them selectively.
#include <stdexcept>
#include <string>

namespace kagemusha {

// Base of everything the library throws on bad input or failed I/O.
class Error : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

// A file or folder the user named does not exist or cannot be read.
class FileError : public Error {
 public:
  using Error::Error;
};

// A video that cannot be decoded: empty, truncated, not a video at all.
class VideoError : public Error {
 public:
  using Error::Error;
};

// A JSON document (calibration, take manifest) with a missing or wrong field.
// `field` is a JSON-pointer-like path such as "cameras[2].K".
class FormatError : public Error {
 public:
  FormatError(const std::string& file, const std::string& field, const std::string& problem);
  const std::string& field() const { return field_; }
  const std::string& problem() const { return problem_; }

 private:
  std::string field_;
  std::string problem_;
};

// The footage does not fit the job: no person, several people, frames too small.
class InputError : public Error {
 public:
  using Error::Error;
};

}  // namespace kagemusha
