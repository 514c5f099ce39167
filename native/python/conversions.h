#pragma once
// Conversions between the core's types and Python objects.
#include <functional>
#include <string>

#include <nlohmann/json.hpp>
#include <opencv2/core.hpp>
#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>

#include "kagemusha/pipeline/progress.h"

namespace kagemusha::python {

pybind11::object json_to_python(const nlohmann::json& value);
nlohmann::json python_to_json(const pybind11::handle& value);

// 8-bit images: HxW (grey) or HxWx3 (BGR), always copied.
pybind11::array_t<uint8_t> mat_to_array(const cv::Mat& mat);
// A single-channel float image (HxW float32), copied.
pybind11::array_t<float> float_mat_to_array(const cv::Mat& mat);
cv::Mat array_to_mat(const pybind11::array_t<uint8_t, pybind11::array::c_style | pybind11::array::forcecast>& array);

// A job's progress callback that calls a Python callable progress(fraction,
// message), taking the GIL for the call; None or a true result goes on, a
// false one cancels. Taken as an object, not a std::function<bool(...)>,
// whose conversion would read a None result as false. `progress` must outlive
// the job.
ProgressCallback python_progress(const pybind11::object& progress);

// Runs a long job, job(progress callback), with the GIL released (the
// callback takes it back for each report) and returns the job's C++ result.
template <typename Job>
auto run_without_gil(const pybind11::object& progress, Job&& job) {
  const ProgressCallback callback = python_progress(progress);
  pybind11::gil_scoped_release release;
  return job(callback);
}

}  // namespace kagemusha::python
