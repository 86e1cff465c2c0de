/* The machine's single-core f32 multiply-add peak, for reading roadsense's and PyTorch's
 * matrix-product rates against (BENCHMARKS.md, "Against PyTorch on 2026-12-24's machine"):
 * 16 independent AVX-512 FMA chains, so the loop is throughput- not latency-bound.
 *
 *   gcc -O2 -mavx512f -o /tmp/fma_peak scripts/fma_peak.c && /tmp/fma_peak
 */
#include <immintrin.h>
#include <stdio.h>
#include <time.h>

int main(void) {
    __m512 acc[16];
    const __m512 b = _mm512_set1_ps(1.0000001f), c = _mm512_set1_ps(1e-7f);
    for (int i = 0; i < 16; i++) acc[i] = _mm512_set1_ps((float)i);
    const long iters = 200000000;
    struct timespec t0, t1;
    clock_gettime(CLOCK_MONOTONIC, &t0);
    for (long k = 0; k < iters; k++) {
#pragma GCC unroll 16
        for (int i = 0; i < 16; i++) acc[i] = _mm512_fmadd_ps(acc[i], b, c);
    }
    clock_gettime(CLOCK_MONOTONIC, &t1);
    double s = (t1.tv_sec - t0.tv_sec) + (t1.tv_nsec - t0.tv_nsec) * 1e-9;
    float sum = 0;
    for (int i = 0; i < 16; i++) sum += _mm512_reduce_add_ps(acc[i]);
    /* 16 chains × 16 lanes × 2 flops per FMA. */
    printf("%.1f GFLOP/s per core (%.3f s; checksum %g)\n", iters * 16.0 * 16 * 2 / s / 1e9, s, sum);
    return 0;
}
