// The time-domain kernel of qcm_jax as an XLA FFI custom call (CPU).
//
// It computes exactly what kernel.lane_metrics's lax.scan computes: for every simulation s
// (its own coefficients, its own road u = roads[road_of[s]]), the shifted FOH recurrence
//
//     ξ_0 = −B_1 u_0,   y_k = C ξ_k + (C B_1 + D) u_k,   ξ_{k+1} = A_d ξ_k + (A_d B_1 + B_0) u_k,
//
// where a tyre damper adds d_v (u_{k+1} − u_{k−1}) to F_dyn (d_v = c_p/2dt; u_{−1} = u_0, and
// after the last measured sample u_{k+1} = 2u_k − u_{k−1}: see simulate.py),
//
// and, over the measured samples n_settle ≤ k < n_valid, the running statistics Σ y_m² (every
// output), max |F_dyn|, the number of samples with F_dyn < −F_stat and max |travel|. What differs is where
// the state lives: XLA:CPU compiles the scan body into one loop per carried array, so every
// time step reloads the whole carry and every coefficient from cache; here W simulations (one
// SIMD vector: 16 float32 or 8 float64 lanes) are advanced through all time steps with the
// state and the statistics in registers, and the coefficients are read from L1.
//
// Everything physical is data: the coefficients (from any vehicle, design and time step), the
// static load and the road. The step counts are data too (``sizes``), so the roads buffer may
// be longer than n_valid (a shape bucket): the samples past n_valid are never read.
//
// The system's shape is fixed at build time (qcm_jax/native.py compiles one library per shape):
//   QCM_N      number of states (4, or 12 with the W_k comfort filter)
//   QCM_M      number of outputs (3: z̈_s, F_dyn, travel); output 1 is F_dyn
//   QCM_CMASK  bit m*N + j set where C[m][j] is structurally nonzero (zeros are skipped, as the
//              lax.scan kernel skips them)
//   QCM_DMASK  the bits of QCM_CMASK that only a tyre damper makes nonzero. A vector whose lanes
//              all have zero damper coefficients (the paper's tyre) skips those terms and d_v:
//              the scan adds them as exact zeros, so both paths give the same numbers.
//
// Determinism: every lane of every vector runs the same instructions, a partial last vector is
// run on a padded copy, the split over threads only decides who runs a block, and every worker
// thread takes the calling thread's floating-point environment (rounding, and the flushing of
// denormals XLA sets up), so a simulation's result does not depend on the batch it is in, on
// the other simulations' roads or on the thread count.
//
// Inputs:  roads (n_roads, T); road_of (S,) int32 row of each simulation's road;
//          system_of (S,) int32 column of coef each simulation runs (its design and vehicle);
//          coef (K, n_systems) with rows, in order, A_d (N×N, row-major), g = A_d B_1 + B_0 (N),
//          B_1 (N), C (M×N, row-major), C B_1 + D (M), d_v (1), F_stat (1);
//          sizes (2,) int32: n_settle (samples advanced, not measured), n_valid (samples used).
// Output:  stats (M + 3, S): Σ y_0², …, Σ y_{M−1}², max |F_dyn|, lift-off count, max |travel|.
// Attribute: threads.

#include <algorithm>
#include <cfenv>
#include <cstdint>
#include <system_error>
#include <thread>
#include <type_traits>
#include <vector>

#include "xla/ffi/api/ffi.h"

namespace ffi = xla::ffi;

#if !defined(QCM_N) || !defined(QCM_M) || !defined(QCM_CMASK) || !defined(QCM_DMASK)
#error "build with -DQCM_N=… -DQCM_M=… -DQCM_CMASK=… -DQCM_DMASK=… (see qcm_jax/native.py)"
#endif

namespace {

constexpr int N = QCM_N;
constexpr int M = QCM_M;
constexpr unsigned long long CMASK = QCM_CMASK;
constexpr unsigned long long DMASK = QCM_DMASK;
constexpr int kFdyn = 1, kTravel = 2;
constexpr int kStats = M + 3;
// Row offsets in coef.
constexpr int kA = 0, kG = N * N, kB1 = kG + N, kC = kB1 + N, kDu = kC + M * N;
constexpr int kDv = kDu + M, kFstat = kDv + 1;
constexpr int K = kFstat + 1;

// C[m][j] is computed: structurally nonzero, and for an undamped vector not a damper term.
template <bool kDamped>
constexpr bool nonzero(int m, int j) {
  return ((CMASK >> (m * N + j)) & 1ULL) && (kDamped || !((DMASK >> (m * N + j)) & 1ULL));
}

template <typename T>
struct Simd {
  static constexpr int W = 64 / sizeof(T);
  using I = std::conditional_t<sizeof(T) == 4, int32_t, int64_t>;
  typedef T V __attribute__((vector_size(64)));
  typedef I IV __attribute__((vector_size(64)));
};

// One block: simulations s0 … s0+W−1, one per SIMD lane (a partial last block is padded with
// its last simulation; padded lanes are computed and not stored). Every lane has its own
// coefficients and its own road. Where all lanes drive the same road (a design grid), the road
// sample is a broadcast scalar; otherwise (Monte Carlo over roads, any mix) the lanes' samples
// are gathered into a lane-interleaved tile of kTile steps first. Both feed the same vector
// arithmetic, so a simulation's result does not depend on which path its block took.
constexpr int64_t kTile = 64;

template <typename T, bool kDamped>
void run_lanes(const typename Simd<T>::V* c, const T* const* u, bool uniform, int64_t n_sims,
               int64_t s0, int64_t n_settle, int64_t n_valid, T* out) {
  using V = typename Simd<T>::V;
  using IV = typename Simd<T>::IV;
  constexpr int W = Simd<T>::W;
  const V threshold = -c[kFstat];

  V x[N];
  V u0;
  for (int l = 0; l < W; ++l) u0[l] = u[l][0];
  for (int i = 0; i < N; ++i) x[i] = -c[kB1 + i] * u0;
  V uprev = u0;  // u_{k−1}, for the tyre damper (u_{−1} = u_0)
  V unext = u0;  // u_{k+1}

  V sums[M] = {};
  V fmax = {};
  V tmax = {};
  IV lift = {};

  auto advance = [&](V ut) {
    V nx[N];
#pragma GCC unroll 16
    for (int i = 0; i < N; ++i) {
      V s = c[kG + i] * ut;
#pragma GCC unroll 16
      for (int j = 0; j < N; ++j) s = s + c[kA + i * N + j] * x[j];
      nx[i] = s;
    }
#pragma GCC unroll 16
    for (int i = 0; i < N; ++i) x[i] = nx[i];
  };
  auto measure = [&](V ut) {
#pragma GCC unroll 4
    for (int m = 0; m < M; ++m) {
      V y = c[kDu + m] * ut;
#pragma GCC unroll 16
      for (int j = 0; j < N; ++j)
        if (nonzero<kDamped>(m, j)) y = y + c[kC + m * N + j] * x[j];
      if (kDamped && m == kFdyn) y = y + c[kDv] * (unext - uprev);  // last, as in the scan
      sums[m] = sums[m] + y * y;
      if (m == kFdyn) {
        V a = y < 0 ? -y : y;
        fmax = fmax >= a ? fmax : a;  // a NaN propagates
        lift -= (y < threshold);      // true is −1
      }
      if (m == kTravel) {
        V a = y < 0 ? -y : y;
        tmax = tmax >= a ? tmax : a;
      }
    }
    advance(ut);
  };
  // u_{k+1}: the next sample, or after the last measured one the road's last slope.
  auto ahead = [&](int64_t t, V ut, V next) { return t + 1 < n_valid ? next : (ut + ut) - uprev; };
  auto step = [&](int64_t t, V ut, V next) {
    if (t < n_settle) {
      advance(ut);
    } else {
      if (kDamped) unext = ahead(t, ut, next);
      measure(ut);
    }
    if (kDamped) uprev = ut;
  };

  if (uniform) {
    const T* r = u[0];
    for (int64_t t = 0; t < n_settle; ++t) advance(V{} + r[t]);
    for (int64_t t = n_settle; t < n_valid; ++t) {
      if (kDamped) {
        uprev = V{} + r[t > 0 ? t - 1 : 0];
        unext = ahead(t, V{} + r[t], V{} + r[t + 1 < n_valid ? t + 1 : t]);
      }
      measure(V{} + r[t]);
    }
  } else {
    V tile[kTile + 1];  // one sample of lookahead for the tyre damper
    for (int64_t t0 = 0; t0 < n_valid; t0 += kTile) {
      const int64_t n = std::min<int64_t>(kTile, n_valid - t0);
      const int64_t loaded = kDamped ? std::min<int64_t>(n + 1, n_valid - t0) : n;
      for (int l = 0; l < W; ++l)
        for (int64_t k = 0; k < loaded; ++k) tile[k][l] = u[l][t0 + k];
      for (int64_t k = 0; k < n; ++k) step(t0 + k, tile[k], tile[k + 1 < loaded ? k + 1 : k]);
    }
  }

  for (int l = 0; l < W && s0 + l < n_sims; ++l) {
    T* o = out + s0 + l;
    for (int m = 0; m < M; ++m) o[m * n_sims] = sums[m][l];
    o[M * n_sims] = fmax[l];
    o[(M + 1) * n_sims] = static_cast<T>(lift[l]);
    o[(M + 2) * n_sims] = tmax[l];
  }
}

template <typename T>
void run_block(const T* roads, int64_t n_t, const int32_t* road_of, const int32_t* system_of,
               const T* coef, int64_t n_systems, int64_t n_sims, int64_t s0, int64_t n_settle,
               int64_t n_valid, T* out) {
  using V = typename Simd<T>::V;
  constexpr int W = Simd<T>::W;

  V c[K];
  const T* u[W];
  bool uniform = true;
  for (int l = 0; l < W; ++l) {
    const int64_t s = std::min<int64_t>(s0 + l, n_sims - 1);
    const T* column = coef + system_of[s];
    for (int k = 0; k < K; ++k) c[k][l] = column[k * n_systems];
    u[l] = roads + static_cast<int64_t>(road_of[s]) * n_t;
    uniform = uniform && u[l] == u[0];
  }
  // A tyre damper anywhere in the vector: run its terms for every lane (exact zeros for the
  // undamped ones, so a lane's numbers do not depend on its neighbours).
  bool damped = false;
  for (int l = 0; l < W; ++l) {
    damped = damped || c[kDv][l] != 0;
    for (int i = 0; i < M * N; ++i)
      if ((DMASK >> i) & 1ULL) damped = damped || c[kC + i][l] != 0;
  }
  if (damped)
    run_lanes<T, true>(c, u, uniform, n_sims, s0, n_settle, n_valid, out);
  else
    run_lanes<T, false>(c, u, uniform, n_sims, s0, n_settle, n_valid, out);
}

template <typename T>
void run_all(const T* roads, int64_t n_t, const int32_t* road_of, const int32_t* system_of,
             const T* coef, int64_t n_systems, int64_t n_sims, int64_t n_settle,
             int64_t n_valid, T* out, int64_t threads) {
  constexpr int W = Simd<T>::W;
  const int64_t tasks = (n_sims + W - 1) / W;
  auto work = [&](int64_t begin, int64_t end) {
    for (int64_t task = begin; task < end; ++task)
      run_block<T>(roads, n_t, road_of, system_of, coef, n_systems, n_sims, task * W,
                   n_settle, n_valid, out);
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
ffi::Error Recurrence(ffi::Buffer<DT> roads, ffi::Buffer<ffi::S32> road_of,
                      ffi::Buffer<ffi::S32> system_of, ffi::Buffer<DT> coef,
                      ffi::Buffer<ffi::S32> sizes, ffi::ResultBuffer<DT> stats,
                      int64_t threads) {
  using T = ffi::NativeType<DT>;
  auto rd = roads.dimensions();
  auto cd = coef.dimensions();
  auto od = stats->dimensions();
  const int64_t n_sims = road_of.element_count();
  if (rd.size() != 2 || cd.size() != 2 || od.size() != 2 ||
      system_of.element_count() != n_sims || sizes.element_count() != 2)
    return ffi::Error::InvalidArgument(
        "qcm recurrence: roads (R, T), road_of (S,), system_of (S,), coef (K, n_systems), "
        "sizes (2,), stats (St, S)");
  const int64_t n_roads = rd[0], n_t = rd[1], n_systems = cd[1];
  if (cd[0] != K || od[0] != kStats || od[1] != n_sims)
    return ffi::Error::InvalidArgument("qcm recurrence: shapes do not match the built system");
  const int32_t* idx = road_of.typed_data();
  const int64_t n_settle = sizes.typed_data()[0], n_valid = sizes.typed_data()[1];
  if (n_settle < 0 || n_settle >= n_valid || n_valid > n_t || n_roads < 1 || n_sims < 1 ||
      n_systems < 1)
    return ffi::Error::InvalidArgument("qcm recurrence: need 0 <= n_settle < n_valid <= T");
  const int32_t* sys = system_of.typed_data();
  for (int64_t s = 0; s < n_sims; ++s) {
    if (idx[s] < 0 || idx[s] >= n_roads)
      return ffi::Error::InvalidArgument("qcm recurrence: a road index is out of range");
    if (sys[s] < 0 || sys[s] >= n_systems)
      return ffi::Error::InvalidArgument("qcm recurrence: a system index is out of range");
  }
  run_all<T>(roads.typed_data(), n_t, idx, sys, coef.typed_data(), n_systems, n_sims,
             n_settle, n_valid, stats->typed_data(), threads);
  return ffi::Error::Success();
}

}  // namespace

#define QCM_BIND(DT)                        \
  ffi::Ffi::Bind()                          \
      .Arg<ffi::Buffer<DT>>()               \
      .Arg<ffi::Buffer<ffi::S32>>()         \
      .Arg<ffi::Buffer<ffi::S32>>()         \
      .Arg<ffi::Buffer<DT>>()               \
      .Arg<ffi::Buffer<ffi::S32>>()         \
      .Ret<ffi::Buffer<DT>>()               \
      .Attr<int64_t>("threads")

XLA_FFI_DEFINE_HANDLER_SYMBOL(QcmRecurrenceF32, Recurrence<ffi::F32>, QCM_BIND(ffi::F32));
XLA_FFI_DEFINE_HANDLER_SYMBOL(QcmRecurrenceF64, Recurrence<ffi::F64>, QCM_BIND(ffi::F64));
