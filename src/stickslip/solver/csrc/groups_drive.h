/* G vectors of W lanes stepped together for the runs with a measured top drive (a PI drive runs
 * folded, groups.h): lanes.h's coupled block (its `extra` branch, whose distributed terms are then
 * zero and left out: x - 0 is x) with the Newton solves of the G groups in lockstep, as
 * groups.h does for the folded block. Each group performs the operations of the coupled block
 * in the same order, so a realization's bits are those of one lane.
 * Needs lanes.h included with the same W before, and G defined. */

#define BLOCK_DG CAT(CAT(block_drive_g, G), CAT(_w, W))
#if defined(__clang__)
#define UNROLL_DG _Pragma("unroll")
#elif defined(__GNUC__)
#define UNROLL_DG _Pragma("GCC unroll 8")
#else
#define UNROLL_DG
#endif

static void BLOCK_DG(const kernel_args *A, const modal_coefs *C, int64_t r0)
{
    const int m = (int)A->m;
    const double dt = A->dt, gamma = A->gamma, delta = A->delta;
    const VD zero = BCAST(0.0), one = BCAST(1.0), top_speed = BCAST(A->top_speed);
    const VD gdt = BCAST(gamma * dt), dt_delta = BCAST(dt * delta), dt_rest = BCAST(dt * (1.0 - delta));
    SUFFIX(lanes_t) L[G];
    int failed = 0;
    UNROLL_DG for (int g = 0; g < G; g++) {
        if (SUFFIX(lanes_init)(A, C, r0 + W * g, &L[g]) != 0) {
            failed = 1;
            L[g].factor = NULL;
        }
    }
    VD *scratch = failed ? NULL : aligned_malloc_(sizeof(VD), sizeof(VD) * 10 * (size_t)m * G);
    if (scratch == NULL) {
        for (int64_t r = r0; r < r0 + W * G; r++) A->status[r] = 1;
        UNROLL_DG for (int g = 0; g < G; g++) SUFFIX(lanes_free)(&L[g]);
        return;
    }
    /* per group g: modes [g m, (g + 1) m) of each array */
    VD *Q = scratch, *VP = Q + m * G, *V = VP + m * G, *Q2 = V + m * G, *V2 = Q2 + m * G;
    VD *E1V = V2 + m * G, *TERMS = E1V + m * G, *DX = TERMS + m * G, *DS = DX + m * G;
    VD torque3[G], torque2[G], w2[G], w3[G], kicked[G], hyst[G], fac3[G], motor[G];
    SUFFIX(last_solve) last[G];
    SUFFIX(stage_t) S[G];
    VL alive[G], stuck[G];
    int64_t k[G];
    int live[G];
    UNROLL_DG for (int g = 0; g < G; g++) {
        for (int i = 0; i < m; i++) Q[g * m + i] = VP[g * m + i] = zero;
        torque3[g] = L[g].t_old;
        w3[g] = L[g].w_old;  /* the top speed at t = 0 */
        kicked[g] = zero;
        motor[g] = zero;
        last[g] = (SUFFIX(last_solve)){L[g].w_old, L[g].w_old, zero, one};
        alive[g] = EQ(zero, zero);
        stuck[g] = ~alive[g];
        k[g] = 1;
        live[g] = 1;
    }
    int any_live = 1;

    for (int64_t n = 0; n < A->n_steps && any_live; n++) {
        const VD top2 = BCAST(SUFFIX(top_at)(A, (n + gamma) * dt));
        const VD top3 = BCAST(SUFFIX(top_at)(A, (n + 1) * dt));
        /* stage 2: the explicit stage with the drive's terms, then the solve's begin */
        UNROLL_DG for (int g = 0; g < G; g++) {
            live[g] = ANY(alive[g]);
            if (!live[g]) {
                S[g].newton.active = alive[g];
                continue;
            }
            SUFFIX(lanes_t) *Lg = &L[g];
            VD *q = Q + g * m, *vp = VP + g * m, *v = V + g * m, *q2 = Q2 + g * m, *v2 = V2 + g * m;
            VD *e1v = E1V + g * m, *terms = TERMS + g * m, *dx = DX + g * m, *ds = DS + g * m;
            hyst[g] = SEL(Lg->hyst_on, Lg->g1 * SUFFIX(vtanh)(Lg->g2 * Lg->a_old), zero);
            VD fac2 = SUFFIX(factor_at)(A, Lg->factor, (n + gamma) * dt);
            fac3[g] = SUFFIX(factor_at)(A, Lg->factor, (n + 1) * dt);
            for (int i = 0; i < m; i++) v[i] = vp[i] - Lg->kick[i] * kicked[g];
            SUFFIX(drive_terms)(A, Lg, dx, q, v, ds, n * dt, &motor[g]);
            for (int i = 0; i < m; i++) {
                e1v[i] = (-Lg->om2[i] * q[i] - Lg->txo[i] * v[i]) - dx[i];
                q2[i] = q[i] + gdt * v[i];
                v2[i] = v[i] + gdt * e1v[i];
                terms[i] = Lg->phi[i] * v2[i];
            }
            VD wb = top2 + SUFFIX(sum)(terms, m);
            SUFFIX(stage_begin)(&S[g], wb, (wb - Lg->cg * (one - Lg->mu2) * torque3[g]) * Lg->inv2,
                                Lg->cg, Lg->mu2, Lg->inv2, hyst[g], fac2, Lg->a0, Lg->t_static,
                                &stuck[g], &last[g]);
        }
        SUFFIX(solve_lockstep)(S, L, G);
        /* stage 3: the second explicit stage with T2, the end-of-step states, the solve's begin */
        UNROLL_DG for (int g = 0; g < G; g++) {
            if (!live[g]) continue;
            SUFFIX(lanes_t) *Lg = &L[g];
            VD *q = Q + g * m, *vp = VP + g * m, *v = V + g * m, *q2 = Q2 + g * m, *v2 = V2 + g * m;
            VD *e1v = E1V + g * m, *terms = TERMS + g * m, *dx = DX + g * m, *ds = DS + g * m;
            torque2[g] = SUFFIX(stage_end)(&S[g], Lg->inv_cg, alive[g], &w2[g], &last[g]);
            for (int i = 0; i < m; i++) v2[i] = v2[i] - Lg->kick[i] * torque2[g];
            SUFFIX(drive_terms)(A, Lg, dx, q2, v2, ds, (n + gamma) * dt, &motor[g]);
            for (int i = 0; i < m; i++) {
                VD e2v = (-Lg->om2[i] * q2[i] - Lg->txo[i] * v2[i]) - dx[i];
                q[i] = q[i] + (dt_delta * v[i] + dt_rest * v2[i]);
                vp[i] = (v[i] + (dt_delta * e1v[i] + dt_rest * e2v)) - Lg->kick3[i] * torque2[g];
                terms[i] = Lg->phi[i] * vp[i];
            }
            VD wb = top3 + SUFFIX(sum)(terms, m);
            SUFFIX(stage_begin)(&S[g], wb, (wb - Lg->cg * (one - Lg->mu3) * torque2[g]) * Lg->inv3,
                                Lg->cg, Lg->mu3, Lg->inv3, hyst[g], fac3[g], Lg->a0, Lg->t_static,
                                &stuck[g], &last[g]);
        }
        SUFFIX(solve_lockstep)(S, L, G);
        /* end of step: the drive's outputs, the record, divergence */
        any_live = 0;
        UNROLL_DG for (int g = 0; g < G; g++) {
            if (!live[g]) continue;
            SUFFIX(lanes_t) *Lg = &L[g];
            VD *q = Q + g * m, *vp = VP + g * m, *v = V + g * m, *terms = TERMS + g * m;
            VD *dx = DX + g * m, *ds = DS + g * m;
            torque3[g] = SUFFIX(stage_end)(&S[g], Lg->inv_cg, alive[g], &w3[g], &last[g]);
            stuck[g] |= alive[g] & Lg->static_lane & LT(VABS(w3[g]), BCAST(1e-3));
            for (int i = 0; i < m; i++) terms[i] = Lg->top_row[i] * q[i];
            VD top_acc = Lg->top_bit * torque3[g] + SUFFIX(sum)(terms, m);
            VD speed_new = Lg->speed_new;
            const int wanted = k[g] < A->n_out
                               && k[g] * A->out_dt <= ((n + 1) * dt + dt) * (1.0 + 1e-12);
            if (A->drive == 1 && wanted) {  /* where this step or the next holds a sample */
                for (int i = 0; i < m; i++) v[i] = vp[i] - Lg->kick[i] * torque3[g];
                for (int i = 0; i < m; i++) terms[i] = Lg->dphi[i] * v[i];
                speed_new = top_speed + SUFFIX(sum)(terms, m);
                SUFFIX(drive_terms)(A, Lg, dx, q, v, ds, (n + 1) * dt, &top_acc);
            } else if (A->drive == 2) {
                speed_new = top3;
            }
            Lg->speed_new = speed_new;
            VL bad = SUFFIX(record)(A, Lg, n, &k[g], &alive[g], w3[g], torque3[g], top_acc);
            if (ANY(bad)) SUFFIX(restart)(bad, m, &torque3[g], q, vp, &last[g]);
            kicked[g] = torque3[g];
            any_live |= ANY(alive[g]);
        }
    }
    aligned_free_(scratch);
    UNROLL_DG for (int g = 0; g < G; g++) SUFFIX(lanes_free)(&L[g]);
}
#undef BLOCK_DG
#undef UNROLL_DG
