// C++ client tests against real `e3grasp serve` processes (started by serve_fixture.py).
//
//   e3grasp_client_tests <case> [STATE_DIR]
//
// Each case is one ctest test. STATE_DIR/servers.env names the servers; STATE_DIR/reference.txt holds
// the Python client's grasps for samples/scene_0000 (unary and stream).
#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <condition_variable>
#include <cstdio>
#include <cstring>
#include <fstream>
#include <functional>
#include <limits>
#include <map>
#include <mutex>
#include <set>
#include <sstream>
#include <string>
#include <thread>
#include <vector>

#include <netinet/in.h>
#include <sys/socket.h>
#include <unistd.h>

#include "e3grasp/client.hpp"
#include "png_io.hpp"

namespace {

using e3grasp::Detection;
using e3grasp::Frame;
using e3grasp::Result;
using e3grasp::Status;
using e3grasp::StatusCode;

int g_failures = 0;

#define CHECK(cond)                                                      \
  do {                                                                   \
    if (!(cond)) {                                                       \
      std::fprintf(stderr, "%s:%d: CHECK failed: %s\n", __FILE__, __LINE__, #cond); \
      ++g_failures;                                                      \
    }                                                                    \
  } while (0)

#define CHECK_MSG(cond, ...)                                             \
  do {                                                                   \
    if (!(cond)) {                                                       \
      std::fprintf(stderr, "%s:%d: CHECK failed: %s: ", __FILE__, __LINE__, #cond); \
      std::fprintf(stderr, __VA_ARGS__);                                 \
      std::fprintf(stderr, "\n");                                        \
      ++g_failures;                                                      \
    }                                                                    \
  } while (0)

#define REQUIRE(cond)                                                    \
  do {                                                                   \
    if (!(cond)) {                                                       \
      std::fprintf(stderr, "%s:%d: REQUIRE failed: %s\n", __FILE__, __LINE__, #cond); \
      return 1;                                                          \
    }                                                                    \
  } while (0)

std::map<std::string, std::string> g_env;

std::string env(const std::string& key) {
  auto it = g_env.find(key);
  if (it == g_env.end()) {
    std::fprintf(stderr, "servers.env has no %s\n", key.c_str());
    std::exit(1);
  }
  return it->second;
}

bool load_env(const std::string& state) {
  std::ifstream file(state + "/servers.env");
  if (!file) return false;
  std::string line;
  while (std::getline(file, line)) {
    const auto eq = line.find('=');
    if (eq != std::string::npos) g_env[line.substr(0, eq)] = line.substr(eq + 1);
  }
  return true;
}

std::string read_file(const std::string& path) {
  std::ifstream file(path);
  std::stringstream buffer;
  buffer << file.rdbuf();
  return buffer.str();
}

e3grasp::ClientOptions secure_options() {
  e3grasp::ClientOptions options;
  options.api_key = env("api_key");
  options.root_certificates_pem = read_file(env("ca_file"));
  return options;
}

// --------------------------------------------------------------------- frames
struct Sample {
  e3grasp::examples::Image rgb, depth;
  Frame frame;
};

bool load_sample(Sample* s) {
  const std::string dir = env("sample_dir");
  std::string error;
  auto rgb = e3grasp::examples::read_png(dir + "/rgb.png", &error);
  auto depth = e3grasp::examples::read_png(dir + "/depth.png", &error);
  e3grasp::Intrinsics k;
  double scale = 0.001;
  if (!rgb || !depth || !e3grasp::examples::read_intrinsics(dir + "/intrinsics.json", &k, &scale, &error)) {
    std::fprintf(stderr, "sample: %s\n", error.c_str());
    return false;
  }
  s->rgb = std::move(*rgb);
  s->depth = std::move(*depth);
  s->frame = Frame::rgbd(s->rgb.rgb.data(), s->depth.grey16.data(), s->rgb.width, s->rgb.height, k, scale);
  return true;
}

// A small synthetic table with a box (for the secure server's 160x96 random-init network).
struct Synthetic {
  std::vector<std::uint8_t> rgb;
  std::vector<std::uint16_t> depth;
  Frame frame;
  explicit Synthetic(int w = 160, int h = 96) : rgb(static_cast<std::size_t>(w) * h * 3, 90), depth(w * h, 700) {
    for (int y = h / 3; y < h * 2 / 3; ++y) {
      for (int x = w / 3; x < w / 2; ++x) {
        depth[y * w + x] = 620;
        rgb[(y * w + x) * 3] = 200;
      }
    }
    frame = Frame::rgbd(rgb.data(), depth.data(), w, h, {w * 0.9, w * 0.9, w / 2.0, h / 2.0});
  }
};

// --------------------------------------------------------------------- reference
struct RefGrasp {
  std::vector<double> v;  // score width height depth t(3) q(4) R(9) pose(16)
  int object_id = -1;
};

std::map<std::string, std::vector<RefGrasp>> load_reference() {
  std::map<std::string, std::vector<RefGrasp>> out;
  std::ifstream file(env("reference"));
  std::string mode;
  int n = 0;
  while (file >> mode >> n) {
    auto& list = out[mode];
    for (int i = 0; i < n; ++i) {
      RefGrasp g;
      g.v.resize(36);
      for (double& x : g.v) file >> x;
      file >> g.object_id;
      list.push_back(g);
    }
  }
  return out;
}

double max_abs_diff(const double* a, const double* b, int n) {
  double worst = 0;
  for (int i = 0; i < n; ++i) worst = std::max(worst, std::abs(a[i] - b[i]));
  return worst;
}

// Scores within 1e-6; positions, rotations, poses and quaternions (up to sign) within 1e-9.
void compare(const std::vector<e3grasp::Grasp>& got, const std::vector<RefGrasp>& want, const char* what) {
  CHECK_MSG(got.size() == want.size(), "%s: %zu grasps, Python had %zu", what, got.size(), want.size());
  double score = 0, pose = 0;
  for (std::size_t i = 0; i < std::min(got.size(), want.size()); ++i) {
    const auto& g = got[i];
    const auto& r = want[i].v;
    score = std::max(score, std::abs(g.score - r[0]));
    CHECK(std::abs(g.width - r[1]) <= 1e-6 && std::abs(g.height - r[2]) <= 1e-6 && std::abs(g.depth - r[3]) <= 1e-6);
    pose = std::max(pose, max_abs_diff(g.position.data(), &r[4], 3));
    const double q_same = max_abs_diff(g.quaternion_xyzw.data(), &r[7], 4);
    double q_flip = 0;
    for (int k = 0; k < 4; ++k) q_flip = std::max(q_flip, std::abs(g.quaternion_xyzw[k] + r[7 + k]));
    pose = std::max(pose, std::min(q_same, q_flip));
    pose = std::max(pose, max_abs_diff(g.rotation.data(), &r[11], 9));
    pose = std::max(pose, max_abs_diff(g.pose.data(), &r[20], 16));
    CHECK(g.object_id == want[i].object_id);
  }
  std::printf("%s: %zu grasps, max |score diff| %.3g, max |pose diff| %.3g\n", what, got.size(), score, pose);
  CHECK_MSG(score <= 1e-6, "%s: score diff %.3g", what, score);
  CHECK_MSG(pose <= 1e-9, "%s: pose diff %.3g", what, pose);
}

// Collects stream results and waits for them.
struct Collector {
  std::mutex mutex;
  std::condition_variable cv;
  std::vector<Result<Detection>> results;
  e3grasp::ResultCallback callback() {
    return [this](Result<Detection> r) {
      std::lock_guard<std::mutex> lock(mutex);
      results.push_back(std::move(r));
      cv.notify_all();
    };
  }
  bool wait_for(std::size_t n, double seconds) {
    std::unique_lock<std::mutex> lock(mutex);
    return cv.wait_for(lock, std::chrono::duration<double>(seconds), [&] { return results.size() >= n; });
  }
};

void check_invalid(const Status& s, const std::string& field) {
  CHECK_MSG(s.code() == StatusCode::kInvalidArgument, "want INVALID_ARGUMENT for %s, got %s", field.c_str(),
            s.to_string().c_str());
  CHECK_MSG(s.field() == field, "want field %s, got '%s' (%s)", field.c_str(), s.field().c_str(),
            s.to_string().c_str());
  CHECK_MSG(s.message().find(field) != std::string::npos, "message should name %s: %s", field.c_str(),
            s.message().c_str());
  CHECK(s.attempts() == 0);  // refused before sending
}

int free_port() {
  const int fd = ::socket(AF_INET, SOCK_STREAM, 0);
  sockaddr_in addr{};
  addr.sin_family = AF_INET;
  addr.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  addr.sin_port = 0;
  socklen_t len = sizeof(addr);
  ::bind(fd, reinterpret_cast<sockaddr*>(&addr), sizeof(addr));
  ::getsockname(fd, reinterpret_cast<sockaddr*>(&addr), &len);
  ::close(fd);
  return ntohs(addr.sin_port);
}

double seconds_since(std::chrono::steady_clock::time_point t) {
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - t).count();
}

// ===================================================================== cases
int test_parity() {
  Sample sample;
  REQUIRE(load_sample(&sample));
  auto reference = load_reference();
  REQUIRE(!reference["unary"].empty());
  e3grasp::GraspClient client(env("plain_target"));

  auto unary = client.detect(sample.frame);
  REQUIRE(unary.ok());
  compare(unary->grasps, reference["unary"], "unary vs Python unary");

  // Stream: one frame at a time (each written after the previous answer), so none is dropped.
  Collector collector;
  auto stream = client.stream(collector.callback());
  REQUIRE(stream.ok());
  for (int i = 0; i < 3; ++i) {
    REQUIRE(stream.value()->write(sample.frame).ok());
    REQUIRE(collector.wait_for(static_cast<std::size_t>(i + 1), 30));
  }
  const Status final_status = stream.value()->finish();
  CHECK_MSG(final_status.ok(), "%s", final_status.to_string().c_str());
  REQUIRE(collector.results.size() == 3);
  for (int i = 0; i < 3; ++i) {
    auto& r = collector.results[static_cast<std::size_t>(i)];
    REQUIRE(r.ok());
    CHECK(r->request_id == std::to_string(i));  // numbered like the Python client
    compare(r->grasps, reference["stream"], "stream vs Python stream");
  }
  const auto stats = stream.value()->stats();
  CHECK(stats.written == 3 && stats.sent == 3 && stats.results == 3 && stats.replaced == 0);
  return 0;
}

// Padded rows (a stride larger than width * bpp) and the copying path give the same grasps.
int test_padded_stride() {
  Sample sample;
  REQUIRE(load_sample(&sample));
  auto reference = load_reference();
  const int w = sample.rgb.width, h = sample.rgb.height;
  const std::size_t rgb_stride = static_cast<std::size_t>(w) * 3 + 64, depth_stride = static_cast<std::size_t>(w) * 2 + 6;
  std::vector<std::uint8_t> rgb(rgb_stride * h, 0xAB), depth(depth_stride * h, 0xCD);
  for (int y = 0; y < h; ++y) {
    std::memcpy(&rgb[y * rgb_stride], &sample.rgb.rgb[static_cast<std::size_t>(y) * w * 3], static_cast<std::size_t>(w) * 3);
    std::memcpy(&depth[y * depth_stride], &sample.depth.grey16[static_cast<std::size_t>(y) * w], static_cast<std::size_t>(w) * 2);
  }
  Frame frame = sample.frame;
  frame.rgb = {rgb.data(), w, h, rgb_stride};
  frame.depth = {depth.data(), e3grasp::DepthType::kUint16, w, h, depth_stride};
  e3grasp::GraspClient client(env("plain_target"));
  auto padded = client.detect(frame);
  REQUIRE(padded.ok());
  compare(padded->grasps, reference["unary"], "padded rows vs Python unary");

  e3grasp::ClientOptions copying;
  copying.zero_copy = false;
  e3grasp::GraspClient copy_client(env("plain_target"), copying);
  auto copied = copy_client.detect(sample.frame);
  REQUIRE(copied.ok());
  compare(copied->grasps, reference["unary"], "zero_copy=false vs Python unary");

  // float32 depth in metres (depth_scale 1) is the same scene.
  std::vector<float> metres(static_cast<std::size_t>(w) * h);
  for (std::size_t i = 0; i < metres.size(); ++i) metres[i] = sample.depth.grey16[i] * 0.001f;
  Frame f32 = sample.frame;
  f32.depth = {metres.data(), e3grasp::DepthType::kFloat32, w, h, 0};
  f32.depth_scale = 1.0;
  auto as_float = client.detect(f32);
  REQUIRE(as_float.ok());
  CHECK(!as_float->grasps.empty());
  return 0;
}

int test_bad_input() {
  Synthetic s;
  // No server is needed: every one of these is refused before anything is sent.
  e3grasp::GraspClient client("127.0.0.1:1");
  auto expect = [&](const Frame& frame, const std::string& field, const e3grasp::DetectOptions& o = {}) {
    auto r = client.detect(frame, o);
    REQUIRE(!r.ok());
    check_invalid(r.status(), field);
    return 0;
  };
  Frame f = s.frame;
  f.rgb.width = 0;
  f.depth.width = 0;
  expect(f, "rgb.width");  // zero-size frame
  f = s.frame;
  f.rgb.height = 0;
  expect(f, "rgb.height");
  f = s.frame;
  f.rgb.stride = 100;  // < 160 * 3
  expect(f, "rgb.stride");
  f = s.frame;
  f.depth.stride = 300;  // < 160 * 2
  expect(f, "depth.stride");
  f = s.frame;
  f.rgb.data = nullptr;
  expect(f, "rgb.data");
  f = s.frame;
  f.depth.width = 80;
  expect(f, "depth");  // not registered with rgb
  f = s.frame;
  f.intrinsics.fx = std::numeric_limits<double>::quiet_NaN();
  expect(f, "intrinsics.fx");
  f = s.frame;
  f.intrinsics.cy = std::numeric_limits<double>::infinity();
  expect(f, "intrinsics.cy");
  f = s.frame;
  f.intrinsics.fy = -1;
  expect(f, "intrinsics.fy");
  f = s.frame;
  f.depth_scale = 0;
  expect(f, "depth_scale");
  f = s.frame;
  f.camera_to_base = std::array<double, 16>{1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 2};
  expect(f, "camera_to_base");
  e3grasp::DetectOptions o;
  o.min_score = std::numeric_limits<double>::quiet_NaN();
  expect(s.frame, "options.min_score", o);
  o = {};
  o.roi = std::array<double, 4>{10, 10, 5, 20};
  expect(s.frame, "options.roi", o);
  o = {};
  std::vector<std::uint8_t> mask(80 * 96, 1);
  o.workspace_mask = e3grasp::MaskView{mask.data(), 80, 96, 0};
  expect(s.frame, "options.workspace_mask", o);

  // The stream's write() checks the same way, and the stream stays usable.
  Collector collector;
  auto stream = client.stream(collector.callback());
  REQUIRE(stream.ok());
  f = s.frame;
  f.rgb.stride = 1;
  check_invalid(stream.value()->write(f), "rgb.stride");
  f = s.frame;
  f.intrinsics.fx = std::numeric_limits<double>::quiet_NaN();
  check_invalid(stream.value()->write(f), "intrinsics.fx");
  stream.value()->cancel();
  CHECK(stream.value()->finish().code() != StatusCode::kOk);
  return 0;
}

int test_server_side_invalid() {
  // A check only the server makes still comes back as INVALID_ARGUMENT naming the field.
  Synthetic s(64, 48);
  e3grasp::GraspClient client(env("plain_target"));
  e3grasp::DetectOptions o;
  o.min_score = 5.0;  // the server requires [0, 1]
  auto r = client.detect(s.frame, o);
  REQUIRE(!r.ok());
  std::printf("server-side refusal: %s\n", r.status().to_string().c_str());
  CHECK(r.status().code() == StatusCode::kInvalidArgument);
  CHECK_MSG(r.status().field().find("min_score") != std::string::npos, "field '%s'", r.status().field().c_str());
  CHECK(r.status().attempts() == 1);  // not retried
  return 0;
}

int test_server_down() {
  const std::string target = "127.0.0.1:" + std::to_string(free_port());  // nothing listens there
  e3grasp::ClientOptions options;
  options.timeout_s = 10;
  options.retry.max_attempts = 3;
  options.retry.backoff_s = 0.02;
  e3grasp::GraspClient client(target, options);
  Synthetic s;
  const auto start = std::chrono::steady_clock::now();
  auto r = client.detect(s.frame);
  const double took = seconds_since(start);
  REQUIRE(!r.ok());
  std::printf("server down: %s in %.3f s\n", r.status().to_string().c_str(), took);
  CHECK(r.status().code() == StatusCode::kUnavailable);
  CHECK(r.status().attempts() == 3);
  CHECK(took < 5.0);
  CHECK(client.health() == "UNREACHABLE");
  CHECK(!client.is_live(0.5));
  CHECK(client.model_info(0.5).status().code() == StatusCode::kUnavailable);

  Collector collector;
  auto stream = client.stream(collector.callback());
  REQUIRE(stream.ok());
  const Status first = stream.value()->write(s.frame);  // queued, or refused once the call has failed
  CHECK_MSG(first.ok() || first.code() == StatusCode::kFailedPrecondition, "%s", first.to_string().c_str());
  const Status final_status = stream.value()->finish();
  std::printf("stream to a down server: %s\n", final_status.to_string().c_str());
  CHECK(final_status.code() == StatusCode::kUnavailable);
  CHECK(!stream.value()->write(s.frame).ok());  // ended
  return 0;
}

int test_deadline() {
  // Every batch of the secure server takes slow_batch_ms; a 300 ms deadline expires first.
  e3grasp::GraspClient client(env("secure_target"), secure_options());
  Synthetic s;
  e3grasp::DetectOptions o;
  o.timeout_s = 0.3;
  const auto start = std::chrono::steady_clock::now();
  auto r = client.detect(s.frame, o);
  const double took = seconds_since(start);
  REQUIRE(!r.ok());
  std::printf("deadline: %s in %.3f s\n", r.status().to_string().c_str(), took);
  CHECK(r.status().code() == StatusCode::kDeadlineExceeded);
  CHECK(r.status().attempts() == 1);  // DEADLINE_EXCEEDED is not retried
  CHECK(took >= 0.25 && took < 0.9);

  // A stream with a deadline ends with DEADLINE_EXCEEDED too.
  Collector collector;
  e3grasp::StreamOptions so;
  so.timeout_s = 0.3;
  auto stream = client.stream(collector.callback(), so);
  REQUIRE(stream.ok());
  CHECK(stream.value()->write(s.frame).ok());
  std::this_thread::sleep_for(std::chrono::milliseconds(500));
  const Status final_status = stream.value()->finish();
  std::printf("stream deadline: %s\n", final_status.to_string().c_str());
  CHECK(final_status.code() == StatusCode::kDeadlineExceeded);
  return 0;
}

int test_secure() {
  Synthetic s;
  e3grasp::GraspClient client(env("secure_target"), secure_options());
  CHECK(client.is_ready());
  auto info = client.model_info();
  REQUIRE(info.ok());
  CHECK(info->model_id.find("random-init") != std::string::npos);
  CHECK(info->input_width == 160 && info->input_height == 96);
  auto r = client.detect(s.frame);
  CHECK_MSG(r.ok(), "%s", r.status().to_string().c_str());

  // "grpcs://" implies TLS as in the Python client.
  e3grasp::ClientOptions no_tls_flag = secure_options();
  e3grasp::GraspClient prefixed("grpcs://" + env("secure_target"), no_tls_flag);
  CHECK(prefixed.is_ready());

  e3grasp::ClientOptions no_key = secure_options();
  no_key.api_key.clear();
  e3grasp::GraspClient keyless(env("secure_target"), no_key);
  auto refused = keyless.detect(s.frame);
  REQUIRE(!refused.ok());
  std::printf("without the API key: %s\n", refused.status().to_string().c_str());
  CHECK(refused.status().code() == StatusCode::kUnauthenticated);

  // A stream the server ends on its own: write() fails soon after, finish() tells why.
  Collector collector;
  auto stream = keyless.stream(collector.callback());
  REQUIRE(stream.ok());
  Status write_status;
  for (int i = 0; i < 100 && write_status.ok(); ++i) {
    write_status = stream.value()->write(s.frame);
    std::this_thread::sleep_for(std::chrono::milliseconds(50));
  }
  CHECK_MSG(write_status.code() == StatusCode::kFailedPrecondition, "%s", write_status.to_string().c_str());
  const Status ended = stream.value()->finish();
  std::printf("stream without the API key: %s\n", ended.to_string().c_str());
  CHECK(ended.code() == StatusCode::kUnauthenticated);

  e3grasp::ClientOptions wrong_ca;
  wrong_ca.api_key = env("api_key");
  wrong_ca.retry.max_attempts = 1;
  wrong_ca.tls = true;  // system roots do not trust the self-signed certificate
  e3grasp::GraspClient untrusted(env("secure_target"), wrong_ca);
  CHECK(untrusted.detect(s.frame).status().code() == StatusCode::kUnavailable);
  return 0;
}

int test_health() {
  e3grasp::GraspClient client(env("plain_target"));
  CHECK(client.health() == "SERVING");
  CHECK(client.is_live());
  CHECK(client.is_ready());
  CHECK(client.health("no.such.Service") == "SERVICE_UNKNOWN" || client.health("no.such.Service") == "UNREACHABLE");
  auto info = client.model_info();
  REQUIRE(info.ok());
  std::printf("model %s, input %ux%u, max request %llu bytes\n", info->model_id.c_str(), info->input_width,
              info->input_height, static_cast<unsigned long long>(info->max_request_bytes));
  CHECK(!info->model_id.empty() && info->max_request_bytes > 0 && !info->info_json.empty());
  return 0;
}

int test_stream_latest_wins() {
  // Frames written faster than the (slow) secure server answers: the newest is always answered, and
  // every frame is either answered or listed as dropped (on the client or the server).
  e3grasp::GraspClient client(env("secure_target"), secure_options());
  Synthetic s;
  Collector collector;
  auto stream = client.stream(collector.callback());
  REQUIRE(stream.ok());
  const int n = 6;
  for (int i = 0; i < n; ++i) {
    Frame f = s.frame;
    f.request_id = "frame-" + std::to_string(i);
    REQUIRE(stream.value()->write(f).ok());
    std::this_thread::sleep_for(std::chrono::milliseconds(50));
  }
  const Status final_status = stream.value()->finish();
  CHECK_MSG(final_status.ok(), "%s", final_status.to_string().c_str());
  std::set<std::string> accounted;
  std::string last;
  for (auto& r : collector.results) {
    REQUIRE(r.ok());
    accounted.insert(r->request_id);
    last = r->request_id;
    for (const auto& id : r->dropped_request_ids) accounted.insert(id);
  }
  const auto stats = stream.value()->stats();
  std::printf("latest frame wins: %zu answers for %d frames (%llu replaced on the client), last %s\n",
              collector.results.size(), n, static_cast<unsigned long long>(stats.replaced), last.c_str());
  CHECK(last == "frame-" + std::to_string(n - 1));
  CHECK(collector.results.size() < static_cast<std::size_t>(n));
  CHECK(accounted.size() == static_cast<std::size_t>(n));

  // 1280x720 frames (4.6 MB each over TLS) written back-to-back: a write usually finds the previous
  // frame still being sent, so frames are replaced on the client as well; all are accounted for.
  Synthetic big(1280, 720);
  Collector big_results;
  auto big_stream = client.stream(big_results.callback());
  REQUIRE(big_stream.ok());
  const int m = 8;
  for (int i = 0; i < m; ++i) {
    Frame f = big.frame;
    f.request_id = "big-" + std::to_string(i);
    REQUIRE(big_stream.value()->write(f).ok());
  }
  const Status big_final = big_stream.value()->finish();
  CHECK_MSG(big_final.ok(), "%s", big_final.to_string().c_str());
  std::set<std::string> big_accounted;
  for (auto& r : big_results.results) {
    REQUIRE(r.ok());
    big_accounted.insert(r->request_id);
    last = r->request_id;
    for (const auto& id : r->dropped_request_ids) big_accounted.insert(id);
  }
  const auto big_stats = big_stream.value()->stats();
  std::printf("back-to-back 1280x720: %zu answers for %d frames, %llu replaced on the client, %llu sent\n",
              big_results.results.size(), m, static_cast<unsigned long long>(big_stats.replaced),
              static_cast<unsigned long long>(big_stats.sent));
  CHECK(last == "big-" + std::to_string(m - 1));
  CHECK(big_accounted.size() == static_cast<std::size_t>(m));
  CHECK(big_stats.sent + big_stats.replaced == static_cast<std::uint64_t>(m));
  // How many are replaced on the client depends on timing (0 on a fast link), so it is only printed.
  return 0;
}

int test_overload() {
  // More frames at once than the slow secure server can queue (1 in flight + 4 queued): the rest are
  // refused with RESOURCE_EXHAUSTED and the server's retry-after (seconds to work off its queue). The
  // client retries after it while that fits in the 1.5 s deadline, else gives up at once.
  const int n = 8;
  std::vector<Status> statuses(n);
  std::vector<std::thread> threads;
  e3grasp::GraspClient client(env("secure_target"), secure_options());
  Synthetic s;
  const auto start = std::chrono::steady_clock::now();
  for (int i = 0; i < n; ++i) {
    threads.emplace_back([&, i] {
      e3grasp::DetectOptions o;
      o.timeout_s = 1.5;
      auto r = client.detect(s.frame, o);
      statuses[static_cast<std::size_t>(i)] = r.ok() ? Status::Ok() : r.status();
    });
  }
  for (auto& t : threads) t.join();
  const double took = seconds_since(start);
  int refused = 0, retried = 0;
  for (const auto& st : statuses) {
    if (st.code() == StatusCode::kResourceExhausted) {
      ++refused;
      CHECK(st.retry_after_s().has_value() && *st.retry_after_s() >= 1.0);
      // Retried while the advised wait fit in the deadline, then returned at once.
      CHECK(st.attempts() >= 1 && st.attempts() <= 4);
      retried += st.attempts() > 1 ? 1 : 0;
      std::printf("overloaded: %s\n", st.to_string().c_str());
    } else {
      CHECK_MSG(st.ok() || st.code() == StatusCode::kDeadlineExceeded, "%s", st.to_string().c_str());
    }
  }
  std::printf("%d of %d concurrent frames refused as overloaded (%d after a retry), all done in %.2f s\n",
              refused, n, retried, took);
  CHECK(refused >= 1);
  CHECK(took < 2.5);  // nobody waited past the deadline
  return 0;
}

int test_tracking() {
  if (!e3grasp::kProtoHasTracking || !e3grasp::kProtoHasTrackOption) {
    std::printf("SKIP: grasp.proto has no tracking fields in this build\n");
    return 77;
  }
  Sample sample;
  REQUIRE(load_sample(&sample));
  e3grasp::GraspClient client(env("plain_target"));
  Collector collector;
  auto stream = client.stream(collector.callback());
  REQUIRE(stream.ok());
  e3grasp::DetectOptions o;
  o.track = true;
  for (int i = 0; i < 3; ++i) {
    REQUIRE(stream.value()->write(sample.frame, o).ok());
    REQUIRE(collector.wait_for(static_cast<std::size_t>(i + 1), 30));
  }
  CHECK(stream.value()->finish().ok());
  REQUIRE(collector.results.size() == 3 && collector.results.back().ok());
  std::int64_t max_age = 0;
  for (const auto& g : collector.results.back()->grasps) {
    max_age = std::max(max_age, g.age);
    if (g.age > 0) CHECK(g.track_id != 0);
  }
  std::printf("tracking: %zu grasps, oldest track seen in %lld frames\n", collector.results.back()->grasps.size(),
              static_cast<long long>(max_age));
  CHECK(max_age >= 2);
  return 0;
}

}  // namespace

int main(int argc, char** argv) {
  if (argc < 2) {
    std::fprintf(stderr, "usage: %s CASE [STATE_DIR]\n", argv[0]);
    return 2;
  }
  const std::string name = argv[1];
  const std::map<std::string, std::function<int()>> cases = {
      {"parity", test_parity},
      {"padded_stride", test_padded_stride},
      {"bad_input", test_bad_input},
      {"server_side_invalid", test_server_side_invalid},
      {"server_down", test_server_down},
      {"deadline", test_deadline},
      {"secure", test_secure},
      {"health", test_health},
      {"stream_latest_wins", test_stream_latest_wins},
      {"tracking", test_tracking},
      {"overload", test_overload},
  };
  auto it = cases.find(name);
  if (it == cases.end()) {
    std::fprintf(stderr, "unknown case %s\n", name.c_str());
    return 2;
  }
  const bool needs_servers = name != "bad_input" && name != "server_down";
  if (needs_servers && (argc < 3 || !load_env(argv[2]))) {
    std::fprintf(stderr, "%s needs the server fixture's STATE_DIR/servers.env\n", name.c_str());
    return 1;
  }
  const int rc = it->second();
  if (rc != 0) return rc;
  if (g_failures > 0) {
    std::fprintf(stderr, "%s: %d check(s) failed\n", name.c_str(), g_failures);
    return 1;
  }
  std::printf("%s: ok\n", name.c_str());
  return 0;
}
