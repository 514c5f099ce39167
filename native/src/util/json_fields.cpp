#include "kagemusha/util/json_fields.h"

#include <cmath>

#include "kagemusha/util/errors.h"

namespace kagemusha {

void JsonReader::fail(const std::string& problem) const { throw FormatError(file_, path_, problem); }

JsonReader JsonReader::at(const std::string& key) const {
  if (!node_.is_object()) fail("expected an object");
  const auto it = node_.find(key);
  const std::string child = path_.empty() ? key : path_ + "." + key;
  if (it == node_.end()) throw FormatError(file_, child, "is missing");
  return JsonReader(*it, file_, child);
}

JsonReader JsonReader::at(size_t index) const {
  if (!node_.is_array()) fail("expected a list");
  const std::string child = path_ + "[" + std::to_string(index) + "]";
  if (index >= node_.size()) throw FormatError(file_, child, "is missing (list too short)");
  return JsonReader(node_[index], file_, child);
}

size_t JsonReader::array_size() const {
  if (!node_.is_array()) fail("expected a list");
  return node_.size();
}

std::string JsonReader::string() const {
  if (!node_.is_string()) fail("expected a string");
  return node_.get<std::string>();
}

double JsonReader::number() const {
  if (!node_.is_number()) fail("expected a number");
  const double v = node_.get<double>();
  if (!std::isfinite(v)) fail("must be finite");
  return v;
}

int JsonReader::integer() const {
  if (!node_.is_number_integer()) fail("expected a whole number");
  return node_.get<int>();
}

bool JsonReader::boolean() const {
  if (!node_.is_boolean()) fail("expected true or false");
  return node_.get<bool>();
}

Eigen::VectorXd JsonReader::vector() const {
  const size_t n = array_size();
  Eigen::VectorXd v(static_cast<Eigen::Index>(n));
  for (size_t i = 0; i < n; ++i) v[static_cast<Eigen::Index>(i)] = at(i).number();
  return v;
}

nlohmann::json to_json(const Eigen::MatrixXd& m) {
  nlohmann::json out = nlohmann::json::array();
  if (m.cols() == 1) {
    for (Eigen::Index i = 0; i < m.rows(); ++i) out.push_back(m(i, 0));
    return out;
  }
  for (Eigen::Index r = 0; r < m.rows(); ++r) {
    nlohmann::json row = nlohmann::json::array();
    for (Eigen::Index c = 0; c < m.cols(); ++c) row.push_back(m(r, c));
    out.push_back(row);
  }
  return out;
}

}  // namespace kagemusha
