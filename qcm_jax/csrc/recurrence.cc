// The time-domain kernel of qcm_jax as an XLA FFI custom call (CPU).
//
// It computes exactly what simulate.batch_metrics's lax.scan computes: for every road r and
// design d, the shifted FOH recurrence
//
//     ξ_0 = −B_1 u_0,   y_k = C ξ_k + (C B_1 + D) u_k,   ξ_{k+1} = A_d ξ_k + (A_d B_1 + B_0) u_k,
//
// and, over the measured samples k ≥ n_settle, the running statistics Σ y_m² (every output),
// max |F_dyn| and the number of samples with F_dyn < −F_static. What differs is where the
// state lives: XLA:CPU compiles the scan body into one loop per carried array, so every time
// step reloads the whole carry and every per-design coefficient from cache; here W designs (one
// SIMD vector: 16 float32 or 8 float64 lanes) × ROADS roads are advanced through all time steps
// with the state and the statistics in registers, and the coefficients are read from L1.
//
// The system's shape is fixed at build time (qcm_jax/native.py compiles one library per shape):
//   QCM_N      number of states (4, or 12 with the W_k comfort filter)
//   QCM_M      number of outputs (3: z̈_s, F_dyn, travel); output 1 is F_dyn
//   QCM_CMASK  bit m*N + j set where C[m][j] is structurally nonzero (zeros are skipped, as the
//              lax.scan kernel skips them)
//   QCM_ROADS  roads advanced together per design vector (they share the coefficients)
//
// Determinism: every lane of every vector runs the same instructions, a partial last vector is
// run on a padded copy, the split over threads only decides who runs a block, and every worker
// thread takes the calling thread's floating-point environment (rounding, and the flushing of
// denormals XLA sets up), so a simulation's result does not depend on the batch it is in or on
// the thread count.
//
// Inputs:  roads (n_roads, T); coef (K, n_designs) with rows, in order,
//          A_d (N×N, row-major), g = A_d B_1 + B_0 (N), B_1 (N), C (M×N, row-major), C B_1 + D (M).
// Output:  stats (M + 2, n_roads, n_designs): Σ y_0², …, Σ y_{M−1}², max |F_dyn|, lift-off count.
// Attributes: n_settle (samples advanced but not measured), f_static (N), threads.

#include <algorithm>
#include <cfenv>
#include <cstdint>
#include <system_error>
#include <thread>
#include <type_traits>
#include <vector>

#include "xla/ffi/api/ffi.h"

namespace ffi = xla::ffi;

#if !defined(QCM_N) || !defined(QCM_M) || !defined(QCM_CMASK) || !defined(QCM_ROADS)
#error "build with -DQCM_N=… -DQCM_M=… -DQCM_CMASK=… -DQCM_ROADS=… (see qcm_jax/native.py)"
#endif

namespace {

constexpr int N = QCM_N;
constexpr int M = QCM_M;
constexpr int R = QCM_ROADS;
constexpr unsigned long long CMASK = QCM_CMASK;
constexpr int kFdyn = 1;
constexpr int kStats = M + 2;
// Row offsets in coef.
constexpr int kA = 0, kG = N * N, kB1 = kG + N, kC = kB1 + N, kDu = kC + M * N;
constexpr int K = kDu + M;

constexpr bool nonzero(int m, int j) { return (CMASK >> (m * N + j)) & 1ULL; }

template <typename T>
struct Simd {
  static constexpr int W = 64 / sizeof(T);
  using I = std::conditional_t<sizeof(T) == 4, int32_t, int64_t>;
  typedef T V __attribute__((vector_size(64)));
  typedef I IV __attribute__((vector_size(64)));
};

// One block: designs d0 … d0+W−1 (padded with the last design) × roads r0 … r0+R−1 (padded
// with the last road). Padded lanes and roads are computed and not stored.
template <typename T>
void run_block(const T* roads, int64_t n_roads, int64_t n_t, const T* coef, int64_t n_designs,
               int64_t r0, int64_t d0, int64_t n_settle, T f_static, T* out) {
  using V = typename Simd<T>::V;
  using IV = typename Simd<T>::IV;
  constexpr int W = Simd<T>::W;

  V c[K];
  for (int k = 0; k < K; ++k)
    for (int l = 0; l < W; ++l) c[k][l] = coef[k * n_designs + std::min<int64_t>(d0 + l, n_designs - 1)];

  const T* u[R];
  for (int r = 0; r < R; ++r) u[r] = roads + std::min<int64_t>(r0 + r, n_roads - 1) * n_t;

  V x[R][N];
  for (int r = 0; r < R; ++r)
    for (int i = 0; i < N; ++i) x[r][i] = -c[kB1 + i] * u[r][0];

  auto advance = [&](V (&xr)[N], T ut) {
    V nx[N];
#pragma GCC unroll 16
    for (int i = 0; i < N; ++i) {
      V s = c[kG + i] * ut;
#pragma GCC unroll 16
      for (int j = 0; j < N; ++j) s = s + c[kA + i * N + j] * xr[j];
      nx[i] = s;
    }
#pragma GCC unroll 16
    for (int i = 0; i < N; ++i) xr[i] = nx[i];
  };

  for (int64_t t = 0; t < n_settle; ++t)
#pragma GCC unroll 8
    for (int r = 0; r < R; ++r) advance(x[r], u[r][t]);

  const T threshold = -f_static;
  V sums[R][M] = {};
  V fmax[R] = {};
  IV lift[R] = {};
  for (int64_t t = n_settle; t < n_t; ++t) {
#pragma GCC unroll 8
    for (int r = 0; r < R; ++r) {
      const T ut = u[r][t];
#pragma GCC unroll 4
      for (int m = 0; m < M; ++m) {
        V y = c[kDu + m] * ut;
#pragma GCC unroll 16
        for (int j = 0; j < N; ++j)
          if (nonzero(m, j)) y = y + c[kC + m * N + j] * x[r][j];
        sums[r][m] = sums[r][m] + y * y;
        if (m == kFdyn) {
          V a = y < 0 ? -y : y;
          fmax[r] = fmax[r] >= a ? fmax[r] : a;  // a NaN propagates
          lift[r] -= (y < threshold);            // true is −1
        }
      }
      advance(x[r], ut);
    }
  }

  for (int r = 0; r < R; ++r) {
    if (r0 + r >= n_roads) break;
    for (int l = 0; l < W && d0 + l < n_designs; ++l) {
      T* o = out + (r0 + r) * n_designs + d0 + l;
      const int64_t plane = n_roads * n_designs;
      for (int m = 0; m < M; ++m) o[m * plane] = sums[r][m][l];
      o[M * plane] = fmax[r][l];
      o[(M + 1) * plane] = static_cast<T>(lift[r][l]);
    }
  }
}

template <typename T>
void run_all(const T* roads, int64_t n_roads, int64_t n_t, const T* coef, int64_t n_designs,
             int64_t n_settle, T f_static, T* out, int64_t threads) {
  constexpr int W = Simd<T>::W;
  const int64_t blocks = (n_designs + W - 1) / W;
  const int64_t groups = (n_roads + R - 1) / R;
  const int64_t tasks = blocks * groups;
  auto work = [&](int64_t begin, int64_t end) {
    for (int64_t task = begin; task < end; ++task)
      run_block<T>(roads, n_roads, n_t, coef, n_designs, (task % groups) * R,
                   (task / groups) * W, n_settle, f_static, out);
  };
  const int64_t n = std::max<int64_t>(1, std::min<int64_t>(threads, tasks));
  if (n == 1) {
    work(0, tasks);
    return;
  }
  std::fenv_t env;
  std::fegetenv(&env);
  auto worker = [&](int64_t begin, int64_t end) {
    std::fesetenv(&env);
    work(begin, end);
  };
  std::vector<std::thread> pool;
  int64_t started = 1;
  try {
    for (; started < n; ++started)
      pool.emplace_back(worker, tasks * started / n, tasks * (started + 1) / n);
  } catch (const std::system_error&) {  // no more threads: run the rest here
  }
  work(0, tasks / n);
  if (started < n) work(tasks * started / n, tasks);
  for (auto& th : pool) th.join();
}

template <ffi::DataType DT>
ffi::Error Recurrence(ffi::Buffer<DT> roads, ffi::Buffer<DT> coef, ffi::ResultBuffer<DT> stats,
                      int64_t n_settle, double f_static, int64_t threads) {
  using T = ffi::NativeType<DT>;
  auto rd = roads.dimensions();
  auto cd = coef.dimensions();
  auto od = stats->dimensions();
  if (rd.size() != 2 || cd.size() != 2 || od.size() != 3)
    return ffi::Error::InvalidArgument("qcm recurrence: roads (R, T), coef (K, D), stats (S, R, D)");
  const int64_t n_roads = rd[0], n_t = rd[1], n_designs = cd[1];
  if (cd[0] != K || od[0] != kStats || od[1] != n_roads || od[2] != n_designs)
    return ffi::Error::InvalidArgument("qcm recurrence: shapes do not match the built system");
  if (n_settle < 0 || n_settle >= n_t || n_roads < 1 || n_designs < 1)
    return ffi::Error::InvalidArgument("qcm recurrence: need 0 <= n_settle < T and a batch");
  run_all<T>(roads.typed_data(), n_roads, n_t, coef.typed_data(), n_designs, n_settle,
             static_cast<T>(f_static), stats->typed_data(), threads);
  return ffi::Error::Success();
}

}  // namespace

#define QCM_BIND(DT)                        \
  ffi::Ffi::Bind()                          \
      .Arg<ffi::Buffer<DT>>()               \
      .Arg<ffi::Buffer<DT>>()               \
      .Ret<ffi::Buffer<DT>>()               \
      .Attr<int64_t>("n_settle")            \
      .Attr<double>("f_static")             \
      .Attr<int64_t>("threads")

XLA_FFI_DEFINE_HANDLER_SYMBOL(QcmRecurrenceF32, Recurrence<ffi::F32>, QCM_BIND(ffi::F32));
XLA_FFI_DEFINE_HANDLER_SYMBOL(QcmRecurrenceF64, Recurrence<ffi::F64>, QCM_BIND(ffi::F64));
