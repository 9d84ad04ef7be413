/* The compiled integrator of stickslip (see solver.py for the scheme). Called through ctypes;
 * the module init only makes the file importable so that Python can find it. */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>
#include "kernel_args.h"

#define ALWAYS static inline __attribute__((always_inline))

/* eight doubles: GCC vector extensions (AVX-512 registers where the CPU has them), the eight
 * lanes of a block; four doubles: four modes of one realization (modes_w1.h) */
typedef double VD8 __attribute__((vector_size(64)));
typedef long long VL8 __attribute__((vector_size(64)));
ALWAYS VD8 sel_w8(VL8 m, VD8 a, VD8 b) { return (VD8)((m & (VL8)a) | (~m & (VL8)b)); }
ALWAYS int any_w8(VL8 m)  /* any lane set: OR the halves together */
{
    m |= __builtin_shuffle(m, (VL8){4, 5, 6, 7, 0, 1, 2, 3});
    m |= __builtin_shuffle(m, (VL8){2, 3, 0, 1, 6, 7, 4, 5});
    m |= __builtin_shuffle(m, (VL8){1, 0, 3, 2, 5, 4, 7, 6});
    return m[0] != 0;
}
ALWAYS VD8 bcast_w8(double x) { return x - (VD8){}; /* x - 0 == x, -0 included */ }
ALWAYS VL8 bcastl_w8(long long x) { return x + (VL8){}; }
ALWAYS VD8 vabs_w8(VD8 x) { return (VD8)((VL8)x & bcastl_w8(0x7fffffffffffffffLL)); }
typedef double VD4 __attribute__((vector_size(32)));
ALWAYS VD4 bcast_w4(double x) { return x - (VD4){}; }

/* a b + c, fused: written out where wanted (the compiler contracts nothing, -ffp-contract=off),
 * so that one lane, four modes and eight lanes round alike; unfused where the CPU has no FMA */
#if defined(__FMA__)
#include <immintrin.h>
ALWAYS double fma_w1(double a, double b, double c) { return __builtin_fma(a, b, c); }
ALWAYS VD4 fma_w4(VD4 a, VD4 b, VD4 c) { return (VD4)_mm256_fmadd_pd((__m256d)a, (__m256d)b, (__m256d)c); }
#if defined(__AVX512F__)
ALWAYS VD8 fma_w8(VD8 a, VD8 b, VD8 c) { return (VD8)_mm512_fmadd_pd((__m512d)a, (__m512d)b, (__m512d)c); }
#else
ALWAYS VD8 fma_w8(VD8 a, VD8 b, VD8 c)
{
    VD4 lo = fma_w4(__builtin_shufflevector(a, a, 0, 1, 2, 3), __builtin_shufflevector(b, b, 0, 1, 2, 3),
                    __builtin_shufflevector(c, c, 0, 1, 2, 3));
    VD4 hi = fma_w4(__builtin_shufflevector(a, a, 4, 5, 6, 7), __builtin_shufflevector(b, b, 4, 5, 6, 7),
                    __builtin_shufflevector(c, c, 4, 5, 6, 7));
    return __builtin_shufflevector(lo, hi, 0, 1, 2, 3, 4, 5, 6, 7);
}
#endif
#else
ALWAYS double fma_w1(double a, double b, double c) { return a * b + c; }
ALWAYS VD4 fma_w4(VD4 a, VD4 b, VD4 c) { return a * b + c; }
ALWAYS VD8 fma_w8(VD8 a, VD8 b, VD8 c) { return a * b + c; }
#endif

/* The per-mode constants of a step, modes padded with zeros to a multiple of four (aligned, so
 * that four of them load as one VD4). */
typedef struct {
    int padded;
    double *phi, *top_row, *om2, *txo, *kick, *kick3, *c1, *c2, *bq, *bv, *qq, *qv, *cv, *cq;
    double cg, beta2, beta3;  /* gamma dt phi.phi; the betas of lanes.h's block */
    double *memory;
} modal_coefs;

static int modal_coefs_init(const kernel_args *A, modal_coefs *C)
{
    const int m = A->m, mp = 4 * ((m + 3) / 4);
    const double dt = A->dt, gamma = A->gamma, delta = A->delta, gdt = gamma * dt;
    C->padded = mp;
    C->memory = aligned_alloc(64, sizeof(double) * 14 * (size_t)mp);
    if (C->memory == NULL) return -1;
    memset(C->memory, 0, sizeof(double) * 14 * (size_t)mp);
    double **fields[] = {&C->phi, &C->top_row, &C->om2, &C->txo, &C->kick, &C->kick3, &C->c1,
                         &C->c2, &C->bq, &C->bv, &C->qq, &C->qv, &C->cv, &C->cq};
    for (int f = 0; f < 14; f++) *fields[f] = C->memory + (size_t)f * mp;
    double bit_compliance = 0.0, beta2 = 0.0, beta3 = 0.0;
    for (int i = 0; i < m; i++) {
        const double phi = A->phi[i], om2 = A->omega[i] * A->omega[i];
        const double txo = 2.0 * A->damping_ratio[i] * A->omega[i];
        C->phi[i] = phi;
        C->top_row[i] = A->top_row[i];
        C->om2[i] = om2;
        C->txo[i] = txo;
        C->kick[i] = gdt * phi;                  /* v -= kick T after a stage */
        C->kick3[i] = dt * (1.0 - gamma) * phi;  /* T2's share in the end-of-step velocity */
        C->c1[i] = phi * (1.0 - gdt * txo);      /* wb2 = Omega + sum c1 v + c2 q */
        C->c2[i] = -phi * (gdt * om2);
        bit_compliance += phi * phi;
        beta2 -= C->kick[i] * C->c1[i];
        /* without extra terms the explicit part of a step is linear in (q, v) per mode:
         * e1 = -om2 q - txo v, q2 = q + gdt v, v2 = v + gdt e1, e2 = -om2 q2 - txo v2,
         * base = v + dt (delta e1 + (1 - delta) e2) = bq q + bv v,
         * qb = q + dt (delta v + (1 - delta) v2) = qq q + qv v */
        const double dd = dt * delta, dr = dt * (1.0 - delta);
        const double e1q = -om2, e1v = -txo;
        const double v2q = gdt * e1q, v2v = 1.0 + gdt * e1v;
        const double e2q = -om2 * 1.0 - txo * v2q, e2v = -om2 * gdt - txo * v2v;
        C->bq[i] = dd * e1q + dr * e2q;
        C->bv[i] = 1.0 + dd * e1v + dr * e2v;
        C->qq[i] = 1.0 + dr * v2q;
        C->qv[i] = dd + dr * v2v;
        C->cv[i] = dt * (1.0 - delta) * txo * C->kick[i] - C->kick3[i];
        C->cq[i] = -dt * (1.0 - delta) * C->kick[i];
        beta3 += phi * C->cv[i];
    }
    C->cg = gamma * dt * bit_compliance;
    C->beta2 = beta2;
    C->beta3 = beta3;
    return 0;
}

/* ---- one lane: plain doubles ---- */
typedef double VD1;
typedef long long VL1;
#define VD VD1
#define VL VL1
#define W 1
#define LANE(x, l) (x)
#define SUFFIX(name) name##_w1
#define FMA(a, b, c) fma_w1(a, b, c)
#define LT(a, b) (-(VL)((a) < (b)))
#define LE(a, b) (-(VL)((a) <= (b)))
#define GT(a, b) (-(VL)((a) > (b)))
#define EQ(a, b) (-(VL)((a) == (b)))
#define SEL(mask, a, b) ((mask) ? (a) : (b))
#define ANY(mask) ((mask) != 0)
#define VABS(x) fabs(x)
#define BCAST(x) ((double)(x))
#define BCASTL(x) ((long long)(x))
ALWAYS double as_vd_w1(long long x) { double d; memcpy(&d, &x, 8); return d; }
#define AS_VD(x) as_vd_w1(x)
ALWAYS long long as_vl_w1(double x) { long long i; memcpy(&i, &x, 8); return i; }
#define AS_VL(x) as_vl_w1(x)
#include "lanes.h"
#include "modes_w1.h"
#undef VD
#undef VL
#undef W
#undef LANE
#undef SUFFIX
#undef FMA
#undef LT
#undef LE
#undef GT
#undef EQ
#undef SEL
#undef ANY
#undef VABS
#undef BCAST
#undef BCASTL
#undef AS_VD
#undef AS_VL

/* ---- eight lanes ---- */
#define VD VD8
#define VL VL8
#define W 8
#define LANE(x, l) ((x)[l])
#define SUFFIX(name) name##_w8
#define FMA(a, b, c) fma_w8(a, b, c)
#define LT(a, b) ((a) < (b))
#define LE(a, b) ((a) <= (b))
#define GT(a, b) ((a) > (b))
#define EQ(a, b) ((a) == (b))
#define SEL(mask, a, b) sel_w8(mask, a, b)
#define ANY(mask) any_w8(mask)
#define VABS(x) vabs_w8(x)
#define BCAST(x) bcast_w8(x)
#define BCASTL(x) bcastl_w8(x)
#define AS_VD(x) ((VD8)(x))
#define AS_VL(x) ((VL8)(x))
#include "lanes.h"

/* Integrate realizations [0, n_real) of A; lanes = 1 or 8 (same bits either way). One lane
 * holds its modes four to a vector, except with mud damping (a full modal matrix). Four, not
 * eight: 512-bit instructions among the scalar Newton code slowed it by half here. */
int stickslip_integrate(const kernel_args *A, int lanes)
{
    modal_coefs C;
    if (modal_coefs_init(A, &C) != 0) {
        for (int r = 0; r < A->n_real; r++) A->status[r] = 1;
        return -1;
    }
    if (lanes == 8) {
        for (int r0 = 0; r0 < A->n_real; r0 += 8) block_w8(A, &C, r0);
    } else if (A->has_extra) {
        for (int r0 = 0; r0 < A->n_real; r0++) block_w1(A, &C, r0);
    } else {
        for (int r0 = 0; r0 < A->n_real; r0++) block_w1v(A, &C, r0);
    }
    free(C.memory);
    return 0;
}

int stickslip_kernel_abi(void) { return (int)sizeof(kernel_args); }

static struct PyModuleDef kernel_module = {PyModuleDef_HEAD_INIT, "_kernel", "compiled integrator (ctypes)", -1, NULL};
PyMODINIT_FUNC PyInit__kernel(void) { return PyModule_Create(&kernel_module); }
