#include "kagemusha/model/pose_prior.h"

#include <algorithm>
#include <cmath>
#include <initializer_list>
#include <limits>
#include <vector>

namespace kagemusha {
namespace {

struct PriorFeature {
  const char* part;
  std::initializer_list<int> components;
};

#include "pose_prior_cmu.inc"

struct Mixture {
  std::vector<int> parameter;  // pose-vector index of each feature
  int dims = 0;
  std::vector<Eigen::VectorXd> means;
  std::vector<Eigen::MatrixXd> precisions;
  std::vector<double> log_norm;
  double best_log_density = 0.0;  // the highest component's peak (weight and spread), the cost's zero
};

const Mixture& mixture() {
  static const Mixture m = [] {
    Mixture out;
    for (const PriorFeature& f : kFeatures)
      for (const int c : f.components) out.parameter.push_back(joint_parameter_offset(part_from_name(f.part)) + c);
    out.dims = static_cast<int>(out.parameter.size());
    const int d = out.dims;
    out.best_log_density = -std::numeric_limits<double>::infinity();
    for (int k = 0; k < kComponents; ++k) {
      out.means.push_back(Eigen::Map<const Eigen::VectorXd>(kMeans + k * d, d));
      out.precisions.push_back(Eigen::Map<const Eigen::MatrixXd>(kPrecisions + k * d * d, d, d));
      out.log_norm.push_back(kLogNorm[k]);
      out.best_log_density = std::max(out.best_log_density, kLogNorm[k]);
    }
    return out;
  }();
  return m;
}

}  // namespace

int pose_prior_dimensions() { return mixture().dims; }

PosePriorTerm pose_prior_term(const BodyPose& pose, bool with_derivatives) {
  const Mixture& m = mixture();
  const Eigen::VectorXd v = pose_to_vector(pose);
  Eigen::VectorXd x(m.dims);
  for (int i = 0; i < m.dims; ++i) x[i] = v[m.parameter[static_cast<size_t>(i)]];
  const size_t k_count = m.means.size();
  std::vector<double> log_p(k_count);
  std::vector<Eigen::VectorXd> pulled(k_count);
  for (size_t k = 0; k < k_count; ++k) {
    pulled[k] = m.precisions[k] * (x - m.means[k]);
    log_p[k] = m.log_norm[k] - 0.5 * (x - m.means[k]).dot(pulled[k]);
  }
  const double top = *std::max_element(log_p.begin(), log_p.end());
  double total = 0;
  for (const double l : log_p) total += std::exp(l - top);
  const double log_density = top + std::log(total);
  PosePriorTerm out;
  out.cost = m.best_log_density - log_density;
  if (!with_derivatives) return out;
  Eigen::VectorXd g = Eigen::VectorXd::Zero(m.dims);
  Eigen::MatrixXd h = Eigen::MatrixXd::Zero(m.dims, m.dims);
  for (size_t k = 0; k < k_count; ++k) {
    const double r = std::exp(log_p[k] - log_density);  // responsibility
    g += r * pulled[k];
    h += r * m.precisions[k];
  }
  out.gradient = Eigen::VectorXd::Zero(kPoseParameterCount);
  out.hessian = Eigen::MatrixXd::Zero(kPoseParameterCount, kPoseParameterCount);
  for (int i = 0; i < m.dims; ++i) {
    const int a = m.parameter[static_cast<size_t>(i)];
    out.gradient[a] = g[i];
    for (int j = 0; j < m.dims; ++j) out.hessian(a, m.parameter[static_cast<size_t>(j)]) = h(i, j);
  }
  return out;
}

}  // namespace kagemusha
