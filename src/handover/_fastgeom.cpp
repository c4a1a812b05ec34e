// handover._fastgeom: the geometry of the simulated scene in one compiled call per sensor frame
// each, instead of dozens of numpy calls on arrays of a few hundred elements, where numpy's
// per-call cost dominates:
//   * the occlusion rays of the simulated sensors (handover.sim.geometry);
//   * the receiver's 32 joints and their frames from its posture (handover.sim.human,
//     ReceiverModel.joints after _posture, which keeps its trigonometry in numpy).
//
// The numpy functions in handover.sim.geometry are the specification and the fallback; these
// compute the same quantities with the same operations in the same order (-ffp-contract=off:
// no fused multiply-adds). Only numpy's matrix products (the ray-capsule dot products go
// through BLAS, which may fuse or reorder) can differ, in the last bits, so a ray that grazes
// a capsule to within ~1e-16 m may be called the other way (and the joints' norms of single
// vectors, which numpy takes through BLAS's dot, may differ in the last bit). Identical on the
// machine this was written on: 600 Table I handovers, every figure to the last bit.
// tests/sim/test_geometry.py and tests/sim/test_human.py hold the two to each other;
// tests/bench/test_lockstep_fast.py runs whole handovers both ways.

#include <cmath>
#include <cstddef>
#include <cstdint>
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
using IdxVec = nb::ndarray<const std::int64_t, nb::ndim<1>, nb::c_contig, nb::device::cpu>;
using BoolVec = nb::ndarray<const bool, nb::ndim<1>, nb::c_contig, nb::device::cpu>;
using Out1 = nb::ndarray<nb::numpy, double, nb::ndim<1>>;
using Out2 = nb::ndarray<nb::numpy, double, nb::ndim<2>>;

constexpr double kInf = std::numeric_limits<double>::infinity();
constexpr std::size_t kJoints = 32;  // K4ABT's joints (handover.k4abt.NUM_JOINTS)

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

// -- what a simulated sensor sees (handover.sim.sensor_model.SensorModel.visibility) --------

// (p - t) @ R for one point: the point in the camera frame (R's columns are the camera axes).
inline void to_camera(const double* p, const double* t, const double* R, double* out) {
  const double d[3] = {p[0] - t[0], p[1] - t[1], p[2] - t[2]};
  for (int j = 0; j < 3; ++j) out[j] = d[0] * R[j] + d[1] * R[3 + j] + d[2] * R[6 + j];
}

// in_view_of: inside the field of view and the depth range; the distance.
inline bool in_view(const double* cam, double th, double tv, double lo, double hi, double* dist) {
  const double z = cam[2];
  const double d = std::sqrt(dot3(cam, cam));
  *dist = d;
  return z > 0 && std::fabs(cam[0]) <= th * z && std::fabs(cam[1]) <= tv * z && d >= lo &&
         d <= hi;
}

// SensorModel.visibility: (visible fraction, distance, occluder gap) per joint, each (32,).
// Targets: the traced joints, then (rim rows) points on each hand-like joint's silhouette disk.
// The capsules are the arm links (occ_*: hide every target) and the body (body_*: not the
// targets ignore_body marks, a joint's own limb); sample points inside the arm links or a box
// do not count.
nb::tuple sensor_visibility(Vec cam_t, Mat3 cam_R, Mat3 joints, IdxVec traced, IdxVec hand_like,
                            Mat3 rim, double hand_radius, Vec view, Mat3 occ_a, Mat3 occ_b,
                            Vec occ_r, Mat3 body_a, Mat3 body_b, Vec body_r, Mask ignore_body,
                            Mat3 box_center, Rot box_rotation, Mat3 box_half, IdxVec owners,
                            double end_margin_m) {
  need(cam_t.shape(0) == 3 && cam_R.shape(0) == 3 && cam_R.shape(1) == 3,
       "sensor_visibility: cam_t (3,), cam_R (3, 3)");
  need(joints.shape(0) == kJoints && joints.shape(1) == 3, "sensor_visibility: joints (32, 3)");
  need(rim.shape(1) == 2, "sensor_visibility: rim (n, 2)");
  need(view.shape(0) == 4, "sensor_visibility: view (tan h, tan v, near, far)");
  const Caps occ = check_caps(occ_a, occ_b, occ_r);
  const Caps body = check_caps(body_a, body_b, body_r);
  const Boxes boxes = check_boxes(box_center, box_rotation, box_half);
  const std::size_t n_traced = traced.shape(0);
  const std::size_t n_hand = hand_like.shape(0);
  const std::size_t n_rim = rim.shape(0);
  const std::size_t n = n_traced + n_hand * n_rim;
  need(owners.shape(0) == n, "sensor_visibility: one owner per target");
  need(ignore_body.shape(0) == n && ignore_body.shape(1) == body.n,
       "sensor_visibility: ignore_body (targets, body capsules)");
  auto joint = [](std::int64_t j) {
    need(j >= 0 && static_cast<std::size_t>(j) < kJoints, "sensor_visibility: joint out of range");
    return static_cast<std::size_t>(j);
  };
  const double* t = cam_t.data();
  const double* R = cam_R.data();
  const double* J = joints.data();
  const double th = view.data()[0], tv = view.data()[1], lo = view.data()[2], hi = view.data()[3];

  // _targets
  std::vector<double> tg(3 * n);
  for (std::size_t i = 0; i < n_traced; ++i) {
    const double* p = J + 3 * joint(traced.data()[i]);
    for (int j = 0; j < 3; ++j) tg[3 * i + j] = p[j];
  }
  const double* rm = rim.data();
  for (std::size_t h = 0; h < n_hand; ++h) {
    const double* c = J + 3 * joint(hand_like.data()[h]);
    double u[3] = {c[0] - t[0], c[1] - t[1], c[2] - t[2]};
    const double nu = maxd(std::sqrt(dot3(u, u)), 1e-9);
    for (double& v : u) v = v / nu;
    double e1[3] = {u[1], -u[0], 0.0};
    const double n1 = std::sqrt(e1[0] * e1[0] + e1[1] * e1[1]);
    if (n1 > 1e-6) {
      const double den = maxd(n1, 1e-9);
      for (double& v : e1) v = v / den;
    } else {
      e1[0] = 1.0;
      e1[1] = 0.0;
      e1[2] = 0.0;
    }
    const double e2[3] = {u[1] * e1[2] - u[2] * e1[1], u[2] * e1[0] - u[0] * e1[2],
                          u[0] * e1[1] - u[1] * e1[0]};
    for (std::size_t k = 0; k < n_rim; ++k) {
      double* out = tg.data() + 3 * (n_traced + h * n_rim + k);
      for (int j = 0; j < 3; ++j)
        out[j] = c[j] + hand_radius * (rm[2 * k] * e1[j] + rm[2 * k + 1] * e2[j]);
    }
  }

  auto* frac = new double[kJoints];
  nb::capsule own_f(frac, [](void* p) noexcept { delete[] static_cast<double*>(p); });
  auto* dist_all = new double[kJoints];
  nb::capsule own_d(dist_all, [](void* p) noexcept { delete[] static_cast<double*>(p); });
  auto* gap = new double[kJoints]();
  nb::capsule own_g(gap, [](void* p) noexcept { delete[] static_cast<double*>(p); });
  for (std::size_t i = 0; i < kJoints; ++i) {  // untraced joints: field of view and range only
    double cam[3];
    to_camera(J + 3 * i, t, R, cam);
    frac[i] = in_view(cam, th, tv, lo, hi, dist_all + i) ? 1.0 : 0.0;
  }

  std::vector<double> seen_sum(kJoints, 0.0), count_sum(kJoints, 0.0);
  const bool* ign = ignore_body.data();
  for (std::size_t i = 0; i < n; ++i) {
    const double* p = tg.data() + 3 * i;
    double cam[3];
    to_camera(p, t, R, cam);
    double dist;
    const bool visible = in_view(cam, th, tv, lo, hi, &dist);
    // cast_rays against the arm links and the body (both in one capsule list there), and boxes
    const double d[3] = {p[0] - t[0], p[1] - t[1], p[2] - t[2]};
    const double L = std::sqrt(dot3(d, d));
    const double scale = maxd(L - end_margin_m, 0.0) / maxd(L, 1e-12);
    const double d1[3] = {d[0] * scale, d[1] * scale, d[2] * scale};
    double first = kInf;
    if (occ.n + body.n > 0) {
      const double h_occ = capsule_depth(t, d1, occ, nullptr);
      const double h_body = capsule_depth(t, d1, body, ign + i * body.n);
      first = h_occ <= h_body ? h_occ : h_body;
    }
    if (boxes.n > 0) {
      const double den = maxd(L, 1e-12);
      const double u[3] = {d[0] / den, d[1] / den, d[2] / den};
      const double hb = box_entry(t, u, maxd(L - end_margin_m, 0.0), boxes);
      first = first <= hb ? first : hb;
    }
    const bool blocked = std::isfinite(first);
    // a rim point inside an arm link or a box is no surface: it does not count
    double counted = 1.0;
    if (i >= n_traced) {
      bool inside_occ = false;
      for (std::size_t k = 0; k < boxes.n && !inside_occ; ++k) {
        const double* BR = boxes.R + 9 * k;
        const double* c = boxes.c + 3 * k;
        const double* h = boxes.h + 3 * k;
        const double rel[3] = {p[0] - c[0], p[1] - c[1], p[2] - c[2]};
        bool all = true;
        for (int j = 0; j < 3; ++j) {
          const double l = BR[j] * rel[0] + BR[3 + j] * rel[1] + BR[6 + j] * rel[2];
          if (!(std::fabs(l) <= h[j])) all = false;
        }
        inside_occ = all;
      }
      for (std::size_t k = 0; k < occ.n && !inside_occ; ++k) {
        const double* a = occ.a + 3 * k;
        const double* b = occ.b + 3 * k;
        const double dd[3] = {b[0] - a[0], b[1] - a[1], b[2] - a[2]};
        const double L2 = maxd(dot3(dd, dd), 1e-12);
        const double rel[3] = {p[0] - a[0], p[1] - a[1], p[2] - a[2]};
        const double s = clip(dot3(rel, dd) / L2, 0.0, 1.0);
        const double q[3] = {p[0] - (a[0] + s * dd[0]), p[1] - (a[1] + s * dd[1]),
                             p[2] - (a[2] + s * dd[2])};
        inside_occ = dot3(q, q) < occ.r[k] * occ.r[k];
      }
      counted = inside_occ ? 0.0 : 1.0;
    }
    const std::size_t o = joint(owners.data()[i]);
    count_sum[o] += counted;
    seen_sum[o] += (visible && !blocked ? 1.0 : 0.0) * counted;
    const double g = blocked ? maxd(dist - first, 0.0) : 0.0;
    if (g > gap[o]) gap[o] = g;  // np.maximum.at from zeros
  }
  for (std::size_t i = 0; i < n_traced; ++i) {
    const std::size_t j = joint(traced.data()[i]);
    frac[j] = seen_sum[j] / maxd(count_sum[j], 1.0);
  }
  return nb::make_tuple(Out1(frac, {kJoints}, own_f), Out1(dist_all, {kJoints}, own_d),
                        Out1(gap, {kJoints}, own_g));
}

// -- the receiver's body (handover.sim.human) -----------------------------------------------

inline void cross3(const double* a, const double* b, double* out) {
  out[0] = a[1] * b[2] - a[2] * b[1];
  out[1] = a[2] * b[0] - a[0] * b[2];
  out[2] = a[0] * b[1] - a[1] * b[0];
}

// human._two_link_elbow
void two_link_elbow(const double* shoulder, const double* wrist, double l1, double l2,
                    const double* outward, double* out) {
  const double d[3] = {wrist[0] - shoulder[0], wrist[1] - shoulder[1], wrist[2] - shoulder[2]};
  const double norm_d = std::sqrt(dot3(d, d));
  double D = norm_d;
  const double lo = std::fabs(l1 - l2) + 1e-3;
  D = D >= lo ? D : lo;  // max(D, lo): Python's max keeps the first on ties
  const double hi = l1 + l2 - 1e-4;
  D = hi < D ? hi : D;  // min(D, hi)
  const double den = maxd(norm_d, 1e-9);
  const double u[3] = {d[0] / den, d[1] / den, d[2] / den};
  const double a = (l1 * l1 - l2 * l2 + D * D) / (2 * D);
  const double h = std::sqrt(maxd(l1 * l1 - a * a, 0.0));
  double pref[3] = {0.0 + 0.35 * outward[0], 0.0 + 0.35 * outward[1], -1.0 + 0.35 * outward[2]};
  const double pu = dot3(pref, u);
  for (int j = 0; j < 3; ++j) pref[j] = pref[j] - pu * u[j];
  const double n = std::sqrt(dot3(pref, pref));
  if (n > 1e-9) {
    for (double& v : pref) v = v / n;
  } else {
    pref[0] = 0.0;
    pref[1] = 0.0;
    pref[2] = -1.0;
  }
  for (int j = 0; j < 3; ++j) out[j] = (shoulder[j] + a * u[j]) + h * pref[j];
}

// spatial.matrices_to_wxyz for one matrix with columns x, y, z (Shepperd's method).
void columns_to_wxyz(const double* x, const double* y, const double* z, double* q) {
  // R[i][j] = column j's component i
  const double m00 = x[0], m11 = y[1], m22 = z[2];
  const double r21 = y[2], r12 = z[1], r02 = z[0], r20 = x[2], r10 = x[1], r01 = y[0];
  const double tr = m00 + m11 + m22;
  int k = 0;  // np.argmax: the first of equal maxima
  double best = tr;
  if (m00 > best) { k = 1; best = m00; }
  if (m11 > best) { k = 2; best = m11; }
  if (m22 > best) { k = 3; best = m22; }
  const double diag[4] = {tr, 2 * m00 - tr, 2 * m11 - tr, 2 * m22 - tr};
  const double s = std::sqrt(maxd(1.0 + diag[k], 1e-12)) * 2;
  const double w0 = 0.25 * s;
  switch (k) {
    case 0: q[0] = w0; q[1] = (r21 - r12) / s; q[2] = (r02 - r20) / s; q[3] = (r10 - r01) / s; break;
    case 1: q[0] = (r21 - r12) / s; q[1] = w0; q[2] = (r01 + r10) / s; q[3] = (r02 + r20) / s; break;
    case 2: q[0] = (r02 - r20) / s; q[1] = (r01 + r10) / s; q[2] = w0; q[3] = (r12 + r21) / s; break;
    default: q[0] = (r10 - r01) / s; q[1] = (r02 + r20) / s; q[2] = (r12 + r21) / s; q[3] = w0;
  }
  const double n = std::sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]);
  for (int j = 0; j < 4; ++j) q[j] = q[j] / n;
  if (q[0] < 0) {
    for (int j = 0; j < 4; ++j) q[j] = q[j] * -1.0;
  }
}


// ReceiverModel.joints from its posture: (32, 3) positions and (32, 4) wxyz frames (world).
// axes: (3, 3) rows forward, left, up (the receiver's frame); posture: (6, 3) rows feet base,
// pelvis, trunk up, trunk forward, left hand, right hand; trunk/legs: joint index and
// (height, left, forward) / H per row; arms: (2, 6) shoulder, elbow, wrist, hand, hand tip,
// thumb per side (left first); chain: each joint with a child, its child, and whether the
// frame's hint is forward (the pelvis) rather than up; lengths: H, upper arm, forearm, hand.
nb::tuple receiver_joints(Mat3 axes, Mat3 posture, IdxVec trunk_idx, Mat3 trunk_coef,
                          IdxVec leg_idx, Mat3 leg_coef, IdxVec arms, IdxVec chain_parents,
                          IdxVec chain_children, BoolVec chain_from_pelvis, Vec lengths,
                          bool palm_down) {
  need(axes.shape(0) == 3 && axes.shape(1) == 3 && posture.shape(0) == 6 &&
           posture.shape(1) == 3 && lengths.shape(0) == 4 && arms.shape(0) == 12,
       "receiver_joints: axes (3, 3), posture (6, 3), lengths (4,), arms (12,)");
  need(trunk_coef.shape(0) == trunk_idx.shape(0) && trunk_coef.shape(1) == 3 &&
           leg_coef.shape(0) == leg_idx.shape(0) && leg_coef.shape(1) == 3 &&
           chain_children.shape(0) == chain_parents.shape(0) &&
           chain_from_pelvis.shape(0) == chain_parents.shape(0),
       "receiver_joints: the joint tables differ in length");
  auto joint = [](std::int64_t j) {
    need(j >= 0 && static_cast<std::size_t>(j) < kJoints, "receiver_joints: joint out of range");
    return static_cast<std::size_t>(j);
  };
  const double* f = axes.data();
  const double* lft = axes.data() + 3;
  const double* up = axes.data() + 6;
  const double* ps = posture.data();
  const double *base = ps, *pelvis = ps + 3, *up_t = ps + 6, *f_t = ps + 9;
  const double* hands[2] = {ps + 12, ps + 15};
  const double* L = lengths.data();
  const double H = L[0], l_upper = L[1], l_fore = L[2], lh = L[3];

  auto* P = new double[kJoints * 3]();
  nb::capsule own_p(P, [](void* p) noexcept { delete[] static_cast<double*>(p); });
  for (std::size_t r = 0; r < trunk_idx.shape(0); ++r) {
    const double* c = trunk_coef.data() + 3 * r;
    double* out = P + 3 * joint(trunk_idx.data()[r]);
    const double a = (c[0] - 0.530) * H, b = c[1] * H, e = c[2] * H;
    for (int j = 0; j < 3; ++j) out[j] = pelvis[j] + a * up_t[j] + b * lft[j] + e * f_t[j];
  }
  for (std::size_t r = 0; r < leg_idx.shape(0); ++r) {
    const double* c = leg_coef.data() + 3 * r;
    double* out = P + 3 * joint(leg_idx.data()[r]);
    const double a = c[0] * H, b = c[1] * H, e = c[2] * H;
    for (int j = 0; j < 3; ++j) out[j] = base[j] + a * up[j] + b * lft[j] + e * f[j];
  }
  for (int side = 0; side < 2; ++side) {
    const std::int64_t* idx = arms.data() + 6 * side;
    const double sign = side == 0 ? 1.0 : -1.0;
    const double* hand = hands[side];
    const double outward[3] = {lft[0] * sign, lft[1] * sign, lft[2] * sign};
    double thumb_dir[3];
    for (int j = 0; j < 3; ++j) thumb_dir[j] = palm_down ? -outward[j] : outward[j];
    double wrist[3];
    for (int j = 0; j < 3; ++j) wrist[j] = hand[j] - f[j] * (0.4 * lh);
    double elbow[3];
    two_link_elbow(P + 3 * joint(idx[0]), wrist, l_upper, l_fore, outward, elbow);
    double* el = P + 3 * joint(idx[1]);
    double* wr = P + 3 * joint(idx[2]);
    double* ha = P + 3 * joint(idx[3]);
    double* tip = P + 3 * joint(idx[4]);
    double* th = P + 3 * joint(idx[5]);
    for (int j = 0; j < 3; ++j) {
      el[j] = elbow[j];
      wr[j] = wrist[j];
      ha[j] = hand[j];
      tip[j] = wrist[j] + f[j] * lh;
      th[j] = wrist[j] + f[j] * (0.35 * lh) + thumb_dir[j] * (0.45 * lh);
    }
  }
  for (std::size_t i = 0; i < kJoints; ++i) P[3 * i + 2] = maxd(P[3 * i + 2], 0.0);

  auto* Q = new double[kJoints * 4];
  nb::capsule own_q(Q, [](void* p) noexcept { delete[] static_cast<double*>(p); });
  for (std::size_t i = 0; i < kJoints; ++i) {
    Q[4 * i] = 1.0;
    Q[4 * i + 1] = Q[4 * i + 2] = Q[4 * i + 3] = 0.0;
  }
  const double y_axis[3] = {0.0, 1.0, 0.0};
  for (std::size_t r = 0; r < chain_parents.shape(0); ++r) {
    const std::size_t pa = joint(chain_parents.data()[r]);
    const std::size_t ch = joint(chain_children.data()[r]);
    double x[3] = {P[3 * ch] - P[3 * pa], P[3 * ch + 1] - P[3 * pa + 1], P[3 * ch + 2] - P[3 * pa + 2]};
    const double nx = maxd(std::sqrt(dot3(x, x)), 1e-9);
    for (double& v : x) v = v / nx;
    const double* hint = chain_from_pelvis.data()[r] ? f : up;
    double y[3];
    cross3(hint, x, y);
    double ny = std::sqrt(dot3(y, y));
    if (ny < 1e-6) {
      cross3(y_axis, x, y);
      ny = std::sqrt(dot3(y, y));
    }
    for (double& v : y) v = v / ny;
    double z[3];
    cross3(x, y, z);
    columns_to_wxyz(x, y, z, Q + 4 * pa);
  }
  return nb::make_tuple(Out2(P, {kJoints, 3}, own_p), Out2(Q, {kJoints, 4}, own_q));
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
  m.def("sensor_visibility", &sensor_visibility, nb::arg("cam_t"), nb::arg("cam_R"),
        nb::arg("joints"), nb::arg("traced"), nb::arg("hand_like"), nb::arg("rim"),
        nb::arg("hand_radius"), nb::arg("view"), nb::arg("occ_a"), nb::arg("occ_b"),
        nb::arg("occ_r"), nb::arg("body_a"), nb::arg("body_b"), nb::arg("body_r"),
        nb::arg("ignore_body"), nb::arg("box_center"), nb::arg("box_rotation"),
        nb::arg("box_half"), nb::arg("owners"), nb::arg("end_margin_m"),
        "A simulated sensor's visible fraction, distance and occluder gap per joint.");
  m.def("receiver_joints", &receiver_joints, nb::arg("axes"), nb::arg("posture"),
        nb::arg("trunk_idx"), nb::arg("trunk_coef"), nb::arg("leg_idx"), nb::arg("leg_coef"),
        nb::arg("arms"), nb::arg("chain_parents"), nb::arg("chain_children"),
        nb::arg("chain_from_pelvis"), nb::arg("lengths"), nb::arg("palm_down"),
        "The receiver's (32, 3) joint positions and (32, 4) wxyz frames from its posture.");
}
