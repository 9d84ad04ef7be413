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
