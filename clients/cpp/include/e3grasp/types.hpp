// e3grasp C++ client: frames in, grasps out. Plain structs with no protobuf or gRPC types.
//
// Conventions (the project's DESIGN.md §3, same as the Python client):
//   * poses are in the camera's optical frame (OpenCV: x right, y down, z forward), metres, unless a
//     camera-to-base transform was given (then Detection::grasps_base holds them in the base frame);
//   * gripper frame (GraspNet): x = approach, y = closing, z = x × y; `position` is the grasp point and
//     the fingertips reach `depth` past it along x;
//   * quaternions are (x, y, z, w), scalar last; matrices are row-major.
#pragma once

#include <array>
#include <cstddef>
#include <cstdint>
#include <map>
#include <optional>
#include <string>
#include <vector>

namespace e3grasp {

/// Pinhole intrinsics in pixels, for the image as sent.
struct Intrinsics {
  double fx = 0.0;
  double fy = 0.0;
  double cx = 0.0;
  double cy = 0.0;
};

/// A view of caller-owned interleaved RGB8 pixels (row-major, 3 bytes per pixel).
struct RgbView {
  const std::uint8_t* data = nullptr;
  int width = 0;
  int height = 0;
  /// Bytes from one row to the next; 0 = packed (width * 3). Padded rows are packed once while the
  /// request is built; packed ones are sent straight from this buffer.
  std::size_t stride = 0;
};

enum class DepthType {
  kUint16,   ///< sensor units: metres = value * depth_scale; 0 = invalid (RealSense, Azure Kinect)
  kFloat32,  ///< usually metres with depth_scale 1; 0 or NaN = invalid
};

/// A view of caller-owned depth pixels (row-major, host byte order = little-endian).
struct DepthView {
  const void* data = nullptr;
  DepthType type = DepthType::kUint16;
  int width = 0;
  int height = 0;
  /// Bytes from one row to the next; 0 = packed (width * 2 or width * 4).
  std::size_t stride = 0;
};

/// A view of a caller-owned per-pixel mask (uint8, non-zero = keep), same size as the frame.
struct MaskView {
  const std::uint8_t* data = nullptr;
  int width = 0;
  int height = 0;
  std::size_t stride = 0;  ///< 0 = packed (width)
};

/// One registered RGB-D frame. Nothing is copied until detect()/write() builds the request; the
/// buffers must stay valid (and unchanged) for the duration of that call only.
struct Frame {
  RgbView rgb;
  DepthView depth;
  Intrinsics intrinsics;
  double depth_scale = 0.001;  ///< metres per depth unit (RealSense D4xx: 0.001)
  /// Row-major 4x4 camera-to-base transform (T_base_camera): when set, the answer also carries the
  /// grasps in the base frame (Detection::grasps_base).
  std::optional<std::array<double, 16>> camera_to_base;
  std::string frame_id;    ///< camera frame name echoed in the result (server default "camera")
  std::string request_id;  ///< echoed; streams number frames "0", "1", ... when empty
  double stamp = 0.0;      ///< capture time (s), echoed

  /// A packed RGB8 + uint16 depth frame, the common case.
  static Frame rgbd(const std::uint8_t* rgb, const std::uint16_t* depth, int width, int height,
                    const Intrinsics& intrinsics, double depth_scale = 0.001) {
    Frame f;
    f.rgb = {rgb, width, height, 0};
    f.depth = {depth, DepthType::kUint16, width, height, 0};
    f.intrinsics = intrinsics;
    f.depth_scale = depth_scale;
    return f;
  }
};

/// Per-call detection options; unset fields take the server's defaults.
struct DetectOptions {
  std::optional<std::uint32_t> max_grasps;  ///< Python's top_k
  std::optional<double> min_score;
  std::optional<double> nms_distance;   ///< m
  std::optional<double> nms_angle_deg;  ///< degrees
  std::optional<double> min_width;      ///< m
  std::optional<double> max_width;      ///< m
  std::optional<bool> collision_check;
  std::optional<std::array<double, 4>> roi;  ///< u_min, v_min, u_max, v_max (input pixels)
  std::optional<std::string> base_frame_id;  ///< name of Frame::camera_to_base's target frame
  /// Grasp tracking across a stream (DetectOptions.track in the proto); refused with
  /// INVALID_ARGUMENT when this build's proto has no such field (see kProtoHasTracking).
  std::optional<bool> track;
  std::optional<MaskView> workspace_mask;  ///< copied into the request (1 byte per pixel)
  std::optional<MaskView> object_mask;
  /// Deadline of this call in seconds, retries included (default: ClientOptions::timeout_s).
  std::optional<double> timeout_s;
};

/// One parallel-jaw grasp.
struct Grasp {
  double score = 0.0;   ///< confidence in [0, 1]
  double width = 0.0;   ///< jaw opening (m)
  double height = 0.0;  ///< finger height (m)
  double depth = 0.0;   ///< how far the fingertips reach past `position` along the approach axis (m)
  std::array<double, 3> position{};         ///< grasp point (m)
  std::array<double, 4> quaternion_xyzw{};  ///< orientation as sent by the server (unit, x y z w)
  /// Row-major 3x3 rotation from the (normalised) quaternion; its columns are the approach, closing
  /// and height axes.
  std::array<double, 9> rotation{};
  /// Row-major 4x4 homogeneous pose [rotation | position; 0 0 0 1].
  std::array<double, 16> pose{};
  int object_id = -1;         ///< -1 = unknown
  std::int64_t track_id = 0;  ///< stable id across a tracked stream; 0 = untracked
  std::int64_t age = 0;       ///< frames this track has been seen; 0 = untracked

  std::array<double, 3> approach() const { return {rotation[0], rotation[3], rotation[6]}; }
  std::array<double, 3> closing() const { return {rotation[1], rotation[4], rotation[7]}; }
};

/// The answer for one frame.
struct Detection {
  std::string request_id;
  std::string model_id;
  std::string frame_id;
  double stamp = 0.0;
  std::vector<Grasp> grasps;  ///< in frame_id, by descending score
  std::string base_frame_id;  ///< set when Frame::camera_to_base was given
  std::vector<Grasp> grasps_base;  ///< the same grasps in base_frame_id
  std::map<std::string, double> timings_ms;  ///< decode, queue, preprocess, network, total, ...
  std::vector<std::string> warnings;
  /// Streams only: frames superseded by this one, on the client (replaced before they were sent)
  /// or on the server (replaced while queued).
  std::vector<std::string> dropped_request_ids;
  std::string applied_options_json;  ///< the options the server applied, as JSON
};

/// GetModelInfo.
struct ModelInfo {
  std::string model_id;
  std::string variant;
  std::uint32_t input_width = 0;
  std::uint32_t input_height = 0;
  std::uint32_t max_batch_size = 0;
  std::uint64_t max_request_bytes = 0;
  std::string info_json;  ///< the detector's full info(): config, model card
};

/// Rotation matrix (row-major) of a quaternion (x, y, z, w), normalised first; identity for a zero one.
std::array<double, 9> quaternion_to_rotation(const std::array<double, 4>& xyzw);

}  // namespace e3grasp
