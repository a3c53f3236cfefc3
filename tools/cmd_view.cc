// voltree view: the interactive viewer. A GLFW window with an OpenGL 4.5 core context; the
// frame pipeline (render/frame.h) draws into the renderer's framebuffer, which is composited
// over the background into the window (shaders/present.*.glsl) under a Dear ImGui panel.
// Many viewers share one voltreed (the blocks come from its shared-memory cache).
//
// Scripted mode (--replay FILE): one view per line, each drawn, shown and saved as
// DIR/step-NNN.png (--screenshots DIR), then exit 0. A step's screenshot is the renderer's
// image, the same pixels `voltree render` writes for that view, TF, budget and metric.
#include <epoxy/gl.h>
// GLFW after epoxy, with GLFW_INCLUDE_NONE (tools/CMakeLists.txt): epoxy declares GL.
#include <GLFW/glfw3.h>
#include <imgui.h>
#include <imgui_impl_glfw.h>
#include <imgui_impl_opengl3.h>

#include <CLI/CLI.hpp>
#include <algorithm>
#include <array>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <future>
#include <nlohmann/json.hpp>
#include <sstream>
#include <string>
#include <vector>

#include "cli/cli.h"
#include "client/block_source_factory.h"
#include "client/protocol.h"
#include "render/camera.h"
#include "render/frame.h"
#include "render/gl_context.h"
#include "render/gl_objects.h"
#include "render/image.h"
#include "render/lod.h"
#include "storage/background_block_source.h"
#include "storage/block_source.h"
#include "storage/output_path.h"
#include "storage/series.h"
#include "storage/store.h"
#include "storage/tables_file.h"
#include "storage/transfer_function.h"
#include "tools/command.h"
#include "tools/reading_options.h"
#include "tools/render_json.h"
#include "tools/render_options.h"
#include "tools/view_schedule.h"
#include "tools/view_tf.h"
#include "tools/view_tf_editor.h"

namespace voltree::tools {
namespace {

using Clock = std::chrono::steady_clock;
double ms_since(Clock::time_point t0) {
  return std::chrono::duration<double, std::milli>(Clock::now() - t0).count();
}

constexpr std::array<render::LodMetric, 7> kMetrics = {
    render::LodMetric::kImage,     render::LodMetric::kImageHistogram, render::LodMetric::kMse,
    render::LodMetric::kSnrmse,    render::LodMetric::kScreen,         render::LodMetric::kMsePaper,
    render::LodMetric::kSnrmsePaper};

struct ReplayStep {
  render::View view;
  int64_t budget = -1;  // -1: --budget
  std::string tf;       // tf=NAME: a TF edit at the step's start ("": the one before)
  int time = -1;        // time=T: a time series' step T (-1: the one before)
  int hold_ms = 0;      // hold=MS: stay on the step this long after its final frame
};

// "AZ,EL,ZOOM [BUDGET] [tf=NAME] [time=T] [hold=MS]" per line; blank lines and '#' comments are skipped.
Result<std::vector<ReplayStep>> read_replay(const std::string& path) {
  std::error_code ec;
  if (std::filesystem::is_directory(path, ec))
    return Status::InvalidArgument("--replay: " + path + " is a folder; give a file of steps, one a line");
  std::ifstream in(path);
  if (!in) return Status::NotFound("--replay: cannot open " + path);
  std::vector<ReplayStep> steps;
  std::string line;
  int number = 0;
  auto whole_number = [](const std::string& text, long long* n) {
    char* end = nullptr;
    *n = std::strtoll(text.c_str(), &end, 10);
    return end != text.c_str() && *end == '\0' && *n >= 0;
  };
  while (std::getline(in, line)) {
    ++number;
    const size_t hash = line.find('#');
    if (hash != std::string::npos) line.erase(hash);
    // A binary file's bytes are not echoed back to the terminal.
    for (unsigned char ch : line)
      if (ch < 0x20 && ch != '\t' && ch != '\r')
        return Status::InvalidArgument("--replay: " + path + ":" + std::to_string(number) +
                                       " is not text (a binary file?); give a file of steps, one a line");
    std::istringstream words(line);
    std::string view_text;
    if (!(words >> view_text)) continue;
    const std::string where = path + ":" + std::to_string(number) + ": ";
    ReplayStep step;
    auto view = render::parse_view(view_text);
    if (!view.ok()) return Status::InvalidArgument(where + view.status().message());
    step.view = *view;
    bool have_budget = false;
    for (std::string w; words >> w;) {
      long long n = 0;
      if (w.rfind("tf=", 0) == 0) {
        step.tf = w.substr(3);
        // Loaded now, so that a bad name fails before the window opens, at its line (it
        // failed at its step, after the steps before it were drawn, naming no line).
        if (auto tf = TransferFunction::Load(step.tf); !tf.ok()) return tf.status().WithContext(where + w);
      } else if (w.rfind("time=", 0) == 0) {
        if (!whole_number(w.substr(5), &n) || n > (1 << 30)) {
          return Status::InvalidArgument(where + "expected time=T with T >= 0, got '" + w + "'");
        }
        step.time = static_cast<int>(n);
      } else if (w.rfind("hold=", 0) == 0) {
        if (!whole_number(w.substr(5), &n) || n > 3'600'000) {
          return Status::InvalidArgument(where + "expected hold=MS with 0 <= MS <= 3600000, got '" + w + "'");
        }
        step.hold_ms = static_cast<int>(n);
      } else if (!have_budget) {
        if (!whole_number(w, &n)) return Status::InvalidArgument(where + "expected a budget >= 0, got '" + w + "'");
        step.budget = n;
        have_budget = true;
      } else {
        return Status::InvalidArgument(where + "expected AZ,EL,ZOOM [BUDGET] [tf=NAME] [time=T] [hold=MS], got more: '" +
                                       w + "'");
      }
    }
    steps.push_back(step);
  }
  if (steps.empty()) return Status::InvalidArgument("--replay: " + path + " has no steps");
  return steps;
}

struct Viewer {
  GLFWwindow* window = nullptr;
  render::View view, initial_view;
  int64_t budget = 0, max_budget = 1;
  int metric = 0;  // index into kMetrics
  // The command line's reading (its flags over its preset), used while its preset is chosen.
  int start_metric = 0;
  render::LodReading start_reading;
  bool visibility = true, shading = false;
  float sampling_rate = 1.0f;
  bool dirty = true;
  bool rotating = false, panning = false;
  double last_x = 0, last_y = 0;
  bool want_view_shot = false, want_window_shot = false, quit = false;
  bool show_tf = false;  // the transfer-function editor's window (key t)
  int time_step_by = 0;  // keys , and . (a time series): -1 or +1, taken by the loop
  int want_time = -1;    // the time slider's step
  int window_height = 1;
};

Viewer& viewer_of(GLFWwindow* w) { return *static_cast<Viewer*>(glfwGetWindowUserPointer(w)); }

void on_key(GLFWwindow* w, int key, int /*scancode*/, int action, int /*mods*/) {
  if (action != GLFW_PRESS && action != GLFW_REPEAT) return;
  if (ImGui::GetCurrentContext() != nullptr && ImGui::GetIO().WantTextInput) return;
  Viewer& v = viewer_of(w);
  switch (key) {
    case GLFW_KEY_R:
      v.view = v.initial_view;
      v.dirty = true;
      break;
    case GLFW_KEY_S:
      v.want_view_shot = true;
      break;
    case GLFW_KEY_P:
      v.want_window_shot = true;
      break;
    case GLFW_KEY_LEFT_BRACKET:  // budget down: halve (from full resolution: half the leaves)
      v.budget = v.budget == 0 ? std::max<int64_t>(1, v.max_budget / 2) : std::max<int64_t>(1, v.budget / 2);
      v.dirty = true;
      break;
    case GLFW_KEY_RIGHT_BRACKET:  // budget up: double, up to full resolution (0)
      if (v.budget != 0) v.budget = v.budget * 2 >= v.max_budget ? 0 : v.budget * 2;
      v.dirty = true;
      break;
    case GLFW_KEY_M:
      v.metric = (v.metric + 1) % static_cast<int>(kMetrics.size());
      v.dirty = true;
      break;
    case GLFW_KEY_V:
      v.visibility = !v.visibility;
      v.dirty = true;
      break;
    case GLFW_KEY_T:
      v.show_tf = !v.show_tf;
      v.dirty = true;  // a frame that reports where the editor is (--frames-json)
      break;
    case GLFW_KEY_COMMA:  // a time series' previous and next step
    case GLFW_KEY_LEFT:
      v.time_step_by = -1;
      break;
    case GLFW_KEY_PERIOD:
    case GLFW_KEY_RIGHT:
      v.time_step_by = 1;
      break;
    case GLFW_KEY_Q:
    case GLFW_KEY_ESCAPE:
      v.quit = true;
      break;
    default:
      break;
  }
}

void on_mouse_button(GLFWwindow* w, int button, int action, int /*mods*/) {
  Viewer& v = viewer_of(w);
  if (action == GLFW_PRESS && ImGui::GetCurrentContext() != nullptr && ImGui::GetIO().WantCaptureMouse) return;
  // The drag starts where the last motion event put the pointer (on_cursor keeps it, in event
  // order); glfwGetCursorPos would ask the server, which may have moved on already.
  const bool down = action == GLFW_PRESS;
  if (button == GLFW_MOUSE_BUTTON_LEFT) v.rotating = down;
  if (button == GLFW_MOUSE_BUTTON_RIGHT || button == GLFW_MOUSE_BUTTON_MIDDLE) v.panning = down;
}

void on_cursor(GLFWwindow* w, double x, double y) {
  Viewer& v = viewer_of(w);
  const double dx = x - v.last_x, dy = y - v.last_y;
  v.last_x = x;
  v.last_y = y;
  if (v.rotating) {
    v.view.azimuth_deg = std::fmod(v.view.azimuth_deg - 0.4 * dx, 360.0);
    v.view.elevation_deg = std::clamp(v.view.elevation_deg + 0.4 * dy, -89.0, 89.0);
    v.dirty = true;
  } else if (v.panning) {
    // One window height is about two bounding-sphere radii at zoom 1.
    const double per_pixel = 2.0 / (std::max(1, v.window_height) * v.view.zoom);
    v.view.pan_x -= dx * per_pixel;
    v.view.pan_y += dy * per_pixel;
    v.dirty = true;
  }
}

void on_scroll(GLFWwindow* w, double /*x*/, double y) {
  if (ImGui::GetCurrentContext() != nullptr && ImGui::GetIO().WantCaptureMouse) return;
  Viewer& v = viewer_of(w);
  v.view.zoom = std::clamp(v.view.zoom * std::pow(1.15, y), 0.05, 100.0);
  v.dirty = true;
}

std::string glfw_error_text;
void on_glfw_error(int code, const char* text) {
  glfw_error_text = std::string(text ? text : "") + " (GLFW error " + std::to_string(code) + ")";
}

struct GlfwSession {
  GLFWwindow* window = nullptr;
  bool imgui = false;
  ~GlfwSession() {
    if (imgui) {
      ImGui_ImplOpenGL3_Shutdown();
      ImGui_ImplGlfw_Shutdown();
      ImGui::DestroyContext();
    }
    if (window) glfwDestroyWindow(window);
    glfwTerminate();
  }
};

render::LodReading reading_of(const Viewer& v) {
  render::LodReading r = v.metric == v.start_metric ? v.start_reading : render::reading_preset(kMetrics[v.metric]);
  r.visibility = v.visibility;
  return r;
}

nlohmann::json frame_json(int64_t frame, int step, const Viewer& v, int width, int height,
                          const render::FrameReport& r, const char* phase, double present_ms,
                          double loop_ms, double t_ms, const BlockSource& source) {
  nlohmann::json j{{"frame", frame},
                   {"phase", phase},
                   {"t_ms", t_ms},
                   {"draw_width", r.draw_width},
                   {"draw_height", r.draw_height},
                   {"hits", r.hits},
                   {"requested", r.requested},
                   {"new_lease", r.new_lease},
                   {"missing", r.missing},
                   {"stand_ins", r.stand_ins},
                   {"complete", r.complete},
                   {"errors_pending", r.errors_pending},
                   {"cut_kept", r.cut_kept},
                   {"errors_job_ms", r.errors_job_ms},
                   {"visibility_reused", r.visibility_reused},
                   {"view", v.view.ToString()},
                   {"pan", {v.view.pan_x, v.view.pan_y}},
                   {"width", width},
                   {"height", height},
                   {"budget", v.budget},
                   {"metric", render::reading_label(reading_of(v))},
                   {"visibility", r.visibility_used},
                   {"level", r.level},
                   {"blocks_per_level", r.blocks_per_level},
                   {"blocks", r.stats.blocks},
                   {"drawn", r.stats.drawn},
                   {"uploaded", r.stats.uploaded},
                   {"draw_calls", r.stats.draw_calls},
                   {"budget_capped", r.budget_capped},  // 0: the cut as asked
                   {"damaged", r.damaged},              // cut blocks drawn by a parent: damaged data
                   {"damaged", r.damaged},              // cut blocks drawn by a parent: damaged data
                   {"errors_ms", r.errors_ms},
                   {"visibility_ms", r.visibility_ms},
                   {"prioritise_ms", r.prioritise_ms},
                   {"acquire_ms", r.acquire_ms},
                   {"upload_ms", r.stats.upload_seconds * 1e3},
                   {"draw_ms", r.stats.draw_seconds * 1e3},
                   {"frame_ms", r.total_ms},
                   {"present_ms", present_ms},  // this frame's present pass and whole loop
                   {"loop_ms", loop_ms},
                   {"source", source.kind()}};
  if (step >= 0) j["step"] = step;
  return j;
}

int run_view(int argc, char** argv) {
  CLI::App app{"The interactive viewer: orbit, pan and zoom an LOD cut of a store in a window "
               "(GLFW, OpenGL 4.5). Keys: r reset, s screenshot, p screenshot with the panel, "
               "[ ] budget down/up, m metric, v visibility, t transfer-function editor, , and . a time "
               "series' previous and next step, q quit."};
  std::string store_path, tf_name = "ct-bone", socket, size_text = "512x512", view_text = "30,15,1";
  std::string screenshots = ".", replay_path, frames_json_path, gpu_pool_text, tables_cache_text;
  ReadingOptions reading_options;
  int64_t budget = 0;
  bool shading = false;
  double rate = 1.0;
  app.add_option("STORE", store_path, "store directory")->required();
  int time_step = -1;
  add_time_option(app, &time_step);
  app.add_option("--tf", tf_name, "transfer function: a preset (ct-bone, ct-skin-bone, mri) or a "
                                  "ParaView preset JSON file")
      ->capture_default_str();
  app.add_option("--socket", socket, std::string("the daemon's socket (default ") + client::wire::kDefaultSocketHelp + "); alone without one")
      ->check(cli::NonEmptyPath());
  app.add_option("--size", size_text, "window size WxH")->capture_default_str();
  app.add_option("--view", view_text, "initial camera: azimuth,elevation (degrees),zoom")
      ->capture_default_str();
  app.add_option("--budget", budget, "blocks in the cut; 0 = every leaf (full resolution)")
      ->capture_default_str();
  add_reading_options(app, &reading_options);  // the start; keys m and v change it
  app.add_flag("--shading", shading, "start with gradient shading on");
  app.add_option("--sampling-rate", rate, "samples per voxel along each ray (1-64)")->capture_default_str();
  add_gpu_pool_option(app, &gpu_pool_text);
  add_tables_cache_option(app, &tables_cache_text);
  app.add_option("--screenshots", screenshots, "directory of the screenshots (key s; --replay's steps)")
      ->capture_default_str();
  app.add_option("--replay", replay_path,
                 "scripted mode: one step per line, 'AZ,EL,ZOOM [BUDGET] [tf=NAME] [time=T] [hold=MS]'; each step is drawn and "
                 "saved as DIR/step-NNN.png (NNN from 001), then the viewer exits 0");
  app.add_option("--frames-json", frames_json_path, "append one JSON object per drawn frame to FILE");
  if (auto rc = cli::parse(app, argc, argv)) return *rc;
  // What the viewer reads (the store or series, the TF, the steps) is never written to: the
  // screenshots' folder must not be or lie inside them, nor the frames' file be one.
  // (The default folder, ".", is checked only where steps are saved into it: a viewer
  // started inside a store may still show it.)
  const std::vector<std::string> inputs = {store_path, tf_name, replay_path};
  if (app.count("--screenshots") > 0 || !replay_path.empty()) {
    if (Status st = check_folder_outside_inputs(inputs, screenshots, "--screenshots"); !st.ok()) return fail("view", st);
  }
  if (!frames_json_path.empty()) {
    if (Status st = check_output_file(frames_json_path, "--frames-json"); !st.ok()) return fail("view", st);
    if (Status st = check_not_an_input(inputs, frames_json_path); !st.ok()) return fail("view", st.WithContext("--frames-json"));
  }
  // A time series: every step can be shown (the time slider; keys , and .), from --time on
  // (default 0), its neighbours prefetched.
  std::vector<std::string> step_paths;
  int time_now = 0;
  if (is_series(store_path)) {
    auto series = open_series(store_path);
    if (!series.ok()) return fail("view", series.status());
    step_paths = series->steps;
    time_now = std::max(time_step, 0);
    auto first = resolve_step(store_path, time_now);
    if (!first.ok()) return fail("view", first.status());
    store_path = *first;
  } else if (auto rc = apply_time("view", &store_path, time_step)) {
    return *rc;
  }

  const auto size = parse_wxh(size_text);
  if (!size) {
    return cli::usage_error(app, "--size: expected WxH with sides 1-16384, e.g. 512x512, got '" +
                                     size_text + "'");
  }
  const auto reading = resolve_reading(reading_options);
  if (!reading.ok()) return cli::usage_error(app, reading.status().message());
  const auto metric = render::parse_lod_metric(reading_options.metric);
  if (budget < 0) return cli::usage_error(app, "--budget must be >= 0");
  if (!(rate >= 1.0) || rate > 64) return cli::usage_error(app, "--sampling-rate must be in [1, 64]");
  auto view = render::parse_view(view_text);
  if (!view.ok()) return cli::usage_error(app, view.status().message());
  auto tf = TransferFunction::Load(tf_name);
  if (!tf.ok()) return fail("view", tf.status());
  std::vector<ReplayStep> steps;
  if (!replay_path.empty()) {
    auto read = read_replay(replay_path);
    if (!read.ok()) return fail("view", read.status());
    steps = std::move(read).value();
  }
  auto store = Store::Open(store_path);
  if (!store.ok()) return fail("view", store.status().WithContext("opening " + store_path));
  const StoreMeta& meta = (*store)->meta();
  const Layout& layout = (*store)->layout();
  *tf = tf->in_stored_units(meta.scale_slope, meta.scale_inter);  // the TF is in data units
  // An image metric on a large store without the decoded tables file first reads every
  // table (half a minute at 2.4 M nodes): say once how to skip that.
  if (is_image_metric(render::error_metric_for(*reading)) && layout.node_count() >= 100000) {
    auto tables = TablesMap::Open(store_path, (*store)->header_checksum(), layout.node_count());
    if (!tables.ok())
      std::fprintf(stderr,
                   "voltree view: note: the image metric reads all %lld nodes' tables before its first cut (%s); "
                   "`voltree summarize --tables %s` writes them decoded, and then it starts at once\n",
                   static_cast<long long>(layout.node_count()),
                   tables.status().IsNotFound() ? "no tables file" : tables.status().ToString().c_str(),
                   store_path.c_str());
  }
  for (const ReplayStep& rs : steps) {
    if (rs.time > 0 && rs.time >= static_cast<int>(step_paths.size())) {
      return fail("view", Status::InvalidArgument("--replay: time=" + std::to_string(rs.time) + ", but " +
                                                  (step_paths.empty() ? std::string("the store is not a time series")
                                                                      : "the series has steps 0.." +
                                                                            std::to_string(step_paths.size() - 1))));
    }
  }
  std::error_code ec;
  std::filesystem::create_directories(screenshots, ec);
  if (ec) return fail("view", Status::IoError("--screenshots: " + screenshots + ": " + ec.message()));
  std::ofstream frames_json;
  if (!frames_json_path.empty()) {
    frames_json.open(frames_json_path, std::ios::app);
    if (!frames_json) return fail("view", Status::IoError("--frames-json: cannot write " + frames_json_path));
  }

  // The window. No display: say what to do instead.
  const char* display = std::getenv("DISPLAY");
  const char* wayland = std::getenv("WAYLAND_DISPLAY");
  if ((display == nullptr || *display == '\0') && (wayland == nullptr || *wayland == '\0')) {
    std::fprintf(stderr,
                 "voltree view: no display ($DISPLAY is not set): run it under a virtual X server "
                 "(xvfb-run -a voltree view ...), or use 'voltree render' for images without a window\n");
    return 1;
  }
  glfwSetErrorCallback(on_glfw_error);
  if (!glfwInit()) {
    std::fprintf(stderr,
                 "voltree view: cannot open the display '%s': %s; run it under a virtual X server "
                 "(xvfb-run -a voltree view ...), or use 'voltree render' for images without a window\n",
                 display ? display : "", glfw_error_text.c_str());
    return 1;
  }
  GlfwSession session;
  glfwWindowHint(GLFW_CONTEXT_VERSION_MAJOR, 4);
  glfwWindowHint(GLFW_CONTEXT_VERSION_MINOR, 5);
  glfwWindowHint(GLFW_OPENGL_PROFILE, GLFW_OPENGL_CORE_PROFILE);
  glfwWindowHint(GLFW_OPENGL_FORWARD_COMPAT, GLFW_TRUE);
  glfwWindowHint(GLFW_DOUBLEBUFFER, GLFW_TRUE);
  const std::string title = "voltree view - " + store_path + " (pid " + std::to_string(::getpid()) + ")";
  session.window = glfwCreateWindow(size->w, size->h, title.c_str(), nullptr, nullptr);
  if (!session.window) {
    std::fprintf(stderr, "voltree view: no OpenGL 4.5 core window on this display: %s\n",
                 glfw_error_text.c_str());
    return 1;
  }
  GLFWwindow* window = session.window;
  glfwMakeContextCurrent(window);
  glfwSwapInterval(steps.empty() ? 1 : 0);
  auto ctx = render::GlContext::AdoptCurrent("glfw");
  if (!ctx.ok()) return fail("view", ctx.status());

  const int64_t leaves = layout.grid(layout.leaf_level()).count();
  const size_t cache_bytes = (static_cast<size_t>(leaves) * 2 + 64) *
                             static_cast<size_t>(layout.voxels_with_apron()) * dtype_size(meta.dtype);
  auto opened_source = client::connect_or_local(**store, socket, std::min(cache_bytes, size_t{1} << 30));
  if (!opened_source.ok()) return fail("view", opened_source.status());
  std::unique_ptr<BlockSource> source = std::move(opened_source).value();
  const std::string source_text = client::describe_source(*source, socket);
  // The local source rebuilds a cut inside acquire: a worker thread makes it progressive.
  auto progressive_source = [](std::unique_ptr<BlockSource> s) {
    return std::string(s->kind()) == "local" ? make_background_block_source(std::move(s)) : std::move(s);
  };
  source = progressive_source(std::move(source));
  // The steps of a time series, opened when first shown or prefetched.
  struct TimeStep {
    std::unique_ptr<Store> owned_store;
    std::unique_ptr<BlockSource> owned_source;
    const Store* store = nullptr;
    BlockSource* source = nullptr;
    std::unique_ptr<Lease> prefetch;  // the local source's: pins what it rebuilds
    std::vector<NodeId> prefetched;   // the cut last asked for
    // Its ErrorModel (store-backed, ErrorModel::Open): opened in the background while it is a
    // neighbour, or kept from when it was shown (a step's first frame would otherwise spend
    // most of its time reading the node records).
    std::unique_ptr<ErrorModel> model;
    std::future<Result<ErrorModel>> loading;
  };
  std::vector<TimeStep> time_steps(step_paths.size());
  if (!time_steps.empty()) {
    time_steps[time_now].store = store->get();
    time_steps[time_now].source = source.get();
  }
  auto open_step = [&](int t) -> Status {
    TimeStep& s = time_steps[static_cast<size_t>(t)];
    if (s.source != nullptr) return Status::Ok();
    auto opened = Store::Open(step_paths[static_cast<size_t>(t)]);
    if (!opened.ok()) return opened.status().WithContext("opening " + step_paths[static_cast<size_t>(t)]);
    s.owned_store = std::move(opened).value();
    ASSIGN_OR_RETURN(std::unique_ptr<BlockSource> step_source,
                     client::connect_or_local(*s.owned_store, socket, std::min(cache_bytes, size_t{1} << 30)));
    s.owned_source = progressive_source(std::move(step_source));
    s.store = s.owned_store.get();
    s.source = s.owned_source.get();
    return Status::Ok();
  };

  render::FramePipelineOptions options;
  options.render.shading = shading;
  options.render.sampling_rate = rate;
  if (!resolve_gpu_pool(app, gpu_pool_text, &options.render.pool_bytes)) return 2;
  if (!resolve_tables_cache(app, tables_cache_text, &options.tables_cache_bytes)) return 2;
  // The loop waits for events while the image errors are computed: their job wakes it.
  options.errors_done = [] { glfwPostEmptyEvent(); };
  auto pipeline_or = render::FramePipeline::Create(**ctx, **store, *source, options);
  if (!pipeline_or.ok()) return fail("view", pipeline_or.status());
  render::FramePipeline& pipeline = **pipeline_or;
  Status st = pipeline.set_transfer_function(*tf);
  if (!st.ok()) return fail("view", st);
  auto present = render::Program::Build(
      {{GL_VERTEX_SHADER, "present.vert.glsl"}, {GL_FRAGMENT_SHADER, "present.frag.glsl"}});
  if (!present.ok()) return fail("view", present.status());
  render::VertexArray present_vao = render::make_vertex_array();

  Viewer v;
  v.window = window;
  v.view = v.initial_view = *view;
  v.budget = budget;
  v.max_budget = std::max<int64_t>(1, leaves);
  v.metric = static_cast<int>(std::find(kMetrics.begin(), kMetrics.end(), *metric) - kMetrics.begin());
  v.start_metric = v.metric;
  v.start_reading = *reading;
  v.visibility = reading->visibility;
  v.shading = shading;
  v.sampling_rate = static_cast<float>(rate);
  glfwSetWindowUserPointer(window, &v);
  glfwGetCursorPos(window, &v.last_x, &v.last_y);
  // Ours first: ImGui's backend chains to the callbacks installed before it.
  glfwSetKeyCallback(window, on_key);
  glfwSetMouseButtonCallback(window, on_mouse_button);
  glfwSetCursorPosCallback(window, on_cursor);
  glfwSetScrollCallback(window, on_scroll);

  IMGUI_CHECKVERSION();
  ImGui::CreateContext();
  ImGui::GetIO().IniFilename = nullptr;  // no imgui.ini in the user's directory
  ImGui::StyleColorsDark();
  session.imgui = true;
  if (!ImGui_ImplGlfw_InitForOpenGL(window, true) || !ImGui_ImplOpenGL3_Init("#version 450 core")) {
    return fail("view", Status::Internal("Dear ImGui's GLFW/OpenGL 3 backends failed to start"));
  }
  std::printf("voltree view: %s, %s; blocks from %s\n", store_path.c_str(), (*ctx)->renderer().c_str(),
              source_text.c_str());
  std::fflush(stdout);

  render::FrameReport last;
  bool have_frame = false;
  bool capped_said = false;  // the capped cut told on stdout
  size_t damage_said = 0;    // the damaged blocks told on stderr so far
  int64_t frames = 0;
  int shots = 0, window_shots = 0;
  size_t step = 0;
  double loop_ms = 0, present_ms = 0;
  int drawn_w = 0, drawn_h = 0;
  // Progressive drawing (tools/view_schedule.h).
  ViewSchedule schedule;
  render::View drawn_view;
  bool last_moving = false, step_first = true, step_done = false;
  // On a software rasteriser (llvmpipe) the draw and the image errors' job share the cores:
  // after a move or an edit whose errors are pending, the full-resolution frame waits for
  // them, up to kDeferFullMs after they were first pending. A GPU draws beside the job.
  const bool software_gl = (*ctx)->is_software();
  constexpr double kDeferFullMs = 1000;
  Clock::time_point pending_since{};
  auto defer_full = [&] {
    return software_gl && have_frame && last.errors_pending && ms_since(pending_since) < kDeferFullMs;
  };
  Clock::time_point step_done_at{};
  const char* phase = "final";
  int hits = 0, requested = 0;  // at the last acquire of a cut
  const auto t_start = Clock::now();
  auto step_start = t_start;
  nlohmann::json frame_line;  // this frame's, written after its present pass
  auto next_shot = [&](const char* prefix, int* counter) {
    char name[64];
    std::snprintf(name, sizeof name, "%s-%03d.png", prefix, ++*counter);
    return (std::filesystem::path(screenshots) / name).string();
  };
  const bool replay = !steps.empty();
  double tf_ms = -1;  // a TF just set: its cost, reported with the next frame
  auto data_tf = TransferFunction::Load(tf_name);
  if (!data_tf.ok()) return fail("view", data_tf.status());
  auto editor_or = TfEditor::Create(**store, *data_tf);
  if (!editor_or.ok()) return fail("view", editor_or.status());
  TfEditor& editor = *editor_or;
  // A TF edit (data units): sampled, and at this loop's frame the errors recomputed through
  // the tables and the cut made again.
  auto apply_tf = [&](const TransferFunction& data) -> Status {
    const auto t0 = Clock::now();
    const StoreMeta& shown = pipeline.store().meta();
    RETURN_IF_ERROR(pipeline.set_transfer_function(data.in_stored_units(shown.scale_slope, shown.scale_inter)));
    tf_ms = ms_since(t0);
    v.dirty = true;
    return Status::Ok();
  };
  auto set_tf = [&](const std::string& name) -> Status {
    ASSIGN_OR_RETURN(TransferFunction next, TransferFunction::Load(name));
    editor.set(next);
    return apply_tf(next);
  };
  // Step t of the time series: the pipeline switched to its store (the TF kept, in its units).
  auto show_time = [&](int t) -> Status {
    if (t == time_now) return Status::Ok();
    RETURN_IF_ERROR(open_step(t));
    TimeStep& s = time_steps[static_cast<size_t>(t)];
    if (!s.model && s.loading.valid()) {
      auto loaded = s.loading.get();  // started as a neighbour: mostly done by now
      if (loaded.ok()) s.model = std::make_unique<ErrorModel>(std::move(loaded).value());
    }
    time_steps[static_cast<size_t>(time_now)].model = pipeline.release_error_model();
    RETURN_IF_ERROR(pipeline.set_store(*s.store, *s.source, std::move(s.model)));
    time_now = t;
    v.dirty = true;
    return apply_tf(editor.tf());
  };
  // After a final frame: the neighbouring steps build this cut's blocks (a daemon through the
  // visibility it prefetches from when idle, the local source through a lease), so that the
  // next or previous step comes from memory. Steps further away let theirs go.
  int prefetched_blocks = 0;
  auto prefetch_neighbours = [&]() -> Status {
    const std::vector<NodeId>& cut = pipeline.last_cut();
    for (int t = 0; t < static_cast<int>(time_steps.size()); ++t) {
      TimeStep& s = time_steps[static_cast<size_t>(t)];
      if (t != time_now - 1 && t != time_now + 1) {
        s.prefetch.reset();
        s.prefetched.clear();
        // A load still running is left to finish (its future would wait here).
        if (!s.loading.valid()) s.model.reset();
        continue;
      }
      if (cut.empty() || s.prefetched == cut) continue;
      RETURN_IF_ERROR(open_step(t));
      if (!s.model && !s.loading.valid()) {
        s.loading = std::async(std::launch::async, [store = s.store, cap = options.tables_cache_bytes] {
          return ErrorModel::OpenCapped(*store, cap);
        });
      }
      if (std::string(s.source->kind()) == "daemon") {
        std::vector<std::pair<NodeId, float>> hints;
        hints.reserve(cut.size());
        // The cut's order is its priority: the first blocks the most wanted.
        for (size_t i = 0; i < cut.size(); ++i) hints.emplace_back(cut[i], 1.0f - 0.5f * i / cut.size());
        RETURN_IF_ERROR(s.source->publish_visibility(hints));
      } else {
        ASSIGN_OR_RETURN(s.prefetch, s.source->acquire(cut));
      }
      s.prefetched = cut;
      prefetched_blocks += static_cast<int>(cut.size());
    }
    return Status::Ok();
  };
  auto begin_step = [&](size_t i) -> Status {
    if (steps[i].time >= 0) RETURN_IF_ERROR(show_time(steps[i].time));
    v.view = steps[i].view;
    v.budget = steps[i].budget >= 0 ? steps[i].budget : budget;
    v.dirty = true;
    step_first = true;
    step_done = false;
    step_start = Clock::now();
    if (!steps[i].tf.empty()) RETURN_IF_ERROR(set_tf(steps[i].tf));
    return Status::Ok();
  };
  // The editor's canvas: in the last loop, and last reported settled in --frames-json.
  TfEditor::Rect last_loop_canvas, reported_canvas;
  bool canvas_settled = false;
  // --tf FILE edited on disk (by hand or another program): reloaded at the next loop.
  TfFileWatch tf_watch(tf_name);
  if (replay) {
    st = begin_step(0);
    if (!st.ok()) return fail("view", st);
  }

  while (!v.quit && !glfwWindowShouldClose(window)) {
    const auto t_loop = Clock::now();
    // Refining (blocks to come, or full resolution after a move): a short wait for events.
    // Waiting only for the image errors computed off this thread: their job wakes the loop
    // when they are ready (FramePipelineOptions::errors_done), and until then every present
    // of the window would take the cores from it.
    const bool deferring = last_moving && defer_full();
    const bool errors_only = have_frame && last.errors_pending && ((last.complete && !last_moving) || deferring);
    const bool refining = have_frame && (!frame_settled(last) || last_moving) && !errors_only;
    if (v.dirty || v.want_window_shot) {
      glfwPollEvents();
    } else {
      double wait_s = refining ? 0.005 : 0.25;
      if (deferring) wait_s = std::clamp((kDeferFullMs - ms_since(pending_since)) / 1e3, 0.001, wait_s);
      if (replay && step_done) wait_s = std::clamp((steps[step].hold_ms - ms_since(step_done_at)) / 1e3, 0.001, wait_s);
      glfwWaitEventsTimeout(wait_s);
    }
    if (tf_watch.changed()) {
      st = set_tf(tf_watch.path());
      if (st.ok()) {
        std::printf("voltree view: reloaded %s\n", tf_watch.path().c_str());
      } else {  // half-written or broken: keep the last one, say why
        std::fprintf(stderr, "voltree view: %s: %s (kept the last transfer function)\n",
                     tf_watch.path().c_str(), st.ToString().c_str());
      }
      std::fflush(stdout);
    }
    int fb_w = 0, fb_h = 0, win_w = 0, win_h = 0;
    glfwGetFramebufferSize(window, &fb_w, &fb_h);
    glfwGetWindowSize(window, &win_w, &win_h);
    v.window_height = win_h;
    if (fb_w <= 0 || fb_h <= 0) continue;  // minimised

    // The panel (may change the state).
    ImGui_ImplOpenGL3_NewFrame();
    ImGui_ImplGlfw_NewFrame();
    ImGui::NewFrame();
    ImGui::SetNextWindowPos(ImVec2(8, 8), ImGuiCond_FirstUseEver);
    ImGui::SetNextWindowBgAlpha(0.7f);
    if (ImGui::Begin("voltree view", nullptr, ImGuiWindowFlags_AlwaysAutoResize)) {
      ImGui::PushItemWidth(150);
      int b = static_cast<int>(std::min<int64_t>(v.budget, v.max_budget));
      if (ImGui::SliderInt("budget", &b, 0, static_cast<int>(v.max_budget), b == 0 ? "full" : "%d")) {
        v.budget = b;
        v.dirty = true;
      }
      const char* names[kMetrics.size()];
      for (size_t i = 0; i < kMetrics.size(); ++i) names[i] = render::lod_metric_name(kMetrics[i]);
      if (ImGui::Combo("metric", &v.metric, names, static_cast<int>(kMetrics.size()))) v.dirty = true;
      if (ImGui::SliderFloat("sampling", &v.sampling_rate, 1.0f, 4.0f, "%.2f /voxel")) v.dirty = true;
      if (ImGui::Checkbox("shading", &v.shading)) v.dirty = true;
      ImGui::SameLine();
      if (ImGui::Checkbox("visibility", &v.visibility)) v.dirty = true;
      ImGui::PopItemWidth();
      if (time_steps.size() > 1) {
        int t = time_now;
        if (ImGui::SliderInt("time", &t, 0, static_cast<int>(time_steps.size()) - 1)) v.want_time = t;
      }
      ImGui::Text("view %s  pan %.2f,%.2f", v.view.ToString().c_str(), v.view.pan_x, v.view.pan_y);
      ImGui::Separator();
      if (have_frame) {
        ImGui::Text("frame %.1f ms (loop %.1f ms)", last.total_ms, loop_ms);
        ImGui::Text(" errors %.1f  visibility %.1f", last.errors_ms, last.visibility_ms);
        if (last.errors_pending) ImGui::TextColored(ImVec4(1, 0.8f, 0.3f, 1), " computing the image errors (the last ones shown)");
        ImGui::Text(" prioritise %.1f  acquire %.1f", last.prioritise_ms, last.acquire_ms);
        ImGui::Text(" upload %.1f  draw %.1f", last.stats.upload_seconds * 1e3, last.stats.draw_seconds * 1e3);
        ImGui::Text("blocks %d, drawn %d, uploaded %d", last.stats.blocks, last.stats.drawn, last.stats.uploaded);
        ImGui::Text("%s at %dx%d%s", phase, last.draw_width, last.draw_height,
                    last.visibility_reused ? ", visibility kept" : "");
        ImGui::Text("missing %d (%d stand-ins)", last.missing, last.stand_ins);
        ImGui::Text("%s hits %d, requested %d", pipeline.source().kind(), hits, requested);
        if (time_steps.size() > 1) ImGui::Text("time step %d of 0..%zu", time_now, time_steps.size() - 1);
        std::string per_level = "per level:";
        for (size_t l = 0; l < last.blocks_per_level.size(); ++l) {
          per_level += " " + std::to_string(last.blocks_per_level[l]);
        }
        ImGui::TextUnformatted(per_level.c_str());
        if (last.budget_capped > 0) {
          ImGui::TextWrapped("cut capped at %lld blocks: one lease of the source (voltree render streams "
                             "larger cuts)", static_cast<long long>(last.budget_capped));
        }
      }
      ImGui::TextWrapped("source: %s", source_text.c_str());

      ImGui::TextDisabled("drag: orbit, right drag: pan, wheel: zoom\nr reset  s shot  [ ] budget  m metric\nv visibility  t transfer function  , . time  q quit");
    }
    ImGui::End();
    // The transfer-function editor, its own window in the bottom right corner.
    ImGui::SetNextWindowPos(ImVec2(static_cast<float>(win_w) - 8, static_cast<float>(win_h) - 8),
                            ImGuiCond_FirstUseEver, ImVec2(1, 1));
    ImGui::SetNextWindowBgAlpha(0.7f);
    if (v.show_tf) {
      // End is due whatever Begin returned (collapsed, or closed by its button).
      if (ImGui::Begin("transfer function", &v.show_tf, ImGuiWindowFlags_AlwaysAutoResize)) {
        bool tf_dragging = false;
        if (editor.draw(&tf_dragging)) {
          st = apply_tf(editor.tf());
          if (!st.ok()) return fail("view", st);
          if (tf_dragging) schedule.moved(Clock::now());  // a drag draws as a moving camera does
        }
      }
      ImGui::End();
      // The editor settles its size over its first frames: frames are drawn until the place
      // of its canvas, the same two loops in a row, is reported (--frames-json: a scripted
      // click aims there).
      canvas_settled = editor.canvas() == last_loop_canvas;
      last_loop_canvas = editor.canvas();
      if (frames_json.is_open() && !(canvas_settled && editor.canvas() == reported_canvas)) v.dirty = true;
    }
    ImGui::Render();

    // A time step asked for (slider, keys , and .).
    if (!time_steps.empty() && (v.want_time >= 0 || v.time_step_by != 0)) {
      const int last_step = static_cast<int>(time_steps.size()) - 1;
      const int t = std::clamp(v.want_time >= 0 ? v.want_time : time_now + v.time_step_by, 0, last_step);
      v.want_time = -1;
      v.time_step_by = 0;
      st = show_time(t);
      if (!st.ok()) return fail("view", st);
    }
    v.want_time = -1;
    v.time_step_by = 0;

    // The volume, when anything changed, after a move (full resolution), or as blocks arrive.
    if (fb_w != drawn_w || fb_h != drawn_h) v.dirty = true;
    const auto now = Clock::now();
    if (have_frame && !replay && v.view != drawn_view) schedule.moved(now);
    const bool is_moving = replay ? step_first : schedule.moving(now);
    bool draw = v.dirty || (have_frame && last_moving && !is_moving && !defer_full());
    if (!draw && have_frame && !last.complete) {
      auto arrived = pipeline.poll_arrivals();
      if (!arrived.ok()) return fail("view", arrived.status());
      draw = *arrived > 0;
    }
    // The image errors computed in the background are ready: the cut they select.
    if (!draw && have_frame && last.errors_pending && pipeline.errors_ready()) draw = true;
    if (draw) {
      pipeline.set_shading(v.shading);
      st = pipeline.set_sampling_rate(v.sampling_rate);
      if (!st.ok()) return fail("view", st);
      render::FrameRequest rq;
      rq.view = v.view;
      rq.width = fb_w;
      rq.height = fb_h;
      rq.budget = v.budget;
      rq.reading = reading_of(v);
      schedule.apply(is_moving, v.max_budget, &rq);
      auto report = pipeline.render(rq);
      if (!report.ok()) return fail("view", report.status());
      if (report->errors_pending && !last.errors_pending) pending_since = Clock::now();
      last = *report;
      if (pipeline.damaged().size() > damage_said) {  // as more is found: a new region drawn coarser
        std::fprintf(stderr, "voltree view: warning: %s\n", damage_warning(pipeline, store_path).c_str());
        damage_said = pipeline.damaged().size();
      }
      if (last.budget_capped > 0 && !capped_said) {  // once: the panel shows it on every frame
        std::printf("voltree view: the cut is capped at %lld blocks, what one lease of %s holds; "
                    "`voltree render` streams larger cuts\n",
                    static_cast<long long>(last.budget_capped), pipeline.source().kind());
        std::fflush(stdout);
        capped_said = true;
      }
      schedule.drawn(last, is_moving);
      have_frame = true;
      drawn_w = fb_w;
      drawn_h = fb_h;
      drawn_view = v.view;
      last_moving = is_moving;
      step_first = false;
      v.dirty = false;
      if (last.new_lease) {
        hits = last.hits;
        requested = last.requested;
      }
      phase = frame_phase(last, is_moving);
      ++frames;
      if (frames_json.is_open()) {
        frame_line = frame_json(frames, replay ? static_cast<int>(step) + 1 : -1, v, fb_w, fb_h, last, phase,
                                0, 0, ms_since(t_start), pipeline.source());
        if (replay && !is_moving && frame_settled(last)) frame_line["step_ms"] = ms_since(step_start);
        if (tf_ms >= 0) frame_line["tf_ms"] = tf_ms;
        frame_line["cut_budget"] = rq.budget;  // a moving frame's may be smaller
      }
      tf_ms = -1;
      if (!is_moving && frame_settled(last) && time_steps.size() > 1) {
        st = prefetch_neighbours();
        if (!st.ok()) return fail("view", st);
      }
      if (frames_json.is_open() && v.show_tf) {
        const TfEditor::Rect& c = editor.canvas();
        frame_line["tf_canvas"] = {c.x0, c.y0, c.x1, c.y1};
        frame_line["tf_canvas_settled"] = canvas_settled;
        if (canvas_settled) reported_canvas = c;
      }
      if (frames_json.is_open() && !time_steps.empty()) {
        frame_line["time"] = time_now;
        frame_line["prefetched"] = prefetched_blocks;  // blocks asked of the neighbouring steps so far
      }
      // A replayed step ends at its final refinement: full resolution, every block there.
      if (replay && !is_moving && frame_settled(last)) {
        v.want_view_shot = true;
        step_done = true;
        step_done_at = Clock::now();
      }
    }
    // Key s: the view at window size, so it waits for the final refinement of a still view.
    const bool refined = have_frame && !last_moving && frame_settled(last) && last.draw_width == fb_w &&
                         last.draw_height == fb_h;
    if (v.want_view_shot && refined) {
      v.want_view_shot = false;
      auto image = pipeline.read_image();
      if (!image.ok()) return fail("view", image.status());
      const std::string path = replay ? [&] {
        char name[64];
        std::snprintf(name, sizeof name, "step-%03zu.png", step + 1);
        return (std::filesystem::path(screenshots) / name).string();
      }()
                                      : next_shot("view", &shots);
      st = render::write_png(path, *image);
      if (!st.ok()) return fail("view", st);
      std::printf("wrote %s\n", path.c_str());
      std::fflush(stdout);
    }

    // Present: the frame over the background, the panel over it.
    const auto t_present = Clock::now();
    glBindFramebuffer(GL_FRAMEBUFFER, 0);
    glViewport(0, 0, fb_w, fb_h);
    glDisable(GL_BLEND);
    glDisable(GL_DEPTH_TEST);
    glDisable(GL_SCISSOR_TEST);
    glDisable(GL_CULL_FACE);
    glUseProgram(present->id());
    const auto& bg = pipeline.renderer().options().background;
    glUniform3f(present->uniform("u_background"), bg[0], bg[1], bg[2]);
    // A frame drawn at a reduced scale while moving is upscaled (bilinear) to the window.
    glUniform2f(present->uniform("u_scale"), have_frame ? static_cast<float>(last.draw_width) / fb_w : 1.0f,
                have_frame ? static_cast<float>(last.draw_height) / fb_h : 1.0f);
    glBindTextureUnit(0, pipeline.renderer().color_texture());
    glBindVertexArray(present_vao.get());
    glDrawArrays(GL_TRIANGLES, 0, 3);
    glBindVertexArray(0);
    glUseProgram(0);
    ImGui_ImplOpenGL3_RenderDrawData(ImGui::GetDrawData());
    if (v.want_window_shot) {
      v.want_window_shot = false;
      render::Image shot;
      shot.width = fb_w;
      shot.height = fb_h;
      std::vector<uint8_t> rows(static_cast<size_t>(fb_w) * fb_h * 3);
      glPixelStorei(GL_PACK_ALIGNMENT, 1);
      glReadBuffer(GL_BACK);
      glReadPixels(0, 0, fb_w, fb_h, GL_RGB, GL_UNSIGNED_BYTE, rows.data());
      shot.rgb.resize(rows.size());
      const size_t row = static_cast<size_t>(fb_w) * 3;
      for (int y = 0; y < fb_h; ++y) {
        std::copy_n(&rows[static_cast<size_t>(fb_h - 1 - y) * row], row, &shot.rgb[static_cast<size_t>(y) * row]);
      }
      const std::string path = next_shot("window", &window_shots);
      st = render::write_png(path, shot);
      if (!st.ok()) return fail("view", st);
      std::printf("wrote %s\n", path.c_str());
      std::fflush(stdout);
    }
    glfwSwapBuffers(window);
    present_ms = ms_since(t_present);
    loop_ms = ms_since(t_loop);
    if (!frame_line.is_null()) {
      frame_line["present_ms"] = present_ms;
      frame_line["loop_ms"] = loop_ms;
      frames_json << frame_line.dump() << "\n";
      frames_json.flush();
      frame_line = nullptr;
    }

    // hold=MS: the step stays shown (blocks arrive, prefetches run) before the next.
    if (replay && step_done && ms_since(step_done_at) < steps[step].hold_ms) continue;
    if (replay && step_done) {
      ++step;
      if (step >= steps.size()) break;
      st = begin_step(step);
      if (!st.ok()) return fail("view", st);
    }
  }
  std::printf("voltree view: %lld frames\n", static_cast<long long>(frames));
  return 0;
}

}  // namespace
VOLTREE_COMMAND("view", "the interactive viewer (GLFW window; --replay: scripted)", run_view);
}  // namespace voltree::tools
