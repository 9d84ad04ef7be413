/* One block of W realizations (lanes), integrated over all steps with its state in L1.
 * Included once per lane width; needs VD (W doubles), VL (W int64 masks), W, SUFFIX and the
 * helpers LANE, LT, LE, GT, EQ (masks of -1/0), SEL, ANY, VABS, AS_VD, AS_VL, BCAST, BCASTL.
 * Every lane runs the same IEEE operations whatever W is, so a realization's bits do not
 * depend on the block it is in (no FMA contraction: -ffp-contract=off). */


static inline __attribute__((always_inline)) VD SUFFIX(vmin)(VD a, VD b) { return SEL(LT(a, b), a, b); }
static inline __attribute__((always_inline)) VD SUFFIX(vmax)(VD a, VD b) { return SEL(GT(a, b), a, b); }

/* exp(x) for |x| <= 40: x = k ln2 + r, |r| <= ln2/2, Taylor to degree 13 (truncation below
 * 1e-17 relative) evaluated by Estrin's scheme (short latency), 2^k by the exponent bits. */
static inline __attribute__((always_inline)) VD SUFFIX(vexp)(VD x)
{
    const VD shift = BCAST(6755399441055744.0); /* 1.5 * 2^52: adding it rounds to integer */
    VD y = x * BCAST(1.4426950408889634) + shift;
    VD kf = y - shift;
    VD r = (x - kf * BCAST(6.93147180369123816490e-01)) - kf * BCAST(1.90821492927058770002e-10);
    VD r2 = r * r, r4 = r2 * r2, r8 = r4 * r4;
    VD q0 = BCAST(1.0) + r;
    VD q1 = BCAST(1.0 / 2.0) + BCAST(1.0 / 6.0) * r;
    VD q2 = BCAST(1.0 / 24.0) + BCAST(1.0 / 120.0) * r;
    VD q3 = BCAST(1.0 / 720.0) + BCAST(1.0 / 5040.0) * r;
    VD q4 = BCAST(1.0 / 40320.0) + BCAST(1.0 / 362880.0) * r;
    VD q5 = BCAST(1.0 / 3628800.0) + BCAST(1.0 / 39916800.0) * r;
    VD q6 = BCAST(1.0 / 479001600.0) + BCAST(1.0 / 6227020800.0) * r;
    VD u0 = (q0 + q1 * r2) + (q2 + q3 * r2) * r4;
    VD u1 = (q4 + q5 * r2) + q6 * r4;
    VL bits = (AS_VL(y) - AS_VL(shift) + BCASTL(1023)) << 52;  /* k sits in y's low bits */
    return (u0 + u1 * r8) * AS_VD(bits);
}

#define SATURATED 19.0 /* tanh(19) == 1.0 in double precision */

/* tanh through one exp: 1 - 2 / (exp(2x) + 1), +-1 beyond +-19. */
static inline __attribute__((always_inline)) VD SUFFIX(vtanh)(VD x)
{
    VD xc = SUFFIX(vmin)(SUFFIX(vmax)(x, BCAST(-SATURATED)), BCAST(SATURATED));
    VD t = BCAST(1.0) - BCAST(2.0) / (SUFFIX(vexp)(BCAST(2.0) * xc) + BCAST(1.0));
    t = SEL(GT(x, BCAST(SATURATED)), BCAST(1.0), t);
    return SEL(LT(x, BCAST(-SATURATED)), BCAST(-1.0), t);
}

/* f(w) = tanh(a1 w) + a2 w / (1 + a3 w^2) (only at the start of a run) */
static inline __attribute__((always_inline)) VD SUFFIX(friction)(VD w, VD a1, VD a2, VD a3)
{
    return SUFFIX(vtanh)(a1 * w) + a2 * w / (BCAST(1.0) + a3 * w * w);
}

/* Root of g(w) = w - wb + c f(w) = 0 (c >= 0), bracketed by 0 and wb: safeguarded Newton; a
 * lane that has converged is frozen while the others go on.
 * One division an iteration: with E = exp(2 a1 w), P = E + 1 and D = 1 + a3 w^2, tanh = (E-1)/P
 * and tanh' = 4 a1 E / P^2, so N = g P D and M = g' P^2 D^2 are polynomials and the Newton
 * step is g / g' = N P D / M (P, D > 0: N and M have the signs of g and g'). Where tanh is
 * saturated (|a1 w| > 19) it is +-1 with zero slope: P = 1, "E - 1" = +-1, "4 a1 E" = 0. */
static inline __attribute__((always_inline)) VD SUFFIX(solve)(VD wb, VD c, VD guess, VD a1, VD a2, VD a3)
{
    const VD zero = BCAST(0.0), one = BCAST(1.0);
    VL trivial = EQ(wb, zero) | EQ(c, zero);
    VL positive = GT(wb, zero);
    VD lo = SEL(positive, zero, wb), hi = SEL(positive, wb, zero);
    VD w = SUFFIX(vmin)(SUFFIX(vmax)(guess, lo), hi);
    VD result = wb;
    VL active = ~trivial;
    for (int it = 0; it < 80 && ANY(active); it++) {
        VD x = a1 * w;
        VL sat = GT(VABS(x), BCAST(SATURATED));
        VD p = one, tp = SEL(GT(x, zero), one, BCAST(-1.0)), dtp2 = zero;
        if (ANY(~sat)) {
            VD xc = SUFFIX(vmin)(SUFFIX(vmax)(x, BCAST(-SATURATED)), BCAST(SATURATED));
            VD e = SUFFIX(vexp)(BCAST(2.0) * xc);
            p = SEL(sat, one, e + one);
            tp = SEL(sat, tp, e - one);
            dtp2 = SEL(sat, zero, BCAST(4.0) * a1 * e);
        }
        VD w2a3 = a3 * w * w;
        VD d = one + w2a3;
        VD pd = p * d;
        VD num = (w - wb) * pd + c * (tp * d + a2 * w * p);
        VD den = pd * pd + c * (dtp2 * (d * d) + a2 * (one - w2a3) * (p * p));
        VL root = active & EQ(num, zero);
        result = SEL(root, w, result);
        active &= ~root;
        VL above = GT(num, zero);
        hi = SEL(active & above, w, hi);
        lo = SEL(active & ~above, w, lo);
        VD mid = BCAST(0.5) * (lo + hi);
        VD wn = SEL(GT(den, zero), w - num * (pd / den), mid);
        /* Newton's error after a step s is about |g''/(2 g')| s^2: near zero speed tanh's
         * curvature makes |g''/g'| up to ~a1 ~ 1e4, so stop at |s| < 1e-11; where tanh is
         * saturated g' ~ 1 and |g''| < 1, and |s| < 1e-7 leaves an error below 1e-14. */
        VD tol = SEL(sat, BCAST(1e-7), BCAST(1e-11));
        VL done = active & LE(VABS(wn - w), tol * (one + VABS(wn)));
        result = SEL(done, wn, result);
        active &= ~done;
        VL inside = LT(lo, wn) & LT(wn, hi);
        w = SEL(active, SEL(inside, wn, mid), w);
    }
    return SEL(active, w, result);
}

/* One implicit stage: w = wb - cg T with T = (1 - mu) T_prev + mu T_law(w) (frictional memory;
 * mu = 1 without), T_law = a0 H factor f(w) + visc w, inv = 1 / (1 + cg mu visc); a lane held
 * by static friction stays at rest with the holding torque wb / cg. */
static inline __attribute__((always_inline)) VD SUFFIX(stage)(VD wb, VD cg, VD inv_cg, VD mu, VD inv, VD tprev, VD tguess, VD hyst, VD fac,
                                VD a0, VD a1, VD a2, VD a3, VD t_static, VL *stuck, VL alive, VD *w_out)
{
    const VD zero = BCAST(0.0), one = BCAST(1.0);
    VD shifted = wb - cg * (one - mu) * tprev;
    VD sgn = SEL(GT(shifted, zero), one, SEL(LT(shifted, zero), BCAST(-1.0), zero));
    VD h = one + sgn * hyst;
    h = SEL(GT(h, zero), h, zero) * fac;
    VD amp = a0 * h;
    VL hold = *stuck & LE(VABS(wb), cg * t_static);
    *stuck = hold;
    VD wbe = shifted * inv;
    VD w = SUFFIX(solve)(wbe, cg * mu * amp * inv, wbe - cg * tguess, a1, a2, a3);
    VD torque = (wb - w) * inv_cg;
    torque = SEL(hold, wb * inv_cg, torque);
    w = SEL(hold, zero, w);
    *w_out = w;
    return SEL(alive, torque, zero);
}

static inline __attribute__((always_inline)) void SUFFIX(extra_terms)(const kernel_args *A, VD *out, const VD *v, VD scale)
{
    const int m = A->m;
    for (int i = 0; i < m; i++) {
        VD acc = BCAST(A->extra_force[i]);
        for (int j = 0; j < m; j++)
            acc = acc + BCAST(A->extra_damping[i * m + j]) * v[j];
        out[i] = acc * scale;
    }
}

/* the torque factor at time t, linear between samples and held after the last; ``lanes`` is
 * the block's factor series transposed to (n_factor, W), so a lookup is two vector loads */
static inline __attribute__((always_inline)) VD SUFFIX(factor_at)(const kernel_args *A, const VD *lanes, double t)
{
    const int nf = A->n_factor;
    if (nf == 1) return lanes[0];
    double x = t / A->factor_dt;
    int j = (int)x;
    if (j >= nf - 1) return lanes[nf - 1];
    VD theta = BCAST(x - j);
    return lanes[j] + theta * (lanes[j + 1] - lanes[j]);
}

#define LOAD(dst, src) for (int l = 0; l < W; l++) LANE(dst, l) = (src)[ridx[l]]

/* sum of x[0..m) in a fixed order (four running sums, then pairs): short latency, and the
 * same order whatever W */
static inline __attribute__((always_inline)) VD SUFFIX(sum)(const VD *x, int m)
{
    VD s0 = BCAST(0.0), s1 = s0, s2 = s0, s3 = s0;
    int i = 0;
    for (; i + 3 < m; i += 4) {
        s0 = s0 + x[i]; s1 = s1 + x[i + 1]; s2 = s2 + x[i + 2]; s3 = s3 + x[i + 3];
    }
    if (i < m) s0 = s0 + x[i];
    if (i + 1 < m) s1 = s1 + x[i + 1];
    if (i + 2 < m) s2 = s2 + x[i + 2];
    return (s0 + s1) + (s2 + s3);
}

/* The bit speeds that enter the two implicit stages are linear in the torque of the stage
 * before: wb2 = alpha2 + beta2 T3(previous step), wb3 = alpha3 + beta3 T2, with constant
 * betas. The alphas are computed from the states before that torque is known, so the chain
 * from one Newton solve to the next is a multiply-add long, and the modal updates overlap
 * with the solves. (With mud damping the extra terms enter too: there wb is summed directly.) */
static void SUFFIX(block)(const kernel_args *A, int r0)
{
    const int m = A->m, n_out = A->n_out, extra = A->has_extra;
    const double dt = A->dt, gamma = A->gamma, delta = A->delta, out_dt = A->out_dt;
    const VD zero = BCAST(0.0), one = BCAST(1.0), top_speed = BCAST(A->top_speed);
    int n_valid = A->n_real - r0 < W ? A->n_real - r0 : W;
    int ridx[W];
    for (int l = 0; l < W; l++) ridx[l] = r0 + (l < n_valid ? l : n_valid - 1);

    VD a0, a1, a2, a3, g1, g2, visc, ratio, tau, escale;
    LOAD(a0, A->a0); LOAD(a1, A->a1); LOAD(a2, A->a2); LOAD(a3, A->a3);
    LOAD(g1, A->g1); LOAD(g2, A->g2); LOAD(visc, A->visc); LOAD(ratio, A->static_ratio);
    LOAD(tau, A->tau); LOAD(escale, A->extra_scale);

    const double gdt_s = gamma * dt;
    double om2[m], txo[m], phi[m], top_row[m], kick[m], kick3[m], c1[m], c2[m], cv[m], cq[m];
    double bq[m], bv[m], qq[m], qv[m];
    double bit_compliance = 0.0, beta2_s = 0.0, beta3_s = 0.0;
    for (int i = 0; i < m; i++) {
        phi[i] = A->phi[i];
        top_row[i] = A->top_row[i];
        om2[i] = A->omega[i] * A->omega[i];
        txo[i] = 2.0 * A->damping_ratio[i] * A->omega[i];
        kick[i] = gdt_s * phi[i];                 /* v -= kick T after a stage */
        kick3[i] = dt * (1.0 - gamma) * phi[i];   /* T2's share in the end-of-step velocity */
        c1[i] = phi[i] * (1.0 - gdt_s * txo[i]);  /* wb2 = Omega + sum c1 v + c2 q */
        c2[i] = -phi[i] * (gdt_s * om2[i]);
        bit_compliance += phi[i] * phi[i];
        beta2_s -= kick[i] * c1[i];
        /* without extra terms the explicit part of a step is linear in (q, v) per mode:
         * e1 = -om2 q - txo v, q2 = q + gdt v, v2 = v + gdt e1, e2 = -om2 q2 - txo v2,
         * base = v + dt (delta e1 + (1 - delta) e2) = bq q + bv v,
         * qb = q + dt (delta v + (1 - delta) v2) = qq q + qv v */
        {
            const double dd = dt * delta, dr = dt * (1.0 - delta);
            const double e1q = -om2[i], e1v_ = -txo[i];
            const double v2q = gdt_s * e1q, v2v = 1.0 + gdt_s * e1v_;
            const double e2q = -om2[i] * 1.0 - txo[i] * v2q, e2v_ = -om2[i] * gdt_s - txo[i] * v2v;
            bq[i] = dd * e1q + dr * e2q;
            bv[i] = 1.0 + dd * e1v_ + dr * e2v_;
            qq[i] = 1.0 + dr * v2q;
            qv[i] = dd + dr * v2v;
        }
        cv[i] = dt * (1.0 - delta) * txo[i] * kick[i] - kick3[i];
        cq[i] = -dt * (1.0 - delta) * kick[i];
        beta3_s += phi[i] * cv[i];
    }
    const VD dt_delta = BCAST(dt * delta), dt_rest = BCAST(dt * (1.0 - delta));
    const VD cg = BCAST(gamma * dt * bit_compliance), gdt = BCAST(gdt_s);
    const VD inv_cg = BCAST(1.0 / (gamma * dt * bit_compliance));
    const VD beta2 = BCAST(beta2_s), beta3 = BCAST(beta3_s);

    VD t_static;  /* static torque: ratio x the law's peak a0 (1 + a2 / (2 sqrt(a3))) */
    for (int l = 0; l < W; l++) {
        double p = LANE(a3, l) > 0.0 ? LANE(a2, l) / (2.0 * sqrt(LANE(a3, l))) : 0.0;
        LANE(t_static, l) = LANE(ratio, l) * (LANE(a0, l) * (1.0 + p));
    }
    VL static_lane = GT(ratio, one);
    VD mu2 = gdt / (tau + gdt), mu3 = (BCAST(dt) - gdt) / (tau + BCAST(dt) - gdt);
    VD inv2 = one / (one + cg * mu2 * visc), inv3 = one / (one + cg * mu3 * visc);

    /* vp: the velocities before the last stage's kick (v = vp - kick T3) */
    VD q[m], vp[m], v[m], q2[m], v2[m], e1v[m], e1x[m], e2x[m], terms[m], terms3[m], base[m], qb[m];
    for (int i = 0; i < m; i++) q[i] = vp[i] = e1x[i] = e2x[i] = zero;

    VD *factor = aligned_alloc(sizeof(VD), sizeof(VD) * (size_t)A->n_factor);  /* (n_factor, W) */
    if (factor == NULL) {
        for (int l = 0; l < n_valid; l++) A->status[r0 + l] = 1;
        return;
    }
    for (int j = 0; j < A->n_factor; j++)
        for (int l = 0; l < W; l++) LANE(factor[j], l) = A->factor[(long)ridx[l] * A->n_factor + j];
    VD fac0 = SUFFIX(factor_at)(A, factor, 0.0);
    VD f0 = SUFFIX(friction)(top_speed, a1, a2, a3);
    VD t_old = a0 * fac0 * f0 + visc * top_speed;
    VD top_old = BCAST(A->top_bit) * t_old, w_old = top_speed, a_old = zero;
    VD torque2 = zero, torque3 = t_old, w2, w3;
    VD kicked = zero;  /* the T3 still to be taken from vp (none at the start) */
    VL alive = EQ(zero, zero), stuck = ~alive;
    VL hyst_on = ~EQ(g1, zero);
    for (int l = 0; l < n_valid; l++) {
        long o = (long)(r0 + l) * n_out;
        A->out_speed[o] = A->top_speed;
        A->out_torque[o] = LANE(t_old, l);
        A->out_acc[o] = 0.0;
        A->out_top[o] = LANE(top_old, l);
    }
    int k = 1;

    for (int n = 0; n < A->n_steps; n++) {
        /* stage 2: explicit part to gamma dt, then the implicit bit torque */
        VD hyst = SEL(hyst_on, g1 * SUFFIX(vtanh)(g2 * a_old), zero);
        VD wb, fac2 = SUFFIX(factor_at)(A, factor, (n + gamma) * dt);
        VD fac3 = SUFFIX(factor_at)(A, factor, (n + 1) * dt);
        if (!extra) {
            /* the end-of-step states are linear in T2: vp = base + cv T2, q = qb + cq T2 */
            for (int i = 0; i < m; i++) {
                v[i] = vp[i] - BCAST(kick[i]) * kicked;
                terms[i] = BCAST(c1[i]) * vp[i] + BCAST(c2[i]) * q[i];
            }
            wb = (top_speed + SUFFIX(sum)(terms, m)) + beta2 * kicked;
            for (int i = 0; i < m; i++) {  /* the explicit stages, folded per mode */
                base[i] = BCAST(bq[i]) * q[i] + BCAST(bv[i]) * v[i];
                qb[i] = BCAST(qq[i]) * q[i] + BCAST(qv[i]) * v[i];
                terms3[i] = BCAST(phi[i]) * base[i];
            }
            torque2 = SUFFIX(stage)(wb, cg, inv_cg, mu2, inv2, torque3, torque3, hyst, fac2, a0, a1,
                                    a2, a3, t_static, &stuck, alive, &w2);
            wb = (top_speed + SUFFIX(sum)(terms3, m)) + beta3 * torque2;
            for (int i = 0; i < m; i++) {
                vp[i] = base[i] + BCAST(cv[i]) * torque2;
                q[i] = qb[i] + BCAST(cq[i]) * torque2;
            }
        } else {  /* mud damping: a full damping matrix couples the modes; sum wb directly */
            for (int i = 0; i < m; i++) v[i] = vp[i] - BCAST(kick[i]) * kicked;
            SUFFIX(extra_terms)(A, e1x, v, escale);
            for (int i = 0; i < m; i++) {
                e1v[i] = BCAST(-om2[i]) * q[i] - BCAST(txo[i]) * v[i] - e1x[i];
                q2[i] = q[i] + gdt * v[i];
                v2[i] = v[i] + gdt * e1v[i];
                terms[i] = BCAST(phi[i]) * v2[i];
            }
            wb = top_speed + SUFFIX(sum)(terms, m);
            torque2 = SUFFIX(stage)(wb, cg, inv_cg, mu2, inv2, torque3, torque3, hyst, fac2, a0, a1,
                                    a2, a3, t_static, &stuck, alive, &w2);
            for (int i = 0; i < m; i++) v2[i] = v2[i] - BCAST(kick[i]) * torque2;
            SUFFIX(extra_terms)(A, e2x, v2, escale);
            for (int i = 0; i < m; i++) {
                VD e2v = BCAST(-om2[i]) * q2[i] - BCAST(txo[i]) * v2[i] - e2x[i];
                q[i] = q[i] + (dt_delta * v[i] + dt_rest * v2[i]);
                vp[i] = (v[i] + (dt_delta * e1v[i] + dt_rest * e2v)) - BCAST(kick3[i]) * torque2;
                terms[i] = BCAST(phi[i]) * vp[i];
            }
            wb = top_speed + SUFFIX(sum)(terms, m);
        }
        /* stage 3 (end of step): the implicit bit torque */
        torque3 = SUFFIX(stage)(wb, cg, inv_cg, mu3, inv3, torque2, torque2, hyst, fac3, a0, a1, a2,
                                a3, t_static, &stuck, alive, &w3);
        /* static friction: a bit slowing to (nearly) rest is held there while the holding
         * torque stays below T_s; it breaks away when the string's torque exceeds T_s */
        stuck |= alive & static_lane & LT(VABS(w3), BCAST(1e-3));
        for (int i = 0; i < m; i++) terms[i] = BCAST(top_row[i]) * q[i];
        VD top_acc = BCAST(A->top_bit) * torque3 + SUFFIX(sum)(terms, m);
        /* bookkeeping: divergence check, interpolated output on the regular grid */
        double t_new = (n + 1) * dt;
        int write = k < n_out && k * out_dt <= t_new * (1.0 + 1e-12);
        VD a_new = (w3 - w_old) / BCAST(dt);
        VL finite = LE(VABS(a_new), BCAST(1.79769313486231570e308));
        VL bad = alive & ~(LE(VABS(w3), BCAST(A->speed_limit)) & finite);
        if (ANY(bad)) {
            for (int l = 0; l < n_valid; l++)
                if (LANE(bad, l)) A->status[r0 + l] = 1;
            alive &= ~bad;
            torque3 = SEL(bad, zero, torque3);
            for (int i = 0; i < m; i++) {
                q[i] = SEL(bad, zero, q[i]);
                vp[i] = SEL(bad, zero, vp[i]);
            }
        }
        if (write) {
            for (int l = 0; l < n_valid; l++) {
                if (!LANE(alive, l)) continue;
                long o = (long)(r0 + l) * n_out;
                for (int kk = k; kk < n_out && kk * out_dt <= t_new * (1.0 + 1e-12); kk++) {
                    double theta = (kk * out_dt - n * dt) / dt;
                    A->out_speed[o + kk] = LANE(w_old, l) + theta * (LANE(w3, l) - LANE(w_old, l));
                    A->out_torque[o + kk] = LANE(t_old, l) + theta * (LANE(torque3, l) - LANE(t_old, l));
                    A->out_acc[o + kk] = LANE(a_old, l) + theta * (LANE(a_new, l) - LANE(a_old, l));
                    A->out_top[o + kk] = LANE(top_old, l) + theta * (LANE(top_acc, l) - LANE(top_old, l));
                }
            }
            while (k < n_out && k * out_dt <= t_new * (1.0 + 1e-12)) k++;
        }
        kicked = torque3;
        w_old = SEL(alive, w3, w_old);
        t_old = SEL(alive, torque3, t_old);
        a_old = SEL(alive, a_new, a_old);
        top_old = SEL(alive, top_acc, top_old);
    }
    free(factor);
}
#undef LOAD
