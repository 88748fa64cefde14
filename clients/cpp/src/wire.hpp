// Internal: frame checks, DetectRequest bytes built around the caller's pixels, answer conversion and
// gRPC status mapping. Not installed.
#pragma once

#include <grpcpp/grpcpp.h>

#include <atomic>
#include <condition_variable>
#include <cstddef>
#include <memory>
#include <mutex>
#include <string>
#include <vector>

#include "e3grasp/status.hpp"
#include "e3grasp/types.hpp"
#include "e3grasp/v1/grasp.pb.h"

namespace e3grasp::detail {

inline constexpr const char* kReadinessService = "e3grasp.v1.GraspDetection";
inline constexpr const char* kDetectMethod = "/e3grasp.v1.GraspDetection/Detect";
inline constexpr const char* kStreamMethod = "/e3grasp.v1.GraspDetection/DetectStream";
inline constexpr const char* kHealthMethod = "/grpc.health.v1.Health/Check";
inline constexpr const char* kApiKeyMetadata = "x-api-key";

/// Checks a frame and its options as the server would, before anything is sent: sizes, strides,
/// registration, finite intrinsics / depth_scale / transform / options. The Status names the field.
Status validate(const Frame& frame, const DetectOptions& options);

/// Counts the gRPC slices that still point into caller memory; wait() blocks until gRPC released
/// them all (after the call completed, this is at most the tail of a socket write).
class PixelPins {
 public:
  void add() { refs_.fetch_add(1); }
  static void release(void* self);
  void wait();

 private:
  std::atomic<int> refs_{0};
  std::mutex mutex_;
  std::condition_variable released_;
};

/// Everything except `rgb` / `depth`, as a protobuf message (pixels are appended as raw records).
e3grasp::v1::DetectRequest request_header(const Frame& frame, const DetectOptions& options,
                                          const std::string& request_id);

/// The serialised DetectRequest as a gRPC ByteBuffer: the header serialised by protobuf, then the
/// `rgb` and `depth` fields as length-delimited records whose payload slices are
///   * with `pins`: the caller's buffers themselves when packed (no copy), tracked by `pins`;
///   * without: one copy into a gRPC-owned slice (packing padded rows on the way).
/// Padded rows are always packed into a gRPC-owned slice (one copy).
grpc::ByteBuffer request_buffer(const e3grasp::v1::DetectRequest& header, const Frame& frame,
                                PixelPins* pins);

/// The plain protobuf way (pixels copied into the message's std::string fields, then serialised):
/// kept for the benchmark and as a reference in tests.
grpc::ByteBuffer request_buffer_protobuf_copy(const e3grasp::v1::DetectRequest& header,
                                              const Frame& frame);

/// A Status from a failed gRPC call (field and retry-after from the server's trailing metadata).
Status status_from_grpc(const grpc::Status& status, const grpc::ClientContext& context);

/// A Detection from a DetectResponse (per-frame `error` is the caller's business).
Detection detection_from_proto(const e3grasp::v1::DetectResponse& message);

/// A Status from a DetectStream per-frame error.
Status status_from_stream_error(const e3grasp::v1::Error& error);

bool parse_buffer(const grpc::ByteBuffer& buffer, google::protobuf::Message* message);

}  // namespace e3grasp::detail
