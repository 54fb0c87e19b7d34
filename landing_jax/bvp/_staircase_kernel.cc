// The staircase factorisation and substitution of `landing_jax.bvp._staircase` as XLA FFI
// kernels for the CPU: the same elimination (Gaussian elimination with partial pivoting, left to
// right over the panels) and the same factors, for a whole batch in one call.
//
// Why: in XLA's CPU backend the jnp/LAPACK version is a `lax.scan` over the panels, each panel
// several operations and LAPACK calls of a few microseconds each on a 37 x 25 matrix, so its
// time is dispatch and call overhead rather than arithmetic. Here a panel is a few loops over
// contiguous rows.
//
// Layouts (row-major, any leading batch dimensions, flattened to B; q = q_a, m, K = N - 1):
//   factor:  bc_left (B, q, m), left (B, K, m, m), right (B, K, m, m), bc_right (B, m - q, m)
//         -> panel_lu (B, K, q + m, m), panel_perm (B, K, q + m) int32, upper_right (B, K, m, m),
//            final_lu (B, m, m), final_perm (B, m) int32
//   solve:   the five factors, b_left (B, q), b_interior (B, K, m), b_right (B, m - q)
//         -> z (B, K + 1, m)
// `perm` is lax.linalg.lu's: row r of the permuted panel is row perm[r] of the unpermuted one.
// The pivot is the first row of largest magnitude, as LAPACK's getrf picks it.

#include <cmath>
#include <cstdint>
#include <vector>

#include "xla/ffi/api/ffi.h"

namespace ffi = xla::ffi;

namespace {

template <typename Dims>
int64_t Leading(const Dims& dims, int trailing) {
  int64_t b = 1;
  for (size_t i = 0; i + trailing < dims.size(); ++i) b *= dims[i];
  return b;
}

// Compiled for AVX2 and for the baseline instruction set, chosen once when the library loads
// (GCC's target_clones), so that one build is both portable and fast.
#if defined(__GNUC__) && defined(__x86_64__) && !defined(__clang__)
#define LANDING_JAX_CLONES __attribute__((target_clones("arch=x86-64-v3", "default")))
#else
#define LANDING_JAX_CLONES
#endif

// LU with partial pivoting of the first `m` columns of the rows x width matrix `a` (row-major),
// the row operations applied to all `width` columns. `perm` (rows) starts as the identity.
template <typename T>
inline void PartialLUImpl(T* a, int32_t* perm, int rows, int m, int width) {
  for (int r = 0; r < rows; ++r) perm[r] = r;
  for (int k = 0; k < m; ++k) {
    int p = k;
    T best = std::abs(a[k * width + k]);
    for (int r = k + 1; r < rows; ++r) {
      T v = std::abs(a[r * width + k]);
      if (v > best) { best = v; p = r; }
    }
    if (p != k) {
      for (int c = 0; c < width; ++c) std::swap(a[k * width + c], a[p * width + c]);
      std::swap(perm[k], perm[p]);
    }
    const T pivot = a[k * width + k];
    // A zero pivot means a zero column below it: nothing to eliminate, and as in LAPACK's getrf
    // the factors stay finite with a zero on U's diagonal (min_pivot_ratio() then says 0).
    if (pivot == T(0)) continue;
    const T inverse = T(1) / pivot;  // as LAPACK's getf2 scales the column
    const T* row_k = a + k * width;
    for (int r = k + 1; r < rows; ++r) {
      T* row_r = a + r * width;
      const T l = row_r[k] * inverse;
      row_r[k] = l;
      if (l == T(0)) continue;
      T* __restrict y = row_r + k + 1;
      const T* __restrict x = row_k + k + 1;
      for (int c = 0; c < width - k - 1; ++c) y[c] -= l * x[c];
    }
  }
}

LANDING_JAX_CLONES void PartialLU(double* a, int32_t* perm, int rows, int m, int width) {
  PartialLUImpl(a, perm, rows, m, width);
}
LANDING_JAX_CLONES void PartialLU(float* a, int32_t* perm, int rows, int m, int width) {
  PartialLUImpl(a, perm, rows, m, width);
}

template <ffi::DataType D>
ffi::Error Factor(ffi::Buffer<D> bc_left, ffi::Buffer<D> left, ffi::Buffer<D> right, ffi::Buffer<D> bc_right,
                  ffi::ResultBuffer<D> panel_lu, ffi::ResultBuffer<ffi::S32> panel_perm,
                  ffi::ResultBuffer<D> upper_right, ffi::ResultBuffer<D> final_lu,
                  ffi::ResultBuffer<ffi::S32> final_perm) {
  using T = ffi::NativeType<D>;
  auto ld = left.dimensions();
  auto qd = bc_left.dimensions();
  if (ld.size() < 3 || qd.size() < 2) return ffi::Error::InvalidArgument("staircase_factor: bad ranks");
  const int m = static_cast<int>(ld[ld.size() - 1]);
  const int n_int = static_cast<int>(ld[ld.size() - 3]);
  const int q = static_cast<int>(qd[qd.size() - 2]);
  const int64_t batch = Leading(ld, 3);
  const int rows = q + m, width = 2 * m;
  std::vector<T> work(static_cast<size_t>(rows) * width), carry(static_cast<size_t>(q) * m);
  std::vector<int32_t> perm(rows);
  for (int64_t b = 0; b < batch; ++b) {
    const T* s_all = left.typed_data() + b * n_int * m * m;
    const T* r_all = right.typed_data() + b * n_int * m * m;
    T* lu_out = panel_lu->typed_data() + b * n_int * rows * m;
    int32_t* perm_out = panel_perm->typed_data() + b * n_int * rows;
    T* ur_out = upper_right->typed_data() + b * n_int * m * m;
    const T* bcl = bc_left.typed_data() + b * q * m;
    for (int i = 0; i < q * m; ++i) carry[i] = bcl[i];
    for (int k = 0; k < n_int; ++k) {
      // [carry | 0; S_k | R_k], (q + m) x 2m.
      for (int r = 0; r < q; ++r)
        for (int c = 0; c < m; ++c) {
          work[r * width + c] = carry[r * m + c];
          work[r * width + m + c] = T(0);
        }
      const T* s = s_all + k * m * m;
      const T* rr = r_all + k * m * m;
      for (int r = 0; r < m; ++r)
        for (int c = 0; c < m; ++c) {
          work[(q + r) * width + c] = s[r * m + c];
          work[(q + r) * width + m + c] = rr[r * m + c];
        }
      PartialLU(work.data(), perm.data(), rows, m, width);
      // Left part: packed L and U. Right part: rows < m are L11^-1 (P R)_top, the others the
      // Schur complement (P R)_bot - L21 L11^-1 (P R)_top: the next carry.
      T* lu_k = lu_out + k * rows * m;
      for (int r = 0; r < rows; ++r)
        for (int c = 0; c < m; ++c) lu_k[r * m + c] = work[r * width + c];
      T* ur_k = ur_out + k * m * m;
      for (int r = 0; r < m; ++r)
        for (int c = 0; c < m; ++c) ur_k[r * m + c] = work[r * width + m + c];
      for (int r = 0; r < q; ++r)
        for (int c = 0; c < m; ++c) carry[r * m + c] = work[(m + r) * width + m + c];
      for (int r = 0; r < rows; ++r) perm_out[k * rows + r] = perm[r];
    }
    // The last m x m block: the carried rows over bc_right.
    T* fin = final_lu->typed_data() + b * m * m;
    const T* bcr = bc_right.typed_data() + b * (m - q) * m;
    for (int i = 0; i < q * m; ++i) fin[i] = carry[i];
    for (int i = 0; i < (m - q) * m; ++i) fin[q * m + i] = bcr[i];
    PartialLU(fin, final_perm->typed_data() + b * m, m, m, m);
  }
  return ffi::Error::Success();
}

// x <- L^-1 x for the unit lower triangle of the m x m top of a row-major matrix of row
// stride m.
template <typename T>
void LowerUnitSolve(const T* lu, T* x, int m) {
  for (int r = 1; r < m; ++r) {
    T acc = x[r];
    for (int c = 0; c < r; ++c) acc -= lu[r * m + c] * x[c];
    x[r] = acc;
  }
}

template <typename T>
void UpperSolve(const T* lu, T* x, int m) {
  for (int r = m - 1; r >= 0; --r) {
    T acc = x[r];
    for (int c = r + 1; c < m; ++c) acc -= lu[r * m + c] * x[c];
    x[r] = acc / lu[r * m + r];
  }
}

template <ffi::DataType D>
ffi::Error Solve(ffi::Buffer<D> panel_lu, ffi::Buffer<ffi::S32> panel_perm, ffi::Buffer<D> upper_right,
                 ffi::Buffer<D> final_lu, ffi::Buffer<ffi::S32> final_perm, ffi::Buffer<D> b_left,
                 ffi::Buffer<D> b_interior, ffi::Buffer<D> b_right, ffi::ResultBuffer<D> z) {
  using T = ffi::NativeType<D>;
  auto ud = upper_right.dimensions();
  auto qd = b_left.dimensions();
  if (ud.size() < 3 || qd.size() < 1) return ffi::Error::InvalidArgument("staircase_solve: bad ranks");
  const int m = static_cast<int>(ud[ud.size() - 1]);
  const int n_int = static_cast<int>(ud[ud.size() - 3]);
  const int q = static_cast<int>(qd[qd.size() - 1]);
  const int64_t batch = Leading(ud, 3);
  const int rows = q + m;
  std::vector<T> s(rows), carry(q), tops(static_cast<size_t>(n_int) * m), rhs(m), t(m);
  for (int64_t b = 0; b < batch; ++b) {
    const T* lu_all = panel_lu.typed_data() + b * n_int * rows * m;
    const int32_t* perm_all = panel_perm.typed_data() + b * n_int * rows;
    const T* ur_all = upper_right.typed_data() + b * n_int * m * m;
    const T* bi = b_interior.typed_data() + b * n_int * m;
    const T* bl = b_left.typed_data() + b * q;
    for (int i = 0; i < q; ++i) carry[i] = bl[i];
    for (int k = 0; k < n_int; ++k) {
      const T* lu = lu_all + k * rows * m;
      const int32_t* perm = perm_all + k * rows;
      for (int r = 0; r < rows; ++r) {
        const int src = perm[r];
        s[r] = src < q ? carry[src] : bi[k * m + src - q];
      }
      LowerUnitSolve(lu, s.data(), m);
      for (int r = 0; r < q; ++r) {
        T acc = s[m + r];
        const T* l21 = lu + (m + r) * m;
        for (int c = 0; c < m; ++c) acc -= l21[c] * s[c];
        carry[r] = acc;
      }
      for (int c = 0; c < m; ++c) tops[k * m + c] = s[c];
    }
    const T* fin = final_lu.typed_data() + b * m * m;
    const int32_t* fperm = final_perm.typed_data() + b * m;
    const T* br = b_right.typed_data() + b * (m - q);
    for (int r = 0; r < m; ++r) {
      const int src = fperm[r];
      rhs[r] = src < q ? carry[src] : br[src - q];
    }
    LowerUnitSolve(fin, rhs.data(), m);
    UpperSolve(fin, rhs.data(), m);
    T* zb = z->typed_data() + b * (n_int + 1) * m;
    for (int c = 0; c < m; ++c) zb[n_int * m + c] = rhs[c];
    for (int k = n_int - 1; k >= 0; --k) {
      const T* ur = ur_all + k * m * m;
      const T* z_next = zb + (k + 1) * m;
      for (int r = 0; r < m; ++r) {
        T acc = tops[k * m + r];
        for (int c = 0; c < m; ++c) acc -= ur[r * m + c] * z_next[c];
        t[r] = acc;
      }
      UpperSolve(lu_all + k * rows * m, t.data(), m);
      for (int c = 0; c < m; ++c) zb[k * m + c] = t[c];
    }
  }
  return ffi::Error::Success();
}

}  // namespace

#define FACTOR_HANDLER(name, D)                                                              \
  XLA_FFI_DEFINE_HANDLER_SYMBOL(name, Factor<D>,                                             \
                                ffi::Ffi::Bind()                                             \
                                    .Arg<ffi::Buffer<D>>()                                   \
                                    .Arg<ffi::Buffer<D>>()                                   \
                                    .Arg<ffi::Buffer<D>>()                                   \
                                    .Arg<ffi::Buffer<D>>()                                   \
                                    .Ret<ffi::Buffer<D>>()                                   \
                                    .Ret<ffi::Buffer<ffi::S32>>()                            \
                                    .Ret<ffi::Buffer<D>>()                                   \
                                    .Ret<ffi::Buffer<D>>()                                   \
                                    .Ret<ffi::Buffer<ffi::S32>>());

#define SOLVE_HANDLER(name, D)                                                               \
  XLA_FFI_DEFINE_HANDLER_SYMBOL(name, Solve<D>,                                              \
                                ffi::Ffi::Bind()                                             \
                                    .Arg<ffi::Buffer<D>>()                                   \
                                    .Arg<ffi::Buffer<ffi::S32>>()                            \
                                    .Arg<ffi::Buffer<D>>()                                   \
                                    .Arg<ffi::Buffer<D>>()                                   \
                                    .Arg<ffi::Buffer<ffi::S32>>()                            \
                                    .Arg<ffi::Buffer<D>>()                                   \
                                    .Arg<ffi::Buffer<D>>()                                   \
                                    .Arg<ffi::Buffer<D>>()                                   \
                                    .Ret<ffi::Buffer<D>>());

FACTOR_HANDLER(StaircaseFactorF64, ffi::F64)
FACTOR_HANDLER(StaircaseFactorF32, ffi::F32)
SOLVE_HANDLER(StaircaseSolveF64, ffi::F64)
SOLVE_HANDLER(StaircaseSolveF32, ffi::F32)
