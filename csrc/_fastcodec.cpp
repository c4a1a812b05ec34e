// handover._fastcodec: the float32 array checks of the fast decoder (handover.fast_decode) in
// one compiled call per array, instead of four numpy calls for a unit-quaternion check (each
// numpy call on a 32x4 array costs about as much as a reduction, whatever its size).
//
// The Python code is the specification (ArraySpec.coerce, handover.msgs.base) and the fallback.
// Like the rest of the fast decoder this only ever *accepts*: a payload it turns down goes to
// pydantic, which decides exactly. So every check here must be at least as strict as coerce's:
//   * bound: |x| <= bound for every element, NaN failing: coerce's abs().max() <= bound, exactly
//     (float32 to double is exact, and so is fabs);
//   * unit rows: the sum over rows of (|row|^2 - 1)^2, each |row|^2 summed in double, against
//     (2 tol)^2. numpy adds the squares and the deviations in its own order (a pairwise reduce,
//     BLAS's dot), so the sums may differ from these in the last bits. The row sums are numpy's
//     bit for bit (float32 squares are exact in double, and a row of 4 is added left to right
//     by both); the sum of the deviations' squares, non-negative terms in another order, differs
//     by at most ~33 * 2^-53 (7e-15) of itself. Accepting only at or below the bound less 1e-9
//     of it keeps every accepted payload one that coerce accepts; the sliver between goes to
//     pydantic. (Were numpy to add a row in another order, each deviation could move by ~2e-16,
//     which stays inside the margin for a unit tolerance above ~1.3e-6; ours is 1e-3.)
// Little-endian wire bytes; the Python side uses this module only on a little-endian host.

#include <cmath>
#include <cstdint>
#include <cstring>

#include <nanobind/nanobind.h>

namespace nb = nanobind;

namespace {

constexpr double kRowMargin = 1.0 - 1e-9;

// bound: NaN for none. row_len: 0 for no unit-rows check, else the row length (the last axis).
bool f32_ok(nb::bytes raw, double bound, int row_len, double row_limit) {
  const std::size_t n_bytes = raw.size();
  if (n_bytes % 4 != 0 || row_len < 0) return false;
  const std::size_t n = n_bytes / 4;
  if (row_len > 0 && n % static_cast<std::size_t>(row_len) != 0) return false;
  const char* p = raw.c_str();
  const bool bounded = !std::isnan(bound);
  double dev_sq = 0.0;
  double row = 0.0;
  int in_row = 0;
  for (std::size_t i = 0; i < n; ++i) {
    float f;
    std::memcpy(&f, p + 4 * i, 4);  // the bytes may sit at any alignment
    const double x = static_cast<double>(f);
    if (bounded && !(std::fabs(x) <= bound)) return false;  // NaN fails too
    if (row_len > 0) {
      row += x * x;
      if (++in_row == row_len) {
        const double d = row - 1.0;
        dev_sq += d * d;
        row = 0.0;
        in_row = 0;
      }
    }
  }
  if (row_len > 0 && !(dev_sq <= row_limit * kRowMargin)) return false;  // NaN, inf fail
  return true;
}

}  // namespace

NB_MODULE(_fastcodec, m) {
  m.doc() = "Compiled float32 array checks of handover.fast_decode (accept-only).";
  m.def("f32_ok", &f32_ok, nb::arg("raw"), nb::arg("bound"), nb::arg("row_len"),
        nb::arg("row_limit"),
        "True if every element of the little-endian float32 bytes is within ±bound (NaN: no "
        "bound) and, with row_len > 0, the rows' squared-norm deviations' squares sum to at "
        "most row_limit less 1e-9 of it; False sends the payload to pydantic.");
}
