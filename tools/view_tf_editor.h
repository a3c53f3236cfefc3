// voltree view's transfer-function editor (issue 15 item 3): an ImGui canvas over the
// store's value histogram (summary tables: no voxel pass; storage/value_histogram.h), with the opacity
// points as a polyline and the colour points on a gradient bar below. Drag a point to move
// it; click elsewhere on the canvas to add an opacity point there, on the bar a colour
// point (and drag it on); right-click a point to remove it; the selected colour point's colour is edited below.
// Presets, and load / save as ParaView JSON.
//
// The editor keeps the TF in data units; draw() returns true when it changed (the caller
// sets it on the pipeline in the same frame, which recomputes the errors through the
// tables and recuts).
#pragma once

#include <string>
#include <vector>

#include "storage/status.h"
#include "storage/store.h"
#include "storage/transfer_function.h"

namespace voltree::tools {

class TfEditor {
 public:
  // The histogram of voltree hist (the node histograms of one level), in data units over the volume's range.
  static Result<TfEditor> Create(const Store& store, const TransferFunction& data_tf);

  // The editor, in the current ImGui window. True when the TF changed; `dragging` says a drag is in progress.
  bool draw(bool* dragging);
  const TransferFunction& tf() const { return tf_; }
  void set(const TransferFunction& data_tf);
  // Where the opacity canvas was last drawn, in window coordinates (what a scripted click
  // aims at; --frames-json reports it).
  struct Rect {
    float x0 = 0, y0 = 0, x1 = 0, y1 = 0;
    bool operator==(const Rect&) const = default;
  };
  const Rect& canvas() const { return canvas_; }
  // Why the last load or save failed ("" when it did not).
  const std::string& message() const { return message_; }

 private:
  TfEditor() = default;
  bool rebuild();  // tf_ from the points; false (and message_) when they are invalid
  bool draw_canvas(bool* dragging);
  bool draw_files();
  // A loaded TF taken into the editor (true), or its error kept in message_ (false).
  bool adopt(const Result<TransferFunction>& loaded);

  double lo_ = 0, hi_ = 1;           // the canvas's value range, data units
  std::vector<float> bars_;          // log-scaled counts in [0, 1], evenly over [lo, hi]
  std::vector<TransferFunction::ColourPoint> colour_;
  std::vector<TransferFunction::OpacityPoint> opacity_;
  TransferFunction::ColourSpace space_ = TransferFunction::ColourSpace::kRgb;
  TransferFunction tf_;
  int drag_opacity_ = -1, drag_colour_ = -1, selected_colour_ = 0;
  int preset_ = -1;
  char path_[256] = "tf.json";
  std::string message_;
  Rect canvas_;
};

}  // namespace voltree::tools
