#include "conversions.h"

#include <cstring>
#include <string>

namespace py = pybind11;
using nlohmann::json;

namespace kagemusha::python {

py::object json_to_python(const json& value) {
  switch (value.type()) {
    case json::value_t::null: return py::none();
    case json::value_t::boolean: return py::bool_(value.get<bool>());
    case json::value_t::number_integer: return py::int_(value.get<long long>());
    case json::value_t::number_unsigned: return py::int_(value.get<unsigned long long>());
    case json::value_t::number_float: return py::float_(value.get<double>());
    case json::value_t::string: return py::str(value.get<std::string>());
    case json::value_t::array: {
      py::list out;
      for (const auto& v : value) out.append(json_to_python(v));
      return std::move(out);
    }
    case json::value_t::object: {
      py::dict out;
      for (auto it = value.begin(); it != value.end(); ++it) out[py::str(it.key())] = json_to_python(it.value());
      return std::move(out);
    }
    default: return py::none();
  }
}

json python_to_json(const py::handle& value) {
  if (value.is_none()) return nullptr;
  if (py::isinstance<py::bool_>(value)) return value.cast<bool>();
  if (py::isinstance<py::int_>(value)) return value.cast<long long>();
  if (py::isinstance<py::float_>(value)) return value.cast<double>();
  if (py::isinstance<py::str>(value)) return value.cast<std::string>();
  if (py::isinstance<py::dict>(value)) {
    json out = json::object();
    for (auto item : value.cast<py::dict>()) out[py::str(item.first).cast<std::string>()] = python_to_json(item.second);
    return out;
  }
  if (py::isinstance<py::list>(value) || py::isinstance<py::tuple>(value)) {
    json out = json::array();
    for (auto item : value) out.push_back(python_to_json(item));
    return out;
  }
  throw py::type_error("cannot store a " + std::string(py::str(value.get_type())) + " in a take (use dict, list, str, number, bool or None)");
}

py::array_t<uint8_t> mat_to_array(const cv::Mat& mat) {
  CV_Assert(mat.depth() == CV_8U);
  std::vector<py::ssize_t> shape = {mat.rows, mat.cols};
  if (mat.channels() > 1) shape.push_back(mat.channels());
  py::array_t<uint8_t> out(shape);
  const size_t row_bytes = static_cast<size_t>(mat.cols) * mat.elemSize();
  auto* dst = static_cast<uint8_t*>(out.mutable_data());
  for (int y = 0; y < mat.rows; ++y) std::memcpy(dst + y * row_bytes, mat.ptr(y), row_bytes);
  return out;
}

py::array_t<float> float_mat_to_array(const cv::Mat& mat) {
  CV_Assert(mat.type() == CV_32F);
  py::array_t<float> out({static_cast<py::ssize_t>(mat.rows), static_cast<py::ssize_t>(mat.cols)});
  const size_t row_bytes = static_cast<size_t>(mat.cols) * sizeof(float);
  auto* dst = reinterpret_cast<uint8_t*>(out.mutable_data());
  for (int y = 0; y < mat.rows; ++y) std::memcpy(dst + y * row_bytes, mat.ptr(y), row_bytes);
  return out;
}

cv::Mat array_to_mat(const py::array_t<uint8_t, py::array::c_style | py::array::forcecast>& array) {
  if (array.ndim() != 2 && !(array.ndim() == 3 && array.shape(2) == 3))
    throw py::value_error("expected an HxW or HxWx3 uint8 image, got shape with ndim " + std::to_string(array.ndim()));
  const int rows = static_cast<int>(array.shape(0)), cols = static_cast<int>(array.shape(1));
  const int type = array.ndim() == 2 ? CV_8U : CV_8UC3;
  cv::Mat view(rows, cols, type, const_cast<uint8_t*>(array.data()));
  return view.clone();
}

ProgressCallback python_progress(const pybind11::object& progress) {
  if (progress.is_none()) return {};
  return [&progress](double f, const std::string& msg) {
    pybind11::gil_scoped_acquire acquire;
    const pybind11::object r = progress(f, msg);
    return r.is_none() || pybind11::bool_(r);
  };
}

}  // namespace kagemusha::python
