#pragma once
// Typed access to JSON fields whose errors name the file, the field path and the
// problem ("take.json: field 'camera.K': expected 3x3 numbers, got 2 rows").
#include <string>

#include <Eigen/Core>
#include <nlohmann/json.hpp>

namespace kagemusha {

class JsonReader {
 public:
  JsonReader(const nlohmann::json& node, std::string file, std::string path)
      : node_(node), file_(std::move(file)), path_(std::move(path)) {}

  bool has(const std::string& key) const { return node_.is_object() && node_.contains(key); }
  JsonReader at(const std::string& key) const;   // required object member
  JsonReader at(size_t index) const;             // required array element
  size_t array_size() const;                     // throws unless an array

  std::string string() const;
  double number() const;
  int integer() const;
  bool boolean() const;
  template <int Rows, int Cols>
  Eigen::Matrix<double, Rows, Cols> matrix() const;
  Eigen::VectorXd vector() const;

  const nlohmann::json& raw() const { return node_; }
  const std::string& path() const { return path_; }
  [[noreturn]] void fail(const std::string& problem) const;

 private:
  const nlohmann::json& node_;
  std::string file_;
  std::string path_;
};

nlohmann::json to_json(const Eigen::MatrixXd& m);  // nested rows; a column vector becomes a flat list

template <int Rows, int Cols>
Eigen::Matrix<double, Rows, Cols> JsonReader::matrix() const {
  Eigen::Matrix<double, Rows, Cols> m;
  if constexpr (Cols == 1) {
    const Eigen::VectorXd v = vector();
    if (v.size() != Rows) fail("expected " + std::to_string(Rows) + " numbers, got " + std::to_string(v.size()));
    m = v;
  } else {
    if (!node_.is_array() || node_.size() != Rows)
      fail("expected " + std::to_string(Rows) + "x" + std::to_string(Cols) + " numbers as nested lists");
    for (int r = 0; r < Rows; ++r) {
      const JsonReader row = at(static_cast<size_t>(r));
      if (!row.raw().is_array() || row.raw().size() != Cols)
        row.fail("expected a row of " + std::to_string(Cols) + " numbers");
      for (int c = 0; c < Cols; ++c) m(r, c) = row.at(static_cast<size_t>(c)).number();
    }
  }
  return m;
}

}  // namespace kagemusha
