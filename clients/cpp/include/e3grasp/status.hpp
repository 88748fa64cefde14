// e3grasp C++ client: Status and Result<T>, the only error channel of the API (no exceptions cross it).
//
// Status codes carry gRPC's numbering and names (INVALID_ARGUMENT, UNAVAILABLE, ...), so a controller
// can log them next to server logs; the client maps its own checks onto the same codes:
//
//   INVALID_ARGUMENT    refused before sending, or by the server; field() names the part at fault
//                       ("rgb.stride", "intrinsics.fx", "options.min_score", ...)
//   RESOURCE_EXHAUSTED  server queue full after every retry (retry_after_s() set), or message too large
//   DEADLINE_EXCEEDED   no result within the call's timeout (an expired request is not computed)
//   UNAVAILABLE         server unreachable, warming up or draining (after retries)
//   UNAUTHENTICATED     wrong or missing API key
//   INTERNAL, UNKNOWN   a server bug or an unreadable answer: report it
#pragma once

#include <cstdio>
#include <cstdlib>
#include <optional>
#include <string>
#include <type_traits>
#include <utility>
#include <variant>

namespace e3grasp {

/// gRPC's status codes, same numbers (grpc/status.h), without including gRPC.
enum class StatusCode : int {
  kOk = 0,
  kCancelled = 1,
  kUnknown = 2,
  kInvalidArgument = 3,
  kDeadlineExceeded = 4,
  kNotFound = 5,
  kAlreadyExists = 6,
  kPermissionDenied = 7,
  kResourceExhausted = 8,
  kFailedPrecondition = 9,
  kAborted = 10,
  kOutOfRange = 11,
  kUnimplemented = 12,
  kInternal = 13,
  kUnavailable = 14,
  kDataLoss = 15,
  kUnauthenticated = 16,
};

/// "INVALID_ARGUMENT", "UNAVAILABLE", ... ("UNKNOWN" for numbers outside gRPC's range).
const char* status_code_name(StatusCode code) noexcept;

/// StatusCode from its name ("DEADLINE_EXCEEDED"); kUnknown for anything else.
StatusCode status_code_from_name(const std::string& name) noexcept;

/// Outcome of a call: OK, or a code with a message, the request field at fault (when known), the
/// server's retry advice (RESOURCE_EXHAUSTED) and how many attempts were made.
class Status {
 public:
  Status() = default;  // OK
  Status(StatusCode code, std::string message, std::string field = {})
      : code_(code), message_(std::move(message)), field_(std::move(field)) {}

  static Status Ok() { return Status(); }

  bool ok() const noexcept { return code_ == StatusCode::kOk; }
  StatusCode code() const noexcept { return code_; }
  const char* code_name() const noexcept { return status_code_name(code_); }
  const std::string& message() const noexcept { return message_; }
  /// The request field at fault, e.g. "rgb.stride" or "intrinsics.fx"; empty when not known.
  const std::string& field() const noexcept { return field_; }
  /// Server's advice (seconds) on RESOURCE_EXHAUSTED from a full queue; empty otherwise.
  std::optional<double> retry_after_s() const noexcept { return retry_after_s_; }
  /// Calls made for this result (0 = refused before sending; > 1 = retried).
  int attempts() const noexcept { return attempts_; }

  /// "INVALID_ARGUMENT [rgb.stride]: rgb.stride (100) is smaller than width * 3 (1920)".
  std::string to_string() const;

  Status& set_retry_after_s(std::optional<double> seconds) {
    retry_after_s_ = seconds;
    return *this;
  }
  Status& set_attempts(int attempts) {
    attempts_ = attempts;
    return *this;
  }

 private:
  StatusCode code_ = StatusCode::kOk;
  std::string message_;
  std::string field_;
  std::optional<double> retry_after_s_;
  int attempts_ = 0;
};

/// A value or a non-OK Status. value() on an error is a programming error: it prints the status and
/// aborts (the API never throws); check ok() first.
template <class T>
class Result {
 public:
  Result(T value) : state_(std::in_place_index<0>, std::move(value)) {}  // NOLINT(implicit)
  Result(Status status) : state_(std::in_place_index<1>, std::move(status)) {  // NOLINT(implicit)
    if (std::get<1>(state_).ok()) {
      std::get<1>(state_) = Status(StatusCode::kUnknown, "Result built from an OK status without a value");
    }
  }

  bool ok() const noexcept { return state_.index() == 0; }
  explicit operator bool() const noexcept { return ok(); }

  /// OK when a value is held, else the error.
  const Status& status() const noexcept { return ok() ? ok_status() : std::get<1>(state_); }

  T& value() & { return check(), std::get<0>(state_); }
  const T& value() const& { return check(), std::get<0>(state_); }
  T&& value() && { return check(), std::get<0>(std::move(state_)); }
  T* operator->() { return &value(); }
  const T* operator->() const { return &value(); }
  T& operator*() & { return value(); }
  const T& operator*() const& { return value(); }

 private:
  static const Status& ok_status() noexcept {
    static const Status ok;
    return ok;
  }
  void check() const {
    if (!ok()) {
      std::fprintf(stderr, "e3grasp: Result::value() called on an error: %s\n",
                   std::get<1>(state_).to_string().c_str());
      std::abort();
    }
  }

  std::variant<T, Status> state_;
};

}  // namespace e3grasp
