/* The compiled integrator of stickslip (see solver.py for the scheme). Called through ctypes;
 * the module init only makes the file importable so that Python can find it. */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include "common.h"

#if defined(STICKSLIP_COUNT)
long long stickslip_counts_[CNT_N];
STICKSLIP_API long long *stickslip_kernel_counts(void) { return stickslip_counts_; }
#endif

/* realization r's modal constants (r = 0 without per-realization modal data) */
static int modal_coefs_init(const kernel_args *A, modal_coefs *C, int64_t r)
{
    const int m = (int)A->m, mp = 4 * ((m + 3) / 4);
    const int64_t o = A->modal_per_real ? r * A->m : 0;
    const double *omega = A->omega + o, *ratio = A->damping_ratio + o, *phis = A->phi + o;
    const double *top_row = A->top_row + o;
    C->top_bit = A->modal_per_real ? A->top_bits[r] : A->top_bit;
    const double dt = A->dt, gamma = A->gamma, delta = A->delta, gdt = gamma * dt;
    C->padded = mp;
    C->memory = aligned_malloc_(64, sizeof(double) * 14 * (size_t)mp);
    if (C->memory == NULL) return -1;
    memset(C->memory, 0, sizeof(double) * 14 * (size_t)mp);
    double **fields[] = {&C->phi, &C->top_row, &C->om2, &C->txo, &C->kick, &C->kick3, &C->c1,
                         &C->c2, &C->bq, &C->bv, &C->qq, &C->qv, &C->cv, &C->cq};
    for (int f = 0; f < 14; f++) *fields[f] = C->memory + (size_t)f * mp;
    double bit_compliance = 0.0, beta2 = 0.0, beta3 = 0.0;
    for (int i = 0; i < m; i++) {
        const double phi = phis[i], om2 = omega[i] * omega[i];
        const double txo = 2.0 * ratio[i] * omega[i];
        C->phi[i] = phi;
        C->top_row[i] = top_row[i];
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

/* ---- one lane: plain doubles (every compiler) ---- */
#define W 1
#include "width.h"
#include "lanes.h"
#include "steps.h"
#if defined(STICKSLIP_VECTOR_EXT)
#include "modes_w1.h"
#endif
#include "unwidth.h"

#if defined(STICKSLIP_VECTOR_EXT)
/* ---- SIMD lanes: one vector of VEC_LANES lanes (common.h), with and without mud damping; the
 * blocks of two to eight such vectors in flight are in wide_*.c ---- */
#define W VEC_LANES
#include "width.h"
#include "lanes.h"
#include "steps.h"
#define G 1
#include "groups.h"
#undef G
#include "unwidth.h"
#define BLOCK_VEC CAT(block_w, VEC_LANES)           /* one vector, mud damping (lanes.h) */
#define BLOCK_VEC_G1 CAT(block_g1_w, VEC_LANES)    /* one vector, without (groups.h) */
#endif

/* Integrate realizations [0, n_real) of A in blocks of at most `lanes` (1, 8, 16, 24 or 32; the
 * same bits whatever the width): full blocks of the widest width asked for, the rest in blocks
 * of one vector (VEC_LANES lanes, the last one padded). Wide blocks are several eight-lane vectors in flight: their
 * dependency chains (Newton solve after Newton solve) overlap. One lane holds its modes four
 * to a vector, except with mud damping (a full modal matrix). Four, not eight: 512-bit
 * instructions among the scalar Newton code slowed it by half here. Without vector extensions
 * every block is one lane. */
STICKSLIP_API int stickslip_integrate(const kernel_args *A, int lanes)
{
    /* one set of modal constants, or one a realization (per-realization modal data) */
    const int64_t n_coefs = A->modal_per_real ? A->n_real : 1;
    modal_coefs *C = malloc(sizeof(modal_coefs) * (size_t)n_coefs);
    int64_t made = 0;
    if (C != NULL)
        for (; made < n_coefs; made++)
            if (modal_coefs_init(A, &C[made], made) != 0) break;
    if (made < n_coefs) {
        for (int64_t c = 0; c < made; c++) aligned_free_(C[c].memory);
        free(C);
        for (int64_t r = 0; r < A->n_real; r++) A->status[r] = 1;
        return -1;
    }
    int64_t r0 = 0;
    const int64_t n = A->n_real;
#if defined(STICKSLIP_VECTOR_EXT)
    /* the widths (lanes) and their block codes, widest first */
#if VEC_LANES == 8
    const int widths[] = {32, 24, 16, 8};
    const block_fn codes[] = {block_g4_w8, block_g3_w8, block_g2_w8, block_g1_w8};
#else
    const int widths[] = {32, 24, 16, 8};
    const block_fn codes[] = {block_g8_w4, block_g6_w4, block_g4_w4, block_g2_w4};
#endif
    const int folded = runs_folded(A);
    if (lanes >= 8 && folded)
        for (int i = 0; i < 4; i++)
            if (widths[i] <= lanes)
                for (; n - r0 >= widths[i]; r0 += widths[i]) codes[i](A, C, r0);
    if (lanes >= 8)  /* the rest in vectors, the last one padded */
        for (; r0 < n; r0 += VEC_LANES) (folded ? BLOCK_VEC_G1 : BLOCK_VEC)(A, C, r0);
    for (; r0 < n; r0++) {
        if (folded) block_w1v(A, C, r0);
        else block_w1(A, C, r0);
    }
#else
    (void)lanes;
    for (; r0 < n; r0++) block_w1(A, C, r0);
#endif
    for (int64_t c = 0; c < n_coefs; c++) aligned_free_(C[c].memory);
    free(C);
    return 0;
}

/* the size of the argument struct, checked by kernel.py against its own (a stale build) */
STICKSLIP_API int stickslip_kernel_abi(void) { return (int)sizeof(kernel_args); }

/* the widest block this build has (1 without vector extensions) */
STICKSLIP_API int stickslip_kernel_max_lanes(void)
{
#if defined(STICKSLIP_VECTOR_EXT)
    return 32;
#else
    return 1;
#endif
}

/* what built this kernel: compiler, lanes, instruction set */
STICKSLIP_API const char *stickslip_kernel_build(void)
{
    return
#if defined(__clang__)
        "clang " __clang_version__
#elif defined(__GNUC__)
        "gcc " __VERSION__
#elif defined(_MSC_VER)
        "msvc"
#else
        "C"
#endif
#if defined(STICKSLIP_VECTOR_EXT)
        ", vector extensions"
#else
        ", plain C"
#endif
#if defined(__AVX512F__)
        ", AVX-512"
#elif defined(__AVX2__)
        ", AVX2"
#elif defined(__AVX__)
        ", AVX"
#elif defined(__SSE2__) || defined(_M_X64)
        ", SSE2"
#elif defined(__ARM_NEON)
        ", NEON"
#endif
#if defined(STICKSLIP_FMA)
        ", FMA"
#endif
        ;
}

static struct PyModuleDef kernel_module = {PyModuleDef_HEAD_INIT, "_kernel", "compiled integrator (ctypes)", -1, NULL};
PyMODINIT_FUNC PyInit__kernel(void) { return PyModule_Create(&kernel_module); }
