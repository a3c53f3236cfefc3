// voltree view's progressive schedule (issue 15 item 4): what the next frame is.
//
//   moving    the camera changed within the last `still_after`: the draw at a reduced
//             scale chosen so that the frame fits `moving_ms` (its learnt work outside the
//             draw taken off) at the measured cost per pixel
//             (1/4 .. 1, in eighths), and a smaller budget when that is not enough (a draw
//             costs per block too: the fraction of the budget falls by 0.7 after a moving
//             frame over `moving_ms`, and grows back by 1.25 under half of it), the
//             visibility savings on (θ, front fraction);
//   refining  still: full resolution, an exact visibility estimate, redrawn as blocks
//             arrive;
//   final     still, full resolution and every block of the cut drawn at its own level.
#pragma once

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdint>

#include "render/frame.h"

namespace voltree::tools {

struct ViewSchedule {
  using Clock = std::chrono::steady_clock;
  double moving_ms = 80;                   // the draw's target while the camera moves
  std::chrono::milliseconds still_after{150};
  double theta_deg = 5.0;                  // docs/PAPER.md §6: the paper's θ
  double front_fraction = 0.6;             // and its front part
  // The draw's measured cost per pixel (0: not yet), of moving frames and of full ones
  // apart: a draw has a fixed part per block, so a small image costs more per pixel.
  double moving_ms_per_pixel = 0, full_ms_per_pixel = 0;
  double budget_fraction = 1.0;             // of the budget, while moving (1/16 .. 1)
  // A moving frame's work outside the draw (visibility, selection, uploads), learnt: the
  // draw gets what is left of moving_ms (at least a quarter of it).
  double moving_overhead_ms = 0;
  Clock::time_point moved_at{};
  bool ever_moved = false;

  void moved(Clock::time_point now) {
    moved_at = now;
    ever_moved = true;
  }
  bool moving(Clock::time_point now) const { return ever_moved && now - moved_at < still_after; }
  // The draw's scale for a moving frame of w×h.
  double moving_scale(int w, int h) const {
    const double cost = moving_ms_per_pixel > 0 ? moving_ms_per_pixel : full_ms_per_pixel;
    if (cost <= 0) return 0.5;
    const double room = std::max(moving_ms - moving_overhead_ms, 0.25 * moving_ms);
    const double s = std::sqrt(room / (cost * std::max(1, w) * std::max(1, h)));
    return std::clamp(std::floor(s * 8) / 8, 0.25, 1.0);
  }
  // The budget of a moving frame (`leaves` stands for budget 0, full resolution).
  int64_t moving_budget(int64_t budget, int64_t leaves) const {
    if (budget_fraction >= 1.0) return budget;
    const int64_t full = budget == 0 ? leaves : budget;
    return std::max<int64_t>(std::min<int64_t>(full, 64), std::llround(full * budget_fraction));
  }
  // REQUIRES: rq's size and budget set.
  void apply(bool is_moving, int64_t leaves, render::FrameRequest* rq) const {
    const int w = rq->width, h = rq->height;
    rq->progressive = true;
    if (is_moving) rq->budget = moving_budget(rq->budget, leaves);
    rq->draw_scale = is_moving ? moving_scale(w, h) : 1.0;
    rq->visibility_theta_deg = is_moving ? theta_deg : 0.0;
    rq->front_fraction = is_moving ? front_fraction : 1.0;
  }
  // Learns the cost of a draw (an average that follows the last few frames).
  void drawn(const render::FrameReport& r, bool was_moving) {
    const double pixels = std::max(1, r.draw_width) * static_cast<double>(std::max(1, r.draw_height));
    const double cost = r.stats.draw_seconds * 1e3 / pixels;
    double& learnt = was_moving ? moving_ms_per_pixel : full_ms_per_pixel;
    learnt = learnt <= 0 ? cost : 0.5 * learnt + 0.5 * cost;
    if (was_moving) {
      // The whole frame counts (what the user waits for), not the draw alone.
      const double ms = std::max(r.total_ms, r.stats.draw_seconds * 1e3);
      const double overhead = ms - r.stats.draw_seconds * 1e3;
      moving_overhead_ms = moving_overhead_ms <= 0 ? overhead : 0.5 * moving_overhead_ms + 0.5 * overhead;
      if (ms > moving_ms) budget_fraction = std::max(1.0 / 16, budget_fraction * 0.7);
      if (ms < 0.5 * moving_ms) budget_fraction = std::min(1.0, budget_fraction * 1.25);
    }
  }
};

// A still frame is final once every block of its cut is drawn and its cut was selected by
// the errors of its own TF and metric (not the stand-ins of errors still being computed).
inline bool frame_settled(const render::FrameReport& r) { return r.complete && !r.errors_pending; }

inline const char* frame_phase(const render::FrameReport& r, bool is_moving) {
  if (is_moving) return "moving";
  return frame_settled(r) ? "final" : "refining";
}

}  // namespace voltree::tools
