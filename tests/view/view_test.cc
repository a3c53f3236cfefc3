// voltree view in a real X server: Xvfb on a display it picks itself (-displayfd), the
// built `voltree view` with real GL (llvmpipe through GLX), real input events through
// XTEST (xdotool), and real voltreed processes. Every wait is on a file or a process, with
// a deadline; nothing sleeps a fixed time.
#include <fcntl.h>
#include <gtest/gtest.h>
#include <poll.h>
#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <functional>
#include <nlohmann/json.hpp>
#include <sstream>
#include <string>
#include <thread>
#include <vector>

#include "integration/daemon_harness.h"

namespace voltree {
namespace {

using namespace testing_daemon;
using namespace std::chrono_literals;

// Polls `pred` every 20 ms until it holds or `timeout` passes.
bool wait_until(const std::function<bool()>& pred, std::chrono::milliseconds timeout) {
  const auto deadline = std::chrono::steady_clock::now() + timeout;
  while (std::chrono::steady_clock::now() < deadline) {
    if (pred()) return true;
    std::this_thread::sleep_for(20ms);
  }
  return pred();
}

std::string slurp(const std::string& path) {
  std::ifstream f(path);
  std::stringstream ss;
  ss << f.rdbuf();
  return ss.str();
}

// The JSON lines of a --frames-json file (complete lines only).
std::vector<nlohmann::json> frames(const std::string& path) {
  std::vector<nlohmann::json> out;
  std::istringstream in(slurp(path));
  std::string line;
  while (std::getline(in, line)) {
    if (line.empty()) continue;
    auto j = nlohmann::json::parse(line, nullptr, false);
    if (!j.is_discarded()) out.push_back(j);
  }
  return out;
}

// Xvfb on a free display: it writes the display number to the pipe once it accepts
// connections.
class XServer {
 public:
  XServer() {
    int p[2];
    if (::pipe(p) != 0) return;
    pid_ = ::fork();
    if (pid_ == 0) {
      ::close(p[0]);
      int null = ::open("/dev/null", O_WRONLY);
      if (null >= 0) {
        ::dup2(null, 1);
        ::dup2(null, 2);
      }
      const std::string fd = std::to_string(p[1]);
      ::execlp("Xvfb", "Xvfb", "-displayfd", fd.c_str(), "-screen", "0", "1024x768x24", "-nolisten",
               "tcp", "-noreset", static_cast<char*>(nullptr));
      ::_exit(127);
    }
    ::close(p[1]);
    std::string got;
    const auto deadline = std::chrono::steady_clock::now() + 30s;
    while (got.find('\n') == std::string::npos && std::chrono::steady_clock::now() < deadline) {
      pollfd pfd{p[0], POLLIN, 0};
      if (::poll(&pfd, 1, 200) <= 0) continue;
      char buf[32];
      const ssize_t r = ::read(p[0], buf, sizeof buf);
      if (r <= 0) break;
      got.append(buf, static_cast<size_t>(r));
    }
    ::close(p[0]);
    if (got.find('\n') != std::string::npos) display_ = ":" + got.substr(0, got.find('\n'));
  }
  ~XServer() {
    if (pid_ <= 0) return;
    ::kill(pid_, SIGTERM);
    if (!wait_until([&] { return ::waitpid(pid_, nullptr, WNOHANG) == pid_; }, 10s)) {
      ::kill(pid_, SIGKILL);
      ::waitpid(pid_, nullptr, 0);
    }
  }
  XServer(const XServer&) = delete;
  XServer& operator=(const XServer&) = delete;
  // ":N", or "" when Xvfb did not start.
  const std::string& display() const { return display_; }

 private:
  pid_t pid_ = -1;
  std::string display_;
};

// A command on the X display, output to `log`: `exec`ed by the shell, so pid() is its own.
class Process {
 public:
  Process(const std::string& cmd, const std::string& display, const std::string& log) : log_(log) {
    pid_ = ::fork();
    if (pid_ == 0) {
      ::setenv("DISPLAY", display.c_str(), 1);
      int fd = ::open(log.c_str(), O_WRONLY | O_CREAT | O_TRUNC, 0644);
      if (fd >= 0) {
        ::dup2(fd, 1);
        ::dup2(fd, 2);
      }
      const std::string line = "exec " + cmd + " < /dev/null";
      ::execl("/bin/sh", "sh", "-c", line.c_str(), static_cast<char*>(nullptr));
      ::_exit(127);
    }
  }
  ~Process() {
    if (running()) kill9();
  }
  Process(const Process&) = delete;
  Process& operator=(const Process&) = delete;
  pid_t pid() const { return pid_; }
  std::string log() const { return slurp(log_); }
  bool running() {
    if (pid_ <= 0 || done_) return false;
    int st = 0;
    if (::waitpid(pid_, &st, WNOHANG) == pid_) {
      done_ = true;
      status_ = st;
      return false;
    }
    return true;
  }
  // The exit code, or -1 when it did not exit in time (then it is killed) or died of a signal.
  int wait(std::chrono::milliseconds timeout) {
    if (!wait_until([&] { return !running(); }, timeout)) {
      kill9();
      return -1;
    }
    return WIFEXITED(status_) ? WEXITSTATUS(status_) : -1;
  }
  void kill9() {
    if (pid_ <= 0 || done_) return;
    ::kill(pid_, SIGKILL);
    ::waitpid(pid_, &status_, 0);
    done_ = true;
  }
  bool killed_by(int sig) const { return done_ && WIFSIGNALED(status_) && WTERMSIG(status_) == sig; }

 private:
  std::string log_;
  pid_t pid_ = -1;
  bool done_ = false;
  int status_ = 0;
};

// Runs a command with DISPLAY set and returns its stdout.
std::string capture(const std::string& display, const std::string& cmd, int* rc = nullptr) {
  const std::string line = "DISPLAY=" + display + " " + cmd;
  FILE* f = ::popen(line.c_str(), "r");
  std::string out;
  if (!f) return out;
  char buf[512];
  while (size_t n = std::fread(buf, 1, sizeof buf, f)) out.append(buf, n);
  const int st = ::pclose(f);
  if (rc) *rc = WIFEXITED(st) ? WEXITSTATUS(st) : -1;
  return out;
}

// The viewer's X window (it sets _NET_WM_PID), waiting for it to be mapped.
std::string window_of(const std::string& display, pid_t pid) {
  std::string out = capture(display, "timeout 30 xdotool search --sync --onlyvisible --pid " +
                                         std::to_string(pid) + " 2>/dev/null");
  std::istringstream in(out);
  std::string id;
  in >> id;
  return id;
}

// xdotool through XTEST (no synthetic XSendEvent): the pointer is moved into the window
// first, and the keyboard focus (PointerRoot without a window manager) follows it.
int xdotool(const std::string& display, const std::string& args) {
  int rc = -1;
  capture(display, "timeout 30 xdotool " + args + " 2>&1", &rc);
  return rc;
}

// `voltree diff --json`: the % of pixels at CIELUV ΔE >= 6 (NaN when it fails, e.g. the
// sizes differ: every comparison with it fails).
double delta_e_pct(const std::string& a, const std::string& b) {
  int rc = -1;
  const std::string out = capture("", voltree_bin() + " diff --json " + a + " " + b, &rc);
  if (rc != 0) return std::nan("");
  auto j = nlohmann::json::parse(out, nullptr, false);
  return j.is_discarded() ? std::nan("") : j["pct_ge_6"].get<double>();
}

bool have_tools() {
  return run("command -v Xvfb >/dev/null && command -v xdotool >/dev/null") == 0;
}

// No daemon on the default socket: the viewer and `voltree render` reconstruct locally
// unless a test names one.
std::string local_env(const TempDir& dir) { return "env VOLTREE_SOCKET=" + (dir / "none.sock") + " "; }

TEST(View, ReplayScreenshotsEqualVoltreeRender) {
  ASSERT_TRUE(have_tools()) << "Xvfb and xdotool: scripts/install-deps.sh";
  TempDir dir;
  const std::string store = ct_store(32);
  ASSERT_FALSE(store.empty());
  XServer x;
  ASSERT_FALSE(x.display().empty()) << "Xvfb did not start";
  {
    std::ofstream replay(dir / "replay.txt");
    replay << "# azimuth,elevation,zoom [budget]\n"
           << "30,15,1 40\n"
           << "120,10,1.3 80\n"
           << "\n"
           << "200,-20,0.9\n";
  }
  Process viewer(local_env(dir) + voltree_bin() + " view " + store +
                     " --tf ct-bone --size 256x256 --budget 0 --replay " + (dir / "replay.txt") +
                     " --screenshots " + (dir / "shots") + " --frames-json " + (dir / "frames.json"),
                 x.display(), dir / "viewer.log");
  ASSERT_EQ(viewer.wait(300s), 0) << viewer.log();
  // Each step: a first frame as the camera moves (a reduced draw scale), refined at full
  // resolution until every block of the cut is drawn (the final frame, screenshot).
  const auto all = frames(dir / "frames.json");
  std::vector<nlohmann::json> f;
  for (const auto& j : all) {
    if (j["phase"] == "final") f.push_back(j);
  }
  ASSERT_EQ(f.size(), 3u) << slurp(dir / "frames.json");
  for (int i = 0; i < 3; ++i) {
    auto first = std::find_if(all.begin(), all.end(), [&](const nlohmann::json& j) { return j["step"] == i + 1; });
    ASSERT_NE(first, all.end());
    EXPECT_EQ((*first)["phase"], "moving") << first->dump();
    EXPECT_EQ(f[i]["width"], 256);
    EXPECT_EQ(f[i]["draw_width"], 256);
    EXPECT_EQ(f[i]["missing"], 0);
    EXPECT_GE(f[i]["loop_ms"].get<double>(), f[i]["frame_ms"].get<double>());  // this frame's
  }
  const struct {
    const char* view;
    int budget;
  } steps[] = {{"30,15,1", 40}, {"120,10,1.3", 80}, {"200,-20,0.9", 0}};
  for (int i = 0; i < 3; ++i) {
    char name[32];
    std::snprintf(name, sizeof name, "step-%03d.png", i + 1);
    const std::string shot = (dir / "shots") + "/" + name;
    ASSERT_TRUE(std::filesystem::exists(shot)) << viewer.log();
    EXPECT_EQ(f[i]["step"], i + 1);
    EXPECT_EQ(f[i]["view"], steps[i].view);
    EXPECT_EQ(f[i]["budget"], steps[i].budget);
    EXPECT_EQ(f[i]["source"], "local");
    if (steps[i].budget > 0) {
      EXPECT_LE(f[i]["blocks"].get<int>(), steps[i].budget);
    }
    const std::string ref = dir / ("render-" + std::to_string(i + 1) + ".png");
    ASSERT_EQ(run(local_env(dir) + voltree_bin() + " render " + store + " --tf ct-bone --size 256x256 --view " +
                  steps[i].view + " --budget " + std::to_string(steps[i].budget) + " -o " + ref +
                  " > /dev/null"),
              0);
    const double pct = delta_e_pct(shot, ref);
    EXPECT_LE(pct, 0.1) << "step " << i + 1 << ": " << shot << " vs " << ref;
    std::printf("step %d (%s, budget %d): %.4f%% of pixels at dE >= 6 vs voltree render; frame %.1f ms\n",
                i + 1, steps[i].view, steps[i].budget, pct, f[i]["frame_ms"].get<double>());
  }
  // The steps differ from each other (the views do).
  EXPECT_GT(delta_e_pct((dir / "shots") + "/step-001.png", (dir / "shots") + "/step-002.png"), 1.0);
}

TEST(View, MouseAndKeysMoveTheCameraAndTakeScreenshots) {
  ASSERT_TRUE(have_tools()) << "Xvfb and xdotool: scripts/install-deps.sh";
  TempDir dir;
  const std::string store = ct_store(32);
  ASSERT_FALSE(store.empty());
  XServer x;
  ASSERT_FALSE(x.display().empty()) << "Xvfb did not start";
  const std::string json = dir / "frames.json", shots = dir / "shots";
  Process viewer(local_env(dir) + voltree_bin() + " view " + store +
                     " --tf ct-bone --size 480x360 --budget 40 --screenshots " + shots +
                     " --frames-json " + json,
                 x.display(), dir / "viewer.log");
  ASSERT_TRUE(wait_until([&] { return !frames(json).empty() || !viewer.running(); }, 120s))
      << viewer.log();
  ASSERT_TRUE(viewer.running()) << viewer.log();
  const std::string w = window_of(x.display(), viewer.pid());
  ASSERT_FALSE(w.empty()) << "no window for pid " << viewer.pid();
  const nlohmann::json first = frames(json).front();
  EXPECT_EQ(first["view"], "30,15,1");

  // s: the initial view.
  ASSERT_EQ(xdotool(x.display(), "mousemove --window " + w + " 400 300 key s"), 0);
  const std::string shot1 = shots + "/view-001.png";
  ASSERT_TRUE(wait_until([&] { return std::filesystem::exists(shot1); }, 60s)) << viewer.log();

  // Left drag (orbit) and wheel up (zoom in), then s again.
  ASSERT_EQ(xdotool(x.display(), "mousemove --window " + w + " 400 300 mousedown 1 mousemove --window " +
                                     w + " 450 320 mouseup 1"),
            0);
  ASSERT_EQ(xdotool(x.display(), "mousemove --window " + w + " 400 300 click 4"), 0);
  ASSERT_TRUE(wait_until(
      [&] {
        const auto f = frames(json);
        if (f.empty()) return false;
        // 50 px right: azimuth 30 - 0.4 * 50 = 10; 20 px down: elevation 15 + 8 = 23; one
        // wheel step up: zoom 1.15.
        return f.back()["view"] == "10,23,1.15";
      },
      60s))
      << slurp(json) << viewer.log();
  ASSERT_EQ(xdotool(x.display(), "mousemove --window " + w + " 400 300 key s"), 0);
  const std::string shot2 = shots + "/view-002.png";
  ASSERT_TRUE(wait_until([&] { return std::filesystem::exists(shot2); }, 60s)) << viewer.log();
  const nlohmann::json moved = frames(json).back();
  std::printf("after the drag and the wheel: view %s, frame %.1f ms\n",
              moved["view"].get<std::string>().c_str(), moved["frame_ms"].get<double>());
  EXPECT_EQ(moved["view"], "10,23,1.15");
  EXPECT_GT(delta_e_pct(shot1, shot2), 1.0);

  // r: back to the initial view; q quits with 0.
  ASSERT_EQ(xdotool(x.display(), "mousemove --window " + w + " 400 300 key r"), 0);
  ASSERT_TRUE(wait_until([&] { return frames(json).back()["view"] == "30,15,1"; }, 60s)) << slurp(json);
  ASSERT_EQ(xdotool(x.display(), "mousemove --window " + w + " 400 300 key q"), 0);
  EXPECT_EQ(viewer.wait(60s), 0) << viewer.log();
}

TEST(View, TwoViewersOnOneDaemonSurviveOneKilled) {
  ASSERT_TRUE(have_tools()) << "Xvfb and xdotool: scripts/install-deps.sh";
  TempDir dir;
  const std::string store = ct_store(32);
  ASSERT_FALSE(store.empty());
  DaemonProcess d(dir, {"--mem", "256M", "--disk", "0", store});
  ASSERT_TRUE(d.wait_ready());
  XServer x;
  ASSERT_FALSE(x.display().empty()) << "Xvfb did not start";
  auto start = [&](const std::string& name) {
    return std::make_unique<Process>(voltree_bin() + " view " + store + " --tf ct-bone --socket " + d.socket() +
                                         " --size 320x320 --budget 40 --screenshots " + (dir / name) +
                                         " --frames-json " + (dir / (name + ".json")),
                                     x.display(), dir / (name + ".log"));
  };
  auto a = start("a");
  auto b = start("b");
  for (auto* p : {a.get(), b.get()}) {
    const std::string name = p == a.get() ? "a" : "b";
    ASSERT_TRUE(wait_until([&] { return !frames(dir / (name + ".json")).empty() || !p->running(); }, 120s))
        << p->log();
    ASSERT_TRUE(p->running()) << p->log();
    EXPECT_EQ(frames(dir / (name + ".json")).front()["source"], "daemon") << p->log();
  }
  const std::string wb = window_of(x.display(), b->pid());
  ASSERT_FALSE(wb.empty());

  a->kill9();
  EXPECT_TRUE(a->killed_by(SIGKILL));
  ASSERT_TRUE(d.running()) << d.log();

  // The other viewer goes on: ] doubles its budget (a new cut from the daemon), s saves it.
  ASSERT_EQ(xdotool(x.display(), "mousemove --window " + wb + " 300 300 key bracketright"), 0);
  ASSERT_TRUE(wait_until([&] { return frames(dir / "b.json").back()["budget"] == 80; }, 60s))
      << slurp(dir / "b.json") << b->log();
  const auto last = frames(dir / "b.json").back();
  EXPECT_EQ(last["source"], "daemon");
  EXPECT_GT(last["blocks"].get<int>(), 40);
  ASSERT_EQ(xdotool(x.display(), "mousemove --window " + wb + " 300 300 key s"), 0);
  ASSERT_TRUE(wait_until([&] { return std::filesystem::exists((dir / "b") + "/view-001.png"); }, 60s))
      << b->log();
  EXPECT_TRUE(b->running());
  // The daemon still serves: its counters, and a third client's image.
  EXPECT_EQ(run(voltree_bin() + " stat --socket " + d.socket() + " > /dev/null"), 0);
  EXPECT_EQ(run(voltree_bin() + " render " + store + " --tf ct-bone --budget 40 --size 64x64 --socket " +
                d.socket() + " -o " + (dir / "third.png") + " > /dev/null"),
            0);
  ASSERT_EQ(xdotool(x.display(), "mousemove --window " + wb + " 300 300 key q"), 0);
  EXPECT_EQ(b->wait(60s), 0) << b->log();
  EXPECT_TRUE(d.running()) << d.log();
}

// Issue 15 item 5: the second viewer's first frame of a store the first one has shown comes
// from the daemon's RAM: every block of its cut is a hit, none is requested.
TEST(View, TheSecondViewerOfAStoreHitsTheDaemonsCache) {
  ASSERT_TRUE(have_tools()) << "Xvfb and xdotool: scripts/install-deps.sh";
  TempDir dir;
  const std::string store = ct_store(16);
  ASSERT_FALSE(store.empty());
  DaemonProcess d(dir, {"--mem", "256M", "--disk", "0", store});
  ASSERT_TRUE(d.wait_ready());
  XServer x;
  ASSERT_FALSE(x.display().empty()) << "Xvfb did not start";
  {
    std::ofstream replay(dir / "replay.txt");
    replay << "40,20,1.1 120\n";
  }
  auto show = [&](const std::string& name) {
    Process p(voltree_bin() + " view " + store + " --tf ct-bone --socket " + d.socket() +
                  " --size 256x256 --replay " + (dir / "replay.txt") + " --screenshots " + (dir / name) +
                  " --frames-json " + (dir / (name + ".json")),
              x.display(), dir / (name + ".log"));
    EXPECT_EQ(p.wait(300s), 0) << p.log();
    return frames(dir / (name + ".json"));
  };
  const auto a = show("a");
  ASSERT_FALSE(a.empty());
  EXPECT_EQ(a.front()["source"], "daemon");
  EXPECT_GT(a.front()["requested"].get<int>(), 0) << a.front().dump();  // a cold daemon
  const auto b = show("b");
  ASSERT_FALSE(b.empty());
  int leases = 0;
  for (const auto& f : b) {
    if (!f["new_lease"].get<bool>()) continue;
    ++leases;
    EXPECT_EQ(f["requested"], 0) << f.dump();
    EXPECT_GT(f["hits"].get<int>(), 0) << f.dump();
  }
  EXPECT_GE(leases, 1);
  EXPECT_EQ(b.front()["missing"], 0) << b.front().dump();  // drawn whole at once
  EXPECT_EQ(b.back()["phase"], "final");
  std::printf("first viewer: %d hits, %d requested; second: %d hits, %d requested\n",
              a.front()["hits"].get<int>(), a.front()["requested"].get<int>(), b.front()["hits"].get<int>(),
              b.front()["requested"].get<int>());
  EXPECT_LE(delta_e_pct((dir / "a") + "/step-001.png", (dir / "b") + "/step-001.png"), 0.1);
}

// Issue 15 item 3: a --tf FILE that changes on disk is reloaded; the next screenshot changes.
TEST(View, ATransferFunctionFileChangedOnDiskIsReloaded) {
  ASSERT_TRUE(have_tools()) << "Xvfb and xdotool: scripts/install-deps.sh";
  TempDir dir;
  const std::string store = ct_store(32);
  ASSERT_FALSE(store.empty());
  XServer x;
  ASSERT_FALSE(x.display().empty()) << "Xvfb did not start";
  const std::string presets = std::string(VOLTREE_SOURCE_DIR) + "/presets/";
  const std::string tf = dir / "tf.json";
  std::filesystem::copy_file(presets + "ct-bone.json", tf);
  const std::string json = dir / "frames.json", shots = dir / "shots";
  Process viewer(local_env(dir) + voltree_bin() + " view " + store + " --tf " + tf +
                     " --size 320x240 --budget 60 --screenshots " + shots + " --frames-json " + json,
                 x.display(), dir / "viewer.log");
  ASSERT_TRUE(wait_until([&] { return !frames(json).empty() || !viewer.running(); }, 120s)) << viewer.log();
  const std::string w = window_of(x.display(), viewer.pid());
  ASSERT_FALSE(w.empty()) << "no window for pid " << viewer.pid();
  ASSERT_EQ(xdotool(x.display(), "mousemove --window " + w + " 300 200 key s"), 0);
  const std::string shot1 = shots + "/view-001.png";
  ASSERT_TRUE(wait_until([&] { return std::filesystem::exists(shot1); }, 60s)) << viewer.log();

  // Another TF, written next to the file and renamed over it (as editors save).
  std::filesystem::copy_file(presets + "ct-skin-bone.json", tf + ".new");
  std::filesystem::rename(tf + ".new", tf);
  ASSERT_TRUE(wait_until(
      [&] {
        for (const auto& f : frames(json)) {
          if (f.contains("tf_ms")) return true;
        }
        return false;
      },
      60s))
      << slurp(json) << viewer.log();
  EXPECT_NE(viewer.log().find("reloaded " + tf), std::string::npos) << viewer.log();
  ASSERT_EQ(xdotool(x.display(), "mousemove --window " + w + " 300 200 key s"), 0);
  const std::string shot2 = shots + "/view-002.png";
  ASSERT_TRUE(wait_until([&] { return std::filesystem::exists(shot2); }, 60s)) << viewer.log();
  EXPECT_GT(delta_e_pct(shot1, shot2), 1.0);
  ASSERT_EQ(xdotool(x.display(), "mousemove --window " + w + " 300 200 key q"), 0);
  EXPECT_EQ(viewer.wait(60s), 0) << viewer.log();
}

// Issue 15 items 3 and 7: a TF edit through the panel (key t opens the editor; a click on
// its canvas adds an opacity point) recomputes the errors and recuts: the cut and the image
// change.
TEST(View, AnEditInTheTransferFunctionPanelChangesTheCut) {
  ASSERT_TRUE(have_tools()) << "Xvfb and xdotool: scripts/install-deps.sh";
  TempDir dir;
  const std::string store = ct_store(32);
  ASSERT_FALSE(store.empty());
  XServer x;
  ASSERT_FALSE(x.display().empty()) << "Xvfb did not start";
  const std::string json = dir / "frames.json", shots = dir / "shots";
  Process viewer(local_env(dir) + voltree_bin() + " view " + store +
                     " --tf ct-bone --size 640x480 --budget 60 --screenshots " + shots + " --frames-json " + json,
                 x.display(), dir / "viewer.log");
  ASSERT_TRUE(wait_until([&] { return !frames(json).empty() || !viewer.running(); }, 120s)) << viewer.log();
  const std::string w = window_of(x.display(), viewer.pid());
  ASSERT_FALSE(w.empty()) << "no window for pid " << viewer.pid();
  // Away from both panels: the view, then the editor opened (p: a loop has drawn it).
  ASSERT_EQ(xdotool(x.display(), "mousemove --window " + w + " 600 40 key s"), 0);
  ASSERT_TRUE(wait_until([&] { return std::filesystem::exists(shots + "/view-001.png"); }, 60s)) << viewer.log();
  const auto before = frames(json).back();
  ASSERT_EQ(xdotool(x.display(), "mousemove --window " + w + " 600 40 key t key p"), 0);
  ASSERT_TRUE(wait_until([&] { return std::filesystem::exists(shots + "/window-001.png"); }, 60s)) << viewer.log();
  // Where the editor's canvas is (the viewer reports it once the editor is open). A click
  // at a low value (soft tissue, hidden by ct-bone) with a high opacity adds a point there.
  // It settles over its first frames: the viewer says when it has.
  nlohmann::json canvas;
  ASSERT_TRUE(wait_until(
      [&] {
        for (const auto& f : frames(json)) {
          if (f.value("tf_canvas_settled", false)) canvas = f["tf_canvas"];
        }
        return !canvas.is_null();
      },
      60s))
      << slurp(json) << viewer.log();
  const double x0 = canvas[0], y0 = canvas[1], x1 = canvas[2], y1 = canvas[3];
  ASSERT_GT(x1 - x0, 50) << canvas.dump();
  const int click_x = static_cast<int>(std::lround(x0 + 0.107 * (x1 - x0)));
  const int click_y = static_cast<int>(std::lround(y0 + 0.2 * (y1 - y0)));
  ASSERT_EQ(xdotool(x.display(), "mousemove --window " + w + " " + std::to_string(click_x) + " " +
                                     std::to_string(click_y) + " click 1"),
            0);
  ASSERT_TRUE(wait_until(
      [&] {
        for (const auto& f : frames(json)) {
          if (f.contains("tf_ms")) return true;
        }
        return false;
      },
      60s))
      << slurp(json) << viewer.log();
  ASSERT_EQ(xdotool(x.display(), "mousemove --window " + w + " 600 40 key s"), 0);
  ASSERT_TRUE(wait_until([&] { return std::filesystem::exists(shots + "/view-002.png"); }, 60s)) << viewer.log();
  const auto after = frames(json).back();
  EXPECT_NE(after["blocks_per_level"], before["blocks_per_level"]) << before.dump() << "\n" << after.dump();
  EXPECT_GT(delta_e_pct(shots + "/view-001.png", shots + "/view-002.png"), 1.0);
  ASSERT_EQ(xdotool(x.display(), "mousemove --window " + w + " 600 40 key q"), 0);
  EXPECT_EQ(viewer.wait(60s), 0) << viewer.log();
}

// A time series (a folder of volumes imported as one store per step): replayed steps name
// their time; each step's screenshot is `voltree render --time T` of that view, the steps
// differ, and once a step is refined its neighbours are asked for the same cut.
TEST(View, ATimeSeriesShowsEachStepAndPrefetchesItsNeighbours) {
  ASSERT_TRUE(have_tools()) << "Xvfb and xdotool: scripts/install-deps.sh";
  TempDir dir;
  constexpr int kX = 48, kY = 40, kZ = 32, kSteps = 3;
  std::filesystem::create_directories(dir / "steps");
  for (int t = 0; t < kSteps; ++t) {
    // A dense ball (i16, in HU) that moves along x.
    std::string bytes;
    for (int z = 0; z < kZ; ++z)
      for (int y = 0; y < kY; ++y)
        for (int x = 0; x < kX; ++x) {
          const double dx = x - 12 - 10 * t, dy = y - 20, dz = z - 16;
          const int16_t v = dx * dx + dy * dy + dz * dz < 80 ? 1600 : -1000 + (x * 7 + y * 3 + z) % 11;
          bytes.append(reinterpret_cast<const char*>(&v), 2);
        }
    std::ofstream f(dir / ("steps/t" + std::to_string(t) + ".nrrd"), std::ios::binary);
    f << "NRRD0004\ntype: short\ndimension: 3\nsizes: " << kX << " " << kY << " " << kZ
      << "\nendian: little\nencoding: raw\n\n"
      << bytes;
  }
  const std::string series = dir / "s.voltree";
  ASSERT_EQ(run(voltree_bin() + " import " + (dir / "steps") + " -q --block 8 -o " + series + " > /dev/null"), 0);
  XServer x;
  ASSERT_FALSE(x.display().empty()) << "Xvfb did not start";
  {
    std::ofstream replay(dir / "replay.txt");
    replay << "30,15,1 0 time=0\n"
           << "30,15,1 0 time=2\n"
           << "30,15,1 0 time=1\n";
  }
  Process viewer(local_env(dir) + voltree_bin() + " view " + series + " --tf ct-bone --size 192x192 --replay " +
                     (dir / "replay.txt") + " --screenshots " + (dir / "shots") + " --frames-json " +
                     (dir / "frames.json"),
                 x.display(), dir / "viewer.log");
  ASSERT_EQ(viewer.wait(300s), 0) << viewer.log();
  std::vector<nlohmann::json> finals;
  for (const auto& j : frames(dir / "frames.json")) {
    if (j["phase"] == "final") finals.push_back(j);
  }
  ASSERT_EQ(finals.size(), 3u) << slurp(dir / "frames.json");
  const int times[] = {0, 2, 1};
  for (int i = 0; i < 3; ++i) {
    EXPECT_EQ(finals[i]["time"], times[i]) << finals[i].dump();
    char name[32];
    std::snprintf(name, sizeof name, "step-%03d.png", i + 1);
    const std::string shot = (dir / "shots") + "/" + name;
    const std::string ref = dir / ("render-t" + std::to_string(times[i]) + ".png");
    ASSERT_EQ(run(local_env(dir) + voltree_bin() + " render " + series + " --time " + std::to_string(times[i]) +
                  " --tf ct-bone --size 192x192 --view 30,15,1 --budget 0 -o " + ref + " > /dev/null"),
              0);
    EXPECT_LE(delta_e_pct(shot, ref), 0.1) << "time " << times[i];
  }
  // The ball moved: the steps' images differ.
  EXPECT_GT(delta_e_pct((dir / "shots") + "/step-001.png", (dir / "shots") + "/step-002.png"), 1.0);
  // Step 0 refined: step 1 was asked for its cut. Step 2: step 1 again (a new cut there is
  // the same, so not asked twice). Step 1: steps 0 and 2.
  const int cut = finals[0]["blocks"];
  EXPECT_EQ(finals[0]["prefetched"], cut) << finals[0].dump();
  EXPECT_GE(finals[2]["prefetched"].get<int>(), 2 * cut) << finals[2].dump();
}

// A replay step's tf=NAME is checked when the file is read, before the window opens (or
// the display is looked for), and the error names its line; it failed at that step, after
// the steps before it were drawn.
TEST(View, AReplaysUnknownTransferFunctionFailsAtItsLineBeforeTheWindowOpens) {
  TempDir dir;
  const std::string store = ct_store(32);
  ASSERT_FALSE(store.empty());
  { std::ofstream(dir / "replay.txt") << "30,15,1\n60,15,1 tf=no-such-tf\n"; }
  const std::string err = dir / "err";
  const int rc = run("env -u DISPLAY -u WAYLAND_DISPLAY " + voltree_bin() + " view " + store + " --replay " +
                     (dir / "replay.txt") + " > /dev/null 2> " + err);
  EXPECT_EQ(rc, 1);
  const std::string e = slurp(err);
  EXPECT_NE(e.find("replay.txt:2: tf=no-such-tf"), std::string::npos) << e;
  EXPECT_EQ(e.find("xvfb-run"), std::string::npos) << e;
}

// A folder or a binary file given as --replay is said to be one, its bytes not echoed.
TEST(View, AReplayThatIsNoTextIsAClearError) {
  TempDir dir;
  const std::string store = ct_store(32);
  ASSERT_FALSE(store.empty());
  { std::ofstream(dir / "bin.steps", std::ios::binary) << std::string("30,15,1\n\x01\x02PUM\x7f\x03\n", 14); }
  const std::string err = dir / "err";
  for (const std::string& replay : {dir.path(), dir / "bin.steps"}) {
    const int rc = run("env -u DISPLAY -u WAYLAND_DISPLAY " + voltree_bin() + " view " + store + " --replay " +
                       replay + " > /dev/null 2> " + err);
    EXPECT_EQ(rc, 1) << replay;
    const std::string e = slurp(err);
    EXPECT_NE(e.find(replay == dir.path() ? "is a folder" : "bin.steps:2 is not text"), std::string::npos) << e;
    EXPECT_EQ(e.find('\x01'), std::string::npos) << e;
  }
}

TEST(View, NoDisplayIsAClearError) {
  TempDir dir;
  const std::string store = ct_store(32);
  ASSERT_FALSE(store.empty());
  const std::string err = dir / "err";
  const int rc = run("env -u DISPLAY -u WAYLAND_DISPLAY " + voltree_bin() + " view " + store +
                     " > /dev/null 2> " + err);
  EXPECT_EQ(rc, 1);
  const std::string e = slurp(err);
  EXPECT_NE(e.find("xvfb-run"), std::string::npos) << e;
  EXPECT_NE(e.find("voltree render"), std::string::npos) << e;
  // A display that is not there.
  EXPECT_EQ(run("DISPLAY=:987 " + voltree_bin() + " view " + store + " > /dev/null 2> " + err), 1);
  EXPECT_NE(slurp(err).find("xvfb-run"), std::string::npos) << slurp(err);
}

}  // namespace
}  // namespace voltree
