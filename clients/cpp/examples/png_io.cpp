// Examples only: PNG decoding with libpng's simplified API, intrinsics from a flat JSON object.
#include "png_io.hpp"

#include <png.h>

#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <sstream>

namespace e3grasp::examples {

namespace {
struct PngReader {
  FILE* file = nullptr;
  png_structp png = nullptr;
  png_infop info = nullptr;
  ~PngReader() {
    if (png != nullptr) png_destroy_read_struct(&png, info != nullptr ? &info : nullptr, nullptr);
    if (file != nullptr) std::fclose(file);
  }
};
}  // namespace

// libpng's classic API with only lossless transforms (palette/grey expansion, alpha strip, byte
// swap), so the pixels are exactly what OpenCV's IMREAD_UNCHANGED gives (no gamma handling).
std::optional<Image> read_png(const std::string& path, std::string* error) {
  PngReader r;
  r.file = std::fopen(path.c_str(), "rb");
  if (r.file == nullptr) {
    *error = path + ": cannot open";
    return std::nullopt;
  }
  r.png = png_create_read_struct(PNG_LIBPNG_VER_STRING, nullptr, nullptr, nullptr);
  r.info = r.png != nullptr ? png_create_info_struct(r.png) : nullptr;
  if (r.info == nullptr) {
    *error = path + ": libpng init failed";
    return std::nullopt;
  }
  Image out;
  std::vector<png_bytep> rows;
  if (setjmp(png_jmpbuf(r.png))) {
    *error = path + ": not a readable PNG";
    return std::nullopt;
  }
  png_init_io(r.png, r.file);
  png_read_info(r.png, r.info);
  const int color = png_get_color_type(r.png, r.info);
  const int bits = png_get_bit_depth(r.png, r.info);
  out.width = static_cast<int>(png_get_image_width(r.png, r.info));
  out.height = static_cast<int>(png_get_image_height(r.png, r.info));
  if (color == PNG_COLOR_TYPE_GRAY && bits == 16) {
    out.channels = 1;
    out.bit_depth = 16;
    png_set_swap(r.png);  // PNG stores 16-bit samples big-endian
    out.grey16.resize(static_cast<std::size_t>(out.width) * out.height);
    for (int y = 0; y < out.height; ++y) rows.push_back(reinterpret_cast<png_bytep>(&out.grey16[y * out.width]));
  } else {
    if (bits == 16) png_set_strip_16(r.png);
    if (color == PNG_COLOR_TYPE_PALETTE) png_set_palette_to_rgb(r.png);
    if (color == PNG_COLOR_TYPE_GRAY || color == PNG_COLOR_TYPE_GRAY_ALPHA) png_set_gray_to_rgb(r.png);
    if (bits < 8) png_set_packing(r.png);
    if (color & PNG_COLOR_MASK_ALPHA) png_set_strip_alpha(r.png);
    if (png_get_valid(r.png, r.info, PNG_INFO_tRNS)) png_set_strip_alpha(r.png);
    out.channels = 3;
    out.bit_depth = 8;
    out.rgb.resize(static_cast<std::size_t>(out.width) * out.height * 3);
    for (int y = 0; y < out.height; ++y) rows.push_back(&out.rgb[static_cast<std::size_t>(y) * out.width * 3]);
  }
  png_read_update_info(r.png, r.info);
  const std::size_t expected = static_cast<std::size_t>(out.width) * (out.channels == 3 ? 3 : 2);
  if (png_get_rowbytes(r.png, r.info) != expected) {
    *error = path + ": unsupported PNG layout (need 8-bit RGB or 16-bit grey)";
    return std::nullopt;
  }
  png_read_image(r.png, rows.data());
  png_read_end(r.png, nullptr);
  return out;
}

namespace {
std::optional<double> number_after(const std::string& text, const std::string& key) {
  const auto at = text.find("\"" + key + "\"");
  if (at == std::string::npos) return std::nullopt;
  const auto colon = text.find(':', at);
  if (colon == std::string::npos) return std::nullopt;
  const char* start = text.c_str() + colon + 1;
  char* end = nullptr;
  const double value = std::strtod(start, &end);
  if (end == start) return std::nullopt;
  return value;
}
}  // namespace

bool read_intrinsics(const std::string& path, Intrinsics* out, double* depth_scale, std::string* error) {
  std::ifstream file(path);
  if (!file) {
    *error = path + ": cannot open";
    return false;
  }
  std::stringstream buffer;
  buffer << file.rdbuf();
  const std::string text = buffer.str();
  double* fields[] = {&out->fx, &out->fy, &out->cx, &out->cy};
  const char* names[] = {"fx", "fy", "cx", "cy"};
  for (int i = 0; i < 4; ++i) {
    auto value = number_after(text, names[i]);
    if (!value) {
      *error = path + ": intrinsics." + names[i] + " is missing (fx, fy, cx, cy are required)";
      return false;
    }
    *fields[i] = *value;
  }
  if (auto scale = number_after(text, "depth_scale")) *depth_scale = *scale;
  return true;
}

}  // namespace e3grasp::examples
