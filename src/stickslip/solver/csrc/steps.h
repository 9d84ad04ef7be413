/* The pieces of lanes.h's block that the blocks without mud damping (groups.h, modes_w1.h)
 * take apart further: what does not change from step to step computed once a block, and
 * record's test "an output sample falls in step n" as the step of the next sample.
 * Included once per lane width, after lanes.h. */

#ifndef STICKSLIP_NEXT_SAMPLE
#define STICKSLIP_NEXT_SAMPLE
/* The step in which output sample k falls: the first n >= n_min with record's test
 * k out_dt <= (n + 1) dt (1 + 1e-12) (evaluated as record evaluates it; the test grows with
 * n), INT64_MAX when there is no sample k. */
static inline int64_t next_sample_step(const kernel_args *A, int64_t k, int64_t n_min)
{
    const double dt = A->dt, out_dt = A->out_dt;
    if (k >= A->n_out) return INT64_MAX;
    double x = k * out_dt / dt - 2.0;  /* a little below the step sought */
    if (!(x < 9.0e18)) return INT64_MAX;
    int64_t n = x > (double)n_min ? (int64_t)x : n_min;
    while (n > n_min && k * out_dt <= (double)n * dt * (1.0 + 1e-12)) n--;  /* (n - 1) + 1 = n */
    while (!(k * out_dt <= (n + 1) * dt * (1.0 + 1e-12))) n++;
    return n;
}
#endif

/* lanes.h's stage_begin with what does not change from step to step taken as arguments:
 * c without H (scale = cg mu a0 fac inv), the guess's ratio scale * inv_scale_old as
 * stage_begin computes it, and cg t_static. With a constant torque factor the block computes
 * these once (the same operations on the same doubles: the same bits). */
ALWAYS void SUFFIX(stage_begin_k)(SUFFIX(stage_t) *S, VD wb, VD wbe, VD scale, VD ratio, VD hyst,
                                  VD cg_t_static, VL *stuck, const SUFFIX(last_solve) *last)
{
    const VD zero = BCAST(0.0), one = BCAST(1.0);
    VD cp = scale * SUFFIX(vmax)(one + hyst, zero), cm = scale * SUFFIX(vmax)(one - hyst, zero);
    VL positive = GT(wbe, zero);
    VD c = SEL(positive, cp, SEL(LT(wbe, zero), cm, scale));
    VL hold = *stuck & LE(VABS(wb), cg_t_static);
    *stuck = hold;
    VD g0 = (last->w - wbe) + ratio * (last->wbe - last->w);
    VD guess = last->w - g0 * last->inv_slope;
    S->wb = wb;
    S->wbe = wbe;
    S->c = c;
    S->scale = scale;
    S->hold = hold;
    SUFFIX(solve_begin)(&S->newton, wbe, c, guess);
}

/* lanes.h's record with its test "an output sample falls in step n" evaluated by the caller
 * (once for all groups: it depends on n and k only) and passed as `due` */
ALWAYS VL SUFFIX(record_k)(const kernel_args *A, SUFFIX(lanes_t) *L, int64_t n, int64_t *k, int due,
                           VL *alive, VD w3, VD torque3, VD top_acc)
{
    const double dt = A->dt, out_dt = A->out_dt;
    const int64_t n_out = A->n_out;
    double t_new = (n + 1) * dt;
    VD a_new = (w3 - L->w_old) * BCAST(1.0 / dt);
    VL finite = LE(VABS(a_new), BCAST(1.79769313486231570e308));
    VL bad = *alive & ~(LE(VABS(w3), BCAST(A->speed_limit)) & finite);
    if (ANY(bad)) {
        for (int l = 0; l < L->n_valid; l++)
            if (LANE(bad, l)) A->status[L->r0 + l] = 1;
        *alive &= ~bad;
    }
    if (due) {
        for (int l = 0; l < L->n_valid; l++) {
            if (!LANE(*alive, l)) continue;
            int64_t o = (L->r0 + l) * n_out;
            for (int64_t kk = *k; kk < n_out && kk * out_dt <= t_new * (1.0 + 1e-12); kk++) {
                double theta = (kk * out_dt - n * dt) / dt;
                A->out_speed[o + kk] = LANE(L->w_old, l) + theta * (LANE(w3, l) - LANE(L->w_old, l));
                A->out_torque[o + kk] = LANE(L->t_old, l) + theta * (LANE(torque3, l) - LANE(L->t_old, l));
                A->out_acc[o + kk] = LANE(L->a_old, l) + theta * (LANE(a_new, l) - LANE(L->a_old, l));
                A->out_top[o + kk] = LANE(L->top_old, l) + theta * (LANE(top_acc, l) - LANE(L->top_old, l));
                if (A->drive)
                    A->out_top_speed[o + kk] = LANE(L->speed_old, l)
                                               + theta * (LANE(L->speed_new, l) - LANE(L->speed_old, l));
            }
        }
        while (*k < n_out && *k * out_dt <= t_new * (1.0 + 1e-12)) (*k)++;
    }
    L->w_old = SEL(*alive, w3, L->w_old);
    L->t_old = SEL(*alive, torque3, L->t_old);
    L->a_old = SEL(*alive, a_new, L->a_old);
    L->top_old = SEL(*alive, top_acc, L->top_old);
    if (A->drive) L->speed_old = SEL(*alive, L->speed_new, L->speed_old);
    return bad;
}

/* stage_begin_k, the Newton iterations, stage_end: lanes.h's stage with its step-invariant
 * pieces given (modes_w1.h) */
ALWAYS VD SUFFIX(stage_k)(VD wb, VD wbe, VD scale, VD ratio, VD hyst, VD cg_t_static, VD inv_cg,
                          VD a1, VD a2, VD a3, VL *stuck, VL alive, VD *w_out,
                          SUFFIX(last_solve) *last)
{
    SUFFIX(stage_t) S;
    SUFFIX(stage_begin_k)(&S, wb, wbe, scale, ratio, hyst, cg_t_static, stuck, last);
    for (int it = 0; it < MAX_NEWTON && ANY(S.newton.active); it++)
        SUFFIX(solve_step)(&S.newton, S.wbe, S.c, a1, a2, a3);
    return SUFFIX(stage_end)(&S, inv_cg, alive, w_out, last);
}
