// e3grasp_probe: is the server up, which model does it serve, how long does a frame take?
//
//   e3grasp_probe --target 127.0.0.1:50051 [--api-key K] [--ca cert.pem] [--tls]
//                 [--rgb rgb.png --depth depth.png --intrinsics intrinsics.json --count 5]
//
// Prints one JSON object; exit code 0 when the server is ready (and every detect succeeded), else 1.
#include <algorithm>
#include <chrono>
#include <cstdio>
#include <vector>

#include "cli_common.hpp"

int main(int argc, char** argv) {
  auto flags = e3grasp::examples::parse_flags(argc, argv);
  const std::string target = flags.count("target") ? flags["target"] : "127.0.0.1:50051";
  e3grasp::GraspClient client(target, e3grasp::examples::client_options(flags));
  const std::string live = client.health("");
  const bool ready = client.is_ready();
  std::printf("{\"target\": \"%s\", \"client_version\": \"%s\", \"live\": \"%s\", \"ready\": %s", target.c_str(),
              e3grasp::version(), live.c_str(), ready ? "true" : "false");
  bool ok = ready;
  if (auto info = client.model_info(); info.ok()) {
    std::printf(", \"model_id\": \"%s\", \"input\": [%u, %u]", info->model_id.c_str(), info->input_width,
                info->input_height);
  } else {
    std::printf(", \"model_info_error\": \"%s\"", info.status().code_name());
  }
  if (flags.count("rgb")) {
    e3grasp::examples::LoadedFrame loaded;
    std::string error;
    if (!e3grasp::examples::load_frame(flags, &loaded, &error)) {
      std::printf("}\n");
      std::fprintf(stderr, "e3grasp_probe: %s\n", error.c_str());
      return 2;
    }
    const int count = flags.count("count") ? std::max(1, std::atoi(flags["count"].c_str())) : 5;
    std::vector<double> ms;
    std::size_t grasps = 0;
    for (int i = 0; i < count; ++i) {
      const auto start = std::chrono::steady_clock::now();
      auto result = client.detect(loaded.frame);
      ms.push_back(std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - start).count());
      if (!result.ok()) {
        std::printf(", \"detect_error\": \"%s\"", result.status().to_string().c_str());
        ok = false;
        break;
      }
      grasps = result->grasps.size();
    }
    std::sort(ms.begin(), ms.end());
    std::printf(", \"detects\": %zu, \"grasps\": %zu, \"latency_ms_p50\": %.3f, \"latency_ms_max\": %.3f",
                ms.size(), grasps, ms[ms.size() / 2], ms.back());
  }
  std::printf("}\n");
  return ok ? 0 : 1;
}
