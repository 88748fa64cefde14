// GraspClient: channel set-up (TLS, API key, message limits), unary Detect with retry, health, info.
#include "e3grasp/client.hpp"

#include <google/protobuf/util/json_util.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <condition_variable>
#include <mutex>
#include <random>
#include <thread>
#include <utility>

#include "client_impl.hpp"
#include "wire.hpp"

namespace e3grasp {
namespace {

using Clock = std::chrono::steady_clock;
constexpr const char* kCodeNames[] = {
    "OK",           "CANCELLED",          "UNKNOWN", "INVALID_ARGUMENT", "DEADLINE_EXCEEDED", "NOT_FOUND",
    "ALREADY_EXISTS", "PERMISSION_DENIED", "RESOURCE_EXHAUSTED", "FAILED_PRECONDITION", "ABORTED",
    "OUT_OF_RANGE", "UNIMPLEMENTED",      "INTERNAL", "UNAVAILABLE",      "DATA_LOSS",         "UNAUTHENTICATED"};

bool starts_with(const std::string& s, const char* prefix) { return s.rfind(prefix, 0) == 0; }

// Blocking wrapper around the generic stub's callback unary call.
grpc::Status call_unary(grpc::GenericStub& stub, grpc::ClientContext* context, const char* method,
                        const grpc::ByteBuffer& request, grpc::ByteBuffer* response) {
  std::mutex mutex;
  std::condition_variable done_cv;
  bool done = false;
  grpc::Status result;
  stub.UnaryCall(context, method, grpc::StubOptions(), &request, response, [&](grpc::Status status) {
    std::lock_guard<std::mutex> lock(mutex);
    result = std::move(status);
    done = true;
    done_cv.notify_one();
  });
  std::unique_lock<std::mutex> lock(mutex);
  done_cv.wait(lock, [&] { return done; });
  return result;
}

double jitter(double upper) {
  thread_local std::mt19937_64 rng{std::random_device{}()};
  return upper <= 0 ? 0.0 : std::uniform_real_distribution<double>(0.0, upper)(rng);
}

bool retryable(const Status& s) {
  return s.code() == StatusCode::kUnavailable ||
         (s.code() == StatusCode::kResourceExhausted && s.retry_after_s().has_value());
}

// Python's call_with_retry: attempt(remaining_s) until success, a non-retryable error, the attempts
// run out, or the next wait would overrun the deadline.
template <class T, class Attempt>
Result<T> with_retry(Attempt attempt, const RetryPolicy& policy, double timeout_s) {
  const auto deadline = Clock::now() + std::chrono::duration_cast<Clock::duration>(std::chrono::duration<double>(timeout_s));
  for (int n = 1;; ++n) {
    const double remaining = std::chrono::duration<double>(deadline - Clock::now()).count();
    if (remaining <= 0) {
      return Status(StatusCode::kDeadlineExceeded, "no result within " + std::to_string(timeout_s) + " s")
          .set_attempts(n - 1);
    }
    Result<T> result = attempt(remaining);
    if (result.ok()) return result;
    Status error = result.status();
    error.set_attempts(n);
    if (!retryable(error) || n >= std::max(1, policy.max_attempts)) return error;
    double wait = error.retry_after_s() && *error.retry_after_s() > 0
                      ? *error.retry_after_s()
                      : jitter(std::min(policy.max_backoff_s, policy.backoff_s * std::pow(2.0, n - 1)));
    const auto wake = Clock::now() + std::chrono::duration_cast<Clock::duration>(std::chrono::duration<double>(wait));
    if (wake >= deadline) return error;
    std::this_thread::sleep_until(wake);
  }
}

std::string encode_health_request(const std::string& service) {
  // grpc.health.v1.HealthCheckRequest { string service = 1; }, by hand (no health proto needed).
  std::string out;
  if (service.empty()) return out;
  out.push_back(0x0a);
  std::size_t len = service.size();
  while (len > 0x7F) {
    out.push_back(static_cast<char>((len & 0x7F) | 0x80));
    len >>= 7;
  }
  out.push_back(static_cast<char>(len));
  return out + service;
}

}  // namespace

const char* status_code_name(StatusCode code) noexcept {
  const int i = static_cast<int>(code);
  return i >= 0 && i <= 16 ? kCodeNames[i] : "UNKNOWN";
}

StatusCode status_code_from_name(const std::string& name) noexcept {
  for (int i = 0; i <= 16; ++i) {
    if (name == kCodeNames[i]) return static_cast<StatusCode>(i);
  }
  return StatusCode::kUnknown;
}

std::string Status::to_string() const {
  if (ok()) return "OK";
  std::string out = code_name();
  if (!field_.empty()) out += " [" + field_ + "]";
  out += ": " + message_;
  if (attempts_ > 1) out += " (after " + std::to_string(attempts_) + " attempts)";
  return out;
}

const char* version() noexcept { return E3GRASP_CLIENT_VERSION; }

void detail::ClientState::prepare(grpc::ClientContext& context, std::optional<double> timeout_s) const {
  if (timeout_s) {
    context.set_deadline(std::chrono::system_clock::now() +
                         std::chrono::duration_cast<std::chrono::system_clock::duration>(
                             std::chrono::duration<double>(std::max(0.0, *timeout_s))));
  }
  if (!options.api_key.empty()) context.AddMetadata(detail::kApiKeyMetadata, options.api_key);
}

GraspClient::GraspClient(const std::string& target, ClientOptions options) : impl_(std::make_unique<detail::ClientState>()) {
  std::string address = target;
  if (starts_with(address, "grpcs://")) {
    options.tls = true;
    address = address.substr(8);
  } else if (starts_with(address, "grpc://")) {
    address = address.substr(7);
  }
  const bool tls = options.tls || !options.root_certificates_pem.empty() || !options.client_certificate_pem.empty();
  grpc::ChannelArguments args;
  const int limit = static_cast<int>(std::min<std::size_t>(options.max_message_bytes, 0x7fffffff));
  args.SetMaxSendMessageSize(limit);
  args.SetMaxReceiveMessageSize(limit);
  std::shared_ptr<grpc::ChannelCredentials> credentials;
  if (tls) {
    grpc::SslCredentialsOptions ssl;
    ssl.pem_root_certs = options.root_certificates_pem;
    ssl.pem_cert_chain = options.client_certificate_pem;
    ssl.pem_private_key = options.client_private_key_pem;
    credentials = grpc::SslCredentials(ssl);
  } else {
    credentials = grpc::InsecureChannelCredentials();
  }
  impl_->target = address;
  impl_->options = std::move(options);
  impl_->channel = grpc::CreateCustomChannel(address, credentials, args);
  impl_->generic = std::make_unique<grpc::GenericStub>(impl_->channel);
  impl_->stub = e3grasp::v1::GraspDetection::NewStub(impl_->channel);
}

GraspClient::~GraspClient() = default;
GraspClient::GraspClient(GraspClient&&) noexcept = default;
GraspClient& GraspClient::operator=(GraspClient&&) noexcept = default;

const std::string& GraspClient::target() const { return impl_->target; }
const ClientOptions& GraspClient::options() const { return impl_->options; }

std::string GraspClient::health(const std::string& service, std::optional<double> timeout_s) const {
  grpc::ClientContext context;
  impl_->prepare(context, timeout_s.value_or(impl_->options.timeout_s));
  const std::string body = encode_health_request(service);
  const grpc::Slice slice(body);
  const grpc::ByteBuffer request(&slice, 1);
  grpc::ByteBuffer response;
  if (!call_unary(*impl_->generic, &context, detail::kHealthMethod, request, &response).ok()) return "UNREACHABLE";
  // HealthCheckResponse { ServingStatus status = 1; } = 0x08 <varint>; absent = UNKNOWN (0).
  std::vector<grpc::Slice> slices;
  std::string data;
  if (response.Dump(&slices).ok()) {
    for (const auto& s : slices) data.append(reinterpret_cast<const char*>(s.begin()), s.size());
  }
  const int status = data.size() >= 2 && data[0] == 0x08 ? static_cast<unsigned char>(data[1]) : 0;
  switch (status) {
    case 1: return "SERVING";
    case 2: return "NOT_SERVING";
    case 3: return "SERVICE_UNKNOWN";
    default: return "UNKNOWN";
  }
}

bool GraspClient::is_live(std::optional<double> timeout_s) const { return health("", timeout_s) == "SERVING"; }

bool GraspClient::is_ready(std::optional<double> timeout_s) const {
  return health(detail::kReadinessService, timeout_s) == "SERVING";
}

Result<ModelInfo> GraspClient::model_info(std::optional<double> timeout_s) const {
  grpc::ClientContext context;
  impl_->prepare(context, timeout_s.value_or(impl_->options.timeout_s));
  e3grasp::v1::ModelInfo reply;
  const grpc::Status status = impl_->stub->GetModelInfo(&context, e3grasp::v1::GetModelInfoRequest(), &reply);
  if (!status.ok()) return detail::status_from_grpc(status, context).set_attempts(1);
  ModelInfo out;
  out.model_id = reply.model_id();
  out.variant = reply.variant();
  out.input_width = reply.input_width();
  out.input_height = reply.input_height();
  out.max_batch_size = reply.max_batch_size();
  out.max_request_bytes = reply.max_request_bytes();
  if (reply.has_info()) (void)google::protobuf::util::MessageToJsonString(reply.info(), &out.info_json);
  return out;
}

Result<Detection> GraspClient::detect(const Frame& frame, const DetectOptions& options) const {
  Status invalid = detail::validate(frame, options);
  if (!invalid.ok()) return invalid;
  const e3grasp::v1::DetectRequest header = detail::request_header(frame, options, frame.request_id);
  detail::PixelPins pins;
  Result<Detection> result = [&]() -> Result<Detection> {
    const grpc::ByteBuffer request = detail::request_buffer(header, frame, impl_->options.zero_copy ? &pins : nullptr);
    auto attempt = [&](double remaining_s) -> Result<Detection> {
      grpc::ClientContext context;
      impl_->prepare(context, remaining_s);
      grpc::ByteBuffer response;
      const grpc::Status status = call_unary(*impl_->generic, &context, detail::kDetectMethod, request, &response);
      if (!status.ok()) return detail::status_from_grpc(status, context);
      e3grasp::v1::DetectResponse message;
      if (!detail::parse_buffer(response, &message)) {
        return Status(StatusCode::kInternal, "the server's DetectResponse could not be parsed");
      }
      return detail::detection_from_proto(message);
    };
    return with_retry<Detection>(attempt, impl_->options.retry, options.timeout_s.value_or(impl_->options.timeout_s));
  }();
  pins.wait();  // the caller may free its pixels once we return: gRPC must have let go of them
  return result;
}

Result<std::unique_ptr<GraspStream>> GraspClient::stream(ResultCallback on_result,
                                                          const StreamOptions& options) const {
  return detail::open_stream(*impl_, std::move(on_result), options);
}

}  // namespace e3grasp
