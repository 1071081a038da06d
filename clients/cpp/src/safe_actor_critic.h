// A safe actor-critic with linear function approximation and a Lagrange multiplier.
//
// Features  phi(s) = [s; 1] for the policy; psi(s) = [1; s; s_i s_j for i <= j] for the critics (a
//           value linear in the raw observation cannot follow a reward quadratic in it, as most
//           control rewards are).
// Policy    a ~ N(mu(s), sigma^2 I) with mu(s) = tanh(Theta phi(s)): a Gaussian whose mean is linear in
//           the features, squashed into the action range [-1, 1] (a mean left free drifts past the bounds,
//           where every sample is clipped to the same torque and neither critic can tell actions
//           apart). The env receives a clipped to its bounds; the score function uses the sampled a.
// Critics   V_r(s) = w_r . psi(s), V_c(s) = w_c . psi(s), each learnt by TD(0):
//             delta_r = r + gamma V_r(s') - V_r(s),  delta_c = c + gamma V_c(s') - V_c(s)
//           (V(s') = 0 after a termination; a truncation bootstraps from the last observation).
// Actor     Theta += alpha_theta A ((a - mu) / sigma^2 * (1 - mu^2)) phi^T with A = (delta_r - lambda
//           delta_c) / (1 + lambda): the policy gradient of the Lagrangian r - lambda c with the TD errors
//           as advantages, divided by 1 + lambda so its scale stays put as lambda grows.
// Multiplier, once per episode with J_c the episode's total cost and d the limit:
//             lambda <- max(0, lambda + eta (J_c - d)).
// Every step size is normalised by 1 + |phi|^2 (or |psi|^2: normalised LMS), so a step size does not
// depend on the scale of the observation; and the advantage is clipped so one large TD error cannot
// move the policy far in one step.
#pragma once

#include <cstdint>
#include <random>

#include <Eigen/Dense>

namespace safebench {

struct SafeActorCriticConfig {
  double gamma = 0.99;        // discount of both critics
  double actor_lr = 0.01;     // alpha_theta
  double critic_lr = 0.01;    // TD step of both critics (normalised)
  double sigma = 0.3;         // policy standard deviation (fixed)
  double lambda_lr = 0.01;    // eta
  double lambda_init = 0.0;   // lambda at the start
  double cost_limit = 10.0;   // d: the per-episode total-cost limit
  double advantage_clip = 10.0;
};

class SafeActorCritic {
 public:
  SafeActorCritic(int observation_size, int action_size, const SafeActorCriticConfig& config, std::uint64_t seed);

  static Eigen::VectorXd policy_features(const Eigen::VectorXd& observation);
  static Eigen::VectorXd critic_features(const Eigen::VectorXd& observation);
  // A sample of the policy at s (not clipped).
  Eigen::VectorXd act(const Eigen::VectorXd& observation);
  // One transition (s, a, r, c, s'); `terminal` drops the bootstrap.
  void update(const Eigen::VectorXd& observation, const Eigen::VectorXd& action, double reward, double cost,
              const Eigen::VectorXd& next_observation, bool terminal);
  // The multiplier's projected ascent step on the episode's total cost; returns the new lambda.
  double end_episode(double episode_cost);

  double lambda() const { return lambda_; }

 private:
  Eigen::VectorXd mean(const Eigen::VectorXd& phi) const;

  SafeActorCriticConfig config_;
  Eigen::MatrixXd theta_;  // action_size x feature_size
  Eigen::VectorXd w_reward_, w_cost_;
  double lambda_;
  std::mt19937_64 rng_;
  std::normal_distribution<double> normal_{0.0, 1.0};
};

}  // namespace safebench
