/* What every translation unit of the kernel shares: the portable layer, the argument struct,
 * the counting build's counters, the modal constants' struct, the vector width and the wide
 * blocks' entry points. kernel.c holds the entry point, one lane, one vector and the modal
 * constants; wide_*.c hold one wide block (groups.h) each, so that setup.py compiles them side by
 * side (the wide blocks are most of the compile time). */
#ifndef STICKSLIP_COMMON_H
#define STICKSLIP_COMMON_H
#include <math.h>
#include <stdlib.h>
#include <string.h>
#include "kernel_args.h"

#include "simd.h"

/* -DSTICKSLIP_COUNT (experiments/kernel_counts.py): counts of the SIMD blocks' Newton work,
 * read by stickslip_kernel_counts(); nothing of it in an ordinary build */
#if defined(STICKSLIP_COUNT)
enum { CNT_SOLVES, CNT_ITERS, CNT_LANE_ITERS, CNT_EXP_ITERS, CNT_EXP_LANES, CNT_POOLED, CNT_N };
extern long long stickslip_counts_[CNT_N];  /* (kernel.c) */
#define COUNT(what, n) (stickslip_counts_[what] += (n))
#else
#define COUNT(what, n) ((void)0)
#endif

/* The per-mode constants of a step, modes padded with zeros to a multiple of four (aligned, so
 * that four of them load as one VD4). */
typedef struct {
    int padded;
    double *phi, *top_row, *om2, *txo, *kick, *kick3, *c1, *c2, *bq, *bv, *qq, *qv, *cv, *cq;
    double cg, beta2, beta3;  /* gamma dt phi.phi; the betas of lanes.h's block */
    double top_bit;           /* T_top's share of T_bit */
    double *memory;
} modal_coefs;

#if defined(STICKSLIP_VECTOR_EXT)
/* one vector: eight doubles in an AVX-512 register, four in an AVX one (wider generic vectors
 * than the registers compile to slow code) */
#if defined(__AVX512F__)
#define VEC_LANES 8
#else
#define VEC_LANES 4
#endif
#endif

/* 1: the blocks fold the explicit stages per mode (no extra terms, or a top drive: its terms
 * fold, docs/top_drive.md); 0: lanes.h's coupled path (mud damping, with or without a drive) */
static inline int runs_folded(const kernel_args *A)
{
    if (!A->has_extra) return 1;
    if (A->drive == 0) return 0;
    for (int64_t i = 0; i < A->m * A->m; i++)
        if (A->extra_damping[i] != 0.0 || (i < A->m && A->extra_force[i] != 0.0)) return 0;
    return 1;
}

typedef void (*block_fn)(const kernel_args *, const modal_coefs *, int64_t);
/* the blocks of groups.h (G = 1 in kernel.c; G vectors of VEC_LANES lanes: 16, 24 and 32 lanes with AVX-512,
 * 8 to 32 otherwise), one a translation unit (wide_*.c) */
#if defined(STICKSLIP_VECTOR_EXT) && VEC_LANES == 8
KERNEL_INTERNAL void block_g1_w8(const kernel_args *, const modal_coefs *, int64_t);
KERNEL_INTERNAL void block_g2_w8(const kernel_args *, const modal_coefs *, int64_t);
KERNEL_INTERNAL void block_g3_w8(const kernel_args *, const modal_coefs *, int64_t);
KERNEL_INTERNAL void block_g4_w8(const kernel_args *, const modal_coefs *, int64_t);
#elif defined(STICKSLIP_VECTOR_EXT)
KERNEL_INTERNAL void block_g1_w4(const kernel_args *, const modal_coefs *, int64_t);
KERNEL_INTERNAL void block_g2_w4(const kernel_args *, const modal_coefs *, int64_t);
KERNEL_INTERNAL void block_g4_w4(const kernel_args *, const modal_coefs *, int64_t);
KERNEL_INTERNAL void block_g6_w4(const kernel_args *, const modal_coefs *, int64_t);
KERNEL_INTERNAL void block_g8_w4(const kernel_args *, const modal_coefs *, int64_t);
#endif
#endif
