// e3grasp_detect: one RGB-D frame from PNG files to grasps as JSON on stdout.
//
//   e3grasp_detect --target 127.0.0.1:50051 --rgb rgb.png --depth depth.png \
//                  --intrinsics intrinsics.json [--top-k 10] [--min-score 0.2] [--stream]
//                  [--api-key K] [--ca cert.pem] [--timeout-s 10]
//
// --stream sends the frame over DetectStream instead of Detect. Exit codes (as the Python CLI):
// 0 ok, 1 server or transport error, 2 bad input.
#include <condition_variable>
#include <cstdio>
#include <mutex>
#include <optional>

#include "cli_common.hpp"

namespace {

void print_grasp(const e3grasp::Grasp& g, bool last) {
  std::printf(
      "    {\"score\": %.9g, \"width\": %.9g, \"height\": %.9g, \"depth\": %.9g, \"position\": [%.17g, %.17g, "
      "%.17g], \"quaternion_xyzw\": [%.17g, %.17g, %.17g, %.17g], \"object_id\": %d, \"track_id\": %lld, "
      "\"age\": %lld}%s\n",
      g.score, g.width, g.height, g.depth, g.position[0], g.position[1], g.position[2], g.quaternion_xyzw[0],
      g.quaternion_xyzw[1], g.quaternion_xyzw[2], g.quaternion_xyzw[3], g.object_id,
      static_cast<long long>(g.track_id), static_cast<long long>(g.age), last ? "" : ",");
}

int fail(const e3grasp::Status& status) {
  std::fprintf(stderr, "e3grasp_detect: %s\n", status.to_string().c_str());
  return status.code() == e3grasp::StatusCode::kInvalidArgument && status.attempts() == 0 ? 2 : 1;
}

}  // namespace

int main(int argc, char** argv) {
  auto flags = e3grasp::examples::parse_flags(argc, argv);
  e3grasp::examples::LoadedFrame loaded;
  std::string error;
  if (!e3grasp::examples::load_frame(flags, &loaded, &error)) {
    std::fprintf(stderr, "e3grasp_detect: %s\n", error.c_str());
    return 2;
  }
  e3grasp::DetectOptions options;
  if (flags.count("top-k")) options.max_grasps = static_cast<std::uint32_t>(std::atoi(flags["top-k"].c_str()));
  if (flags.count("min-score")) options.min_score = std::atof(flags["min-score"].c_str());
  const std::string target = flags.count("target") ? flags["target"] : "127.0.0.1:50051";
  e3grasp::GraspClient client(target, e3grasp::examples::client_options(flags));

  std::optional<e3grasp::Result<e3grasp::Detection>> result;
  if (flags.count("stream")) {
    std::mutex mutex;
    std::condition_variable answered;
    auto stream = client.stream([&](e3grasp::Result<e3grasp::Detection> r) {
      std::lock_guard<std::mutex> lock(mutex);
      result.emplace(std::move(r));
      answered.notify_one();
    });
    if (!stream.ok()) return fail(stream.status());
    if (auto s = stream.value()->write(loaded.frame, options); !s.ok()) return fail(s);
    const auto final_status = stream.value()->finish();
    if (!result) return fail(final_status.ok() ? e3grasp::Status(e3grasp::StatusCode::kUnknown, "no answer")
                                               : final_status);
  } else {
    result.emplace(client.detect(loaded.frame, options));
  }
  if (!result->ok()) return fail(result->status());
  const e3grasp::Detection& d = result->value();
  std::printf("{\n  \"model_id\": \"%s\",\n  \"request_id\": \"%s\",\n  \"frame_id\": \"%s\",\n  \"grasps\": [\n",
              d.model_id.c_str(), d.request_id.c_str(), d.frame_id.c_str());
  for (std::size_t i = 0; i < d.grasps.size(); ++i) print_grasp(d.grasps[i], i + 1 == d.grasps.size());
  std::printf("  ],\n  \"timings_ms\": {");
  bool first = true;
  for (const auto& [name, ms] : d.timings_ms) {
    std::printf("%s\"%s\": %.3f", first ? "" : ", ", name.c_str(), ms);
    first = false;
  }
  std::printf("}\n}\n");
  return 0;
}
