/* The small portable layer under the kernel: inlining, aligned memory, and the lane types.
 *
 * - GCC and clang (STICKSLIP_VECTOR_EXT): the lanes are generic vectors (vector_size), which
 *   both compilers accept with the same operators; what they do not share (shuffles, fused
 *   multiply-adds, "any lane set") is written with x86 intrinsics where the build has them
 *   and with a plain per-lane loop otherwise.
 * - Any other C compiler (MSVC among them), or -DSTICKSLIP_PLAIN_C: no lane types; the kernel
 *   runs every block one lane at a time (same bits, see lanes.h).
 */
#ifndef STICKSLIP_SIMD_H
#define STICKSLIP_SIMD_H
#include <stdlib.h>
#include <string.h>

#if defined(__GNUC__) || defined(__clang__)
#define ALWAYS static inline __attribute__((always_inline))
#define MAYBE_UNUSED __attribute__((unused))
#define KERNEL_INTERNAL __attribute__((visibility("hidden")))  /* shared by the units, not exported */
#elif defined(_MSC_VER)
#define ALWAYS static __forceinline
#else
#define ALWAYS static inline
#endif
#if !defined(MAYBE_UNUSED)
#define MAYBE_UNUSED
#define KERNEL_INTERNAL
#endif
/* the entry points ctypes calls: exported from the DLL on Windows (where setuptools exports
 * only the module's init), visible elsewhere */
#if defined(_WIN32)
#define STICKSLIP_API __declspec(dllexport)
#elif defined(__GNUC__) || defined(__clang__)
#define STICKSLIP_API __attribute__((visibility("default")))
#else
#define STICKSLIP_API
#endif

#if (defined(__GNUC__) || defined(__clang__)) && !defined(STICKSLIP_PLAIN_C)
#define STICKSLIP_VECTOR_EXT 1
#endif

#if defined(__x86_64__) || defined(__i386__) || defined(_M_X64)
#if defined(__FMA__) || defined(__AVX__) || defined(__SSE2__)
#include <immintrin.h>
#endif
#endif

/* aligned memory: the lanes' series and the modal constants load as whole vectors */
static inline void *aligned_malloc_(size_t alignment, size_t size)
{
    size = (size + alignment - 1) / alignment * alignment;  /* C11 wants a multiple */
    if (size == 0) size = alignment;
#if defined(_WIN32)
    return _aligned_malloc(size, alignment);
#else
    void *p = NULL;
    return posix_memalign(&p, alignment < sizeof(void *) ? sizeof(void *) : alignment, size) == 0 ? p : NULL;
#endif
}
static inline void aligned_free_(void *p)
{
#if defined(_WIN32)
    _aligned_free(p);
#else
    free(p);
#endif
}

/* a b + c, fused where the build has FMA (written out: the compiler contracts nothing,
 * -ffp-contract=off), unfused where it does not; either way the same in every lane width */
#if defined(__FMA__) || defined(__ARM_FEATURE_FMA)
#define STICKSLIP_FMA 1
ALWAYS double fma_w1(double a, double b, double c) { return __builtin_fma(a, b, c); }
#else
ALWAYS double fma_w1(double a, double b, double c) { return a * b + c; }
#endif

#if defined(STICKSLIP_VECTOR_EXT)
/* four doubles: four modes of one realization (modes_w1.h) */
typedef double VD4 __attribute__((vector_size(32)));
typedef long long VL4 __attribute__((vector_size(32)));
ALWAYS VD4 bcast_w4(double x) { VD4 z = {0.0, 0.0, 0.0, 0.0}; return x - z; /* x - 0 == x, -0 included */ }
ALWAYS VD4 fma_w4(VD4 a, VD4 b, VD4 c)
{
#if defined(__FMA__)
    __m256d r = _mm256_fmadd_pd((__m256d)a, (__m256d)b, (__m256d)c);
    return (VD4)r;
#elif defined(STICKSLIP_FMA)
    VD4 r;
    for (int l = 0; l < 4; l++) r[l] = __builtin_fma(a[l], b[l], c[l]);
    return r;
#else
    return a * b + c;
#endif
}

ALWAYS VD4 sel_w4(VL4 m, VD4 a, VD4 b) { return (VD4)((m & (VL4)a) | (~m & (VL4)b)); }
ALWAYS int any_w4(VL4 m)  /* any lane set */
{
#if defined(__AVX__)
    __m256i x;
    memcpy(&x, &m, sizeof x);
    return !_mm256_testz_si256(x, x);
#else
    return (m[0] | m[1] | m[2] | m[3]) != 0;
#endif
}
ALWAYS VL4 bcastl_w4(long long x) { VL4 z = {0, 0, 0, 0}; return x + z; }
ALWAYS VD4 vabs_w4(VD4 x) { return (VD4)((VL4)x & bcastl_w4(0x7fffffffffffffffLL)); }

/* eight doubles: the lanes of a block (one AVX-512 register, two AVX ones) */
typedef double VD8 __attribute__((vector_size(64)));
typedef long long VL8 __attribute__((vector_size(64)));
ALWAYS VD8 sel_w8(VL8 m, VD8 a, VD8 b) { return (VD8)((m & (VL8)a) | (~m & (VL8)b)); }
ALWAYS int any_w8(VL8 m)  /* any lane set */
{
#if defined(__AVX512F__)
    __m512i x;
    memcpy(&x, &m, sizeof x);
    return _mm512_test_epi64_mask(x, x) != 0;
#elif defined(__AVX__)
    __m256d lo, hi;
    memcpy(&lo, &m, sizeof lo);
    memcpy(&hi, (const char *)&m + sizeof lo, sizeof hi);
    __m256i x = _mm256_castpd_si256(_mm256_or_pd(lo, hi));
    return !_mm256_testz_si256(x, x);
#else
    VL4 lo, hi;
    memcpy(&lo, &m, sizeof lo);
    memcpy(&hi, (const char *)&m + sizeof lo, sizeof hi);
    lo |= hi;
    return (lo[0] | lo[1] | lo[2] | lo[3]) != 0;
#endif
}
ALWAYS VD8 bcast_w8(double x) { VD8 z = {0.0}; return x - z; }
ALWAYS VL8 bcastl_w8(long long x) { VL8 z = {0}; return x + z; }
ALWAYS VD8 vabs_w8(VD8 x) { return (VD8)((VL8)x & bcastl_w8(0x7fffffffffffffffLL)); }
ALWAYS VD8 fma_w8(VD8 a, VD8 b, VD8 c)
{
#if defined(__AVX512F__) && defined(__FMA__)
    return (VD8)_mm512_fmadd_pd((__m512d)a, (__m512d)b, (__m512d)c);
#else
    VD4 a2[2], b2[2], c2[2];
    memcpy(a2, &a, sizeof a);
    memcpy(b2, &b, sizeof b);
    memcpy(c2, &c, sizeof c);
    a2[0] = fma_w4(a2[0], b2[0], c2[0]);
    a2[1] = fma_w4(a2[1], b2[1], c2[1]);
    memcpy(&a, a2, sizeof a);
    return a;
#endif
}

#endif /* STICKSLIP_VECTOR_EXT */

#endif
