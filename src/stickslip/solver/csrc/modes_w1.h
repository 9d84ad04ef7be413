/* One realization with its modes held four to a vector (VD4), for the runs without mud
 * damping (the stiff drive, or a top drive folded in): the per-mode updates of lanes.h's
 * block with the same IEEE operations in the same order (sums included: sum_modes below is
 * lanes.h's sum), four modes an instruction.
 * Padded modes have zero coefficients, so their states stay +0.0 and add nothing.
 * Needs lanes.h included with W = 1 before. */

ALWAYS double sum_modes(const VD4 *x, int blocks)
{
    VD4 y = x[0];
    for (int b = 1; b < blocks; b++) y = y + x[b];
    return (y[0] + y[2]) + (y[1] + y[3]);
}

/* the total of four partial sums, as sum_modes's */
ALWAYS double total_w4(VD4 y) { return (y[0] + y[2]) + (y[1] + y[3]); }

/* lanes.h's dot: the products' sum in sum_modes's order (padded products are +0.0) */
ALWAYS double dot_modes(const VD4 *a, const VD4 *b, int blocks)
{
    VD4 y = a[0] * b[0];
    for (int k = 1; k < blocks; k++) y = y + a[k] * b[k];
    return (y[0] + y[2]) + (y[1] + y[3]);
}

/* a PI drive's modal rows, four modes a vector (lanes_t_w1's, padded with zeros) */
typedef struct { VD4 *x1_vp, *x1_q, *x2_vp, *x2_q, *psi_d1, *dr_psi, *drg_psi, *psi, *cv, *c1, *c2; } pi_rows4;

/* lanes.h's pi_top_end on four modes a vector */
ALWAYS double pi_top_end_v4(const lanes_t_w1 *L, const pi_rows4 *P, const VD4 *kick, const VD4 *q,
                            const VD4 *vp, VD4 *v, double torque3, int nb, double top_speed,
                            double *motor)
{
    const VD4 torque3_4 = bcast_w4(torque3);
    for (int b = 0; b < nb; b++) v[b] = fma_w4(-kick[b], torque3_4, vp[b]);
    double psi_v = dot_modes(P->psi, v, nb);
    *motor = pi_torque_w1(L, psi_v, dot_modes(P->psi, q, nb));
    return top_speed + psi_v;
}

static void block_w1v(const kernel_args *A, const modal_coefs *Cs, int64_t r0)
{
    const modal_coefs *C = Cs + (A->modal_per_real ? r0 : 0);  /* this realization's modes */
    const int nb = C->padded / 4;
    const double dt = A->dt, gamma = A->gamma, top_speed = A->top_speed;
    lanes_t_w1 L;
    if (lanes_init_w1(A, Cs, r0, &L) != 0) return;
    const double cg = C->cg, inv_cg = 1.0 / C->cg, beta2 = L.beta2, beta3 = L.beta3;
    const int pi = A->drive == 1, measured = A->drive == 2;  /* folded: lanes.h's drive_fold_init */
    /* wbe of the next stage, affine in this stage's root: see lanes.h's block */
    const VD4 *kick = (const VD4 *)C->kick, *c1 = (const VD4 *)C->c1, *c2 = (const VD4 *)C->c2;
    const VD4 *bq = (const VD4 *)C->bq, *bv = (const VD4 *)C->bv, *qq = (const VD4 *)C->qq;
    const VD4 *qv = (const VD4 *)C->qv, *phi = (const VD4 *)C->phi, *cv = (const VD4 *)C->cv;
    const VD4 *cq = (const VD4 *)C->cq, *top_row = (const VD4 *)C->top_row;
    VD4 *scratch = aligned_malloc_(sizeof(VD4), sizeof(VD4) * (A->drive ? 20 : 7) * (size_t)nb);
    if (scratch == NULL) {
        A->status[r0] = 1;
        lanes_free_w1(&L);
        return;
    }
    VD4 *q = scratch, *vp = q + nb, *v = vp + nb, *terms = v + nb, *terms3 = terms + nb;
    VD4 *base = terms3 + nb, *qb = base + nb;
    for (int b = 0; b < nb; b++) q[b] = vp[b] = bcast_w4(0.0);
    pi_rows4 P;
    VD4 *x1 = qb + nb, *x2 = x1 + nb;  /* a PI drive's sums' terms */
    double X1 = 0.0, X2 = 0.0;
    if (A->drive) {
        VD4 **rows[] = {&P.x1_vp, &P.x1_q, &P.x2_vp, &P.x2_q, &P.psi_d1, &P.dr_psi, &P.drg_psi,
                        &P.psi, &P.cv, &P.c1, &P.c2};
        const double *from[] = {L.x1_vp, L.x1_q, L.x2_vp, L.x2_q, L.psi_d1, L.dr_psi, L.drg_psi,
                                L.dphi, L.cv, L.c1, L.c2};
        for (int f = 0; f < 11; f++) {
            *rows[f] = x2 + nb * (1 + f);
            double *row = (double *)*rows[f];
            for (int i = 0; i < C->padded; i++) row[i] = i < A->m ? from[f][i] : 0.0;
        }
        cv = P.cv, c1 = P.c1, c2 = P.c2;  /* with the drive's parts (lanes.h's drive_fold_init) */
    }
    double torque2 = 0.0, torque3 = L.t_old, w2, w3 = L.w_old, kicked = 0.0;
    const double k2 = (beta2 - cg * (1.0 - L.mu2)) * inv_cg, k3 = (beta3 - cg * (1.0 - L.mu3)) * inv_cg;
    const double slope2 = k2 * L.inv2, slope3 = k3 * L.inv3;
    double alpha2 = 0.0, p2 = 0.0;
    last_solve_w1 last = {L.w_old, L.w_old, 0.0, 1.0};  /* the top speed at t = 0 */
    long long alive = -1, stuck = 0;
    int64_t k = 1, due_step = next_sample_step(A, 1, 0);
    /* what the steps do not change (steps.h): cg t_static; with a constant torque factor c
     * without H and the guess's ratio (scale * 0 where the last scale is 0: the first solve) */
    const int const_factor = A->n_factor == 1;
    const double cg_ts = cg * L.t_static, fac0 = L.factor[0];
    const double scale2 = cg * L.mu2 * L.a0 * fac0 * L.inv2, scale3 = cg * L.mu3 * L.a0 * fac0 * L.inv3;
    const double ratio2 = scale2 * (1.0 / scale3), ratio3 = scale3 * (1.0 / scale2);
    const double zero2 = scale2 * 0.0, zero3 = scale3 * 0.0;

    for (int64_t n = 0; n < A->n_steps && alive; n++) {
        double hyst = L.hyst_on ? L.g1 * vtanh_w1(L.g2 * L.a_hyst) : 0.0;
        double s2 = scale2, s3 = scale3, fac3 = 0.0;
        if (!const_factor) {
            double fac2 = factor_at_w1(A, L.factor, (n + gamma) * dt);
            fac3 = factor_at_w1(A, L.factor, (n + 1) * dt);
            s2 = cg * L.mu2 * L.a0 * fac2 * L.inv2;
        }
        VD4 kicked4 = bcast_w4(kicked);
        for (int b = 0; b < nb; b++) v[b] = fma_w4(-kick[b], kicked4, vp[b]);
        if (n == 0) {
            for (int b = 0; b < nb; b++) terms[b] = fma_w4(c1[b], vp[b], c2[b] * q[b]);
            double sum = sum_modes(terms, nb);
            alpha2 = measured ? measured_alpha2_w1(&L, A, sum, 0) : top_speed + sum;
            if (pi) {
                for (int b = 0; b < nb; b++) {
                    x1[b] = fma_w4(P.x1_vp[b], vp[b], P.x1_q[b] * q[b]);
                    x2[b] = fma_w4(P.x2_vp[b], vp[b], P.x2_q[b] * q[b]);
                }
                X1 = sum_modes(x1, nb);
                X2 = sum_modes(x2, nb);
                alpha2 = alpha2 + L.pi_alpha2_t0;
            }
        }
        double wb = alpha2 + beta2 * kicked;
        double wbe = n == 0 ? (wb - cg * (1.0 - L.mu2) * torque3) * L.inv2 : (alive ? p2 - slope2 * w3 : 0.0);
        double top3 = top_speed, sum3;
        if (A->drive) {  /* the drive's stage torques (lanes.h's block) */
            double tm1, a2;
            if (pi) {
                pi_stage_torques_w1(&L, X1, X2, kicked, &tm1, &a2);
            } else {
                tm1 = -top_accel_at_w1(A, n * dt);
                a2 = -top_accel_at_w1(A, (n + gamma) * dt);
                top3 = top_at_w1(A, (n + 1) * dt);
            }
            const VD4 tm1_4 = bcast_w4(tm1), a2_4 = bcast_w4(a2);
            VD4 y = bcast_w4(0.0);  /* a PI drive's sum fused (lanes.h's MODE_FUSED) */
            for (int b = 0; b < nb; b++) {
                base[b] = fma_w4(bq[b], q[b], bv[b] * v[b]);
                qb[b] = fma_w4(qq[b], q[b], qv[b] * v[b]);
                base[b] = fma_w4(P.dr_psi[b], a2_4, fma_w4(P.psi_d1[b], tm1_4, base[b]));
                qb[b] = fma_w4(P.drg_psi[b], tm1_4, qb[b]);
                if (pi) y = fma_w4(phi[b], base[b], y);
                else terms3[b] = phi[b] * base[b];
            }
            sum3 = pi ? total_w4(y) : sum_modes(terms3, nb);
        } else {
            for (int b = 0; b < nb; b++) {
                base[b] = fma_w4(bq[b], q[b], bv[b] * v[b]);
                qb[b] = fma_w4(qq[b], q[b], qv[b] * v[b]);
                terms3[b] = phi[b] * base[b];
            }
            sum3 = sum_modes(terms3, nb);
        }
        double alpha3 = top3 + sum3;
        double p3 = (alpha3 + k3 * wb) * L.inv3;
        double r2 = const_factor ? (last.scale == 0.0 ? zero2 : ratio2)
                                 : s2 * (last.scale == 0.0 ? 0.0 : 1.0 / last.scale);
        torque2 = stage_k_w1(wb, wbe, s2, r2, hyst, cg_ts, inv_cg, L.a1, L.a2, L.a3, &stuck, alive,
                             &w2, &last);
        wb = alpha3 + beta3 * torque2;
        double wbe3 = alive ? p3 - slope3 * w2 : 0.0;
        VD4 torque2_4 = bcast_w4(torque2);
        if (pi) {
            VD4 y0 = bcast_w4(0.0), y1 = y0, y2 = y0;  /* fused (lanes.h's MODE_FUSED) */
            for (int b = 0; b < nb; b++) {
                vp[b] = fma_w4(cv[b], torque2_4, base[b]);
                q[b] = fma_w4(cq[b], torque2_4, qb[b]);
                y0 = fma_w4(c1[b], vp[b], fma_w4(c2[b], q[b], y0));
                y1 = fma_w4(P.x1_vp[b], vp[b], fma_w4(P.x1_q[b], q[b], y1));
                y2 = fma_w4(P.x2_vp[b], vp[b], fma_w4(P.x2_q[b], q[b], y2));
            }
            X1 = total_w4(y1);
            X2 = total_w4(y2);
            alpha2 = (top_speed + total_w4(y0)) + L.pi_alpha2_t0;
        } else {
            for (int b = 0; b < nb; b++) {
                vp[b] = fma_w4(cv[b], torque2_4, base[b]);
                q[b] = fma_w4(cq[b], torque2_4, qb[b]);
                terms[b] = fma_w4(c1[b], vp[b], c2[b] * q[b]);
            }
            double sum = sum_modes(terms, nb);
            alpha2 = measured ? measured_alpha2_w1(&L, A, sum, n + 1) : top_speed + sum;
        }
        if (!const_factor) s3 = cg * L.mu3 * L.a0 * fac3 * L.inv3;
        double r3 = const_factor ? (last.scale == 0.0 ? zero3 : ratio3)
                                 : s3 * (last.scale == 0.0 ? 0.0 : 1.0 / last.scale);
        torque3 = stage_k_w1(wb, wbe3, s3, r3, hyst, cg_ts, inv_cg, L.a1, L.a2, L.a3, &stuck, alive,
                             &w3, &last);
        p2 = (alpha2 + k2 * wb) * L.inv2;
        stuck |= alive & L.static_lane & -(long long)(fabs(w3) < 1e-3);
        /* the top torque only where an output sample needs it (this step's or the next's) */
        const int due = n == due_step;
        double top_acc = 0.0;
        if ((due || n + 1 == due_step) && pi) {
            L.speed_new = pi_top_end_v4(&L, &P, kick, q, vp, v, torque3, nb, top_speed, &top_acc);
        } else if (due || n + 1 == due_step) {
            for (int b = 0; b < nb; b++) terms[b] = top_row[b] * q[b];
            top_acc = C->top_bit * torque3 + sum_modes(terms, nb);
            if (measured) L.speed_new = top3;
        }
        if (record_k_w1(A, &L, n, &k, due, &alive, w3, torque3, top_acc))
            break;  /* diverged: nothing more of this realization is written */
        if (due) due_step = next_sample_step(A, k, n + 1);
        kicked = torque3;
    }
    aligned_free_(scratch);
    lanes_free_w1(&L);
}
