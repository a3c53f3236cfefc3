#include "tools/reading_options.h"

namespace voltree::tools {

void add_reading_options(CLI::App& app, ReadingOptions* o) {
  app.add_option("--metric", o->metric,
                 "block importance, a preset of the reading: image (Eqn 5), image-hist, mse, snrmse "
                 "(e x nu), mse-paper, snrmse-paper (e alone, the paper's Section V), screen (Guthe "
                 "et al.: e x projected size x nu); the flags below override its parts")
      ->capture_default_str();
  app.add_option("--error", o->error,
                 "the multiresolution error e: image (Eqn 6), image-cd (Eqn 6 with the covariance "
                 "of the parent-child colour distance), image-de (the mean parent-child Delta E), "
                 "mse, snrmse");
  app.add_option("--emission", o->emission,
                 "the emission factor: mean (|CIELUV(c(m)a(m))| at the block's mean), hist (averaged "
                 "over its histogram), none");
  app.add_option("--thickness", o->thickness,
                 "the thickness factor: on (t), off, opacity ((1-(1-a)^t)/a: the opacity accumulated "
                 "through the block)");
  app.add_option("--area", o->area, "the projected-area factor a: on|off");
  app.add_option("--visibility", o->visibility, "the visibility factor nu: on|off");
  app.add_flag("--no-visibility", o->no_visibility, "the same as --visibility off (nu = 1)");
}

namespace {

Status on_off(const std::string& name, const std::string& text, bool* out) {
  if (text.empty()) return Status::Ok();
  if (text == "on") {
    *out = true;
  } else if (text == "off") {
    *out = false;
  } else {
    return Status::InvalidArgument(name + ": expected on or off, got '" + text + "'");
  }
  return Status::Ok();
}

}  // namespace

Result<render::LodReading> resolve_reading(const ReadingOptions& o) {
  const auto preset = render::parse_lod_metric(o.metric);
  if (!preset) {
    return Status::InvalidArgument("--metric: expected image, image-hist, mse, snrmse, screen, "
                                   "mse-paper or snrmse-paper, got '" + o.metric + "'");
  }
  render::LodReading r = render::reading_preset(*preset);
  if (!o.error.empty()) {
    const auto e = parse_error_metric(o.error);
    if (!e) {
      return Status::InvalidArgument("--error: expected image, image-cd, image-de, mse or snrmse, got '" +
                                     o.error + "'");
    }
    r.error = *e;
  }
  if (!o.emission.empty()) {
    const auto e = render::parse_lod_emission(o.emission);
    if (!e) return Status::InvalidArgument("--emission: expected mean, hist or none, got '" + o.emission + "'");
    r.emission = *e;
  }
  if (!o.thickness.empty()) {
    const auto t = render::parse_lod_thickness(o.thickness);
    if (!t) {
      return Status::InvalidArgument("--thickness: expected on, off or opacity, got '" + o.thickness + "'");
    }
    r.thickness = *t;
  }
  RETURN_IF_ERROR(on_off("--area", o.area, &r.area));
  RETURN_IF_ERROR(on_off("--visibility", o.visibility, &r.visibility));
  if (o.no_visibility) {
    if (o.visibility == "on") {
      return Status::InvalidArgument("--no-visibility and --visibility on contradict each other");
    }
    r.visibility = false;
  }
  return r;
}

std::string reading_help() {
  return "The LOD reading: importance = E x e x T x A x N (render/lod.h).\n"
         "  --metric presets:   error   emission thickness area visibility\n"
         "    image             image   mean     on        on   on   (Eqn 5)\n"
         "    image-hist        image   hist     on        on   on\n"
         "    mse / snrmse      mse     none     off       off  on   (e x nu)\n"
         "    mse-paper         mse     none     off       off  off  (e alone, Section V)\n"
         "    snrmse-paper      snrmse  none     off       off  off\n"
         "    screen (default)  mse     none     off       on   on   (Guthe et al.)\n"
         "  --error, --emission, --thickness, --area, --visibility override the preset's value;\n"
         "  --json names the preset (or \"custom\") and the full reading.";
}

}  // namespace voltree::tools
