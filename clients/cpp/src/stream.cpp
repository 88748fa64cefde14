// GraspStream over DetectStream with gRPC's callback API (ClientBidiReactor on the generic stub).
//
// One write is in flight at a time (gRPC's rule for a stream). Behind it there is one slot: a frame
// written while the previous one is still being sent takes the slot, replacing any frame already
// waiting there (latest frame wins). The server keeps only the newest of the frames queued on its
// side as well. Replaced ids are reported in the dropped_request_ids of the frame that replaced them.
#include <condition_variable>
#include <map>
#include <mutex>
#include <utility>
#include <vector>

#include "client_impl.hpp"
#include "wire.hpp"

namespace e3grasp::detail {
namespace {

struct Outgoing {
  grpc::ByteBuffer buffer;
  std::string request_id;
  std::vector<std::string> replaced;  // frames this one superseded on the client
};

class StreamImpl final : public GraspStream, public grpc::ClientBidiReactor<grpc::ByteBuffer, grpc::ByteBuffer> {
 public:
  StreamImpl(const ClientState& client, ResultCallback on_result, const StreamOptions& options)
      : on_result_(std::move(on_result)) {
    client.prepare(context_, options.timeout_s);
    client.generic->PrepareBidiStreamingCall(&context_, kStreamMethod, grpc::StubOptions(), this);
    // The hold keeps OnDone (after which no Start* may be called) back until we stop writing.
    AddHold();
    StartRead(&incoming_);
    StartCall();
  }

  ~StreamImpl() override {
    cancel();
    bool release = false;
    {
      std::lock_guard<std::mutex> lock(mutex_);
      closing_ = true;
      release = take_hold_locked();
    }
    if (release) RemoveHold();
    std::unique_lock<std::mutex> lock(mutex_);
    done_cv_.wait(lock, [this] { return done_; });
  }

  Status write(const Frame& frame, const DetectOptions& options) override {
    Status invalid = validate(frame, options);
    if (!invalid.ok()) return invalid;
    std::string id = frame.request_id;
    {
      std::lock_guard<std::mutex> lock(mutex_);
      if (closing_) return Status(StatusCode::kFailedPrecondition, "the stream has ended or is finishing", "stream");
      if (id.empty()) id = std::to_string(next_number_++);
    }
    // Built outside the lock; copies the pixels (no pins) so the caller may reuse its buffer.
    Outgoing frame_out{request_buffer(request_header(frame, options, id), frame, nullptr), id, {}};
    bool start = false;
    {
      std::lock_guard<std::mutex> lock(mutex_);
      if (closing_) return Status(StatusCode::kFailedPrecondition, "the stream has ended or is finishing", "stream");
      ++stats_.written;
      if (writing_) {
        if (pending_) {
          frame_out.replaced = std::move(pending_->replaced);
          frame_out.replaced.push_back(pending_->request_id);
          ++stats_.replaced;
        }
        pending_ = std::move(frame_out);
      } else {
        writing_ = true;
        start = true;
        start_locked(std::move(frame_out));
      }
    }
    if (start) StartWrite(&in_flight_);
    return Status::Ok();
  }

  Status finish() override {
    bool half_close = false, release = false;
    {
      std::lock_guard<std::mutex> lock(mutex_);
      closing_ = true;
      half_close = take_writes_done_locked();
      release = take_hold_locked();
    }
    if (half_close) StartWritesDone();
    if (release) RemoveHold();
    std::unique_lock<std::mutex> lock(mutex_);
    done_cv_.wait(lock, [this] { return done_; });
    return final_;
  }

  void cancel() override {
    {
      std::lock_guard<std::mutex> lock(mutex_);
      // Without the hold, OnDone may have run and gRPC may have freed the call: nothing to cancel.
      if (!hold_) return;
      cancelled_ = closing_ = true;
      ++cancelling_;  // keeps the hold (and so the call) until TryCancel has returned
    }
    context_.TryCancel();
    bool release = false;
    {
      std::lock_guard<std::mutex> lock(mutex_);
      --cancelling_;
      release = take_hold_locked();
    }
    if (release) RemoveHold();
  }

  StreamStats stats() const override {
    std::lock_guard<std::mutex> lock(mutex_);
    return stats_;
  }

  // ------------------------------------------------------------------ reactions (gRPC threads)
  void OnWriteDone(bool ok) override {
    bool next = false, half_close = false, release = false;
    {
      std::lock_guard<std::mutex> lock(mutex_);
      in_flight_.Clear();
      if (ok && pending_) {  // finish() still sends the frame waiting in the slot
        start_locked(std::move(*pending_));
        pending_.reset();
        next = true;
      } else {
        writing_ = false;
        pending_.reset();
        if (!ok) closing_ = broken_ = true;  // the call is over; OnDone tells why
        half_close = take_writes_done_locked();
        release = take_hold_locked();
      }
    }
    if (next) StartWrite(&in_flight_);
    if (half_close) StartWritesDone();
    if (release) RemoveHold();
  }

  void OnWritesDoneDone(bool /*ok*/) override {
    bool release = false;
    {
      std::lock_guard<std::mutex> lock(mutex_);
      writing_ = false;
      release = take_hold_locked();
    }
    if (release) RemoveHold();
  }

  void OnReadDone(bool ok) override {
    if (!ok) {  // the server ended the stream (an error, or the answer to our half-close)
      bool release = false;
      {
        std::lock_guard<std::mutex> lock(mutex_);
        read_done_ = closing_ = true;  // write() now fails at once instead of queueing into a finished call
        release = take_hold_locked();
      }
      if (release) RemoveHold();  // lets OnDone deliver the final status
      return;
    }
    e3grasp::v1::DetectResponse message;
    const bool parsed = parse_buffer(incoming_, &message);
    incoming_.Clear();
    std::vector<std::string> replaced;
    {
      std::lock_guard<std::mutex> lock(mutex_);
      ++stats_.results;
      // Frames replaced on the client before this one, or before a frame the server dropped for it.
      auto take = [&](const std::string& id) {
        auto it = replaced_by_.find(id);
        if (it == replaced_by_.end()) return;
        replaced.insert(replaced.end(), it->second.begin(), it->second.end());
        replaced_by_.erase(it);
      };
      take(message.request_id());
      for (const auto& id : message.dropped_request_ids()) take(id);
    }
    if (on_result_) {
      if (!parsed) {
        on_result_(Status(StatusCode::kInternal, "a DetectResponse could not be parsed"));
      } else if (message.has_error()) {
        on_result_(status_from_stream_error(message.error()));
      } else {
        Detection detection = detection_from_proto(message);
        detection.dropped_request_ids.insert(detection.dropped_request_ids.begin(), replaced.begin(), replaced.end());
        on_result_(std::move(detection));
      }
    }
    StartRead(&incoming_);
  }

  void OnDone(const grpc::Status& status) override {
    std::lock_guard<std::mutex> lock(mutex_);
    final_ = status.ok() ? Status::Ok() : status_from_grpc(status, context_);
    if (status.error_code() == grpc::StatusCode::CANCELLED && cancelled_) {
      final_ = Status(StatusCode::kCancelled, "stream cancelled by the client");
    }
    done_ = true;
    done_cv_.notify_all();
  }

 private:
  // Half-close once: when closing, nothing is being written and the call is still going. Counts as a
  // write in flight (OnWritesDoneDone ends it), so the hold stays until gRPC is done with it.
  bool take_writes_done_locked() {
    if (!closing_ || writing_ || writes_done_sent_ || broken_ || cancelled_ || read_done_ || !hold_) return false;
    writes_done_sent_ = writing_ = true;
    return true;
  }
  // Let OnDone happen once no write can start any more and the server has ended the call (until then
  // the hold keeps the call alive, so cancel() may always call TryCancel while it holds).
  bool take_hold_locked() {
    if (!closing_ || writing_ || !read_done_ || cancelling_ > 0 || !hold_) return false;
    hold_ = false;
    return true;
  }

  void start_locked(Outgoing frame) {
    in_flight_ = std::move(frame.buffer);
    if (!frame.replaced.empty()) replaced_by_[frame.request_id] = std::move(frame.replaced);
    ++stats_.sent;
  }

  ResultCallback on_result_;
  grpc::ClientContext context_;
  grpc::ByteBuffer in_flight_;
  grpc::ByteBuffer incoming_;

  mutable std::mutex mutex_;
  std::condition_variable done_cv_;
  std::optional<Outgoing> pending_;
  std::map<std::string, std::vector<std::string>> replaced_by_;
  StreamStats stats_;
  std::uint64_t next_number_ = 0;
  bool writing_ = false;
  bool closing_ = false;
  bool writes_done_sent_ = false;
  bool broken_ = false;
  bool cancelled_ = false;
  bool hold_ = true;
  bool read_done_ = false;
  int cancelling_ = 0;
  bool done_ = false;
  Status final_;
};

}  // namespace

Result<std::unique_ptr<GraspStream>> open_stream(const ClientState& client, ResultCallback on_result,
                                                 const StreamOptions& options) {
  if (options.timeout_s && !(*options.timeout_s > 0)) {
    return Status(StatusCode::kInvalidArgument, "options.timeout_s: must be > 0", "options.timeout_s");
  }
  return std::unique_ptr<GraspStream>(std::make_unique<StreamImpl>(client, std::move(on_result), options));
}

}  // namespace e3grasp::detail
