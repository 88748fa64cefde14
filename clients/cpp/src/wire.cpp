// Frame checks, request bytes, answer conversion, status mapping (see wire.hpp).
//
// Protobuf's C++ API keeps `bytes` fields in std::string, so setting `rgb` / `depth` copies the pixels
// and serialising copies them again. The wire format does not need that: a message is a sequence of
// (tag, value) records, so the header (every other field) is serialised by protobuf and the two pixel
// fields are appended as length-delimited records whose payload slices point at the caller's buffers.
// The server sees an ordinary DetectRequest (the Python client does the same, _wire.py).
#include "wire.hpp"

#include <google/protobuf/util/json_util.h>
#include <grpcpp/impl/codegen/proto_utils.h>
#include <grpcpp/support/proto_buffer_reader.h>

#include <cmath>
#include <cstring>
#include <sstream>
#include <utility>

#include "e3grasp/config.hpp"

#if defined(__BYTE_ORDER__) && __BYTE_ORDER__ == __ORDER_BIG_ENDIAN__
#error "e3grasp_client sends depth pixels as they are in memory; the wire format is little-endian"
#endif

namespace e3grasp {

std::array<double, 9> quaternion_to_rotation(const std::array<double, 4>& xyzw) {
  const double norm = std::sqrt(xyzw[0] * xyzw[0] + xyzw[1] * xyzw[1] + xyzw[2] * xyzw[2] + xyzw[3] * xyzw[3]);
  if (!(norm > 1e-9)) return {1, 0, 0, 0, 1, 0, 0, 0, 1};
  const double x = xyzw[0] / norm, y = xyzw[1] / norm, z = xyzw[2] / norm, w = xyzw[3] / norm;
  return {1 - 2 * (y * y + z * z), 2 * (x * y - z * w),     2 * (x * z + y * w),
          2 * (x * y + z * w),     1 - 2 * (x * x + z * z), 2 * (y * z - x * w),
          2 * (x * z - y * w),     2 * (y * z + x * w),     1 - 2 * (x * x + y * y)};
}

}  // namespace e3grasp

namespace e3grasp::detail {
namespace {

namespace pb = e3grasp::v1;

Status invalid(const std::string& field, const std::string& reason) {
  return Status(StatusCode::kInvalidArgument, field + ": " + reason, field);
}

std::string str(double v) {
  std::ostringstream out;
  out << v;
  return out.str();
}

Status check_image(const std::string& name, const void* data, int width, int height, std::size_t stride,
                   std::size_t bytes_per_pixel) {
  if (width <= 0) return invalid(name + ".width", "must be > 0, got " + std::to_string(width));
  if (height <= 0) return invalid(name + ".height", "must be > 0, got " + std::to_string(height));
  if (data == nullptr) return invalid(name + ".data", "is null");
  const std::size_t row = static_cast<std::size_t>(width) * bytes_per_pixel;
  if (stride != 0 && stride < row) {
    return invalid(name + ".stride", "(" + std::to_string(stride) + " bytes) is smaller than width * " +
                                         std::to_string(bytes_per_pixel) + " (" + std::to_string(row) + ")");
  }
  return Status::Ok();
}

Status check_finite(const std::string& field, const std::optional<double>& value) {
  if (value && !std::isfinite(*value)) return invalid(field, "must be finite, got " + str(*value));
  return Status::Ok();
}

Status check_mask(const std::string& field, const std::optional<MaskView>& mask, const Frame& frame) {
  if (!mask) return Status::Ok();
  Status s = check_image(field, mask->data, mask->width, mask->height, mask->stride, 1);
  if (!s.ok()) return s;
  if (mask->width != frame.rgb.width || mask->height != frame.rgb.height) {
    return invalid(field, "is " + std::to_string(mask->width) + "x" + std::to_string(mask->height) + " but the frame is " +
                              std::to_string(frame.rgb.width) + "x" + std::to_string(frame.rgb.height));
  }
  return Status::Ok();
}

std::size_t depth_bytes(DepthType type) { return type == DepthType::kFloat32 ? 4 : 2; }

std::string varint(std::uint64_t value) {
  std::string out;
  while (value > 0x7F) {
    out.push_back(static_cast<char>((value & 0x7F) | 0x80));
    value >>= 7;
  }
  out.push_back(static_cast<char>(value));
  return out;
}

std::string record_prefix(int field, std::size_t length) {
  constexpr int kLengthDelimited = 2;
  return varint(static_cast<std::uint64_t>(field) << 3 | kLengthDelimited) + varint(length);
}

// Pixels of one image as a slice: the caller's buffer itself (packed rows and `pins` given), else a
// gRPC-owned copy with the rows packed.
grpc::Slice pixel_slice(const void* data, std::size_t row_bytes, int rows, std::size_t stride, PixelPins* pins) {
  const std::size_t total = row_bytes * static_cast<std::size_t>(rows);
  const bool packed = stride == 0 || stride == row_bytes;
  if (packed && pins != nullptr) {
    pins->add();  // gRPC only reads send slices; the const_cast is for its C signature
    return grpc::Slice(const_cast<void*>(data), total, &PixelPins::release, pins);
  }
  if (packed) return grpc::Slice(data, total);
  grpc::Slice out(total);
  auto* dst = const_cast<std::uint8_t*>(out.begin());  // freshly allocated, not yet shared
  const auto* src = static_cast<const std::uint8_t*>(data);
  for (int r = 0; r < rows; ++r) std::memcpy(dst + r * row_bytes, src + r * stride, row_bytes);
  return out;
}

std::string packed_bytes(const void* data, std::size_t row_bytes, int rows, std::size_t stride) {
  std::string out(row_bytes * static_cast<std::size_t>(rows), '\0');
  const std::size_t step = stride == 0 ? row_bytes : stride;
  const auto* src = static_cast<const char*>(data);
  for (int r = 0; r < rows; ++r) std::memcpy(&out[r * row_bytes], src + r * step, row_bytes);
  return out;
}

void set_mask(pb::Mask* out, const MaskView& mask) {
  out->set_encoding(pb::ENCODING_RAW);
  out->set_data(packed_bytes(mask.data, static_cast<std::size_t>(mask.width), mask.height, mask.stride));
}

Grasp grasp_from_proto(const pb::Grasp& g) {
  Grasp out;
  out.score = g.score();
  out.width = g.width();
  out.height = g.height();
  out.depth = g.depth();
  out.position = {g.position().x(), g.position().y(), g.position().z()};
  out.quaternion_xyzw = {g.orientation().x(), g.orientation().y(), g.orientation().z(), g.orientation().w()};
  out.rotation = quaternion_to_rotation(out.quaternion_xyzw);
  const auto& r = out.rotation;
  const auto& t = out.position;
  out.pose = {r[0], r[1], r[2], t[0], r[3], r[4], r[5], t[1], r[6], r[7], r[8], t[2], 0.0, 0.0, 0.0, 1.0};
  out.object_id = g.object_id();
#if E3GRASP_PROTO_HAS_TRACKING
  out.track_id = static_cast<std::int64_t>(g.track_id());
  out.age = static_cast<std::int64_t>(g.age());
#endif
  return out;
}

std::string metadata_value(const grpc::ClientContext& context, const char* key) {
  const auto& meta = context.GetServerTrailingMetadata();
  auto it = meta.find(key);
  return it == meta.end() ? std::string() : std::string(it->second.data(), it->second.size());
}

}  // namespace

Status validate(const Frame& frame, const DetectOptions& options) {
  Status s = check_image("rgb", frame.rgb.data, frame.rgb.width, frame.rgb.height, frame.rgb.stride, 3);
  if (!s.ok()) return s;
  s = check_image("depth", frame.depth.data, frame.depth.width, frame.depth.height, frame.depth.stride,
                  depth_bytes(frame.depth.type));
  if (!s.ok()) return s;
  if (frame.depth.width != frame.rgb.width || frame.depth.height != frame.rgb.height) {
    return invalid("depth", "is " + std::to_string(frame.depth.width) + "x" + std::to_string(frame.depth.height) +
                                " but rgb is " + std::to_string(frame.rgb.width) + "x" +
                                std::to_string(frame.rgb.height) + "; they must be registered");
  }
  const std::pair<const char*, double> k[] = {{"intrinsics.fx", frame.intrinsics.fx},
                                              {"intrinsics.fy", frame.intrinsics.fy},
                                              {"intrinsics.cx", frame.intrinsics.cx},
                                              {"intrinsics.cy", frame.intrinsics.cy}};
  for (const auto& [field, value] : k) {
    if (!std::isfinite(value)) return invalid(field, "must be finite, got " + str(value));
  }
  if (!(frame.intrinsics.fx > 0)) return invalid("intrinsics.fx", "must be > 0, got " + str(frame.intrinsics.fx));
  if (!(frame.intrinsics.fy > 0)) return invalid("intrinsics.fy", "must be > 0, got " + str(frame.intrinsics.fy));
  if (!std::isfinite(frame.depth_scale) || !(frame.depth_scale > 0)) {
    return invalid("depth_scale", "must be finite and > 0, got " + str(frame.depth_scale));
  }
  if (frame.camera_to_base) {
    const auto& m = *frame.camera_to_base;
    for (double v : m) {
      if (!std::isfinite(v)) return invalid("camera_to_base", "must be finite, got " + str(v));
    }
    if (std::abs(m[12]) > 1e-6 || std::abs(m[13]) > 1e-6 || std::abs(m[14]) > 1e-6 || std::abs(m[15] - 1) > 1e-6) {
      return invalid("camera_to_base", "last row must be 0 0 0 1 (a row-major homogeneous transform)");
    }
  }
  const std::pair<const char*, const std::optional<double>*> numbers[] = {
      {"options.min_score", &options.min_score},   {"options.nms_distance", &options.nms_distance},
      {"options.nms_angle_deg", &options.nms_angle_deg}, {"options.min_width", &options.min_width},
      {"options.max_width", &options.max_width},   {"options.timeout_s", &options.timeout_s}};
  for (const auto& [field, value] : numbers) {
    s = check_finite(field, *value);
    if (!s.ok()) return s;
  }
  if (options.timeout_s && !(*options.timeout_s > 0)) return invalid("options.timeout_s", "must be > 0");
  if (options.max_grasps && *options.max_grasps == 0) return invalid("options.max_grasps", "must be > 0");
  if (options.roi) {
    const auto& r = *options.roi;
    for (double v : r) {
      if (!std::isfinite(v)) return invalid("options.roi", "must be finite, got " + str(v));
    }
    if (!(r[0] < r[2] && r[1] < r[3])) return invalid("options.roi", "needs u_min < u_max and v_min < v_max");
  }
  if (options.track && !kProtoHasTrackOption) {
    return invalid("options.track", "this client was built from a grasp.proto without DetectOptions.track");
  }
  s = check_mask("options.workspace_mask", options.workspace_mask, frame);
  if (!s.ok()) return s;
  return check_mask("options.object_mask", options.object_mask, frame);
}

void PixelPins::release(void* self) {
  auto* pins = static_cast<PixelPins*>(self);
  std::lock_guard<std::mutex> lock(pins->mutex_);
  if (pins->refs_.fetch_sub(1) == 1) pins->released_.notify_all();
}

void PixelPins::wait() {
  std::unique_lock<std::mutex> lock(mutex_);
  released_.wait(lock, [this] { return refs_.load() == 0; });
}

pb::DetectRequest request_header(const Frame& frame, const DetectOptions& options, const std::string& request_id) {
  pb::DetectRequest header;
  header.set_request_id(request_id);
  header.set_rgb_encoding(pb::ENCODING_RAW);
  header.set_depth_encoding(pb::ENCODING_RAW);
  header.set_depth_dtype(frame.depth.type == DepthType::kFloat32 ? pb::DEPTH_DTYPE_FLOAT32 : pb::DEPTH_DTYPE_UINT16);
  header.set_height(static_cast<std::uint32_t>(frame.rgb.height));
  header.set_width(static_cast<std::uint32_t>(frame.rgb.width));
  header.set_depth_scale(frame.depth_scale);
  auto* k = header.mutable_intrinsics();
  k->set_fx(frame.intrinsics.fx);
  k->set_fy(frame.intrinsics.fy);
  k->set_cx(frame.intrinsics.cx);
  k->set_cy(frame.intrinsics.cy);
  header.set_frame_id(frame.frame_id);
  header.set_stamp(frame.stamp);

  auto* o = header.mutable_options();
  if (options.max_grasps) o->set_max_grasps(*options.max_grasps);
  if (options.min_score) o->set_min_score(*options.min_score);
  if (options.nms_distance) o->set_nms_distance(*options.nms_distance);
  if (options.nms_angle_deg) o->set_nms_angle_deg(*options.nms_angle_deg);
  if (options.min_width) o->set_min_width(*options.min_width);
  if (options.max_width) o->set_max_width(*options.max_width);
  if (options.collision_check) o->set_collision_check(*options.collision_check);
  if (options.roi) {
    for (double v : *options.roi) o->add_roi(v);
  }
  if (frame.camera_to_base) {
    for (double v : *frame.camera_to_base) o->add_extrinsics(v);
  }
  if (options.base_frame_id) o->set_base_frame_id(*options.base_frame_id);
#if E3GRASP_PROTO_HAS_TRACK_OPTION
  if (options.track) o->set_track(*options.track);
#endif
  if (options.workspace_mask) set_mask(o->mutable_workspace_mask(), *options.workspace_mask);
  if (options.object_mask) set_mask(o->mutable_object_mask(), *options.object_mask);
  return header;
}

grpc::ByteBuffer request_buffer(const pb::DetectRequest& header, const Frame& frame, PixelPins* pins) {
  const std::size_t rgb_row = static_cast<std::size_t>(frame.rgb.width) * 3;
  const std::size_t depth_row = static_cast<std::size_t>(frame.depth.width) * depth_bytes(frame.depth.type);
  const std::size_t rgb_len = rgb_row * static_cast<std::size_t>(frame.rgb.height);
  const std::size_t depth_len = depth_row * static_cast<std::size_t>(frame.depth.height);
  std::string head;
  header.SerializeToString(&head);  // rgb / depth are empty in the header, so absent from it
  head += record_prefix(pb::DetectRequest::kRgbFieldNumber, rgb_len);
  const grpc::Slice slices[] = {
      grpc::Slice(head),
      pixel_slice(frame.rgb.data, rgb_row, frame.rgb.height, frame.rgb.stride, pins),
      grpc::Slice(record_prefix(pb::DetectRequest::kDepthFieldNumber, depth_len)),
      pixel_slice(frame.depth.data, depth_row, frame.depth.height, frame.depth.stride, pins),
  };
  return grpc::ByteBuffer(slices, 4);
}

grpc::ByteBuffer request_buffer_protobuf_copy(const pb::DetectRequest& header, const Frame& frame) {
  pb::DetectRequest message(header);
  message.set_rgb(packed_bytes(frame.rgb.data, static_cast<std::size_t>(frame.rgb.width) * 3, frame.rgb.height,
                               frame.rgb.stride));
  message.set_depth(packed_bytes(frame.depth.data,
                                 static_cast<std::size_t>(frame.depth.width) * depth_bytes(frame.depth.type),
                                 frame.depth.height, frame.depth.stride));
  grpc::ByteBuffer out;
  bool own = false;
  grpc::SerializationTraits<pb::DetectRequest>::Serialize(message, &out, &own);  // as a generated stub does
  return out;
}

Status status_from_grpc(const grpc::Status& status, const grpc::ClientContext& context) {
  const std::string details = status.error_message();
  switch (status.error_code()) {
    case grpc::StatusCode::INVALID_ARGUMENT: {
      std::string field = metadata_value(context, "e3grasp-field");
      if (field.empty()) field = details.substr(0, details.find(':'));
      return Status(StatusCode::kInvalidArgument, details, field);
    }
    case grpc::StatusCode::RESOURCE_EXHAUSTED: {
      Status out(StatusCode::kResourceExhausted, details);
      const std::string after = metadata_value(context, "retry-after");
      if (!after.empty()) {
        char* end = nullptr;
        const double seconds = std::strtod(after.c_str(), &end);
        if (end != after.c_str() && std::isfinite(seconds)) out.set_retry_after_s(seconds);
      }
      return out;
    }
    case grpc::StatusCode::CANCELLED:
      // This client never cancels a unary call itself: the server dropped it before its handler took
      // it (a draining server). Nothing was computed, so it is as retryable as UNAVAILABLE.
      return Status(StatusCode::kUnavailable, "call cancelled by the server (draining or restarting?): " + details);
    default:
      return Status(static_cast<StatusCode>(status.error_code()), details);
  }
}

Detection detection_from_proto(const pb::DetectResponse& message) {
  Detection out;
  out.request_id = message.request_id();
  out.model_id = message.model_id();
  out.frame_id = message.frame_id().empty() ? "camera" : message.frame_id();
  out.stamp = message.stamp();
  out.grasps.reserve(static_cast<std::size_t>(message.grasps_size()));
  for (const auto& g : message.grasps()) out.grasps.push_back(grasp_from_proto(g));
  out.base_frame_id = message.base_frame_id();
  for (const auto& g : message.grasps_base()) out.grasps_base.push_back(grasp_from_proto(g));
  for (const auto& [name, ms] : message.timings_ms()) out.timings_ms[name] = ms;
  out.warnings.assign(message.warnings().begin(), message.warnings().end());
  out.dropped_request_ids.assign(message.dropped_request_ids().begin(), message.dropped_request_ids().end());
  if (message.has_applied_options()) {
    (void)google::protobuf::util::MessageToJsonString(message.applied_options(), &out.applied_options_json);
  }
  return out;
}

Status status_from_stream_error(const pb::Error& error) {
  return Status(status_code_from_name(error.code()), error.message(), error.field());
}

bool parse_buffer(const grpc::ByteBuffer& buffer, google::protobuf::Message* message) {
  grpc::ByteBuffer copy(buffer);  // shares the slices; ProtoBufferReader wants a mutable buffer
  grpc::ProtoBufferReader reader(&copy);
  return message->ParseFromZeroCopyStream(&reader);
}

}  // namespace e3grasp::detail
