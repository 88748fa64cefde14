// Examples only: flag parsing and file loading shared by e3grasp_probe and e3grasp_detect.
#pragma once

#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <map>
#include <sstream>
#include <string>

#include "e3grasp/client.hpp"
#include "png_io.hpp"

namespace e3grasp::examples {

/// --name value pairs (and bare --flag as "1").
inline std::map<std::string, std::string> parse_flags(int argc, char** argv) {
  std::map<std::string, std::string> flags;
  for (int i = 1; i < argc; ++i) {
    std::string key = argv[i];
    if (key.rfind("--", 0) != 0) continue;
    key = key.substr(2);
    if (i + 1 < argc && std::string(argv[i + 1]).rfind("--", 0) != 0) {
      flags[key] = argv[++i];
    } else {
      flags[key] = "1";
    }
  }
  return flags;
}

inline std::string read_text(const std::string& path) {
  std::ifstream file(path);
  std::stringstream buffer;
  buffer << file.rdbuf();
  return buffer.str();
}

/// ClientOptions from --api-key (or E3GRASP_API_KEY), --ca PEM file, --tls, --timeout-s.
inline ClientOptions client_options(const std::map<std::string, std::string>& flags) {
  ClientOptions options;
  if (flags.count("api-key")) {
    options.api_key = flags.at("api-key");
  } else if (const char* key = std::getenv("E3GRASP_API_KEY")) {
    options.api_key = key;
  }
  if (flags.count("ca")) options.root_certificates_pem = read_text(flags.at("ca"));
  if (flags.count("tls")) options.tls = true;
  if (flags.count("timeout-s")) options.timeout_s = std::atof(flags.at("timeout-s").c_str());
  return options;
}

/// Decoded sample files kept alive for the Frame that views them.
struct LoadedFrame {
  Image rgb;
  Image depth;
  Frame frame;
};

/// Reads --rgb (8-bit RGB PNG), --depth (16-bit PNG) and --intrinsics (JSON); false with `error`.
inline bool load_frame(const std::map<std::string, std::string>& flags, LoadedFrame* out, std::string* error) {
  for (const char* key : {"rgb", "depth", "intrinsics"}) {
    if (!flags.count(key)) {
      *error = std::string("--") + key + " is required";
      return false;
    }
  }
  auto rgb = read_png(flags.at("rgb"), error);
  if (!rgb) return false;
  auto depth = read_png(flags.at("depth"), error);
  if (!depth) return false;
  if (rgb->channels != 3 || depth->channels != 1) {
    *error = "--rgb must be an RGB PNG and --depth a 16-bit grey PNG";
    return false;
  }
  out->rgb = std::move(*rgb);
  out->depth = std::move(*depth);
  Intrinsics k;
  double depth_scale = 0.001;
  if (!read_intrinsics(flags.at("intrinsics"), &k, &depth_scale, error)) return false;
  out->frame = Frame::rgbd(out->rgb.rgb.data(), out->depth.grey16.data(), out->rgb.width, out->rgb.height, k,
                           depth_scale);
  out->frame.depth.width = out->depth.width;  // a size mismatch is reported by the client, naming the field
  out->frame.depth.height = out->depth.height;
  return true;
}

}  // namespace e3grasp::examples
