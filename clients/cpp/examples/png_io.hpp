// Examples only: PNG files to raw buffers (libpng) and a tiny reader for intrinsics.json.
// The library itself never decodes images; it takes raw pixel buffers.
#pragma once

#include <cstdint>
#include <optional>
#include <string>
#include <vector>

#include "e3grasp/types.hpp"

namespace e3grasp::examples {

/// A decoded PNG: 8-bit RGB (channels 3) or 16-bit grey (channels 1, host order).
struct Image {
  int width = 0;
  int height = 0;
  int channels = 0;
  int bit_depth = 0;
  std::vector<std::uint8_t> rgb;     // channels 3, bit_depth 8
  std::vector<std::uint16_t> grey16;  // channels 1, bit_depth 16
};

/// Reads an 8-bit RGB(A) or 16-bit grey PNG; an empty optional (with `error` set) otherwise.
std::optional<Image> read_png(const std::string& path, std::string* error);

/// fx, fy, cx, cy (and depth_scale when present) from a flat JSON object such as
/// samples/scene_0000/intrinsics.json; false with `error` set when a key is missing.
bool read_intrinsics(const std::string& path, Intrinsics* out, double* depth_scale, std::string* error);

}  // namespace e3grasp::examples
