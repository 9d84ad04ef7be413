/* One block of W realizations (lanes), integrated over all steps with its state in L1.
 * Included once per lane width; needs VD (W doubles), VL (W int64 masks), W, SUFFIX and the
 * helpers LANE, LT, LE, GT, EQ (masks of -1/0), SEL, ANY, VABS, AS_VD, AS_VL, BCAST, BCASTL, FMA.
 * Every lane runs the same IEEE operations whatever W is, so a realization's bits do not
 * depend on the block it is in (the compiler contracts nothing, -ffp-contract=off; the fused
 * multiply-adds are written out as FMA). */


#ifndef STICKSLIP_DRIVE_ROWS
#define STICKSLIP_DRIVE_ROWS
/* a folded drive's modal rows as doubles, where every lane of a block holds the same ones
 * (lanes.h's drive_rows_init) */
#define DRIVE_ROWS 17
typedef struct {
    double *kick, *bq, *bv, *qq, *qv, *phi, *psi_d1, *dr_psi, *drg_psi, *cv, *cq, *c1, *c2;
    double *x1_vp, *x1_q, *x2_vp, *x2_q, *memory;
} drive_rows;
static inline void drive_rows_fields(drive_rows *R, double **rows[DRIVE_ROWS])
{
    double **f[DRIVE_ROWS] = {&R->kick, &R->bq, &R->bv, &R->qq, &R->qv, &R->phi, &R->psi_d1,
                              &R->dr_psi, &R->drg_psi, &R->cv, &R->cq, &R->c1, &R->c2,
                              &R->x1_vp, &R->x1_q, &R->x2_vp, &R->x2_q};
    memcpy(rows, f, sizeof f);
}
#endif

ALWAYS VD SUFFIX(vmin)(VD a, VD b) { return SEL(LT(a, b), a, b); }
ALWAYS VD SUFFIX(vmax)(VD a, VD b) { return SEL(GT(a, b), a, b); }

/* exp(x) for |x| <= 40: x = k ln2 + r, |r| <= ln2/2, Taylor to degree 13 (truncation below
 * 1e-17 relative) evaluated by Estrin's scheme with fused multiply-adds (short latency), 2^k
 * by the exponent bits. */
ALWAYS VD SUFFIX(vexp)(VD x)
{
    const VD shift = BCAST(6755399441055744.0); /* 1.5 * 2^52: adding it rounds to integer */
    VD y = FMA(x, BCAST(1.4426950408889634), shift);
    VD kf = y - shift;
    VD r = FMA(kf, BCAST(-1.90821492927058770002e-10), FMA(kf, BCAST(-6.93147180369123816490e-01), x));
    VD r2 = r * r, r4 = r2 * r2, r8 = r4 * r4;
    VD q0 = FMA(BCAST(1.0), r, BCAST(1.0));
    VD q1 = FMA(BCAST(1.0 / 6.0), r, BCAST(1.0 / 2.0));
    VD q2 = FMA(BCAST(1.0 / 120.0), r, BCAST(1.0 / 24.0));
    VD q3 = FMA(BCAST(1.0 / 5040.0), r, BCAST(1.0 / 720.0));
    VD q4 = FMA(BCAST(1.0 / 362880.0), r, BCAST(1.0 / 40320.0));
    VD q5 = FMA(BCAST(1.0 / 39916800.0), r, BCAST(1.0 / 3628800.0));
    VD q6 = FMA(BCAST(1.0 / 6227020800.0), r, BCAST(1.0 / 479001600.0));
    VD u0 = FMA(FMA(q3, r2, q2), r4, FMA(q1, r2, q0));
    VD u1 = FMA(q6, r4, FMA(q5, r2, q4));
    VL bits = (AS_VL(y) - AS_VL(shift) + BCASTL(1023)) << 52;  /* k sits in y's low bits */
    return FMA(u1, r8, u0) * AS_VD(bits);
}

#define SATURATED 19.0 /* tanh(19) == 1.0 in double precision */

/* tanh through one exp: 1 - 2 / (exp(2x) + 1), +-1 beyond +-19. */
ALWAYS VD SUFFIX(vtanh)(VD x)
{
    VD xc = SUFFIX(vmin)(SUFFIX(vmax)(x, BCAST(-SATURATED)), BCAST(SATURATED));
    VD t = BCAST(1.0) - BCAST(2.0) / (SUFFIX(vexp)(BCAST(2.0) * xc) + BCAST(1.0));
    t = SEL(GT(x, BCAST(SATURATED)), BCAST(1.0), t);
    return SEL(LT(x, BCAST(-SATURATED)), BCAST(-1.0), t);
}

/* f(w) = tanh(a1 w) + a2 w / (1 + a3 w^2) (only at the start of a run) */
ALWAYS VD SUFFIX(friction)(VD w, VD a1, VD a2, VD a3)
{
    return SUFFIX(vtanh)(a1 * w) + a2 * w / (BCAST(1.0) + a3 * w * w);
}

/* Root of g(w) = w - wb + c f(w) = 0 (c >= 0), bracketed by 0 and wb: safeguarded Newton; a
 * lane that has converged is frozen while the others go on.
 * One division an iteration: with E = exp(2 a1 w), P = E + 1 and D = 1 + a3 w^2, tanh = (E-1)/P
 * and tanh' = 4 a1 E / P^2, so N = g P D and M = g' P^2 D^2 are polynomials and the Newton
 * step is g / g' = N P D / M (P, D > 0: N and M have the signs of g and g'). Where tanh is
 * saturated (|a1 w| > 19) it is +-1 with zero slope: P = 1, "E - 1" = +-1, "4 a1 E" = 0.
 * Also returns 1 / g' at the last iterate, for the next solve's guess (1 where nothing was
 * iterated or the last step was a bisection). */
typedef struct { VD lo, hi, w, result, r; VL active; } SUFFIX(newton);

/* the solve in three pieces (begin, iterations, end), so that a wide block can iterate the
 * solves of its vectors in lockstep (groups.h) with the very operations of one solve */
ALWAYS void SUFFIX(solve_begin)(SUFFIX(newton) *s, VD wb, VD c, VD guess)
{
    const VD zero = BCAST(0.0), one = BCAST(1.0);
    VL trivial = EQ(wb, zero) | EQ(c, zero);
    VL positive = GT(wb, zero);
    s->lo = SEL(positive, zero, wb);
    s->hi = SEL(positive, wb, zero);
    s->w = SUFFIX(vmin)(SUFFIX(vmax)(guess, s->lo), s->hi);
    s->result = wb;
    s->active = ~trivial;
    s->r = one;
}

ALWAYS void SUFFIX(solve_step)(SUFFIX(newton) *s, VD wb, VD c, VD a1, VD a2, VD a3)
{
    const VD zero = BCAST(0.0), one = BCAST(1.0);
    VD w = s->w, lo = s->lo, hi = s->hi, result = s->result, r = s->r;
    VL active = s->active;
    VD x = a1 * w;
    VL sat = GT(VABS(x), BCAST(SATURATED));
    VD p = one, tp = SEL(GT(x, zero), one, BCAST(-1.0)), dtp2 = zero;
#if defined(STICKSLIP_COUNT) && W > 1
    for (int l = 0; l < W; l++) COUNT(CNT_EXP_LANES, LANE(active, l) && !LANE(sat, l));
#endif
    if (ANY(~sat)) {
        COUNT(CNT_EXP_ITERS, W > 1);
        VD xc = SUFFIX(vmin)(SUFFIX(vmax)(x, BCAST(-SATURATED)), BCAST(SATURATED));
        VD e = SUFFIX(vexp)(BCAST(2.0) * xc);
        p = SEL(sat, one, e + one);
        tp = SEL(sat, tp, e - one);
        dtp2 = SEL(sat, zero, BCAST(4.0) * a1 * e);
    }
    VD w2a3 = (a3 * w) * w;
    VD d = one + w2a3;
    VD pd = p * d;
    VD num = FMA(w - wb, pd, c * FMA(tp, d, a2 * w * p));
    VD den = FMA(pd, pd, c * FMA(dtp2, d * d, a2 * (one - w2a3) * (p * p)));
    VL root = active & EQ(num, zero);
    result = SEL(root, w, result);
    active &= ~root;
    VL above = GT(num, zero);
    hi = SEL(active & above, w, hi);
    lo = SEL(active & ~above, w, lo);
    VD mid = BCAST(0.5) * (lo + hi);
    VD ratio = pd / den;
    VD wn = SEL(GT(den, zero), FMA(-num, ratio, w), mid);
    r = SEL(active, SEL(GT(den, zero), pd * ratio, one), r);  /* 1 / g' at this iterate */
    /* Newton's error after a step s is about |g''/(2 g')| s^2: near zero speed tanh's
     * curvature makes |g''/g'| up to ~a1 ~ 1e4, so stop at |s| < 1e-11; where tanh is
     * saturated g' ~ 1 and |g''| < 1, and |s| < 1e-7 leaves an error below 1e-14. */
    VD tol = SEL(sat, BCAST(1e-7), BCAST(1e-11));
    VL done = active & LE(VABS(wn - w), tol * (one + VABS(wn)));
    result = SEL(done, wn, result);
    active &= ~done;
    VL inside = LT(lo, wn) & LT(wn, hi);
    s->w = SEL(active, SEL(inside, wn, mid), w);
    s->lo = lo;
    s->hi = hi;
    s->result = result;
    s->r = r;
    s->active = active;
}

ALWAYS VD SUFFIX(solve_end)(const SUFFIX(newton) *s, VD *inv_slope)
{
    *inv_slope = s->r;
    return SEL(s->active, s->w, s->result);
}

#define MAX_NEWTON 80

ALWAYS VD SUFFIX(solve)(VD wb, VD c, VD guess, VD a1, VD a2, VD a3, VD *inv_slope)
{
    SUFFIX(newton) s;
    SUFFIX(solve_begin)(&s, wb, c, guess);
    for (int it = 0; it < MAX_NEWTON && ANY(s.active); it++) SUFFIX(solve_step)(&s, wb, c, a1, a2, a3);
    return SUFFIX(solve_end)(&s, inv_slope);
}

/* What the next solve's guess needs of the last one: its root w0, its wbe, its c without H
 * (scale) and 1 / g' at its last iterate. */
typedef struct { VD w, wbe, scale, inv_slope; } SUFFIX(last_solve);

/* An implicit stage between its solve's begin and end: what the end needs. */
typedef struct { VD wb, wbe, c, scale; VL hold; SUFFIX(newton) newton; } SUFFIX(stage_t);

/* One implicit stage: w = wb - cg T with T = (1 - mu) T_prev + mu T_law(w) (frictional memory;
 * mu = 1 without), T_law = a0 H factor f(w) + visc w, inv = 1 / (1 + cg mu visc); a lane held
 * by static friction stays at rest with the holding torque wb / cg.
 * The Newton guess is one Newton step, from the last solve's root w0, on this solve's
 * equation g(w) = w - wbe + c f(w): w0 - g(w0) / g'(w0), with the last solve's 1 / g' and
 * c f(w0) = (c / c_old) (wbe_old - w0) from the last equation. c / c_old is taken as
 * scale / scale_old: the change of H, which comes from the hysteresis at the end of a long
 * chain (speed, acceleration, tanh), is left out of the guess (not out of the solve), so the
 * guess is ready early; it costs 0.04 iterations a solve and saves 14 % of the time.
 * In two pieces around the Newton iterations (stage_begin, stage_end); stage does all. */
ALWAYS void SUFFIX(stage_begin)(SUFFIX(stage_t) *S, VD wb, VD wbe, VD cg, VD mu, VD inv, VD hyst,
                                VD fac, VD a0, VD t_static, VL *stuck, const SUFFIX(last_solve) *last)
{
    const VD zero = BCAST(0.0), one = BCAST(1.0);
    VD scale = cg * mu * a0 * fac * inv;  /* c = scale H, H = max(1 +- hyst, 0) */
    VD cp = scale * SUFFIX(vmax)(one + hyst, zero), cm = scale * SUFFIX(vmax)(one - hyst, zero);
    VD inv_scale_old = SEL(EQ(last->scale, zero), zero, one / last->scale);
    VL positive = GT(wbe, zero);
    VD c = SEL(positive, cp, SEL(LT(wbe, zero), cm, scale));
    VL hold = *stuck & LE(VABS(wb), cg * t_static);
    *stuck = hold;
    VD g0 = (last->w - wbe) + (scale * inv_scale_old) * (last->wbe - last->w);
    VD guess = last->w - g0 * last->inv_slope;
    S->wb = wb;
    S->wbe = wbe;
    S->c = c;
    S->scale = scale;
    S->hold = hold;
    SUFFIX(solve_begin)(&S->newton, wbe, c, guess);
}

ALWAYS VD SUFFIX(stage_end)(const SUFFIX(stage_t) *S, VD inv_cg, VL alive, VD *w_out,
                            SUFFIX(last_solve) *last)
{
    const VD zero = BCAST(0.0);
    VD w = SUFFIX(solve_end)(&S->newton, &last->inv_slope);
    last->w = w;
    last->wbe = S->wbe;
    last->scale = S->scale;
    VD torque = (S->wb - w) * inv_cg;
    torque = SEL(S->hold, S->wb * inv_cg, torque);
    w = SEL(S->hold, zero, w);
    *w_out = w;
    return SEL(alive, torque, zero);
}

ALWAYS VD SUFFIX(stage)(VD wb, VD wbe, VD cg, VD inv_cg, VD mu, VD inv, VD hyst, VD fac,
                        VD a0, VD a1, VD a2, VD a3, VD t_static, VL *stuck, VL alive, VD *w_out,
                        SUFFIX(last_solve) *last)
{
    SUFFIX(stage_t) S;
    SUFFIX(stage_begin)(&S, wb, wbe, cg, mu, inv, hyst, fac, a0, t_static, stuck, last);
    for (int it = 0; it < MAX_NEWTON && ANY(S.newton.active); it++)
        SUFFIX(solve_step)(&S.newton, S.wbe, S.c, a1, a2, a3);
    return SUFFIX(stage_end)(&S, inv_cg, alive, w_out, last);
}

ALWAYS void SUFFIX(extra_terms)(const kernel_args *A, VD *out, const VD *v, VD scale, int mud)
{
    const int m = (int)A->m;
    if (!mud) {  /* a top drive without mud damping: no distributed terms */
        for (int i = 0; i < m; i++) out[i] = BCAST(0.0);
        return;
    }
    for (int i = 0; i < m; i++) {
        VD acc = BCAST(A->extra_force[i]);
        for (int j = 0; j < m; j++)
            acc = acc + BCAST(A->extra_damping[i * m + j]) * v[j];
        out[i] = acc * scale;
    }
}

/* the torque factor at time t, linear between samples and held after the last; ``lanes`` is
 * the block's factor series transposed to (n_factor, W), so a lookup is two vector loads */
ALWAYS VD SUFFIX(factor_at)(const kernel_args *A, const VD *lanes, double t)
{
    const int64_t nf = A->n_factor;
    if (nf == 1) return lanes[0];
    double x = t / A->factor_dt;
    int64_t j = (int64_t)x;
    if (j >= nf - 1) return lanes[nf - 1];
    VD theta = BCAST(x - j);
    return lanes[j] + theta * (lanes[j + 1] - lanes[j]);
}

/* sum of x[0..m) in the kernel's one order, whatever W: four partial sums
 * y_j = x_j + x_{j+4} + ... (+0.0 where j + 4k >= m), then (y0 + y2) + (y1 + y3); this is
 * how one lane sums its modes held four to a vector (modes_w1.h) */
ALWAYS VD SUFFIX(sum)(const VD *x, int m)
{
    const VD zero = BCAST(0.0);
    VD y[4];
    for (int j = 0; j < 4; j++) y[j] = j < m ? x[j] : zero;
    for (int i = 4; i < m; i += 4)
        for (int j = 0; j < 4; j++) y[j] = y[j] + (i + j < m ? x[i + j] : zero);
    return (y[0] + y[2]) + (y[1] + y[3]);
}

/* sum of a[i] * b[i] over i < m in sum()'s order (each product rounded, then added): the same
 * bits as sum() of the products, without writing them out */
ALWAYS VD SUFFIX(dot)(const VD *a, const VD *b, int m)
{
    const VD zero = BCAST(0.0);
    VD y[4];
    for (int j = 0; j < 4; j++) y[j] = j < m ? a[j] * b[j] : zero;
    for (int i = 4; i < m; i += 4)
        for (int j = 0; j < 4; j++) y[j] = y[j] + (i + j < m ? a[i + j] * b[i + j] : zero);
    return (y[0] + y[2]) + (y[1] + y[3]);
}

/* A block's realizations: law parameters and what follows from them, the torque factor
 * series, the starting state; shared by the block codes of both layouts. */
typedef struct {
    int64_t r0;
    int n_valid;
    VD a0, a1, a2, a3, g1, g2, visc, escale, t_static, mu2, mu3, inv2, inv3;
    VL static_lane, hyst_on;
    VD *factor;  /* (n_factor, W) */
    VD w_old, t_old, a_old, top_old;
    VD relax, keep_hyst, a_hyst;  /* the hysteresis's acceleration: relaxed towards a_old by relax a step (keep_hyst = 1 - relax) */
    VD kp, ki, torque0, speed_old, speed_new;  /* the top drive: PI gains, starting torque, top speeds */
    /* the modal coefficients of each lane (modal_coefs's, per realization or shared: the same
     * doubles either way, so the same bits), 14 arrays of m; cg, 1 / cg, the betas, top_bit */
    VD *modal;
    VD *dphi;  /* the drive's modal row (phi_top or Gamma), per lane */
    VD *phi, *top_row, *om2, *txo, *kick, *kick3, *c1, *c2, *bq, *bv, *qq, *qv, *cv, *cq;
    VD cg, inv_cg, beta2, beta3, top_bit;
    /* a top drive folded into the step (drive_fold_init) */
    VD *x1_vp, *x1_q, *x2_vp, *x2_q, *psi_d1, *dr_psi, *drg_psi;
    VD kp_psi_kick, pi_y, pi_tm1_gain, pi_alpha2_t0, gdt_phi_psi;
} SUFFIX(lanes_t);

/* a block's rows in drive_rows_fields's order */
static inline void SUFFIX(drive_rows_of)(const SUFFIX(lanes_t) *L, const VD *src[DRIVE_ROWS])
{
    const VD *f[DRIVE_ROWS] = {L->kick, L->bq, L->bv, L->qq, L->qv, L->phi, L->psi_d1, L->dr_psi,
                               L->drg_psi, L->cv, L->cq, L->c1, L->c2, L->x1_vp, L->x1_q,
                               L->x2_vp, L->x2_q};
    memcpy(src, f, sizeof f);
}

static void SUFFIX(lanes_free)(SUFFIX(lanes_t) *L)
{
    aligned_free_(L->factor);
    aligned_free_(L->modal);
    L->factor = NULL;
    L->modal = NULL;
}

/* A PI drive in the folded step (docs/top_drive.md, "The fold"): with psi = phi_top the
 * feedback adds psi Tm1 and psi Tm2 to the explicit stages' accelerations, where
 * Tm1 = T0 - X1 + kp (psi.kick) T3_prev, Tm2 = A2 + kp (psi.kick) T2 and
 * A2 = T0 - kp gdt |psi|^2 Tm1 - X2 + y T3_prev, X1 and X2 sums over the end-of-step states
 * (x1, x2 below). Per lane, scalar code (the same bits in every width): the sums' modal rows,
 * the states' updates (vp += psi d1 Tm1 + dr psi A2, q += dr gdt psi Tm1, d1 = dd - dr gdt
 * txo), and the parts proportional to the stage torques folded into c1, c2, cv and the betas
 * (alpha2 += gdt (phi.psi) (T0 - X1)). A measured speed folds the same way with psi = Gamma,
 * kp = ki = 0, Tm1 = -a_top(t_n), Tm2 = -a_top(t_n + gdt) (measured_alpha2, drive_stage2).
 * Called once torque0 is set. */
static void SUFFIX(drive_fold_init)(const kernel_args *A, SUFFIX(lanes_t) *L)
{
    const int m = (int)A->m;
    const double dt = A->dt, gdt = A->gamma * dt, dd = dt * A->delta, dr = dt * (1.0 - A->delta);
    for (int l = 0; l < W; l++) {
        const double kp = LANE(L->kp, l), ki = LANE(L->ki, l);
        double psi_kick = 0.0, psi_txo_kick = 0.0, psi_psi = 0.0, phi_psi = 0.0;
        for (int i = 0; i < m; i++) {
            const double psi = LANE(L->dphi[i], l), txo = LANE(L->txo[i], l);
            psi_kick += psi * LANE(L->kick[i], l);
            psi_txo_kick += (psi * txo) * LANE(L->kick[i], l);
            psi_psi += psi * psi;
            phi_psi += LANE(L->phi[i], l) * psi;
        }
        const double kp_psi_kick = kp * psi_kick, gdt_phi_psi = gdt * phi_psi;
        for (int i = 0; i < m; i++) {
            const double psi = LANE(L->dphi[i], l), txo = LANE(L->txo[i], l);
            LANE(L->x1_vp[i], l) = kp * psi;
            LANE(L->x1_q[i], l) = ki * psi;
            LANE(L->x2_vp[i], l) = (kp + ki * gdt) * psi - (kp * gdt) * (psi * txo);
            LANE(L->x2_q[i], l) = ki * psi - (kp * gdt) * (psi * LANE(L->om2[i], l));
            LANE(L->psi_d1[i], l) = psi * (dd - (dr * gdt) * txo);
            LANE(L->dr_psi[i], l) = dr * psi;
            LANE(L->drg_psi[i], l) = (dr * gdt) * psi;
            LANE(L->c1[i], l) = LANE(L->c1[i], l) - gdt_phi_psi * (kp * psi);
            LANE(L->c2[i], l) = LANE(L->c2[i], l) - gdt_phi_psi * (ki * psi);
            LANE(L->cv[i], l) = LANE(L->cv[i], l) + (dr * psi) * kp_psi_kick;
        }
        LANE(L->beta2, l) = LANE(L->beta2, l) + gdt_phi_psi * kp_psi_kick;
        LANE(L->beta3, l) = LANE(L->beta3, l) + (dr * phi_psi) * kp_psi_kick;
        LANE(L->kp_psi_kick, l) = kp_psi_kick;
        LANE(L->pi_y, l) = (kp + ki * gdt) * psi_kick - (kp * gdt) * psi_txo_kick;
        LANE(L->pi_tm1_gain, l) = -(kp * gdt) * psi_psi;
        LANE(L->pi_alpha2_t0, l) = gdt_phi_psi * LANE(L->torque0, l);
        LANE(L->gdt_phi_psi, l) = gdt_phi_psi;
    }
}

/* the PI drive's torque at (psi.v, psi.q) */
ALWAYS VD SUFFIX(pi_torque)(const SUFFIX(lanes_t) *L, VD psi_v, VD psi_q)
{
    return (L->torque0 - L->kp * psi_v) - L->ki * psi_q;
}

/* the stage torques Tm1 and A2 (Tm2 without its T2 part) once T3_prev (kicked) is known */
ALWAYS void SUFFIX(pi_stage_torques)(const SUFFIX(lanes_t) *L, VD x1, VD x2, VD kicked, VD *tm1, VD *a2)
{
    VD t1 = FMA(L->kp_psi_kick, kicked, L->torque0 - x1);
    *a2 = FMA(L->pi_y, kicked, FMA(L->pi_tm1_gain, t1, L->torque0 - x2));
    *tm1 = t1;
}

/* alpha2 (from the folded c1, c2), X1 and X2 of the end-of-step states; the per-mode lines
 * are those of the blocks' fused loops */
ALWAYS VD SUFFIX(pi_end_sums)(const SUFFIX(lanes_t) *L, const VD *q, const VD *vp, VD *terms, VD *x1,
                              VD *x2, int m, VD top_speed, VD *X1, VD *X2)
{
    for (int i = 0; i < m; i++) {
        terms[i] = FMA(L->c1[i], vp[i], L->c2[i] * q[i]);
        x1[i] = FMA(L->x1_vp[i], vp[i], L->x1_q[i] * q[i]);
        x2[i] = FMA(L->x2_vp[i], vp[i], L->x2_q[i] * q[i]);
    }
    *X1 = SUFFIX(sum)(x1, m);
    *X2 = SUFFIX(sum)(x2, m);
    return (top_speed + SUFFIX(sum)(terms, m)) + L->pi_alpha2_t0;
}

/* partial sums y[k][j] over modes i = j mod 4, in sum()'s order, of `terms` terms a mode:
 * MODE(i, t) writes mode i's terms to t[0..terms) */
#define MODE_SUMS(y, terms, m, MODE)                                                      \
    do {                                                                                \
        VD t_[3];                                                                       \
        for (int j = 0; j < 4; j++) {                                                   \
            if (j < (m)) { MODE(j, t_); } else for (int k = 0; k < (terms); k++) t_[k] = zero; \
            for (int k = 0; k < (terms); k++) y[k][j] = t_[k];                         \
        }                                                                               \
        int i_ = 4;                                                                     \
        for (; i_ + 4 <= (m); i_ += 4)                                                  \
            for (int j = 0; j < 4; j++) {                                               \
                MODE(i_ + j, t_);                                                       \
                for (int k = 0; k < (terms); k++) y[k][j] = y[k][j] + t_[k];           \
            }                                                                           \
        if (i_ < (m))                                                                   \
            for (int j = 0; j < 4; j++) {                                               \
                if (i_ + j < (m)) { MODE(i_ + j, t_); } else for (int k = 0; k < (terms); k++) t_[k] = zero; \
                for (int k = 0; k < (terms); k++) y[k][j] = y[k][j] + t_[k];           \
            }                                                                           \
    } while (0)
#define MODE_TOTAL(y, k) (((y)[k][0] + (y)[k][2]) + ((y)[k][1] + (y)[k][3]))

/* the stiff drive's stage 2 and 3 over all modes, the modes' terms summed as sum() sums
 * them (MODE_SUMS) rather than written out: base, qb and alpha3 (top + sum(phi base)); vp, q
 * and sum(c1 vp + c2 q). K(name, i) is a modal coefficient: the lanes' own (STIFF_LANES) or,
 * where every lane has the one model's (STIFF_SHARED), modal_coefs's double broadcast: the
 * same doubles, so the same bits, from an eighth of the cache */
#define STIFF_STAGES(NAME2, NAME3, KTYPE)                                                 \
ALWAYS VD SUFFIX(NAME2)(KTYPE Kc, VD kicked, const VD *vp, const VD *q, VD *base, \
                               VD *qb, int m, VD top)                                \
{                                                                                    \
    const VD zero = BCAST(0.0);                                                      \
    VD y[1][4];                                                                      \
    MODE_SUMS(y, 1, m, STIFF_MODE2);                                                 \
    return top + MODE_TOTAL(y, 0);                                                   \
}                                                                                    \
ALWAYS VD SUFFIX(NAME3)(KTYPE Kc, VD torque2, const VD *base, const VD *qb, VD *vp, \
                               VD *q, int m)                                         \
{                                                                                    \
    const VD zero = BCAST(0.0);                                                      \
    VD y[1][4];                                                                      \
    MODE_SUMS(y, 1, m, STIFF_MODE3);                                                 \
    return MODE_TOTAL(y, 0);                                                         \
}
#define STIFF_MODE2(i, t)                                                            \
    do {                                                                             \
        VD v_ = FMA(-K(kick, i), kicked, vp[i]), q_ = q[i];                          \
        VD b_ = FMA(K(bq, i), q_, K(bv, i) * v_);                                    \
        base[i] = b_;                                                                \
        qb[i] = FMA(K(qq, i), q_, K(qv, i) * v_);                                    \
        (t)[0] = K(phi, i) * b_;                                                     \
    } while (0)
#define STIFF_MODE3(i, t)                                                            \
    do {                                                                             \
        VD vp_ = FMA(K(cv, i), torque2, base[i]), q_ = FMA(K(cq, i), torque2, qb[i]); \
        vp[i] = vp_;                                                                 \
        q[i] = q_;                                                                   \
        (t)[0] = FMA(K(c1, i), vp_, K(c2, i) * q_);                                  \
    } while (0)
#define K(name, i) (Kc->name[i])
STIFF_STAGES(stiff_stage2, stiff_stage3, const SUFFIX(lanes_t) *)
#undef K
#define K(name, i) BCAST(Kc->name[i])
STIFF_STAGES(stiff_shared2, stiff_shared3, const modal_coefs *)
#undef K

/* partial sums as MODE_SUMS's (y[k][j] over modes i = j mod 4, then MODE_TOTAL) with each
 * mode's terms fused into them: ACC(i, y, j) adds mode i's products to y[k][j] by
 * multiply-adds; absent modes add nothing */
#define MODE_FUSED(y, terms, m, ACC)                                                      \
    do {                                                                                \
        for (int k = 0; k < (terms); k++)                                               \
            for (int j = 0; j < 4; j++) y[k][j] = zero;                                 \
        int i_ = 0;                                                                     \
        for (; i_ + 4 <= (m); i_ += 4)                                                  \
            for (int j = 0; j < 4; j++) ACC(i_ + j, y, j);                              \
        for (int j = 0; j < 4; j++)                                                     \
            if (i_ + j < (m)) ACC(i_ + j, y, j);                                        \
    } while (0)

/* a folded drive's stage 2 over all modes, given the stage torques (PI: Tm1, A2; a measured
 * speed: -a_top at t_n, t_n + gdt): base, qb, and alpha3 (top3 + sum(phi base)), the sum in
 * registers: the measured drive's (NAME2) as the stiff drive's (MODE_SUMS), a PI drive's
 * (NAME2F) fused (MODE_FUSED). A PI step's stage 3 (NAME3): vp, q, alpha2, X1, X2, fused.
 * K(name, i): the lanes' rows, or (drive_rows) one set of doubles every lane holds.
 * DRIVE_STAGE2: one stage 2, SUMS (MODE_SUMS or MODE_FUSED) over the modes with its per-mode STEP */
#define DRIVE_STAGE2(NAME, SUMS, STEP, KTYPE)                                            \
ALWAYS VD SUFFIX(NAME)(KTYPE Kc, VD kicked, VD tm1, VD a2, const VD *vp, const VD *q,  \
                       VD *base, VD *qb, int m, VD top3)                             \
{                                                                                    \
    const VD zero = BCAST(0.0);                                                      \
    VD y[1][4];                                                                      \
    SUMS(y, 1, m, STEP);                                                             \
    return top3 + MODE_TOTAL(y, 0);                                                  \
}
#define DRIVE_STAGES(NAME2, NAME2F, NAME3, KTYPE)                                         \
DRIVE_STAGE2(NAME2, MODE_SUMS, DRIVE_MODE2, KTYPE)                                   \
DRIVE_STAGE2(NAME2F, MODE_FUSED, PI_ACC2, KTYPE)                                     \
ALWAYS VD SUFFIX(NAME3)(KTYPE Kc, VD pi_alpha2_t0, VD torque2, const VD *base, const VD *qb, \
                        VD *vp, VD *q, int m, VD top_speed, VD *X1, VD *X2)          \
{                                                                                    \
    const VD zero = BCAST(0.0);                                                      \
    VD y[3][4];                                                                      \
    MODE_FUSED(y, 3, m, PI_ACC3);                                                    \
    *X1 = MODE_TOTAL(y, 1);                                                          \
    *X2 = MODE_TOTAL(y, 2);                                                          \
    return (top_speed + MODE_TOTAL(y, 0)) + pi_alpha2_t0;                            \
}
/* mode i's base and qb (the explicit stages with the drive's torques) */
#define DRIVE_BASE(i, b_)                                                            \
    VD v_ = FMA(-K(kick, i), kicked, vp[i]), q_ = q[i];                              \
    VD b_ = FMA(K(bq, i), q_, K(bv, i) * v_), c_ = FMA(K(qq, i), q_, K(qv, i) * v_); \
    b_ = FMA(K(dr_psi, i), a2, FMA(K(psi_d1, i), tm1, b_));                          \
    base[i] = b_;                                                                    \
    qb[i] = FMA(K(drg_psi, i), tm1, c_)
#define DRIVE_MODE2(i, t)                                                            \
    do {                                                                             \
        DRIVE_BASE(i, b_);                                                           \
        (t)[0] = K(phi, i) * b_;                                                     \
    } while (0)
#define PI_ACC2(i, y, j)                                                             \
    do {                                                                             \
        DRIVE_BASE(i, b_);                                                           \
        y[0][j] = FMA(K(phi, i), b_, y[0][j]);                                       \
    } while (0)
#define PI_ACC3(i, y, j)                                                             \
    do {                                                                             \
        VD vp_ = FMA(K(cv, i), torque2, base[i]), q_ = FMA(K(cq, i), torque2, qb[i]); \
        vp[i] = vp_;                                                                 \
        q[i] = q_;                                                                   \
        y[0][j] = FMA(K(c1, i), vp_, FMA(K(c2, i), q_, y[0][j]));                    \
        y[1][j] = FMA(K(x1_vp, i), vp_, FMA(K(x1_q, i), q_, y[1][j]));               \
        y[2][j] = FMA(K(x2_vp, i), vp_, FMA(K(x2_q, i), q_, y[2][j]));               \
    } while (0)
#define K(name, i) (Kc->name[i])
DRIVE_STAGES(drive_stage2, pi_stage2, pi_stage3, const SUFFIX(lanes_t) *)
#undef K
#define K(name, i) BCAST(Kc->name[i])
DRIVE_STAGES(drive_shared2, pi_shared2, pi_shared3, const drive_rows *)
STIFF_STAGES(stiff_rows2, stiff_rows3, const drive_rows *)
#undef K
#undef DRIVE_MODE2
#undef DRIVE_BASE
#undef PI_ACC2
#undef PI_ACC3
#undef DRIVE_STAGES
#undef DRIVE_STAGE2
#undef STIFF_MODE2
#undef STIFF_MODE3
#undef STIFF_STAGES

/* Where every lane of a block's G vectors holds the same fold rows (one model, the same
 * gains), lane 0's doubles in R (allocated; free R->memory): 1, else 0 */
static inline int SUFFIX(drive_rows_init)(drive_rows *R, const SUFFIX(lanes_t) *L, int G_, int m)
{
    R->memory = NULL;
    double *mem = aligned_malloc_(64, sizeof(double) * DRIVE_ROWS * (size_t)m);
    if (mem == NULL) return 0;
    double **rows[DRIVE_ROWS];
    drive_rows_fields(R, rows);
    for (int f = 0; f < DRIVE_ROWS; f++) *rows[f] = mem + (size_t)f * m;
    for (int g = 0; g < G_; g++) {
        const VD *src[DRIVE_ROWS];
        SUFFIX(drive_rows_of)(&L[g], src);
        for (int f = 0; f < DRIVE_ROWS; f++)
            for (int i = 0; i < m; i++)
                for (int l = 0; l < W; l++) {
                    double x = LANE(src[f][i], l);
                    if (g == 0 && l == 0) (*rows[f])[i] = x;
                    else if (memcmp(&x, &(*rows[f])[i], sizeof x) != 0) {
                        aligned_free_(mem);
                        return 0;
                    }
                }
    }
    R->memory = mem;
    return 1;
}

/* the top speed at time t: the set point, or the measured series (linear between samples,
 * held after the last; the same operations as kernel_numpy's top_at) */
ALWAYS double SUFFIX(top_at)(const kernel_args *A, double t)
{
    if (A->drive != 2) return A->top_speed;
    double x = t / A->drive_dt;
    int64_t j = (int64_t)x;
    if (j >= A->n_drive - 1) return A->drive_speed[A->n_drive - 1];
    return A->drive_speed[j] + (x - j) * (A->drive_speed[j + 1] - A->drive_speed[j]);
}

/* a measured top speed's slope on the sample interval that holds t */
ALWAYS double SUFFIX(top_accel_at)(const kernel_args *A, double t)
{
    int64_t j = (int64_t)(t / A->drive_dt);
    return j >= A->n_drive - 1 ? 0.0 : (A->drive_speed[j + 1] - A->drive_speed[j]) / A->drive_dt;
}

/* top_accel_at with the slope of the last interval kept (*j, *slope; *j = -1 at first): a
 * division only when t enters another interval */
ALWAYS double SUFFIX(top_accel_kept)(const kernel_args *A, double t, int64_t *j, double *slope)
{
    int64_t i = (int64_t)(t / A->drive_dt);
    if (i != *j) {
        *j = i;
        *slope = i >= A->n_drive - 1 ? 0.0 : (A->drive_speed[i + 1] - A->drive_speed[i]) / A->drive_dt;
    }
    return *slope;
}

/* alpha2 of a folded measured drive from a_top(t_n) and the top speed at t_n + gdt */
ALWAYS VD SUFFIX(measured_alpha2_at)(const SUFFIX(lanes_t) *L, double acc, double top2, VD sum)
{
    return FMA(L->gdt_phi_psi, BCAST(-acc), BCAST(top2) + sum);
}

/* alpha2 of a folded measured drive: the stiff sum at the next stage-2 time, with its
 * -gdt (phi.Gamma) a_top(t_n) */
ALWAYS VD SUFFIX(measured_alpha2)(const SUFFIX(lanes_t) *L, const kernel_args *A, VD sum, int64_t n_next)
{
    const double t = (double)n_next * A->dt, t2 = (n_next + A->gamma) * A->dt;
    return SUFFIX(measured_alpha2_at)(L, SUFFIX(top_accel_at)(A, t), SUFFIX(top_at)(A, t2), sum);
}

/* a PI drive's top speed (returned) and torque at the end of a step; v a work array */
ALWAYS VD SUFFIX(pi_top_end)(const SUFFIX(lanes_t) *L, const VD *q, const VD *vp, VD *v, VD torque3,
                             int m, VD top_speed, VD *motor)
{
    for (int i = 0; i < m; i++) v[i] = FMA(-L->kick[i], torque3, vp[i]);
    VD psi_v = SUFFIX(dot)(L->dphi, v, m);
    *motor = SUFFIX(pi_torque)(L, psi_v, SUFFIX(dot)(L->dphi, q, m));
    return top_speed + psi_v;
}

#define LOAD(dst, src) for (int l = 0; l < W; l++) LANE(dst, l) = (src)[ridx[l]]

/* -1 if out of memory (the block's realizations are then marked failed) */
static int SUFFIX(lanes_init)(const kernel_args *A, const modal_coefs *C, int64_t r0, SUFFIX(lanes_t) *L)
{
    /* a measured top speed starts at its first sample */
    const double top0 = A->drive == 2 ? A->drive_speed[0] : A->top_speed;
    const VD one = BCAST(1.0), zero = BCAST(0.0), top_speed = BCAST(top0);
    const double dt = A->dt;
    L->r0 = r0;
    L->n_valid = A->n_real - r0 < W ? (int)(A->n_real - r0) : W;
    int64_t ridx[W];
    for (int l = 0; l < W; l++) ridx[l] = r0 + (l < L->n_valid ? l : L->n_valid - 1);
    VD ratio, tau;
    LOAD(L->a0, A->a0); LOAD(L->a1, A->a1); LOAD(L->a2, A->a2); LOAD(L->a3, A->a3);
    LOAD(L->g1, A->g1); LOAD(L->g2, A->g2); LOAD(L->visc, A->visc); LOAD(ratio, A->static_ratio);
    LOAD(tau, A->tau); LOAD(L->escale, A->extra_scale); LOAD(L->relax, A->lag_relax);
    L->keep_hyst = BCAST(1.0) - L->relax;
    L->kp = L->ki = zero;
    if (A->drive == 1) { LOAD(L->kp, A->drive_kp); LOAD(L->ki, A->drive_ki); }
    for (int l = 0; l < W; l++) {  /* static torque: ratio x the law's peak a0 (1 + a2 / (2 sqrt(a3))), a0 for a2 <= 0 */
        double p = LANE(L->a3, l) > 0.0 && LANE(L->a2, l) > 0.0 ? LANE(L->a2, l) / (2.0 * sqrt(LANE(L->a3, l))) : 0.0;
        LANE(L->t_static, l) = LANE(ratio, l) * (LANE(L->a0, l) * (1.0 + p));
    }
    L->static_lane = GT(ratio, one);
    L->hyst_on = ~EQ(L->g1, zero);
    const int m = (int)A->m;
    L->factor = NULL;
    L->modal = aligned_malloc_(sizeof(VD), sizeof(VD) * 22 * (size_t)m);
    if (L->modal == NULL) {
        for (int l = 0; l < L->n_valid; l++) A->status[r0 + l] = 1;
        return -1;
    }
    memset(L->modal, 0, sizeof(VD) * 22 * (size_t)m);  /* the fold's rows: zero without a drive */
    VD **fields[] = {&L->phi, &L->top_row, &L->om2, &L->txo, &L->kick, &L->kick3, &L->c1,
                     &L->c2, &L->bq, &L->bv, &L->qq, &L->qv, &L->cv, &L->cq};
    for (int f = 0; f < 14; f++) *fields[f] = L->modal + (size_t)f * m;
    L->dphi = L->modal + (size_t)14 * m;
    VD **fold_fields[] = {&L->x1_vp, &L->x1_q, &L->x2_vp, &L->x2_q, &L->psi_d1, &L->dr_psi, &L->drg_psi};
    for (int f = 0; f < 7; f++) *fold_fields[f] = L->modal + (size_t)(15 + f) * m;
    for (int l = 0; l < W; l++) {
        /* with per-realization modes the drive's row is per realization too */
        const double *dphi = A->drive_phi + (A->modal_per_real ? ridx[l] * m : 0);
        for (int i = 0; i < m; i++) LANE(L->dphi[i], l) = A->drive ? dphi[i] : 0.0;
    }
    for (int l = 0; l < W; l++) {
        const modal_coefs *Cl = C + (A->modal_per_real ? ridx[l] : 0);
        const double *src[] = {Cl->phi, Cl->top_row, Cl->om2, Cl->txo, Cl->kick, Cl->kick3,
                               Cl->c1, Cl->c2, Cl->bq, Cl->bv, Cl->qq, Cl->qv, Cl->cv, Cl->cq};
        for (int f = 0; f < 14; f++)
            for (int i = 0; i < m; i++) LANE((*fields[f])[i], l) = src[f][i];
        LANE(L->cg, l) = Cl->cg;
        LANE(L->inv_cg, l) = 1.0 / Cl->cg;
        LANE(L->beta2, l) = Cl->beta2;
        LANE(L->beta3, l) = Cl->beta3;
        LANE(L->top_bit, l) = Cl->top_bit;
    }
    const VD cg = L->cg, gdt = BCAST(A->gamma * dt);
    L->mu2 = gdt / (tau + gdt);
    L->mu3 = (BCAST(dt) - gdt) / (tau + BCAST(dt) - gdt);
    L->inv2 = one / (one + cg * L->mu2 * L->visc);
    L->inv3 = one / (one + cg * L->mu3 * L->visc);
    L->factor = aligned_malloc_(sizeof(VD), sizeof(VD) * (size_t)A->n_factor);
    if (L->factor == NULL) {
        for (int l = 0; l < L->n_valid; l++) A->status[r0 + l] = 1;
        SUFFIX(lanes_free)(L);
        return -1;
    }
    for (int64_t j = 0; j < A->n_factor; j++)
        for (int l = 0; l < W; l++) LANE(L->factor[j], l) = A->factor[ridx[l] * A->n_factor + j];
    VD f0 = SUFFIX(friction)(top_speed, L->a1, L->a2, L->a3);
    L->t_old = L->a0 * SUFFIX(factor_at)(A, L->factor, 0.0) * f0 + L->visc * top_speed;
    L->torque0 = L->t_old;  /* a PI drive starts at the starting bit torque */
    if (A->drive) SUFFIX(drive_fold_init)(A, L);  /* a measured drive: kp = ki = 0 */
    L->top_old = A->drive == 1 ? L->torque0 : L->top_bit * L->t_old;
    L->w_old = top_speed;
    L->a_old = zero;
    L->a_hyst = zero;
    L->speed_old = L->speed_new = top_speed;
    for (int l = 0; l < L->n_valid; l++) {
        int64_t o = (r0 + l) * A->n_out;
        A->out_speed[o] = top0;
        A->out_torque[o] = LANE(L->t_old, l);
        A->out_acc[o] = 0.0;
        A->out_top[o] = LANE(L->top_old, l);
        if (A->drive) A->out_top_speed[o] = top0;
    }
    return 0;
}
#undef LOAD

/* End of step n: the divergence check (returns the lanes that diverged now), the output
 * samples that fall in the step (linear in time; `due`: one does, a test of n and k only that
 * the blocks of groups.h take once for all their groups), the step's values kept for the next. */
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
    L->a_hyst = SEL(*alive, L->relax * a_new + L->keep_hyst * L->a_hyst, L->a_hyst);
    L->top_old = SEL(*alive, top_acc, L->top_old);
    if (A->drive) L->speed_old = SEL(*alive, L->speed_new, L->speed_old);
    return bad;
}

/* record_k with its `due` test evaluated here */
ALWAYS VL SUFFIX(record)(const kernel_args *A, SUFFIX(lanes_t) *L, int64_t n, int64_t *k,
                         VL *alive, VD w3, VD torque3, VD top_acc)
{
    int due = *k < A->n_out && *k * A->out_dt <= (n + 1) * A->dt * (1.0 + 1e-12);
    return SUFFIX(record_k)(A, L, n, k, due, alive, w3, torque3, top_acc);
}

/* what the top drive subtracts from the modal accelerations at (q, v, t): a PI drive's
 * -phi_top T_m, T_m = T_0 - kp sum(phi_top v) - ki sum(phi_top q) (returned in *motor), or a
 * measured speed's Gamma a_top(t), a_top the series' slope on the interval that holds t */
ALWAYS void SUFFIX(drive_terms)(const kernel_args *A, const SUFFIX(lanes_t) *L, VD *out,
                                const VD *q, const VD *v, VD *scratch, double t, VD *motor)
{
    const int m = (int)A->m;
    (void)scratch;
    if (A->drive == 1) {
        VD sv = SUFFIX(dot)(L->dphi, v, m), sq = SUFFIX(dot)(L->dphi, q, m);
        VD tm = (L->torque0 - L->kp * sv) - L->ki * sq;
        for (int i = 0; i < m; i++) out[i] = -L->dphi[i] * tm;
        *motor = tm;
        return;
    }
    int64_t j = (int64_t)(t / A->drive_dt);
    double acc = j >= A->n_drive - 1 ? 0.0
                 : (A->drive_speed[j + 1] - A->drive_speed[j]) / A->drive_dt;
    for (int i = 0; i < m; i++) out[i] = L->dphi[i] * BCAST(acc);
    *motor = BCAST(0.0);
}

/* a lane that diverged now restarts from rest (its outputs are no longer written) */
ALWAYS void SUFFIX(restart)(VL bad, int m, VD *torque3, VD *q, VD *vp, SUFFIX(last_solve) *last)
{
    const VD zero = BCAST(0.0);
    *torque3 = SEL(bad, zero, *torque3);
    for (int i = 0; i < m; i++) {
        q[i] = SEL(bad, zero, q[i]);
        vp[i] = SEL(bad, zero, vp[i]);
    }
    last->w = SEL(bad, zero, last->w);
    last->wbe = SEL(bad, zero, last->wbe);
    last->scale = SEL(bad, zero, last->scale);
    last->inv_slope = SEL(bad, BCAST(1.0), last->inv_slope);
}

/* The bit speeds that enter the two implicit stages are linear in the torque of the stage
 * before: wb2 = alpha2 + beta2 T3(previous step), wb3 = alpha3 + beta3 T2, with constant
 * betas. The alphas are computed from the states before that torque is known, so the chain
 * from one Newton solve to the next is a multiply-add long, and the modal updates overlap
 * with the solves; a top drive's terms fold into the same form (drive_fold_init). (With mud
 * damping the extra terms enter too: there wb is summed directly.)
 * Here each VD holds one mode of W realizations; modes_w1.h holds four modes of one. */
MAYBE_UNUSED static void SUFFIX(block)(const kernel_args *A, const modal_coefs *C, int64_t r0)
{
    const int m = (int)A->m, extra = !runs_folded(A), pi = A->drive == 1, measured = A->drive == 2;
    const double dt = A->dt, gamma = A->gamma, delta = A->delta;
    const VD zero = BCAST(0.0), top_speed = BCAST(A->top_speed);
    SUFFIX(lanes_t) L;
    if (SUFFIX(lanes_init)(A, C, r0, &L) != 0) return;
    const VD dt_delta = BCAST(dt * delta), dt_rest = BCAST(dt * (1.0 - delta));
    const VD cg = L.cg, gdt = BCAST(gamma * dt), inv_cg = L.inv_cg;
    const VD beta2 = L.beta2, beta3 = L.beta3, one = BCAST(1.0);
    /* wbe, the bit speed an implicit stage solves for, is affine in the last stage's root:
     * T = (wb - w) / cg, so wbe2 = (alpha2 + (beta2 - cg (1 - mu2)) T3) inv2 = p2 - q2 w3 and
     * wbe3 = p3 - q3 w2 with p computed before that root is known */
    const VD k2 = (beta2 - cg * (one - L.mu2)) * inv_cg, k3 = (beta3 - cg * (one - L.mu3)) * inv_cg;
    const VD slope2 = k2 * L.inv2, slope3 = k3 * L.inv3;
    VD alpha2 = zero, p2 = zero, wbe3;
    VD X1 = zero, X2 = zero;  /* a PI drive's sums of the last step's end states */

    /* vp: the velocities before the last stage's kick (v = vp - kick T3) */
    VD *scratch = aligned_malloc_(sizeof(VD), sizeof(VD) * 14 * (size_t)m);
    if (scratch == NULL) {
        for (int l = 0; l < L.n_valid; l++) A->status[r0 + l] = 1;
        SUFFIX(lanes_free)(&L);
        return;
    }
    VD *q = scratch, *vp = q + m, *v = vp + m, *q2 = v + m, *v2 = q2 + m, *e1v = v2 + m;
    VD *e1x = e1v + m, *e2x = e1x + m, *terms = e2x + m, *terms3 = terms + m, *base = terms3 + m;
    VD *qb = base + m, *dx = qb + m, *dscratch = dx + m;  /* the drive's terms */
    VD *x1 = q2, *x2 = v2;  /* the folded PI drive's sums' terms */
    for (int i = 0; i < m; i++) q[i] = vp[i] = e1x[i] = e2x[i] = zero;
    const VD top0 = L.w_old;  /* the top speed at t = 0 */
    VD torque2 = zero, torque3 = L.t_old, w2, w3 = top0, motor = zero;
    VD kicked = zero;  /* the T3 still to be taken from vp (none at the start) */
    SUFFIX(last_solve) last = {top0, top0, zero, BCAST(1.0)};
    VL alive = EQ(zero, zero), stuck = ~alive;
    int64_t k = 1;
    int mud = 0;  /* distributed (mud damping) terms: a non-zero modal matrix or force */
    if (extra)
        for (int i = 0; i < m * m && !mud; i++)
            mud = A->extra_damping[i] != 0.0 || (i < m && A->extra_force[i] != 0.0);

    for (int64_t n = 0; n < A->n_steps && ANY(alive); n++) {
        /* stage 2: explicit part to gamma dt, then the implicit bit torque */
        VD hyst = SEL(L.hyst_on, L.g1 * SUFFIX(vtanh)(L.g2 * L.a_hyst), zero);
        VD wb, fac2 = SUFFIX(factor_at)(A, L.factor, (n + gamma) * dt);
        VD fac3 = SUFFIX(factor_at)(A, L.factor, (n + 1) * dt);
        if (!extra) {
            /* the end-of-step states are linear in T2: vp = base + cv T2, q = qb + cq T2 */
            for (int i = 0; i < m; i++) v[i] = FMA(-L.kick[i], kicked, vp[i]);
            if (n == 0 && pi) {
                alpha2 = SUFFIX(pi_end_sums)(&L, q, vp, terms, x1, x2, m, top_speed, &X1, &X2);
            } else if (n == 0) {
                for (int i = 0; i < m; i++) terms[i] = FMA(L.c1[i], vp[i], L.c2[i] * q[i]);
                VD sum = SUFFIX(sum)(terms, m);
                alpha2 = measured ? SUFFIX(measured_alpha2)(&L, A, sum, 0) : top_speed + sum;
            }
            wb = alpha2 + beta2 * kicked;
            VD wbe = n == 0 ? (wb - cg * (one - L.mu2) * torque3) * L.inv2 : SEL(alive, p2 - slope2 * w3, zero);
            VD alpha3;
            if (pi) {  /* the drive's torques folded in */
                VD tm1, a2;
                SUFFIX(pi_stage_torques)(&L, X1, X2, kicked, &tm1, &a2);
                alpha3 = SUFFIX(pi_stage2)(&L, kicked, tm1, a2, vp, q, base, qb, m, top_speed);
            } else if (measured) {
                VD tm1 = BCAST(-SUFFIX(top_accel_at)(A, n * dt));
                VD a2 = BCAST(-SUFFIX(top_accel_at)(A, (n + gamma) * dt));
                alpha3 = SUFFIX(drive_stage2)(&L, kicked, tm1, a2, vp, q, base, qb, m,
                                              BCAST(SUFFIX(top_at)(A, (n + 1) * dt)));
            } else {
                for (int i = 0; i < m; i++) {  /* the explicit stages, folded per mode */
                    base[i] = FMA(L.bq[i], q[i], L.bv[i] * v[i]);
                    qb[i] = FMA(L.qq[i], q[i], L.qv[i] * v[i]);
                    terms3[i] = L.phi[i] * base[i];
                }
                alpha3 = top_speed + SUFFIX(sum)(terms3, m);
            }
            VD p3 = (alpha3 + k3 * wb) * L.inv3;
            torque2 = SUFFIX(stage)(wb, wbe, cg, inv_cg, L.mu2, L.inv2, hyst, fac2, L.a0, L.a1,
                                    L.a2, L.a3, L.t_static, &stuck, alive, &w2, &last);
            wb = alpha3 + beta3 * torque2;
            wbe3 = SEL(alive, p3 - slope3 * w2, zero);
            if (pi) {  /* for the next step */
                alpha2 = SUFFIX(pi_stage3)(&L, L.pi_alpha2_t0, torque2, base, qb, vp, q, m, top_speed, &X1, &X2);
            } else {
                for (int i = 0; i < m; i++) {
                    vp[i] = FMA(L.cv[i], torque2, base[i]);
                    q[i] = FMA(L.cq[i], torque2, qb[i]);
                    terms[i] = FMA(L.c1[i], vp[i], L.c2[i] * q[i]);
                }
                VD sum = SUFFIX(sum)(terms, m);  /* for the next step */
                alpha2 = measured ? SUFFIX(measured_alpha2)(&L, A, sum, n + 1) : top_speed + sum;
            }
        } else {  /* mud damping (a drive, if with it, too): the modes coupled; sum wb directly */
            const int drive = (int)A->drive;
            for (int i = 0; i < m; i++) v[i] = vp[i] - L.kick[i] * kicked;
            SUFFIX(extra_terms)(A, e1x, v, L.escale, mud);
            if (drive) SUFFIX(drive_terms)(A, &L, dx, q, v, dscratch, n * dt, &motor);
            for (int i = 0; i < m; i++) {
                e1v[i] = -L.om2[i] * q[i] - L.txo[i] * v[i] - e1x[i];
                if (drive) e1v[i] = e1v[i] - dx[i];
                q2[i] = q[i] + gdt * v[i];
                v2[i] = v[i] + gdt * e1v[i];
                terms[i] = L.phi[i] * v2[i];
            }
            wb = BCAST(SUFFIX(top_at)(A, (n + gamma) * dt)) + SUFFIX(sum)(terms, m);
            torque2 = SUFFIX(stage)(wb, (wb - cg * (one - L.mu2) * torque3) * L.inv2, cg, inv_cg,
                                    L.mu2, L.inv2, hyst, fac2, L.a0, L.a1, L.a2, L.a3, L.t_static,
                                    &stuck, alive, &w2, &last);
            for (int i = 0; i < m; i++) v2[i] = v2[i] - L.kick[i] * torque2;
            SUFFIX(extra_terms)(A, e2x, v2, L.escale, mud);
            if (drive) SUFFIX(drive_terms)(A, &L, dx, q2, v2, dscratch, (n + gamma) * dt, &motor);
            for (int i = 0; i < m; i++) {
                VD e2v = -L.om2[i] * q2[i] - L.txo[i] * v2[i] - e2x[i];
                if (drive) e2v = e2v - dx[i];
                q[i] = q[i] + (dt_delta * v[i] + dt_rest * v2[i]);
                vp[i] = (v[i] + (dt_delta * e1v[i] + dt_rest * e2v)) - L.kick3[i] * torque2;
                terms[i] = L.phi[i] * vp[i];
            }
            wb = BCAST(SUFFIX(top_at)(A, (n + 1) * dt)) + SUFFIX(sum)(terms, m);
            wbe3 = (wb - cg * (one - L.mu3) * torque2) * L.inv3;
        }
        /* stage 3 (end of step): the implicit bit torque */
        torque3 = SUFFIX(stage)(wb, wbe3, cg, inv_cg, L.mu3, L.inv3, hyst, fac3, L.a0, L.a1, L.a2,
                                L.a3, L.t_static, &stuck, alive, &w3, &last);
        p2 = (alpha2 + k2 * wb) * L.inv2;  /* next step's wbe2 = p2 - q2 w3 (unused with extra terms) */
        /* static friction: a bit slowing to (nearly) rest is held there while the holding
         * torque stays below T_s; it breaks away when the string's torque exceeds T_s */
        stuck |= alive & L.static_lane & LT(VABS(w3), BCAST(1e-3));
        for (int i = 0; i < m; i++) terms[i] = L.top_row[i] * q[i];
        VD top_acc = L.top_bit * torque3 + SUFFIX(sum)(terms, m);
        VD speed_new = L.speed_new;
        /* a PI drive's top speed and torque at the end of the step, where this step or the
         * next holds an output sample (record interpolates between the two); folded, at
         * every step (the values groups.h computes where they are due) */
        const int wanted = k < A->n_out && k * A->out_dt <= ((n + 1) * dt + dt) * (1.0 + 1e-12);
        if (pi && !extra) {
            speed_new = SUFFIX(pi_top_end)(&L, q, vp, v, torque3, m, top_speed, &top_acc);
        } else if (A->drive == 1 && wanted) {
            for (int i = 0; i < m; i++) v[i] = vp[i] - L.kick[i] * torque3;
            for (int i = 0; i < m; i++) terms[i] = L.dphi[i] * v[i];
            speed_new = top_speed + SUFFIX(sum)(terms, m);
            SUFFIX(drive_terms)(A, &L, dx, q, v, dscratch, (n + 1) * dt, &top_acc);
        } else if (A->drive == 2) {
            speed_new = BCAST(SUFFIX(top_at)(A, (n + 1) * dt));
        }
        L.speed_new = speed_new;
        VL bad = SUFFIX(record)(A, &L, n, &k, &alive, w3, torque3, top_acc);
        if (ANY(bad)) SUFFIX(restart)(bad, m, &torque3, q, vp, &last);
        kicked = torque3;
    }
    aligned_free_(scratch);
    SUFFIX(lanes_free)(&L);
}
