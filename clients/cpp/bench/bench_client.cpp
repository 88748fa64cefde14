// e3grasp_bench: C++ client costs for one RGB-D frame, as JSON on stdout.
//
//   e3grasp_bench [--target HOST:PORT] [--width 1280 --height 720] [--iterations 30] [--warmup 2]
//                 [--rgb-raw rgb.bin --depth-raw depth.bin] [--intrinsics fx,fy,cx,cy] [--top-k 50]
//                 [--zero-copy 0|1]
//
// * build_us: building the request bytes alone (no network), per way of building them:
//   `zero_copy` (what detect() does: header by protobuf, pixels as slices of the caller's buffers),
//   `copy_into_slices` (ClientOptions::zero_copy = false: one memcpy per image), and
//   `protobuf_copy` (set_rgb/set_depth on the message, then serialise, as generated stubs do).
// * round_trip_ms (with --target): GraspClient::detect and one-frame-in-flight GraspStream round
//   trips, each list in call order (benchmarks/bench_cpp_client.py computes the statistics).
// Without raw files the frame is a synthetic tabletop.
#include <algorithm>
#include <chrono>
#include <condition_variable>
#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <map>
#include <mutex>
#include <string>
#include <vector>

#include "e3grasp/client.hpp"
#include "wire.hpp"

namespace {

using Clock = std::chrono::steady_clock;

double since_us(Clock::time_point t) { return std::chrono::duration<double, std::micro>(Clock::now() - t).count(); }

double median(std::vector<double> v) {
  std::sort(v.begin(), v.end());
  return v.empty() ? 0.0 : v[v.size() / 2];
}

void print_list(const char* name, const std::vector<double>& values, bool last) {
  std::printf("    \"%s\": [", name);
  for (std::size_t i = 0; i < values.size(); ++i) std::printf("%s%.4f", i ? ", " : "", values[i]);
  std::printf("]%s\n", last ? "" : ",");
}

bool read_raw(const std::string& path, void* out, std::size_t bytes) {
  std::ifstream file(path, std::ios::binary);
  file.read(static_cast<char*>(out), static_cast<std::streamsize>(bytes));
  return static_cast<std::size_t>(file.gcount()) == bytes;
}

}  // namespace

int main(int argc, char** argv) {
  std::map<std::string, std::string> flags;
  for (int i = 1; i + 1 < argc; i += 2) flags[std::string(argv[i]).substr(2)] = argv[i + 1];
  auto flag = [&](const char* key, const char* fallback) { return flags.count(key) ? flags[key] : std::string(fallback); };
  const int width = std::atoi(flag("width", "1280").c_str());
  const int height = std::atoi(flag("height", "720").c_str());
  const int iterations = std::max(1, std::atoi(flag("iterations", "30").c_str()));
  const int warmup = std::max(0, std::atoi(flag("warmup", "2").c_str()));
  const std::size_t pixels = static_cast<std::size_t>(width) * height;

  std::vector<std::uint8_t> rgb(pixels * 3, 90);
  std::vector<std::uint16_t> depth(pixels, 700);
  if (flags.count("rgb-raw")) {
    if (!read_raw(flags["rgb-raw"], rgb.data(), rgb.size()) ||
        !read_raw(flags["depth-raw"], depth.data(), depth.size() * 2)) {
      std::fprintf(stderr, "e3grasp_bench: raw files do not hold %dx%d RGB8 + uint16 depth\n", width, height);
      return 2;
    }
  } else {
    for (int y = height / 3; y < height * 2 / 3; ++y) {
      for (int x = width / 3; x < width / 2; ++x) depth[static_cast<std::size_t>(y) * width + x] = 620;
    }
  }
  e3grasp::Intrinsics k{width * 0.71, width * 0.71, width / 2.0, height / 2.0};
  if (flags.count("intrinsics")) {
    std::sscanf(flags["intrinsics"].c_str(), "%lf,%lf,%lf,%lf", &k.fx, &k.fy, &k.cx, &k.cy);
  }
  const e3grasp::Frame frame = e3grasp::Frame::rgbd(rgb.data(), depth.data(), width, height, k);
  e3grasp::DetectOptions options;
  options.max_grasps = static_cast<std::uint32_t>(std::atoi(flag("top-k", "50").c_str()));

  // ------------------------------------------------ request building alone
  std::map<std::string, std::vector<double>> build;
  std::size_t request_bytes = 0;
  for (int i = 0; i < warmup + iterations; ++i) {
    {
      auto t = Clock::now();
      e3grasp::detail::PixelPins pins;
      {
        const auto header = e3grasp::detail::request_header(frame, options, "bench");
        const grpc::ByteBuffer b = e3grasp::detail::request_buffer(header, frame, &pins);
        request_bytes = b.Length();
      }
      pins.wait();
      if (i >= warmup) build["zero_copy"].push_back(since_us(t));
    }
    {
      auto t = Clock::now();
      {
        const auto header = e3grasp::detail::request_header(frame, options, "bench");
        const grpc::ByteBuffer b = e3grasp::detail::request_buffer(header, frame, nullptr);
      }
      if (i >= warmup) build["copy_into_slices"].push_back(since_us(t));
    }
    {
      auto t = Clock::now();
      {
        const auto header = e3grasp::detail::request_header(frame, options, "bench");
        const grpc::ByteBuffer b = e3grasp::detail::request_buffer_protobuf_copy(header, frame);
      }
      if (i >= warmup) build["protobuf_copy"].push_back(since_us(t));
    }
  }

  std::printf("{\n  \"client\": \"cpp\",\n  \"version\": \"%s\",\n  \"frame\": [%d, %d],\n  \"request_bytes\": %zu,\n",
              e3grasp::version(), width, height, request_bytes);
  std::printf("  \"build_us_p50\": {\"zero_copy\": %.2f, \"copy_into_slices\": %.2f, \"protobuf_copy\": %.2f}",
              median(build["zero_copy"]), median(build["copy_into_slices"]), median(build["protobuf_copy"]));

  // ------------------------------------------------ round trips
  if (flags.count("target")) {
    e3grasp::ClientOptions client_options;
    client_options.timeout_s = 300;
    client_options.retry.max_attempts = 1;
    client_options.zero_copy = flag("zero-copy", "1") != "0";
    e3grasp::GraspClient client(flags["target"], client_options);
    std::vector<double> unary, stream_ms;
    for (int i = 0; i < warmup + iterations; ++i) {
      const auto t = Clock::now();
      auto r = client.detect(frame, options);
      if (!r.ok()) {
        std::fprintf(stderr, "e3grasp_bench: detect failed: %s\n", r.status().to_string().c_str());
        return 1;
      }
      if (i >= warmup) unary.push_back(since_us(t) / 1000.0);
    }
    std::mutex mutex;
    std::condition_variable cv;
    std::size_t answers = 0;
    bool failed = false;
    auto stream = client.stream([&](e3grasp::Result<e3grasp::Detection> r) {
      std::lock_guard<std::mutex> lock(mutex);
      failed = failed || !r.ok();
      ++answers;
      cv.notify_all();
    });
    if (!stream.ok()) return 1;
    for (int i = 0; i < warmup + iterations; ++i) {
      const auto t = Clock::now();
      if (!stream.value()->write(frame, options).ok()) return 1;
      std::unique_lock<std::mutex> lock(mutex);
      cv.wait(lock, [&] { return answers > static_cast<std::size_t>(i); });
      if (i >= warmup) stream_ms.push_back(since_us(t) / 1000.0);
    }
    const auto final_status = stream.value()->finish();
    if (failed || !final_status.ok()) {
      std::fprintf(stderr, "e3grasp_bench: stream failed: %s\n", final_status.to_string().c_str());
      return 1;
    }
    std::printf(",\n  \"round_trip_ms\": {\n");
    print_list("unary", unary, false);
    print_list("stream", stream_ms, true);
    std::printf("  }");
  }
  std::printf(",\n  \"build_us\": {\n");
  print_list("zero_copy", build["zero_copy"], false);
  print_list("copy_into_slices", build["copy_into_slices"], false);
  print_list("protobuf_copy", build["protobuf_copy"], true);
  std::printf("  }\n}\n");
  return 0;
}
