// A progress bar on stderr, drawn only when stderr is a terminal and at most ~10 times a
// second, so that logs and pipes stay clean.
#pragma once

#include <chrono>
#include <cstdint>
#include <cstdio>
#include <string>

namespace voltree::tools {

class ProgressBar {
 public:
  explicit ProgressBar(bool enabled) : enabled_(enabled), start_(Clock::now()) {}
  ~ProgressBar() { finish(); }

  void update(const std::string& phase, int64_t done, int64_t total) {
    if (!enabled_ || total <= 0) return;
    auto now = Clock::now();
    if (phase == phase_ && done < total && now - last_ < std::chrono::milliseconds(100)) return;
    if (phase != phase_ && !phase_.empty()) std::fputc('\n', stderr);
    phase_ = phase;
    last_ = now;
    double f = static_cast<double>(done) / static_cast<double>(total);
    int w = 40, fill = static_cast<int>(f * w);
    double secs = std::chrono::duration<double>(now - start_).count();
    std::fprintf(stderr, "\r%-8s [%s%s] %5.1f%%  %lld/%lld  %.1fs", phase.c_str(),
                 std::string(fill, '#').c_str(), std::string(w - fill, '.').c_str(), 100 * f,
                 static_cast<long long>(done), static_cast<long long>(total), secs);
    std::fflush(stderr);
    drawn_ = true;
  }
  void finish() {
    if (drawn_) std::fputc('\n', stderr);
    drawn_ = false;
  }

 private:
  using Clock = std::chrono::steady_clock;
  bool enabled_;
  bool drawn_ = false;
  std::string phase_;
  Clock::time_point start_, last_;
};

}  // namespace voltree::tools
