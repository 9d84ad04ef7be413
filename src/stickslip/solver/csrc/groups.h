/* G vectors of W lanes stepped together (a block of W G realizations), for the runs without
 * mud damping (the stiff drive, or a top drive folded in: lanes.h's drive_fold_init). One
 * vector's block is one dependency chain (Newton solve after Newton solve) and the CPU waits
 * on its latency; G independent chains in flight fill those waits. Each
 * group performs the operations of lanes.h's block (its pieces: stage_begin, solve_step,
 * stage_end, record), in the same order: the Newton iterations of the G groups' solves run in
 * lockstep, each group iterating while it has an active lane, as it would alone. So a
 * realization's bits are those of one lane. What does not change from step to step is
 * computed once a block (stage_begin_k: c without H and the guess's ratio with a constant
 * torque factor, cg t_static; the step of the next output sample), and the top torque only
 * in the steps whose output samples need it: the same operations on the same doubles for
 * everything that reaches an output. G = 1 is the one-vector block without mud damping.
 * Needs lanes.h included with the same W before, and G defined. */

#define BLOCK_G CAT(CAT(block_g, G), CAT(_w, W))
#define SOLVE_G CAT(CAT(solve_g, G), CAT(_w, W))
#if defined(__clang__)
#define UNROLL_G _Pragma("unroll")
#elif defined(__GNUC__)
#define UNROLL_G _Pragma("GCC unroll 8")
#else
#define UNROLL_G
#endif

/* iterations [it0, it1) of the G groups' solves in lockstep, each group iterating while it
 * has an active lane, as it would alone (split so that the modal work goes between the
 * first iteration and the rest: the next solve's chain is issued first) */
ALWAYS void SOLVE_G(SUFFIX(stage_t) *S, const SUFFIX(lanes_t) *L, int it0, int it1)
{
    for (int it = it0; it < it1; it++) {
        int any = 0;
#if defined(STICKSLIP_COUNT)
        {   /* the vectors' iterations and their active lanes; the vectors these lanes
             * would fill if pooled across the block's G vectors (after the first) */
            int lanes = 0, vectors = 0;
            for (int g = 0; g < G; g++) {
                for (int l = 0; l < W; l++) lanes += LANE(S[g].newton.active, l) != 0;
                vectors += ANY(S[g].newton.active) != 0;
            }
            COUNT(CNT_ITERS, vectors);
            COUNT(CNT_LANE_ITERS, lanes);
            COUNT(CNT_POOLED, it == 0 ? vectors : (lanes + W - 1) / W);
        }
#endif
        UNROLL_G for (int g = 0; g < G; g++) {
            if (!ANY(S[g].newton.active)) continue;
            SUFFIX(solve_step)(&S[g].newton, S[g].wbe, S[g].c, L[g].a1, L[g].a2, L[g].a3);
            any = 1;
        }
        if (!any) break;
    }
    COUNT(CNT_SOLVES, it0 == 0 ? G : 0);
}

KERNEL_INTERNAL void BLOCK_G(const kernel_args *A, const modal_coefs *C, int64_t r0)
{
    const int m = (int)A->m;
    const double dt = A->dt, gamma = A->gamma;
    const VD zero = BCAST(0.0), one = BCAST(1.0), top_speed = BCAST(A->top_speed);
    const int pi = A->drive == 1, measured = A->drive == 2;  /* folded: lanes.h's drive_fold_init */
    /* one model for every lane, the stiff drive (no fold): the modal coefficients as doubles */
    const int shared = !A->modal_per_real && A->drive == 0;
    SUFFIX(lanes_t) L[G];
    int failed = 0;
    UNROLL_G for (int g = 0; g < G; g++) {
        if (SUFFIX(lanes_init)(A, C, r0 + W * g, &L[g]) != 0) {
            failed = 1;
            L[g].factor = NULL;
        }
    }
    /* a folded drive whose rows every lane holds alike: those doubles broadcast, as `shared` */
    drive_rows R;
    const int rows = !failed && A->drive && SUFFIX(drive_rows_init)(&R, L, G, m);
    VD *scratch = failed ? NULL : aligned_malloc_(sizeof(VD), sizeof(VD) * 8 * (size_t)m * G);
    if (scratch == NULL) {
        for (int64_t r = r0; r < r0 + W * G && r < A->n_real; r++) A->status[r] = 1;  /* G = 1: padded */
        UNROLL_G for (int g = 0; g < G; g++) SUFFIX(lanes_free)(&L[g]);
        if (rows) aligned_free_(R.memory);
        return;
    }
    /* per group g: modes [g m, (g + 1) m) of each array */
    VD *Q = scratch, *VP = Q + m * G, *V = VP + m * G, *TERMS = V + m * G;
    VD *BASE = TERMS + m * G, *QB = BASE + m * G, *X1T = QB + m * G, *X2T = X1T + m * G;
    VD k2[G], k3[G], slope2[G], slope3[G], alpha2[G], alpha3[G], p2[G], p3[G], wb3[G];
    VD torque3[G], w2[G], w3[G], kicked[G], hyst[G], fac3[G], wb2[G], torque2[G];
    /* what the stages' begin takes that the steps do not change: cg t_static, and with a
     * constant torque factor c without H (scale) and the guess's ratio to the last stage's
     * (scale * (1 / scale_old), or scale * 0 where scale_old is 0: the first solve, a restart) */
    const int const_factor = A->n_factor == 1;
    VD cg_ts[G], scale2[G], scale3[G], ratio2[G], ratio3[G], zero2[G], zero3[G];
    VD X1[G], X2[G];  /* a PI drive's sums of the end-of-step states (lanes.h's pi_end_sums) */
    SUFFIX(last_solve) last[G];
    SUFFIX(stage_t) S[G];
    VL alive[G], stuck[G];
    int64_t k[G];
    int live[G];
    UNROLL_G for (int g = 0; g < G; g++) {
        for (int i = 0; i < m; i++) Q[g * m + i] = VP[g * m + i] = zero;
        k2[g] = (L[g].beta2 - L[g].cg * (one - L[g].mu2)) * L[g].inv_cg;
        k3[g] = (L[g].beta3 - L[g].cg * (one - L[g].mu3)) * L[g].inv_cg;
        slope2[g] = k2[g] * L[g].inv2;
        slope3[g] = k3[g] * L[g].inv3;
        alpha2[g] = p2[g] = wb2[g] = torque2[g] = zero;
        X1[g] = X2[g] = zero;
        torque3[g] = L[g].t_old;
        w3[g] = L[g].w_old;  /* the top speed at t = 0 */
        kicked[g] = zero;
        last[g] = (SUFFIX(last_solve)){L[g].w_old, L[g].w_old, zero, one};
        alive[g] = EQ(zero, zero);
        stuck[g] = ~alive[g];
        k[g] = 1;
        live[g] = 1;
        SUFFIX(lanes_t) *Lg = &L[g];
        cg_ts[g] = Lg->cg * Lg->t_static;
        VD fac = Lg->factor[0];
        scale2[g] = Lg->cg * Lg->mu2 * Lg->a0 * fac * Lg->inv2;
        scale3[g] = Lg->cg * Lg->mu3 * Lg->a0 * fac * Lg->inv3;
        ratio2[g] = scale2[g] * (one / scale3[g]);
        ratio3[g] = scale3[g] * (one / scale2[g]);
        zero2[g] = scale2[g] * zero;
        zero3[g] = scale3[g] * zero;
    }
    int any_live = 1;
    /* the output samples: record's test evaluated once a step for the block (k is the
     * same in every live group) as "n is the step of the next sample" */
    int64_t k_block = 1, due_step = next_sample_step(A, 1, 0);
    /* a measured drive's slopes kept a stage time (top_accel_kept) */
    int64_t j2 = -1, j3 = -1;
    double slope2_ = 0.0, slope3_ = 0.0, acc_next = 0.0, top2_next = 0.0;

    for (int64_t n = 0; n < A->n_steps && any_live; n++) {
        /* a measured drive's stage torques (-a_top) and top speed at the step's end; a_top at
         * t_{n+1} and the top speed at t_{n+1} + gdt for alpha2 (the block's once a step) */
        VD tm1_measured = zero, a2_measured = zero, top3 = top_speed;
        if (measured) {
            tm1_measured = BCAST(-(n == 0 ? SUFFIX(top_accel_at)(A, n * dt) : acc_next));
            a2_measured = BCAST(-SUFFIX(top_accel_kept)(A, (n + gamma) * dt, &j2, &slope2_));
            top3 = BCAST(SUFFIX(top_at)(A, (n + 1) * dt));
            acc_next = SUFFIX(top_accel_kept)(A, (n + 1) * dt, &j3, &slope3_);
            top2_next = SUFFIX(top_at)(A, (n + 1 + gamma) * dt);
        }
        /* stage 2: the solve's begin, its first iteration, the explicit part (see lanes.h's
         * block), the other iterations */
        UNROLL_G for (int g = 0; g < G; g++) {
            live[g] = ANY(alive[g]);
            if (!live[g]) {
                S[g].newton.active = alive[g];  /* nothing to iterate */
                continue;
            }
            SUFFIX(lanes_t) *Lg = &L[g];
            VD *q = Q + g * m, *vp = VP + g * m, *terms = TERMS + g * m;
            hyst[g] = SEL(Lg->hyst_on, Lg->g1 * SUFFIX(vtanh)(Lg->g2 * Lg->a_hyst), zero);
            VD s2, r2;
            if (const_factor) {
                s2 = scale2[g];
                r2 = SEL(EQ(last[g].scale, zero), zero2[g], ratio2[g]);
            } else {
                VD fac2 = SUFFIX(factor_at)(A, Lg->factor, (n + gamma) * dt);
                fac3[g] = SUFFIX(factor_at)(A, Lg->factor, (n + 1) * dt);
                s2 = Lg->cg * Lg->mu2 * Lg->a0 * fac2 * Lg->inv2;
                r2 = s2 * SEL(EQ(last[g].scale, zero), zero, one / last[g].scale);
            }
            if (n == 0 && pi) {
                alpha2[g] = SUFFIX(pi_end_sums)(Lg, q, vp, terms, X1T + g * m, X2T + g * m, m,
                                                top_speed, &X1[g], &X2[g]);
            } else if (n == 0) {
                for (int i = 0; i < m; i++) terms[i] = FMA(Lg->c1[i], vp[i], Lg->c2[i] * q[i]);
                VD sum = SUFFIX(sum)(terms, m);
                alpha2[g] = measured ? SUFFIX(measured_alpha2)(Lg, A, sum, 0) : top_speed + sum;
            }
            wb2[g] = alpha2[g] + Lg->beta2 * kicked[g];
            VD wbe = n == 0 ? (wb2[g] - Lg->cg * (one - Lg->mu2) * torque3[g]) * Lg->inv2
                            : SEL(alive[g], p2[g] - slope2[g] * w3[g], zero);
            SUFFIX(stage_begin_k)(&S[g], wb2[g], wbe, s2, r2, hyst[g], cg_ts[g], &stuck[g], &last[g]);
        }
        SOLVE_G(S, L, 0, 1);  /* the G solves in lockstep: the first iteration */
        UNROLL_G for (int g = 0; g < G; g++) {  /* the explicit part: alpha3 */
            if (!live[g]) continue;
            SUFFIX(lanes_t) *Lg = &L[g];
            VD *q = Q + g * m, *vp = VP + g * m, *base = BASE + g * m, *qb = QB + g * m;
            if (pi) {  /* lanes.h's block */
                VD tm1, a2;
                SUFFIX(pi_stage_torques)(Lg, X1[g], X2[g], kicked[g], &tm1, &a2);
                alpha3[g] = rows ? SUFFIX(pi_shared2)(&R, kicked[g], tm1, a2, vp, q, base, qb, m, top_speed)
                                 : SUFFIX(pi_stage2)(Lg, kicked[g], tm1, a2, vp, q, base, qb, m, top_speed);
            } else if (measured) {
                VD tm1 = tm1_measured, a2 = a2_measured;
                alpha3[g] = rows ? SUFFIX(drive_shared2)(&R, kicked[g], tm1, a2, vp, q, base, qb, m, top3)
                                 : SUFFIX(drive_stage2)(Lg, kicked[g], tm1, a2, vp, q, base, qb, m, top3);
            } else {
                alpha3[g] = shared ? SUFFIX(stiff_shared2)(C, kicked[g], vp, q, base, qb, m, top_speed)
                                   : SUFFIX(stiff_stage2)(Lg, kicked[g], vp, q, base, qb, m, top_speed);
            }
            p3[g] = (alpha3[g] + k3[g] * wb2[g]) * Lg->inv3;
        }
        SOLVE_G(S, L, 1, MAX_NEWTON);
        /* stage 3: the solve's begin, then the modal updates with T2 */
        UNROLL_G for (int g = 0; g < G; g++) {
            if (!live[g]) continue;
            SUFFIX(lanes_t) *Lg = &L[g];
            torque2[g] = SUFFIX(stage_end)(&S[g], Lg->inv_cg, alive[g], &w2[g], &last[g]);
            wb3[g] = alpha3[g] + Lg->beta3 * torque2[g];
            VD wbe3 = SEL(alive[g], p3[g] - slope3[g] * w2[g], zero);
            VD s3, r3;
            if (const_factor) {
                s3 = scale3[g];
                r3 = SEL(EQ(last[g].scale, zero), zero3[g], ratio3[g]);
            } else {
                s3 = Lg->cg * Lg->mu3 * Lg->a0 * fac3[g] * Lg->inv3;
                r3 = s3 * SEL(EQ(last[g].scale, zero), zero, one / last[g].scale);
            }
            SUFFIX(stage_begin_k)(&S[g], wb3[g], wbe3, s3, r3, hyst[g], cg_ts[g], &stuck[g], &last[g]);
        }
        SOLVE_G(S, L, 0, 1);
        UNROLL_G for (int g = 0; g < G; g++) {  /* the modal updates with T2: the next alpha2 */
            if (!live[g]) continue;
            SUFFIX(lanes_t) *Lg = &L[g];
            VD *q = Q + g * m, *vp = VP + g * m, *base = BASE + g * m, *qb = QB + g * m;
            if (pi) {
                VD t0 = Lg->pi_alpha2_t0;
                alpha2[g] = rows ? SUFFIX(pi_shared3)(&R, t0, torque2[g], base, qb, vp, q, m, top_speed, &X1[g], &X2[g])
                                 : SUFFIX(pi_stage3)(Lg, t0, torque2[g], base, qb, vp, q, m, top_speed, &X1[g], &X2[g]);
            } else {
                VD sum = shared ? SUFFIX(stiff_shared3)(C, torque2[g], base, qb, vp, q, m)
                         : rows ? SUFFIX(stiff_rows3)(&R, torque2[g], base, qb, vp, q, m)
                                : SUFFIX(stiff_stage3)(Lg, torque2[g], base, qb, vp, q, m);
                alpha2[g] = measured ? SUFFIX(measured_alpha2_at)(Lg, acc_next, top2_next, sum) : top_speed + sum;
            }
        }
        SOLVE_G(S, L, 1, MAX_NEWTON);
        /* end of step: outputs, divergence; the top torque only where an output sample needs
         * it (this step's or the next one's: record interpolates from the last step's) */
        const int due = n == due_step, want_top = due || n + 1 == due_step;
        any_live = 0;
        UNROLL_G for (int g = 0; g < G; g++) {
            if (!live[g]) continue;
            SUFFIX(lanes_t) *Lg = &L[g];
            VD *q = Q + g * m, *vp = VP + g * m;
            torque3[g] = SUFFIX(stage_end)(&S[g], Lg->inv_cg, alive[g], &w3[g], &last[g]);
            p2[g] = (alpha2[g] + k2[g] * wb3[g]) * Lg->inv2;
            stuck[g] |= alive[g] & Lg->static_lane & LT(VABS(w3[g]), BCAST(1e-3));
            VD top_acc = zero;
            if (want_top && pi) {
                Lg->speed_new = SUFFIX(pi_top_end)(Lg, q, vp, V + g * m, torque3[g], m, top_speed, &top_acc);
            } else if (want_top) {
                top_acc = Lg->top_bit * torque3[g] + SUFFIX(dot)(Lg->top_row, q, m);
                if (measured) Lg->speed_new = top3;
            }
            VL bad = SUFFIX(record_k)(A, Lg, n, &k[g], due, &alive[g], w3[g], torque3[g], top_acc);
            if (ANY(bad)) {
                torque3[g] = SEL(bad, zero, torque3[g]);
                for (int i = 0; i < m; i++) {
                    q[i] = SEL(bad, zero, q[i]);
                    vp[i] = SEL(bad, zero, vp[i]);
                }
                last[g].w = SEL(bad, zero, last[g].w);
                last[g].wbe = SEL(bad, zero, last[g].wbe);
                last[g].scale = SEL(bad, zero, last[g].scale);
                last[g].inv_slope = SEL(bad, one, last[g].inv_slope);
            }
            kicked[g] = torque3[g];
            any_live |= ANY(alive[g]);
        }
        if (due) {
            const double t_new = (n + 1) * dt;
            while (k_block < A->n_out && k_block * A->out_dt <= t_new * (1.0 + 1e-12)) k_block++;
            due_step = next_sample_step(A, k_block, n + 1);
        }
    }
    aligned_free_(scratch);
    if (rows) aligned_free_(R.memory);
    UNROLL_G for (int g = 0; g < G; g++) SUFFIX(lanes_free)(&L[g]);
}
#undef BLOCK_G
#undef SOLVE_G
#undef UNROLL_G
