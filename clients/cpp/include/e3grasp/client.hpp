// e3grasp C++ client: GraspClient (unary detect, health, model info) and GraspStream (DetectStream).
//
// Mirrors the Python client (clients/python/e3grasp_client/_grpc.py): same defaults (10 s deadline, 4
// attempts with 50 ms exponential backoff and full jitter, 64 MiB message limit), same retry rule
// (UNAVAILABLE, and RESOURCE_EXHAUSTED carrying the server's retry-after), same TLS / x-api-key
// handling. No protobuf or gRPC header is included here; the library links them privately.
//
//   e3grasp::GraspClient client("127.0.0.1:50051");
//   auto result = client.detect(e3grasp::Frame::rgbd(rgb, depth, 1280, 720, {910, 910, 640, 360}));
//   if (!result.ok()) { log(result.status().to_string()); return; }
//   for (const auto& g : result->grasps) use(g.pose);
#pragma once

#include <cstddef>
#include <cstdint>
#include <functional>
#include <memory>
#include <optional>
#include <string>

#include "e3grasp/config.hpp"
#include "e3grasp/status.hpp"
#include "e3grasp/types.hpp"

namespace e3grasp {

namespace detail {
struct ClientState;  // opaque: the channel and stubs (src/client_impl.hpp)
}  // namespace detail

/// When and how long to wait before trying again (Python: RetryPolicy).
struct RetryPolicy {
  int max_attempts = 4;        ///< total tries including the first (1 = no retry)
  double backoff_s = 0.05;     ///< attempt k waits uniform(0, min(max_backoff_s, backoff_s * 2^k))
  double max_backoff_s = 2.0;  ///< cap of one wait
};

struct ClientOptions {
  double timeout_s = 10.0;  ///< default deadline of one detect() call, retries included
  RetryPolicy retry;
  std::size_t max_message_bytes = 64u * 1024u * 1024u;  ///< client send/receive limit
  std::string api_key;  ///< sent as `x-api-key` metadata on every call when non-empty
  bool tls = false;     ///< TLS with the system's CA roots (also implied by a "grpcs://" target)
  std::string root_certificates_pem;  ///< CA bundle to trust instead (implies TLS)
  std::string client_certificate_pem;  ///< mutual TLS (servers with --tls-client-ca-file)
  std::string client_private_key_pem;
  /// Send packed pixels straight from the caller's buffers (detect() then returns only once gRPC has
  /// released them). false = copy them into gRPC-owned memory first (one memcpy per image).
  bool zero_copy = true;
};

/// Counters of one stream.
struct StreamStats {
  std::uint64_t written = 0;   ///< frames accepted by write()
  std::uint64_t sent = 0;      ///< frames handed to gRPC
  std::uint64_t replaced = 0;  ///< frames replaced by a newer one before they were sent
  std::uint64_t results = 0;   ///< answers received (including per-frame errors)
};

struct StreamOptions {
  std::optional<double> timeout_s;  ///< deadline of the whole stream (default: none)
};

/// Called once per answered frame, on a gRPC thread: keep it short (hand the result to your own
/// queue). A frame that failed on the server arrives as a non-OK Result naming the field. It may call
/// GraspStream::write(), but not finish() or the stream's destructor (they wait for the callbacks).
using ResultCallback = std::function<void(Result<Detection>)>;

/// One DetectStream call (camera path), from GraspClient::stream().
///
/// write() never waits for the network: while the previous frame is still being sent, a new frame
/// replaces the one waiting behind it (latest frame wins), and the server does the same with frames
/// queued on its side. Ids of replaced frames show in the next result's dropped_request_ids.
/// write() copies the pixels once, so the caller's buffer can be reused as soon as it returns.
class GraspStream {
 public:
  virtual ~GraspStream() = default;
  /// Queue a frame; fails (naming the field) on bad input or once the stream has ended.
  virtual Status write(const Frame& frame, const DetectOptions& options = {}) = 0;
  /// Send what is queued, close the sending side and wait for the remaining answers; returns the
  /// stream's final status (OK when the server ended it cleanly).
  virtual Status finish() = 0;
  /// Abort the stream now (finish() then returns CANCELLED).
  virtual void cancel() = 0;
  virtual StreamStats stats() const = 0;
};

/// Synchronous, thread-safe client of one e3grasp gRPC server. Constructing it never fails and does
/// not connect; the first call does. A moved-from client may only be destroyed or assigned to.
class GraspClient {
 public:
  /// `target` is "host:port"; a "grpc://" prefix is accepted, "grpcs://" implies TLS.
  explicit GraspClient(const std::string& target, ClientOptions options = {});
  ~GraspClient();
  GraspClient(GraspClient&&) noexcept;
  GraspClient& operator=(GraspClient&&) noexcept;
  GraspClient(const GraspClient&) = delete;
  GraspClient& operator=(const GraspClient&) = delete;

  /// grpc.health.v1 status of `service` ("" = liveness): "SERVING", "NOT_SERVING",
  /// "SERVICE_UNKNOWN", "UNKNOWN" or "UNREACHABLE".
  std::string health(const std::string& service = "", std::optional<double> timeout_s = {}) const;
  /// Health of "" is SERVING.
  bool is_live(std::optional<double> timeout_s = {}) const;
  /// Health of "e3grasp.v1.GraspDetection" is SERVING (warm, not draining).
  bool is_ready(std::optional<double> timeout_s = {}) const;

  Result<ModelInfo> model_info(std::optional<double> timeout_s = {}) const;

  /// Detect grasps in one frame. Bad input fails before anything is sent (INVALID_ARGUMENT naming
  /// the field); UNAVAILABLE and RESOURCE_EXHAUSTED-with-retry-after are retried within the deadline.
  Result<Detection> detect(const Frame& frame, const DetectOptions& options = {}) const;

  /// Open a DetectStream; `on_result` runs once per answered frame (see GraspStream).
  Result<std::unique_ptr<GraspStream>> stream(ResultCallback on_result,
                                              const StreamOptions& options = {}) const;

  const std::string& target() const;
  const ClientOptions& options() const;

 private:
  std::unique_ptr<detail::ClientState> impl_;
};

/// The library's version, "MAJOR.MINOR.PATCH".
const char* version() noexcept;

}  // namespace e3grasp
