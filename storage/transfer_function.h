// Transfer functions: data value -> colour and opacity (c and α of docs/PAPER.md §3-4).
//
// The format users bring is ParaView's colour-map preset JSON, the file ParaView's preset
// export writes: a list of objects (or one object), the first of which is used, with
//   "RGBPoints": [x0, r0, g0, b0, x1, r1, g1, b1, ...]      colours in [0, 1], x in data units
//   "Points":    [x0, o0, mid0, sharp0, x1, o1, ...]         opacity in [0, 1] (optional)
//   "ColorSpace": "RGB" | "HSV" | "Lab" | "CIELAB" | "Diverging" | "Step"   (optional, RGB)
//   "Name": "..."                                             (optional)
// Colours interpolate in the named colour space between RGB points; opacity follows VTK's
// vtkPiecewiseFunction (midpoint shifts where the half-way value is reached, sharpness 0
// is linear, 1 a step). Both clamp outside their points. Without "Points" the opacity is
// ParaView's default ramp, 0 at the first RGB point to 1 at the last.
//
// Built-in presets (compiled in, so they work from any directory; presets/*.json in the
// source tree hold the same JSON): "ct-bone" (alias "bone"), "ct-skin-bone" (aliases
// "skin-bone", "skin"), "mri" — CT in Hounsfield units, MRI for 0..255 data.
//
// A TransferFunction is an immutable value; copying is cheap and it is thread-safe.
#pragma once

#include <string>
#include <vector>

#include "storage/status.h"

namespace voltree {

// Colour (gamma-encoded sRGB, straight, not premultiplied) and opacity, all in [0, 1].
struct Rgba {
  float r = 0, g = 0, b = 0, a = 0;
};

class TransferFunction {
 public:
  enum class ColourSpace { kRgb, kHsv, kLab, kDiverging, kStep };

  struct ColourPoint { double x, r, g, b; };
  // midpoint in [0, 1], sharpness in [0, 1]: the shape of the segment to the next point.
  struct OpacityPoint { double x, opacity, midpoint, sharpness; };

  // ParaView colour-map preset JSON (see above). Errors: NotFound / IoError (the file),
  // InvalidArgument (not JSON, no RGBPoints, lengths not multiples of 4 / of 4, values
  // outside [0, 1], non-finite numbers), each naming the file and what is wrong.
  static Result<TransferFunction> LoadParaView(const std::string& path);
  // The same from JSON text; `origin` names it in error messages.
  static Result<TransferFunction> ParseParaView(const std::string& json,
                                                const std::string& origin);
  // A built-in preset by name (see preset_names(); aliases accepted). NotFound otherwise.
  static Result<TransferFunction> Preset(const std::string& name);
  // A preset name, else a file path.
  static Result<TransferFunction> Load(const std::string& name_or_path);
  // Canonical built-in names.
  static std::vector<std::string> preset_names();
  // The JSON text of a built-in preset (what presets/NAME.json holds). NotFound otherwise.
  static Result<std::string> preset_json(const std::string& name);
  // This function as a ParaView preset (one array element), what ParseParaView reads back
  // to the same points, colour space and name (an unnamed one as "voltree view"; numbers
  // printed exactly).
  std::string ToParaView() const;

  // REQUIRES: colour points non-empty, sorted by x (FromPoints sorts and validates).
  static Result<TransferFunction> FromPoints(std::vector<ColourPoint> colour,
                                             std::vector<OpacityPoint> opacity,
                                             ColourSpace space = ColourSpace::kRgb,
                                             std::string name = "");

  // The same function over stored values, for a store whose data values are
  // slope * stored + inter (StoreMeta::scale_slope, scale_inter; NIfTI scl_slope and
  // scl_inter): every point's x mapped through the inverse. Identity (a copy) when slope
  // is 1 and inter 0, or slope is 0 (no scaling, as NIfTI says).
  TransferFunction in_stored_units(double slope, double inter) const;

  // Colour and opacity at a data value.
  Rgba sample(double value) const;
  // n samples evenly over [lo, hi], endpoints included (n == 1: lo). For the renderer's 1D
  // texture. REQUIRES: n >= 1.
  std::vector<Rgba> table(int n, double lo, double hi) const;

  // The span of all control points (colour and opacity), data units.
  double domain_min() const { return domain_min_; }
  double domain_max() const { return domain_max_; }
  const std::string& name() const { return name_; }
  ColourSpace colour_space() const { return space_; }
  const std::vector<ColourPoint>& colour_points() const { return colour_; }
  const std::vector<OpacityPoint>& opacity_points() const { return opacity_; }

  TransferFunction() = default;

 private:
  static Result<TransferFunction> parse_paraview(const std::string& json, const std::string& origin);
  void sample_colour(double x, double rgb[3]) const;
  double sample_opacity(double x) const;

  std::vector<ColourPoint> colour_;
  std::vector<OpacityPoint> opacity_;
  ColourSpace space_ = ColourSpace::kRgb;
  std::string name_;
  double domain_min_ = 0, domain_max_ = 0;
};

}  // namespace voltree
