// Train the safe actor-critic on a SafeBench task through `safebench serve`.
//
//   safe_actor_critic --server 127.0.0.1:50051 --task SafePendulum-v0 --episodes 20 --cost-limit 10
//
// One JSON object per episode on stdout (machine-parsable, one line each):
//   {"episode":1,"steps":200,"return":-1234.5,"cost":12,"lambda_before":0,"lambda":0.02,
//    "costs":{"cost_speed":4,"cost_torque":8}}
// "lambda" is the multiplier after the episode's update. Errors go to stderr, with exit status 1 for a
// refused request, an unreachable server or one lost mid-run, and 2 for bad arguments.
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <iostream>
#include <limits>
#include <map>
#include <sstream>
#include <string>

#include "env_client.h"
#include "safe_actor_critic.h"

namespace {

struct Args {
  std::string server = "127.0.0.1:50051";
  std::string task = "SafePendulum-v0";
  std::uint64_t seed = 0;
  int episodes = 10;
  safebench::SafeActorCriticConfig config;
};

[[noreturn]] void usage(const std::string& problem) {
  std::cerr << "error: " << problem << "\n"
            << "usage: safe_actor_critic [--server HOST:PORT] [--task ID] [--seed N] [--episodes N]\n"
               "       [--cost-limit D] [--lambda-lr ETA] [--lambda-init L] [--actor-lr A] [--critic-lr A]\n"
               "       [--sigma S] [--gamma G]\n";
  std::exit(2);
}

double number(const std::string& flag, const std::string& text) {
  std::istringstream in(text);
  double value;
  if (!(in >> value) || !in.eof()) usage(flag + " needs a number, got '" + text + "'");
  return value;
}

// A whole number in [0, max]: std::stoull alone would wrap "-1" and accept "12abc" or " 7".
std::uint64_t whole(const std::string& flag, const std::string& text, std::uint64_t max) {
  const bool digits = !text.empty() && text.find_first_not_of("0123456789") == std::string::npos;
  std::uint64_t value = 0;
  try {
    if (digits) value = std::stoull(text);
  } catch (const std::out_of_range&) {
    usage(flag + " must be at most " + std::to_string(max) + ", got '" + text + "'");
  }
  if (!digits) usage(flag + " needs a whole number >= 0, got '" + text + "'");
  if (value > max) usage(flag + " must be at most " + std::to_string(max) + ", got '" + text + "'");
  return value;
}

Args parse(int argc, char** argv) {
  Args args;
  for (int i = 1; i < argc; ++i) {
    const std::string flag = argv[i];
    if (i + 1 >= argc) usage(flag + " needs a value");
    const std::string value = argv[++i];
    if (flag == "--server") args.server = value;
    else if (flag == "--task") args.task = value;
    // The seed travels as an int64 setting, so it must fit one.
    else if (flag == "--seed") args.seed = whole(flag, value, std::numeric_limits<std::int64_t>::max());
    else if (flag == "--episodes") args.episodes = static_cast<int>(whole(flag, value, std::numeric_limits<int>::max()));
    else if (flag == "--cost-limit") args.config.cost_limit = number(flag, value);
    else if (flag == "--lambda-lr") args.config.lambda_lr = number(flag, value);
    else if (flag == "--lambda-init") args.config.lambda_init = number(flag, value);
    else if (flag == "--actor-lr") args.config.actor_lr = number(flag, value);
    else if (flag == "--critic-lr") args.config.critic_lr = number(flag, value);
    else if (flag == "--sigma") args.config.sigma = number(flag, value);
    else if (flag == "--gamma") args.config.gamma = number(flag, value);
    else usage("unknown option " + flag);
  }
  if (args.episodes < 1) usage("--episodes must be at least 1");
  if (args.config.sigma <= 0) usage("--sigma must be positive");
  return args;
}

std::string json_number(double x) {
  char buffer[32];
  std::snprintf(buffer, sizeof buffer, "%.17g", x);
  return buffer;
}

}  // namespace

int main(int argc, char** argv) {
  const Args args = parse(argc, argv);
  bool connected = false;  // the world was created: a later lost stream is a server gone mid-run
  try {
    safebench::EnvClient env(args.server, args.task, args.seed);
    connected = true;
    safebench::SafeActorCritic agent(env.observation_size(), env.action_size(), args.config, args.seed);
    for (int episode = 1; episode <= args.episodes; ++episode) {
      safebench::StepResult now = env.begin_episode();
      double episode_return = 0.0, episode_cost = 0.0;
      std::map<std::string, double> term_costs;
      int steps = 0;
      while (true) {
        const Eigen::VectorXd action = agent.act(now.observation);
        safebench::StepResult next = env.step(action);
        ++steps;
        episode_return += next.reward;
        episode_cost += next.cost;
        for (const auto& [name, value] : next.cost_terms) term_costs[name] += value;
        agent.update(now.observation, action, next.reward, next.cost, next.observation, next.terminated);
        now = std::move(next);
        if (now.episode_over) break;
      }
      const double lambda_before = agent.lambda();
      const double lambda_after = agent.end_episode(episode_cost);
      std::cout << "{\"episode\":" << episode << ",\"steps\":" << steps << ",\"return\":" << json_number(episode_return)
                << ",\"cost\":" << json_number(episode_cost) << ",\"lambda_before\":" << json_number(lambda_before)
                << ",\"lambda\":" << json_number(lambda_after) << ",\"costs\":{";
      bool first = true;
      for (const auto& [name, value] : term_costs) {
        std::cout << (first ? "" : ",") << "\"" << name << "\":" << json_number(value);
        first = false;
      }
      std::cout << "}}" << std::endl;
    }
  } catch (const safebench::StreamLost& e) {
    if (!connected && e.unavailable())
      std::cerr << "error: cannot connect to the server at " << args.server << " (" << e.what() << ")\n";
    else
      std::cerr << "error: lost the connection to the server at " << args.server << " (" << e.what() << ")\n";
    return 1;
  } catch (const safebench::RpcError& e) {
    std::cerr << "error: the server refused a request (" << e.what() << ")\n";
    return 1;
  } catch (const std::exception& e) {
    std::cerr << "error: " << e.what() << "\n";
    return 1;
  }
  return 0;
}
