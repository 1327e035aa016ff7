/* FP32 FMA throughput of one core: 12 independent chains of vector FMAs, no memory traffic.
 *
 * Build with -mavx512f (512-bit vectors, the default) or -DWIDTH=256 -mavx2 -mfma. Prints the
 * achieved GFLOP/s (an FMA counts 2 flops); benchmarks/_common.py runs one copy per core at
 * once and sums them. Twelve chains cover the FMA latency (4 cycles) of two FMA units.
 */
#include <immintrin.h>
#include <stdio.h>
#include <stdlib.h>
#include <time.h>

#ifndef WIDTH
#define WIDTH 512
#endif
#if WIDTH == 512
typedef __m512 vec;
#define SET1 _mm512_set1_ps
#define FMA _mm512_fmadd_ps
#define ADD _mm512_add_ps
#define LANES 16
#else
typedef __m256 vec;
#define SET1 _mm256_set1_ps
#define FMA _mm256_fmadd_ps
#define ADD _mm256_add_ps
#define LANES 8
#endif

static double now(void) {
  struct timespec t;
  clock_gettime(CLOCK_MONOTONIC, &t);
  return t.tv_sec + t.tv_nsec * 1e-9;
}

int main(int argc, char **argv) {
  long iters = argc > 1 ? atol(argv[1]) : 100000000L;
  vec a = SET1(1.0000001f), b = SET1(0.9999999f), x[12];
  for (int k = 0; k < 12; k++) x[k] = SET1((float)k);
  double t0 = now();
  for (long i = 0; i < iters; i++) {
#pragma GCC unroll 12
    for (int k = 0; k < 12; k++) x[k] = FMA(x[k], a, b);
  }
  double seconds = now() - t0;
  vec s = x[0];
  for (int k = 1; k < 12; k++) s = ADD(s, x[k]);
  float out[LANES];
  __builtin_memcpy(out, &s, sizeof(out));
  printf("%.4f %g\n", 12.0 * iters * LANES * 2.0 / seconds / 1e9, (double)out[0]);
  return 0;
}
