/* Arguments of the compiled integrator (mirrored by stickslip/kernel.py, ctypes). */
#ifndef STICKSLIP_KERNEL_ARGS_H
#define STICKSLIP_KERNEL_ARGS_H
#include <stdint.h>
/* counts are 64-bit: a long run at a fine step has more than 2^31 steps */
typedef struct {
    int64_t m, n_real, n_steps, n_out, n_factor, has_extra;
    int64_t modal_per_real;  /* 1: omega, damping_ratio, phi, top_row are (n_real, m), top_bits (n_real,) */
    int64_t drive, n_drive;  /* the top drive: 0 stiff, 1 PI, 2 a measured speed of n_drive samples */
    double top_speed, dt, out_dt, factor_dt, speed_limit, top_bit, gamma, delta;
    double drive_dt;         /* the measured speed's sample interval */
    const double *omega, *damping_ratio, *phi, *top_row;
    const double *a0, *a1, *a2, *a3, *g1, *g2;
    const double *lag_relax;                  /* (n_real,) the lagged acceleration's relaxation */
    const double *factor;                     /* (n_real, n_factor) */
    const double *visc, *static_ratio, *tau;  /* (n_real,) */
    const double *extra_damping, *extra_force, *extra_scale;  /* (m, m), (m,), (n_real,) */
    const double *top_bits;                   /* (n_real,) with modal_per_real, else unused */
    const double *drive_phi;                  /* (m,): phi_top (PI) or Gamma (measured) */
    const double *drive_kp, *drive_ki;        /* (n_real,) PI gains */
    const double *drive_speed;                /* (n_drive,) measured top speed */
    double *out_speed, *out_torque, *out_acc, *out_top;       /* (n_real, n_out) */
    double *out_top_speed;                    /* (n_real, n_out) with a drive, else unused */
    signed char *status;                                       /* (n_real,) */
} kernel_args;
#endif
