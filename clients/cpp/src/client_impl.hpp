// Internal: GraspClient's state, shared by client.cpp and stream.cpp.
#pragma once

#include <grpcpp/generic/generic_stub.h>
#include <grpcpp/grpcpp.h>

#include <memory>
#include <optional>
#include <string>

#include "e3grasp/client.hpp"
#include "e3grasp/v1/grasp.grpc.pb.h"

namespace e3grasp {

namespace detail {

struct ClientState {
  std::string target;
  ClientOptions options;
  std::shared_ptr<grpc::Channel> channel;
  std::unique_ptr<grpc::GenericStub> generic;               // Detect, DetectStream, health
  std::unique_ptr<e3grasp::v1::GraspDetection::Stub> stub;  // GetModelInfo (generated stub)

  /// Deadline (when given) and the API key on a fresh context.
  void prepare(grpc::ClientContext& context, std::optional<double> timeout_s) const;
};

/// Opens a DetectStream on `client` (stream.cpp).
Result<std::unique_ptr<GraspStream>> open_stream(const ClientState& client, ResultCallback on_result,
                                                 const StreamOptions& options);
}  // namespace detail

}  // namespace e3grasp
