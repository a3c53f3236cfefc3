#include "tools/view_tf_editor.h"

#include <imgui.h>

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>

#include "storage/value_histogram.h"

namespace voltree::tools {
namespace {

constexpr float kCanvasW = 300, kCanvasH = 110, kBarH = 14, kPick = 6;
constexpr int kBars = 120;

ImU32 colour_of(const Rgba& c, float alpha = 1.0f) {
  return IM_COL32(static_cast<int>(std::clamp(c.r, 0.0f, 1.0f) * 255), static_cast<int>(std::clamp(c.g, 0.0f, 1.0f) * 255),
                  static_cast<int>(std::clamp(c.b, 0.0f, 1.0f) * 255), static_cast<int>(alpha * 255));
}

}  // namespace

Result<TfEditor> TfEditor::Create(const Store& store, const TransferFunction& data_tf) {
  TfEditor e;
  // The same histogram as `voltree hist` (summary tables, no voxel pass), in even bins
  // over the range, heights on a log scale (a few values hold most voxels).
  ASSIGN_OR_RETURN(ValueHistogram h, value_histogram(store, kBars));
  e.lo_ = h.lo;
  e.hi_ = h.hi;
  const std::vector<double>& counts = h.bins;
  const double top = std::log1p(*std::max_element(counts.begin(), counts.end()));
  e.bars_.resize(kBars);
  for (int i = 0; i < kBars; ++i) e.bars_[i] = top > 0 ? static_cast<float>(std::log1p(counts[i]) / top) : 0.0f;
  e.set(data_tf);
  return e;
}

bool TfEditor::adopt(const Result<TransferFunction>& loaded) {
  if (!loaded.ok()) {
    message_ = loaded.status().message();
    return false;
  }
  set(*loaded);
  message_.clear();
  return true;
}

void TfEditor::set(const TransferFunction& data_tf) {
  tf_ = data_tf;
  colour_ = data_tf.colour_points();
  opacity_ = data_tf.opacity_points();
  space_ = data_tf.colour_space();
  selected_colour_ = std::clamp(selected_colour_, 0, static_cast<int>(colour_.size()) - 1);
  drag_opacity_ = drag_colour_ = -1;
}

bool TfEditor::rebuild() {
  auto tf = TransferFunction::FromPoints(colour_, opacity_, space_, tf_.name());
  if (!tf.ok()) {
    message_ = tf.status().message();
    return false;
  }
  tf_ = std::move(tf).value();
  message_.clear();
  return true;
}

bool TfEditor::draw(bool* dragging) {
  bool changed = draw_canvas(dragging);
  changed |= draw_files();
  if (!message_.empty()) ImGui::TextColored(ImVec4(1, 0.4f, 0.3f, 1), "%s", message_.c_str());
  return changed;
}

bool TfEditor::draw_canvas(bool* dragging) {
  const ImVec2 p0 = ImGui::GetCursorScreenPos();
  const float bar_y = p0.y + kCanvasH + 4;
  canvas_ = {p0.x, p0.y, p0.x + kCanvasW, p0.y + kCanvasH};
  ImGui::InvisibleButton("tf canvas", ImVec2(kCanvasW, kCanvasH + 4 + kBarH),
                         ImGuiButtonFlags_MouseButtonLeft | ImGuiButtonFlags_MouseButtonRight);
  const bool hovered = ImGui::IsItemHovered();
  auto x_of = [&](double v) { return p0.x + static_cast<float>((v - lo_) / (hi_ - lo_)) * kCanvasW; };
  auto y_of = [&](double o) { return p0.y + static_cast<float>(1.0 - o) * kCanvasH; };
  auto value_at = [&](float x) { return lo_ + std::clamp((x - p0.x) / kCanvasW, 0.0f, 1.0f) * (hi_ - lo_); };
  auto opacity_at = [&](float y) { return std::clamp(1.0 - (y - p0.y) / kCanvasH, 0.0, 1.0); };

  ImDrawList* dl = ImGui::GetWindowDrawList();
  dl->AddRectFilled(p0, ImVec2(p0.x + kCanvasW, p0.y + kCanvasH), IM_COL32(16, 16, 16, 220));
  for (int i = 0; i < kBars; ++i) {
    const float x0 = p0.x + i * kCanvasW / kBars, x1 = p0.x + (i + 1) * kCanvasW / kBars;
    dl->AddRectFilled(ImVec2(x0, p0.y + kCanvasH * (1 - bars_[i])), ImVec2(x1, p0.y + kCanvasH),
                      IM_COL32(90, 90, 100, 255));
  }
  // The opacity curve as sampled (midpoint and sharpness shape it), its points, the colours.
  constexpr int kSteps = 150;
  for (int i = 0; i < kSteps; ++i) {
    const double v0 = lo_ + (hi_ - lo_) * i / kSteps, v1 = lo_ + (hi_ - lo_) * (i + 1) / kSteps;
    dl->AddLine(ImVec2(x_of(v0), y_of(tf_.sample(v0).a)), ImVec2(x_of(v1), y_of(tf_.sample(v1).a)),
                IM_COL32(255, 220, 120, 255), 1.5f);
    dl->AddRectFilled(ImVec2(x_of(v0), bar_y), ImVec2(x_of(v1) + 1, bar_y + kBarH), colour_of(tf_.sample(v0)));
  }
  for (size_t i = 0; i < opacity_.size(); ++i) {
    dl->AddCircleFilled(ImVec2(x_of(opacity_[i].x), y_of(opacity_[i].opacity)), 4,
                        static_cast<int>(i) == drag_opacity_ ? IM_COL32(255, 255, 255, 255) : IM_COL32(255, 180, 60, 255));
  }
  for (size_t i = 0; i < colour_.size(); ++i) {
    const float x = x_of(colour_[i].x);
    const ImU32 edge = static_cast<int>(i) == selected_colour_ ? IM_COL32(255, 255, 255, 255) : IM_COL32(0, 0, 0, 255);
    dl->AddTriangleFilled(ImVec2(x, bar_y + kBarH - 5), ImVec2(x - 5, bar_y + kBarH + 4), ImVec2(x + 5, bar_y + kBarH + 4), edge);
  }

  bool changed = false;
  const ImVec2 m = ImGui::GetIO().MousePos;
  const bool on_bar = m.y >= bar_y - 2;
  auto nearest_opacity = [&] {
    int best = -1;
    float best_d = kPick;
    for (size_t i = 0; i < opacity_.size(); ++i) {
      const float d = std::hypot(x_of(opacity_[i].x) - m.x, y_of(opacity_[i].opacity) - m.y);
      if (d <= best_d) best_d = d, best = static_cast<int>(i);
    }
    return best;
  };
  auto nearest_colour = [&] {
    int best = -1;
    float best_d = kPick;
    for (size_t i = 0; i < colour_.size(); ++i) {
      const float d = std::abs(x_of(colour_[i].x) - m.x);
      if (d <= best_d) best_d = d, best = static_cast<int>(i);
    }
    return best;
  };
  if (hovered && ImGui::IsMouseClicked(ImGuiMouseButton_Left)) {
    // On a point: drag it. Elsewhere: a new point there (dragged until the release).
    const double v = value_at(m.x);
    drag_opacity_ = on_bar ? -1 : nearest_opacity();
    drag_colour_ = on_bar ? nearest_colour() : -1;
    if (on_bar && drag_colour_ < 0) {
      const Rgba c = tf_.sample(v);
      colour_.push_back({v, c.r, c.g, c.b});
      std::sort(colour_.begin(), colour_.end(), [](const auto& a, const auto& b) { return a.x < b.x; });
      drag_colour_ = static_cast<int>(std::find_if(colour_.begin(), colour_.end(), [&](const auto& p) { return p.x == v; }) -
                                      colour_.begin());
      changed = rebuild();
    } else if (!on_bar && drag_opacity_ < 0) {
      opacity_.push_back({v, opacity_at(m.y), 0.5, 0.0});
      std::sort(opacity_.begin(), opacity_.end(), [](const auto& a, const auto& b) { return a.x < b.x; });
      drag_opacity_ = static_cast<int>(std::find_if(opacity_.begin(), opacity_.end(), [&](const auto& p) { return p.x == v; }) -
                                       opacity_.begin());
      changed = rebuild();
    }
    if (drag_colour_ >= 0) selected_colour_ = drag_colour_;
  } else if (hovered && ImGui::IsMouseClicked(ImGuiMouseButton_Right)) {
    const int o = on_bar ? -1 : nearest_opacity(), c = on_bar ? nearest_colour() : -1;
    if (o >= 0) opacity_.erase(opacity_.begin() + o);
    if (c >= 0 && colour_.size() > 1) colour_.erase(colour_.begin() + c);
    if (o >= 0 || c >= 0) changed = rebuild();
    selected_colour_ = std::clamp(selected_colour_, 0, static_cast<int>(colour_.size()) - 1);
  }
  if (!ImGui::IsMouseDown(ImGuiMouseButton_Left)) drag_opacity_ = drag_colour_ = -1;
  // A dragged point stays between its neighbours (the points stay sorted).
  auto between = [&](auto& points, int i, double v) {
    const double left = i > 0 ? points[i - 1].x : lo_ - (hi_ - lo_);
    const double right = i + 1 < static_cast<int>(points.size()) ? points[i + 1].x : hi_ + (hi_ - lo_);
    return std::clamp(v, left, right);
  };
  if (drag_opacity_ >= 0 && ImGui::IsMouseDragging(ImGuiMouseButton_Left, 0.0f)) {
    auto& p = opacity_[drag_opacity_];
    p.x = between(opacity_, drag_opacity_, value_at(m.x));
    p.opacity = opacity_at(m.y);
    changed = rebuild();
  }
  if (drag_colour_ >= 0 && ImGui::IsMouseDragging(ImGuiMouseButton_Left, 0.0f)) {
    colour_[drag_colour_].x = between(colour_, drag_colour_, value_at(m.x));
    changed = rebuild();
  }
  *dragging = drag_opacity_ >= 0 || drag_colour_ >= 0;
  ImGui::Text("%.0f .. %.0f  (click: add or drag, right-click: remove)", lo_, hi_);
  if (!colour_.empty()) {
    auto& c = colour_[selected_colour_];
    float rgb[3] = {static_cast<float>(c.r), static_cast<float>(c.g), static_cast<float>(c.b)};
    ImGui::SetNextItemWidth(200);
    if (ImGui::ColorEdit3("point colour", rgb)) {
      c.r = rgb[0];
      c.g = rgb[1];
      c.b = rgb[2];
      changed = rebuild();
    }
  }
  return changed;
}

bool TfEditor::draw_files() {
  bool changed = false;
  // The built-in presets (presets/*.json, compiled in), then any *.json in ./presets.
  std::vector<std::string> names = TransferFunction::preset_names();
  std::error_code ec;
  for (const auto& entry : std::filesystem::directory_iterator("presets", ec)) {
    if (entry.path().extension() == ".json") names.push_back(entry.path().string());
  }
  const char* shown = preset_ >= 0 && preset_ < static_cast<int>(names.size()) ? names[preset_].c_str() : "preset...";
  ImGui::SetNextItemWidth(200);
  if (ImGui::BeginCombo("##preset", shown)) {
    for (size_t i = 0; i < names.size(); ++i) {
      if (ImGui::Selectable(names[i].c_str(), static_cast<int>(i) == preset_)) {
        preset_ = static_cast<int>(i);
        changed = adopt(TransferFunction::Load(names[i])) || changed;
      }
    }
    ImGui::EndCombo();
  }
  ImGui::SetNextItemWidth(200);
  ImGui::InputText("##path", path_, sizeof path_);
  ImGui::SameLine();
  if (ImGui::Button("load")) {
    changed = adopt(TransferFunction::LoadParaView(path_)) || changed;
  }
  ImGui::SameLine();
  if (ImGui::Button("save")) {
    const std::string path = path_, tmp = path + ".partial";
    {
      std::ofstream out(tmp);
      out << tf_.ToParaView();
    }
    std::filesystem::rename(tmp, path, ec);
    message_ = ec ? "saving " + path + ": " + ec.message() : "";
  }
  return changed;
}

}  // namespace voltree::tools
