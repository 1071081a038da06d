#include "safe_actor_critic.h"

#include <algorithm>

namespace safebench {

SafeActorCritic::SafeActorCritic(int observation_size, int action_size, const SafeActorCriticConfig& config,
                                 std::uint64_t seed)
    : config_(config),
      theta_(Eigen::MatrixXd::Zero(action_size, observation_size + 1)),
      w_reward_(Eigen::VectorXd::Zero(critic_features(Eigen::VectorXd::Zero(observation_size)).size())),
      w_cost_(Eigen::VectorXd::Zero(w_reward_.size())),
      lambda_(std::max(0.0, config.lambda_init)),
      rng_(seed) {}

Eigen::VectorXd SafeActorCritic::policy_features(const Eigen::VectorXd& observation) {
  Eigen::VectorXd phi(observation.size() + 1);
  phi << observation, 1.0;
  return phi;
}

Eigen::VectorXd SafeActorCritic::critic_features(const Eigen::VectorXd& observation) {
  const Eigen::Index n = observation.size();
  Eigen::VectorXd psi(1 + n + n * (n + 1) / 2);
  psi[0] = 1.0;
  psi.segment(1, n) = observation;
  Eigen::Index k = 1 + n;
  for (Eigen::Index i = 0; i < n; ++i)
    for (Eigen::Index j = i; j < n; ++j) psi[k++] = observation[i] * observation[j];
  return psi;
}

Eigen::VectorXd SafeActorCritic::mean(const Eigen::VectorXd& phi) const {
  return (theta_ * phi).array().tanh().matrix();
}

Eigen::VectorXd SafeActorCritic::act(const Eigen::VectorXd& observation) {
  Eigen::VectorXd action = mean(policy_features(observation));
  for (Eigen::Index i = 0; i < action.size(); ++i) action[i] += config_.sigma * normal_(rng_);
  return action;
}

void SafeActorCritic::update(const Eigen::VectorXd& observation, const Eigen::VectorXd& action, double reward,
                             double cost, const Eigen::VectorXd& next_observation, bool terminal) {
  const Eigen::VectorXd psi = critic_features(observation);
  const Eigen::VectorXd psi_next = critic_features(next_observation);
  const double bootstrap = terminal ? 0.0 : config_.gamma;
  const double delta_r = reward + bootstrap * w_reward_.dot(psi_next) - w_reward_.dot(psi);
  const double delta_c = cost + bootstrap * w_cost_.dot(psi_next) - w_cost_.dot(psi);
  const double critic_step = config_.critic_lr / (1.0 + psi.squaredNorm());
  w_reward_ += critic_step * delta_r * psi;
  w_cost_ += critic_step * delta_c * psi;

  const Eigen::VectorXd phi = policy_features(observation);
  // Divided by 1 + lambda (as PPO-Lagrangian implementations do) so a large multiplier turns the
  // advantage towards the cost without inflating its scale past the clip.
  const double advantage =
      std::clamp((delta_r - lambda_ * delta_c) / (1.0 + lambda_), -config_.advantage_clip, config_.advantage_clip);
  // d log N(a; tanh(Theta phi), sigma^2) / d Theta = ((a - mu) / sigma^2) * (1 - mu^2) phi^T.
  const Eigen::VectorXd mu = mean(phi);
  const Eigen::VectorXd score =
      ((action - mu) / (config_.sigma * config_.sigma)).cwiseProduct((1.0 - mu.array().square()).matrix());
  theta_ += (config_.actor_lr / (1.0 + phi.squaredNorm())) * advantage * score * phi.transpose();
}

double SafeActorCritic::end_episode(double episode_cost) {
  lambda_ = std::max(0.0, lambda_ + config_.lambda_lr * (episode_cost - config_.cost_limit));
  return lambda_;
}

}  // namespace safebench
