#include "env_client.h"

#include <limits>
#include <numeric>

namespace safebench {
namespace rpc = dm_env_rpc::v1;

namespace {

// A numeric tensor's values as doubles (float, double and integer payloads; a single value with a
// larger shape is broadcast, as the protocol allows).
std::vector<double> values_of(const rpc::Tensor& tensor) {
  std::vector<double> out;
  switch (tensor.payload_case()) {
    case rpc::Tensor::kFloats:
      out.assign(tensor.floats().array().begin(), tensor.floats().array().end());
      break;
    case rpc::Tensor::kDoubles:
      out.assign(tensor.doubles().array().begin(), tensor.doubles().array().end());
      break;
    case rpc::Tensor::kInt32S:
      out.assign(tensor.int32s().array().begin(), tensor.int32s().array().end());
      break;
    case rpc::Tensor::kInt64S:
      for (auto v : tensor.int64s().array()) out.push_back(static_cast<double>(v));
      break;
    case rpc::Tensor::kBools:
      for (bool v : tensor.bools().array()) out.push_back(v ? 1.0 : 0.0);
      break;
    default:
      throw std::runtime_error("tensor payload " + std::to_string(tensor.payload_case()) + " is not numeric");
  }
  long long n = 1;
  for (auto d : tensor.shape()) n *= (d < 0 ? 1 : d);
  if (out.size() == 1 && n > 1) out.assign(static_cast<size_t>(n), out[0]);
  return out;
}

Eigen::VectorXd bound(const rpc::TensorSpec& spec, bool upper, int size) {
  const double none = upper ? std::numeric_limits<double>::infinity() : -std::numeric_limits<double>::infinity();
  Eigen::VectorXd out = Eigen::VectorXd::Constant(size, none);
  if (upper ? !spec.has_max() : !spec.has_min()) return out;
  rpc::Tensor tensor;  // a TensorSpec.Value holds the same payload oneof as a Tensor
  const auto& value = upper ? spec.max() : spec.min();
  if (value.has_floats()) *tensor.mutable_floats() = value.floats();
  if (value.has_doubles()) *tensor.mutable_doubles() = value.doubles();
  std::vector<double> v = values_of(tensor);
  for (int i = 0; i < size; ++i) out[i] = v.size() == 1 ? v[0] : v.at(static_cast<size_t>(i));
  return out;
}

}  // namespace

EnvClient::EnvClient(const std::string& address, const std::string& task, std::uint64_t seed)
    : stub_(rpc::Environment::NewStub(grpc::CreateChannel(address, grpc::InsecureChannelCredentials()))),
      stream_(stub_->Process(&context_)) {
  rpc::EnvironmentRequest create;
  auto& settings = *create.mutable_create_world()->mutable_settings();
  settings["task"].mutable_strings()->add_array(task);
  settings["seed"].mutable_int64s()->add_array(static_cast<std::int64_t>(seed));
  world_ = call(create).create_world().world_name();

  rpc::EnvironmentRequest join;
  join.mutable_join_world()->set_world_name(world_);
  read_specs(call(join).join_world().specs());
  joined_ = true;
}

EnvClient::~EnvClient() {
  // After a lost stream Finish has already been called: gRPC allows no further operation on it (a second
  // Finish aborts the process), and the server has closed the stream's worlds itself.
  if (finished_) return;
  try {
    if (joined_) {
      rpc::EnvironmentRequest leave;
      leave.mutable_leave_world();
      call(leave);
      rpc::EnvironmentRequest destroy;
      destroy.mutable_destroy_world()->set_world_name(world_);
      call(destroy);
    }
  } catch (const std::exception&) {
    // The server closes the stream's worlds when the stream ends; nothing more to do here.
  }
  if (finished_) return;  // the leave or destroy above found the stream gone
  stream_->WritesDone();
  stream_->Finish();
}

rpc::EnvironmentResponse EnvClient::call(const rpc::EnvironmentRequest& request) {
  rpc::EnvironmentResponse response;
  if (!stream_->Write(request) || !stream_->Read(&response)) {
    // The stream is gone (server stopped or unreachable): Finish reports why, and must be its last call.
    finished_ = true;
    const grpc::Status status = stream_->Finish();
    throw StreamLost(status.error_code(), status.error_message());
  }
  if (response.has_error()) throw RpcError(response.error().code(), response.error().message());
  return response;
}

void EnvClient::read_specs(const rpc::ActionObservationSpecs& specs) {
  if (specs.actions_size() != 1) throw std::runtime_error("expected exactly one action tensor");
  const auto& [uid, action] = *specs.actions().begin();
  if (action.name() != "action") throw std::runtime_error("the action tensor is named '" + action.name() + "'");
  if (action.dtype() != rpc::DataType::FLOAT && action.dtype() != rpc::DataType::DOUBLE)
    throw std::runtime_error("this client needs a continuous (float) action; the task's is " +
                             rpc::DataType_Name(action.dtype()));
  action_uid_ = uid;
  action_dtype_ = action.dtype();
  action_size_ = std::accumulate(action.shape().begin(), action.shape().end(), 1, std::multiplies<int>());
  action_low_ = bound(action, false, action_size_);
  action_high_ = bound(action, true, action_size_);
  for (const auto& [obs_uid, obs] : specs.observations()) {
    observation_names_[obs_uid] = obs.name();
    if (obs.name() == "observation")
      observation_size_ = std::accumulate(obs.shape().begin(), obs.shape().end(), 1, std::multiplies<int>());
  }
  if (observation_size_ == 0) throw std::runtime_error("the specs have no 'observation' tensor");
}

StepResult EnvClient::send_step(rpc::EnvironmentRequest& request) {
  for (const auto& [uid, name] : observation_names_) request.mutable_step()->add_requested_observations(uid);
  const rpc::StepResponse response = call(request).step();
  StepResult result;
  result.episode_over = response.state() != rpc::EnvironmentStateType::RUNNING;
  for (const auto& [uid, tensor] : response.observations()) {
    const std::string& name = observation_names_.at(uid);
    std::vector<double> v = values_of(tensor);
    if (name == "observation") {
      result.observation = Eigen::Map<Eigen::VectorXd>(v.data(), static_cast<Eigen::Index>(v.size()));
    } else if (name == "reward") {
      result.reward = v.at(0);
    } else if (name == "cost") {
      result.cost = v.at(0);
    } else if (name.rfind("cost_", 0) == 0) {
      result.cost_terms[name] = v.at(0);
    } else if (name == "terminated") {
      result.terminated = v.at(0) != 0.0;
    } else if (name == "truncated") {
      result.truncated = v.at(0) != 0.0;
    }
  }
  return result;
}

StepResult EnvClient::begin_episode() {
  rpc::EnvironmentRequest request;
  request.mutable_step();
  return send_step(request);
}

StepResult EnvClient::step(const Eigen::VectorXd& action) {
  if (action.size() != action_size_)
    throw std::invalid_argument("action has " + std::to_string(action.size()) + " entries, the task takes " +
                                std::to_string(action_size_));
  const Eigen::VectorXd clipped = action.cwiseMax(action_low_).cwiseMin(action_high_);
  rpc::EnvironmentRequest request;
  rpc::Tensor& tensor = (*request.mutable_step()->mutable_actions())[action_uid_];
  tensor.add_shape(action_size_);
  for (int i = 0; i < action_size_; ++i) {
    if (action_dtype_ == rpc::DataType::FLOAT)
      tensor.mutable_floats()->add_array(static_cast<float>(clipped[i]));
    else
      tensor.mutable_doubles()->add_array(clipped[i]);
  }
  return send_step(request);
}

}  // namespace safebench
