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
//   factor_collocation: bc_left (B, q, m), jy (B, N, n, n), jp (B, N, n, n_p), tau (B, N),
//            bc_right (B, m - q, m), m = n + n_p -> as factor (the blocks built from jy, jp)
//   solve:   the five factors, b_left (B, q), b_interior (B, K, m), b_right (B, m - q)
//         -> z (B, K + 1, m)
// `perm` is lax.linalg.lu's: row r of the permuted panel is row perm[r] of the unpermuted one.
// The pivot is the first row of largest magnitude, as LAPACK's getrf picks it.

#include <algorithm>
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

// LU with partial pivoting of the rows x m matrix `a` (row-major), in place, with the same row
// operations applied to the rows x m matrix whose row r is right[r] (none if `right` is null):
// the panel [carry | 0; S | R] without copying it into one array. `perm` starts as the identity.
template <typename T>
inline void PanelLUImpl(T* a, T* const* right, int32_t* perm, int rows, int m) {
  for (int r = 0; r < rows; ++r) perm[r] = r;
  for (int k = 0; k < m; ++k) {
    int p = k;
    T best = std::abs(a[k * m + k]);
    for (int r = k + 1; r < rows; ++r) {
      T v = std::abs(a[r * m + k]);
      if (v > best) { best = v; p = r; }
    }
    if (p != k) {
      for (int c = 0; c < m; ++c) std::swap(a[k * m + c], a[p * m + c]);
      if (right) for (int c = 0; c < m; ++c) std::swap(right[k][c], right[p][c]);
      std::swap(perm[k], perm[p]);
    }
    const T pivot = a[k * m + k];
    // A zero pivot means a zero column below it: nothing to eliminate, and as in LAPACK's getrf
    // the factors stay finite with a zero on U's diagonal (min_pivot_ratio() then says 0).
    if (pivot == T(0)) continue;
    const T inverse = T(1) / pivot;  // as LAPACK's getf2 scales the column
    const T* __restrict row_k = a + k * m;
    const T* __restrict right_k = right ? right[k] : nullptr;
    for (int r = k + 1; r < rows; ++r) {
      T* __restrict row_r = a + r * m;
      const T l = row_r[k] * inverse;
      row_r[k] = l;
      if (l == T(0)) continue;
      for (int c = k + 1; c < m; ++c) row_r[c] -= l * row_k[c];
      if (right_k) {
        T* __restrict right_r = right[r];
        for (int c = 0; c < m; ++c) right_r[c] -= l * right_k[c];
      }
    }
  }
}

LANDING_JAX_CLONES void PanelLU(double* a, double* const* right, int32_t* perm, int rows, int m) {
  PanelLUImpl(a, right, perm, rows, m);
}
LANDING_JAX_CLONES void PanelLU(float* a, float* const* right, int32_t* perm, int rows, int m) {
  PanelLUImpl(a, right, perm, rows, m);
}

template <typename T>
struct Scratch {
  std::vector<T> carry, next, r_k;
  std::vector<T*> right_rows;
  Scratch(int m, int q) : carry(q * m), next(q * m), r_k(m * m), right_rows(q + m) {}
};

// The elimination of one path. `panel(k, s, r)` writes the m x m blocks S_k and R_k
// (row-major) to s and r; the factors go to the outputs of that path.
template <typename T, typename Panel>
void FactorPath(const T* bc_left, const T* bc_right, Panel panel, T* lu_out, int32_t* perm_out, T* ur_out,
                T* final_lu, int32_t* final_perm, int n_int, int m, int q, Scratch<T>& w) {
  const int rows = q + m;
  auto& carry = w.carry;
  auto& next = w.next;
  auto& right_rows = w.right_rows;
  std::copy_n(bc_left, q * m, carry.data());
  for (int k = 0; k < n_int; ++k) {
    // Left part [carry; S_k] in the output panel; right part [0; R_k]: its first m rows are
    // the output L11^-1 (P R)_top, the last q the Schur complement, the next carry.
    T* lu_k = lu_out + k * rows * m;
    T* ur_k = ur_out + k * m * m;
    std::copy_n(carry.data(), q * m, lu_k);
    panel(k, lu_k + q * m, w.r_k.data());
    for (int r = 0; r < rows; ++r) right_rows[r] = r < m ? ur_k + r * m : next.data() + (r - m) * m;
    for (int r = 0; r < rows; ++r) {
      if (r < q) std::fill_n(right_rows[r], m, T(0));
      else std::copy_n(w.r_k.data() + (r - q) * m, m, right_rows[r]);
    }
    PanelLU(lu_k, right_rows.data(), perm_out + k * rows, rows, m);
    std::swap(carry, next);
  }
  // The last m x m block: the carried rows over bc_right.
  std::copy_n(carry.data(), q * m, final_lu);
  std::copy_n(bc_right, (m - q) * m, final_lu + q * m);
  PanelLU(final_lu, static_cast<T* const*>(nullptr), final_perm, m, m);
}

// `FactorPath` for every path b of the batch, with the blocks of `panels(b)` (a panel function
// as `FactorPath` takes).
template <ffi::DataType D, typename Panels>
void FactorBatch(const ffi::Buffer<D>& bc_left, const ffi::Buffer<D>& bc_right, ffi::ResultBuffer<D>& panel_lu,
                 ffi::ResultBuffer<ffi::S32>& panel_perm, ffi::ResultBuffer<D>& upper_right,
                 ffi::ResultBuffer<D>& final_lu, ffi::ResultBuffer<ffi::S32>& final_perm, int64_t batch, int n_int,
                 int m, int q, Panels panels) {
  using T = ffi::NativeType<D>;
  const int rows = q + m;
  Scratch<T> w(m, q);
  for (int64_t b = 0; b < batch; ++b)
    FactorPath(bc_left.typed_data() + b * q * m, bc_right.typed_data() + b * (m - q) * m, panels(b),
               panel_lu->typed_data() + b * n_int * rows * m, panel_perm->typed_data() + b * n_int * rows,
               upper_right->typed_data() + b * n_int * m * m, final_lu->typed_data() + b * m * m,
               final_perm->typed_data() + b * m, n_int, m, q, w);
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
  auto panels = [&](int64_t b) {
    const T* s_all = left.typed_data() + b * n_int * m * m;
    const T* r_all = right.typed_data() + b * n_int * m * m;
    return [=](int k, T* s, T* r) {
      std::copy_n(s_all + k * m * m, m * m, s);
      std::copy_n(r_all + k * m * m, m * m, r);
    };
  };
  FactorBatch(bc_left, bc_right, panel_lu, panel_perm, upper_right, final_lu, final_perm, Leading(ld, 3), n_int, m,
              q, panels);
  return ffi::Error::Success();
}

// out (n x cols) = a (n x n) b (n x cols), row-major: the inner loop runs along rows of b and out.
template <typename T>
inline void MatMul(const T* __restrict a, const T* __restrict b, T* __restrict out, int n, int cols) {
  std::fill_n(out, n * cols, T(0));
  for (int i = 0; i < n; ++i)
    for (int k = 0; k < n; ++k) {
      const T aik = a[i * n + k];
      if (aik == T(0)) continue;
      for (int j = 0; j < cols; ++j) out[i * cols + j] += aik * b[k * cols + j];
    }
}

// The collocation blocks of `_collocation.jacobian(..., exact_midpoint=False)` for interval k,
// from the RHS Jacobians at its nodes (jy: n x n, jp: n x n_p each): with J_m = (J_k + J_k+1) / 2,
//   S = [-I - h/6 (J_k + 4 J_m (I/2 + h J_k / 8)),  -h/6 (jp_k + 4 dp_m + jp_k+1);  0, -I_p]
//   R = [ I - h/6 (J_k+1 + 4 J_m (I/2 - h J_k+1 / 8)),  0;                          0,  I_p]
//   dp_m = jp_m - h/8 J_m (jp_k+1 - jp_k).
template <typename T>
LANDING_JAX_CLONES void CollocationPanel(const T* jy0, const T* jy1, const T* jp0, const T* jp1, T h, int n, int n_p,
                                         T* s, T* r, T* work) {
  const int m = n + n_p;
  T* jm = work;                  // n x n
  T* a = jm + n * n;             // n x n
  T* prod = a + n * n;           // n x n
  T* dp = prod + n * n;          // n x n_p
  T* dprod = dp + n * n_p;       // n x n_p
  for (int i = 0; i < n * n; ++i) jm[i] = T(0.5) * (jy1[i] + jy0[i]);
  std::fill_n(s, m * m, T(0));
  std::fill_n(r, m * m, T(0));
  for (int side = 0; side < 2; ++side) {
    const T* jy = side == 0 ? jy0 : jy1;
    const T sign = side == 0 ? T(1) : T(-1);
    for (int i = 0; i < n; ++i)
      for (int j = 0; j < n; ++j) a[i * n + j] = (i == j ? T(0.5) : T(0)) + sign * (T(0.125) * h) * jy[i * n + j];
    MatMul(jm, a, prod, n, n);
    T* out = side == 0 ? s : r;
    const T diag = side == 0 ? T(-1) : T(1);
    for (int i = 0; i < n; ++i)
      for (int j = 0; j < n; ++j)
        out[i * m + j] = (i == j ? diag : T(0)) - h / T(6) * (jy[i * n + j] + T(4) * prod[i * n + j]);
  }
  if (n_p > 0) {
    for (int i = 0; i < n * n_p; ++i) dp[i] = jp1[i] - jp0[i];
    MatMul(jm, dp, dprod, n, n_p);
    for (int i = 0; i < n; ++i)
      for (int j = 0; j < n_p; ++j) {
        const T jp_m = T(0.5) * (jp1[i * n_p + j] + jp0[i * n_p + j]);
        const T dp_m = jp_m - T(0.125) * h * dprod[i * n_p + j];
        s[i * m + n + j] = -h / T(6) * (jp0[i * n_p + j] + T(4) * dp_m + jp1[i * n_p + j]);
      }
    for (int j = 0; j < n_p; ++j) {
      s[(n + j) * m + n + j] = T(-1);
      r[(n + j) * m + n + j] = T(1);
    }
  }
}

// `Factor` of the collocation matrix built from the node Jacobians (`CollocationPanel`):
//   bc_left (B, q, m), jy (B, N, n, n), jp (B, N, n, n_p), tau (B, N), bc_right (B, m - q, m).
template <ffi::DataType D>
ffi::Error FactorCollocation(ffi::Buffer<D> bc_left, ffi::Buffer<D> jy, ffi::Buffer<D> jp, ffi::Buffer<D> tau,
                             ffi::Buffer<D> bc_right, ffi::ResultBuffer<D> panel_lu,
                             ffi::ResultBuffer<ffi::S32> panel_perm, ffi::ResultBuffer<D> upper_right,
                             ffi::ResultBuffer<D> final_lu, ffi::ResultBuffer<ffi::S32> final_perm) {
  using T = ffi::NativeType<D>;
  auto yd = jy.dimensions();
  auto pd = jp.dimensions();
  auto qd = bc_left.dimensions();
  if (yd.size() < 3 || pd.size() < 3 || qd.size() < 2)
    return ffi::Error::InvalidArgument("staircase_factor_collocation: bad ranks");
  const int n = static_cast<int>(yd[yd.size() - 1]);
  const int n_nodes = static_cast<int>(yd[yd.size() - 3]);
  const int n_p = static_cast<int>(pd[pd.size() - 1]);
  const int m = n + n_p, n_int = n_nodes - 1;
  const int q = static_cast<int>(qd[qd.size() - 2]);
  std::vector<T> work(3 * n * n + 2 * n * n_p);
  T* scratch = work.data();
  auto panels = [&](int64_t b) {
    const T* jy_b = jy.typed_data() + b * n_nodes * n * n;
    const T* jp_b = n_p > 0 ? jp.typed_data() + b * n_nodes * n * n_p : nullptr;
    const T* tau_b = tau.typed_data() + b * n_nodes;
    return [=](int k, T* s, T* r) {
      const T* jp0 = jp_b ? jp_b + k * n * n_p : nullptr;
      const T* jp1 = jp_b ? jp_b + (k + 1) * n * n_p : nullptr;
      CollocationPanel(jy_b + k * n * n, jy_b + (k + 1) * n * n, jp0, jp1, tau_b[k + 1] - tau_b[k], n, n_p, s, r,
                       scratch);
    };
  };
  FactorBatch(bc_left, bc_right, panel_lu, panel_perm, upper_right, final_lu, final_perm, Leading(yd, 3), n_int, m,
              q, panels);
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

// The results of both factorisations: the fields of StaircaseLU, in their order.
#define STAIRCASE_LU_RESULTS(D)                                                              \
  .Ret<ffi::Buffer<D>>()                                                                     \
      .Ret<ffi::Buffer<ffi::S32>>()                                                          \
      .Ret<ffi::Buffer<D>>()                                                                 \
      .Ret<ffi::Buffer<D>>()                                                                 \
      .Ret<ffi::Buffer<ffi::S32>>()

#define FACTOR_HANDLER(name, D)                                                              \
  XLA_FFI_DEFINE_HANDLER_SYMBOL(name, Factor<D>,                                             \
                                ffi::Ffi::Bind()                                             \
                                    .Arg<ffi::Buffer<D>>()                                   \
                                    .Arg<ffi::Buffer<D>>()                                   \
                                    .Arg<ffi::Buffer<D>>()                                   \
                                    .Arg<ffi::Buffer<D>>() STAIRCASE_LU_RESULTS(D));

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

#define COLLOCATION_HANDLER(name, D)                                                         \
  XLA_FFI_DEFINE_HANDLER_SYMBOL(name, FactorCollocation<D>,                                  \
                                ffi::Ffi::Bind()                                             \
                                    .Arg<ffi::Buffer<D>>()                                   \
                                    .Arg<ffi::Buffer<D>>()                                   \
                                    .Arg<ffi::Buffer<D>>()                                   \
                                    .Arg<ffi::Buffer<D>>()                                   \
                                    .Arg<ffi::Buffer<D>>() STAIRCASE_LU_RESULTS(D));

FACTOR_HANDLER(StaircaseFactorF64, ffi::F64)
FACTOR_HANDLER(StaircaseFactorF32, ffi::F32)
SOLVE_HANDLER(StaircaseSolveF64, ffi::F64)
SOLVE_HANDLER(StaircaseSolveF32, ffi::F32)
COLLOCATION_HANDLER(StaircaseFactorCollocationF64, ffi::F64)
COLLOCATION_HANDLER(StaircaseFactorCollocationF32, ffi::F32)
