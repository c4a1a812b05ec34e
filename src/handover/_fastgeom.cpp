// handover._fastgeom: the occlusion geometry of the simulated sensors (handover.sim.geometry)
// in one compiled call per sensor frame, instead of some forty numpy calls on (rays x
// primitives) arrays of a few hundred elements each, where numpy's per-call cost dominates.
//
// The numpy functions in handover.sim.geometry are the specification and the fallback; these
// compute the same quantities with the same operations in the same order (-ffp-contract=off:
// no fused multiply-adds). Only numpy's matrix products (the ray-capsule dot products go
// through BLAS, which may fuse or reorder) can differ, in the last bits, so a ray that grazes
// a capsule to within ~1e-16 m may be called the other way. tests/sim/test_geometry.py holds
// the two to each other; tests/bench/test_lockstep_fast.py runs whole handovers both ways.

#include <cmath>
#include <cstddef>
#include <limits>
#include <optional>
#include <stdexcept>
#include <string>
#include <vector>

#include <nanobind/nanobind.h>
#include <nanobind/ndarray.h>
#include <nanobind/stl/optional.h>

namespace nb = nanobind;

namespace {

using Mat3 = nb::ndarray<const double, nb::ndim<2>, nb::c_contig, nb::device::cpu>;
using Vec = nb::ndarray<const double, nb::ndim<1>, nb::c_contig, nb::device::cpu>;
using Rot = nb::ndarray<const double, nb::ndim<3>, nb::c_contig, nb::device::cpu>;
using Mask = nb::ndarray<const bool, nb::ndim<2>, nb::c_contig, nb::device::cpu>;

constexpr double kInf = std::numeric_limits<double>::infinity();

// np.clip(x, lo, hi): NaN stays NaN (both comparisons false).
inline double clip(double x, double lo, double hi) { return x < lo ? lo : (x > hi ? hi : x); }
// np.maximum / np.minimum of two values neither of which is NaN here.
inline double maxd(double a, double b) { return a >= b ? a : b; }
inline double dot3(const double* x, const double* y) { return x[0] * y[0] + x[1] * y[1] + x[2] * y[2]; }

void need(bool ok, const std::string& what) {
  if (!ok) throw std::invalid_argument(what);
}

std::size_t rows3(const Mat3& m, const char* name) {
  need(m.shape(1) == 3, std::string(name) + " must be (N, 3)");
  return m.shape(0);
}

struct Caps {
  std::size_t n;
  const double* a;
  const double* b;
  const double* r;
};

struct Boxes {
  std::size_t n;
  const double* c;
  const double* R;  // (n, 3, 3), columns are the box axes
  const double* h;
};

Caps check_caps(const Mat3& a, const Mat3& b, const Vec& r) {
  const std::size_t n = rows3(a, "capsule starts");
  need(rows3(b, "capsule ends") == n && r.shape(0) == n, "capsule arrays differ in length");
  return {n, a.data(), b.data(), r.data()};
}

Boxes check_boxes(const Mat3& c, const Rot& R, const Mat3& h) {
  const std::size_t n = rows3(c, "box centres");
  need(R.shape(0) == n && R.shape(1) == 3 && R.shape(2) == 3 && rows3(h, "box half extents") == n,
       "box arrays differ in shape");
  return {n, c.data(), R.data(), h.data()};
}

// geometry.segment_capsule_hits, for one ray (d1 already shortened by the end margin).
double capsule_depth(const double* o, const double* d1, const Caps& caps, const bool* ignore_row) {
  const double a = dot3(d1, d1);
  double best = kInf;
  for (std::size_t k = 0; k < caps.n; ++k) {
    if (ignore_row != nullptr && ignore_row[k]) continue;
    const double* ca = caps.a + 3 * k;
    const double* cb = caps.b + 3 * k;
    const double d2[3] = {cb[0] - ca[0], cb[1] - ca[1], cb[2] - ca[2]};
    const double r[3] = {o[0] - ca[0], o[1] - ca[1], o[2] - ca[2]};
    const double e = dot3(d2, d2);
    const double f = dot3(d2, r);
    const double rr = dot3(r, r);
    const double c = dot3(d1, r);
    const double b = dot3(d1, d2);
    const double denom = a * e - b * b;
    double s = denom > 1e-12 ? clip((b * f - c * e) / denom, 0.0, 1.0) : 0.0;
    double t = e > 1e-12 ? (b * s + f) / e : 0.0;
    if (t < 0.0) {
      s = clip(-c / a, 0.0, 1.0);
    } else if (t > 1.0) {
      s = clip((b - c) / a, 0.0, 1.0);
    }
    if (!(e > 1e-12)) s = clip(-c / a, 0.0, 1.0);  // a zero-length capsule is a sphere
    t = clip(t, 0.0, 1.0);
    const double dist2 =
        rr + s * s * a + t * t * e + 2.0 * s * c - 2.0 * t * f - 2.0 * s * t * b;
    const double rad = caps.r[k];
    if (dist2 < rad * rad) {
      const double depth = maxd(s * std::sqrt(a) - rad, 0.0);
      if (depth < best) best = depth;
    }
  }
  return best;
}

// geometry.segment_box_hits, for one ray: u its unit direction, lm its length less the margin.
double box_entry(const double* o, const double* u, double lm, const Boxes& boxes) {
  double best = kInf;
  for (std::size_t k = 0; k < boxes.n; ++k) {
    const double* R = boxes.R + 9 * k;
    const double* c = boxes.c + 3 * k;
    const double* h = boxes.h + 3 * k;
    const double oc[3] = {o[0] - c[0], o[1] - c[1], o[2] - c[2]};
    double tmin = -kInf;
    double tmax = kInf;
    for (int i = 0; i < 3; ++i) {
      // column i of R: R[j][i] = R[3 j + i]
      const double ol = R[i] * oc[0] + R[3 + i] * oc[1] + R[6 + i] * oc[2];
      const double ul = R[i] * u[0] + R[3 + i] * u[1] + R[6 + i] * u[2];
      const double inv = 1.0 / ul;
      double t1 = (-h[i] - ol) * inv;
      double t2 = (h[i] - ol) * inv;
      if (std::isnan(t1)) t1 = -kInf;  // 0 * inf: the slab does not bound the ray
      if (std::isnan(t2)) t2 = kInf;
      const double lo = t1 <= t2 ? t1 : t2;
      const double hi = t1 >= t2 ? t1 : t2;
      if (lo > tmin) tmin = lo;
      if (hi < tmax) tmax = hi;
    }
    if (tmax >= maxd(tmin, 0.0) && tmin <= lm) {
      const double entry = maxd(tmin, 0.0);
      if (entry < best) best = entry;
    }
  }
  return best;
}

// geometry.cast_rays: the distance to the first occluder per ray (inf: not blocked).
nb::ndarray<nb::numpy, double, nb::ndim<1>> first_hits(
    Vec origin, Mat3 targets, Mat3 caps_a, Mat3 caps_b, Vec caps_r, std::optional<Mask> ignore,
    Mat3 box_center, Rot box_rotation, Mat3 box_half, double end_margin_m) {
  need(origin.shape(0) == 3, "origin must be (3,)");
  const std::size_t n = rows3(targets, "targets");
  const Caps caps = check_caps(caps_a, caps_b, caps_r);
  const Boxes boxes = check_boxes(box_center, box_rotation, box_half);
  const bool* mask = nullptr;
  if (ignore.has_value() && caps.n > 0) {  // with no capsules numpy never reads it either
    need(ignore->shape(0) == n && ignore->shape(1) == caps.n, "ignore must be (rays, capsules)");
    mask = ignore->data();
  }
  auto* out = new double[n];
  nb::capsule owner(out, [](void* p) noexcept { delete[] static_cast<double*>(p); });
  const double* o = origin.data();
  const double* tg = targets.data();
  for (std::size_t i = 0; i < n; ++i) {
    const double d[3] = {tg[3 * i] - o[0], tg[3 * i + 1] - o[1], tg[3 * i + 2] - o[2]};
    const double L = std::sqrt(dot3(d, d));
    double hc = kInf;
    if (caps.n > 0) {
      const double scale = maxd(L - end_margin_m, 0.0) / maxd(L, 1e-12);
      const double d1[3] = {d[0] * scale, d[1] * scale, d[2] * scale};
      hc = capsule_depth(o, d1, caps, mask != nullptr ? mask + i * caps.n : nullptr);
    }
    double hb = kInf;
    if (boxes.n > 0) {
      const double den = maxd(L, 1e-12);
      const double u[3] = {d[0] / den, d[1] / den, d[2] / den};
      hb = box_entry(o, u, maxd(L - end_margin_m, 0.0), boxes);
    }
    out[i] = hc <= hb ? hc : hb;
  }
  return nb::ndarray<nb::numpy, double, nb::ndim<1>>(out, {n}, owner);
}

// geometry.points_inside: which points lie in any capsule or box.
nb::ndarray<nb::numpy, bool, nb::ndim<1>> inside(Mat3 points, Mat3 caps_a, Mat3 caps_b, Vec caps_r,
                                                 Mat3 box_center, Rot box_rotation, Mat3 box_half) {
  const std::size_t n = rows3(points, "points");
  const Caps caps = check_caps(caps_a, caps_b, caps_r);
  const Boxes boxes = check_boxes(box_center, box_rotation, box_half);
  auto* out = new bool[n];
  nb::capsule owner(out, [](void* p) noexcept { delete[] static_cast<bool*>(p); });
  const double* pts = points.data();
  for (std::size_t i = 0; i < n; ++i) {
    const double* p = pts + 3 * i;
    bool in = false;
    for (std::size_t k = 0; k < boxes.n && !in; ++k) {
      const double* R = boxes.R + 9 * k;
      const double* c = boxes.c + 3 * k;
      const double* h = boxes.h + 3 * k;
      const double rel[3] = {p[0] - c[0], p[1] - c[1], p[2] - c[2]};
      bool all = true;
      for (int j = 0; j < 3; ++j) {
        const double l = R[j] * rel[0] + R[3 + j] * rel[1] + R[6 + j] * rel[2];
        if (!(std::fabs(l) <= h[j])) all = false;
      }
      in = all;
    }
    for (std::size_t k = 0; k < caps.n && !in; ++k) {
      const double* a = caps.a + 3 * k;
      const double* b = caps.b + 3 * k;
      const double d[3] = {b[0] - a[0], b[1] - a[1], b[2] - a[2]};
      const double L2 = maxd(dot3(d, d), 1e-12);
      const double rel[3] = {p[0] - a[0], p[1] - a[1], p[2] - a[2]};
      const double t = clip(dot3(rel, d) / L2, 0.0, 1.0);
      const double q[3] = {p[0] - (a[0] + t * d[0]), p[1] - (a[1] + t * d[1]),
                           p[2] - (a[2] + t * d[2])};
      in = dot3(q, q) < caps.r[k] * caps.r[k];
    }
    out[i] = in;
  }
  return nb::ndarray<nb::numpy, bool, nb::ndim<1>>(out, {n}, owner);
}

}  // namespace

NB_MODULE(_fastgeom, m) {
  m.doc() = "Compiled occlusion geometry of the simulated sensors (see handover.sim.geometry).";
  m.def("first_hits", &first_hits, nb::arg("origin"), nb::arg("targets"), nb::arg("caps_a"),
        nb::arg("caps_b"), nb::arg("caps_r"), nb::arg("ignore").none(), nb::arg("box_center"),
        nb::arg("box_rotation"), nb::arg("box_half"), nb::arg("end_margin_m"),
        "Distance along each ray origin->target to its first occluder (inf if none).");
  m.def("inside", &inside, nb::arg("points"), nb::arg("caps_a"), nb::arg("caps_b"),
        nb::arg("caps_r"), nb::arg("box_center"), nb::arg("box_rotation"), nb::arg("box_half"),
        "Which points lie inside any capsule or box.");
}
