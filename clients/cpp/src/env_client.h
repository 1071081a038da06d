// A SafeBench task over dm_env_rpc: one stream, one world, the protocol's episode semantics.
//
// The world is created with the settings `task` (string) and `seed` (int64) and joined on construction;
// the destructor leaves and destroys it and ends the stream (the server would destroy it anyway when
// the stream ends). Tensors are looked up by name in the specs the server sends on JoinWorld, so the
// client does not depend on uids.
#pragma once

#include <cstdint>
#include <map>
#include <memory>
#include <stdexcept>
#include <string>
#include <vector>

#include <Eigen/Dense>
#include <grpcpp/grpcpp.h>

#include "dm_env_rpc/v1/dm_env_rpc.grpc.pb.h"

namespace safebench {

// A request the server refused: the google.rpc.Status code and the server's (or env's) message.
class RpcError : public std::runtime_error {
 public:
  RpcError(int code, const std::string& message)
      : std::runtime_error("status " + std::to_string(code) + ": " + message), code_(code) {}
  int code() const { return code_; }

 private:
  int code_;
};

// The stream itself ended: the server is unreachable (UNAVAILABLE), stopped, or cancelled the stream.
class StreamLost : public std::runtime_error {
 public:
  StreamLost(int code, const std::string& message)
      : std::runtime_error("gRPC status " + std::to_string(code) + ": " + message), code_(code) {}
  int code() const { return code_; }
  // The server could not be reached (or went away): UNAVAILABLE is gRPC's code for a failed connection.
  bool unavailable() const { return code_ == static_cast<int>(grpc::StatusCode::UNAVAILABLE); }

 private:
  int code_;
};

struct StepResult {
  bool episode_over = false;  // the server reported TERMINATED or INTERRUPTED
  bool terminated = false;    // the task ended the episode (no bootstrap from the last observation)
  bool truncated = false;     // time limit or divergence (bootstrap from the last observation)
  Eigen::VectorXd observation;
  double reward = 0.0;
  double cost = 0.0;                         // the step's total cost
  std::map<std::string, double> cost_terms;  // cost_<term> -> value
};

class EnvClient {
 public:
  EnvClient(const std::string& address, const std::string& task, std::uint64_t seed);
  ~EnvClient();
  EnvClient(const EnvClient&) = delete;
  EnvClient& operator=(const EnvClient&) = delete;

  int observation_size() const { return observation_size_; }
  int action_size() const { return action_size_; }

  // The first step of an episode: the server resets the env and returns its first observation.
  StepResult begin_episode();
  // One env step; the action is clipped to the spec's bounds first (the server refuses values outside).
  StepResult step(const Eigen::VectorXd& action);

 private:
  dm_env_rpc::v1::EnvironmentResponse call(const dm_env_rpc::v1::EnvironmentRequest& request);
  StepResult send_step(dm_env_rpc::v1::EnvironmentRequest& request);
  void read_specs(const dm_env_rpc::v1::ActionObservationSpecs& specs);

  std::unique_ptr<dm_env_rpc::v1::Environment::Stub> stub_;
  grpc::ClientContext context_;
  std::unique_ptr<grpc::ClientReaderWriter<dm_env_rpc::v1::EnvironmentRequest, dm_env_rpc::v1::EnvironmentResponse>>
      stream_;
  std::string world_;
  bool joined_ = false;
  bool finished_ = false;  // Finish has been called: the stream allows no further operation
  std::uint64_t action_uid_ = 0;
  dm_env_rpc::v1::DataType action_dtype_ = dm_env_rpc::v1::DataType::INVALID_DATA_TYPE;
  int action_size_ = 0;
  int observation_size_ = 0;
  Eigen::VectorXd action_low_, action_high_;
  std::map<std::uint64_t, std::string> observation_names_;
};

}  // namespace safebench
