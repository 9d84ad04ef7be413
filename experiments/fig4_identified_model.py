"""Seed Fig. 4: the record's bit-rock interaction, its SWA and the identified hysteretic model
applied to the measured speed and acceleration."""

import numpy as np

from seedfig_common import OUT, SWA_WIDTH, plt, reference, save, swa


def main(out_dir=OUT, duration=None):
    _, _, cycles, ident = reference(duration)
    six = cycles.isel(cycle=slice(1, 7))
    w, a, t = (six[k].values.ravel() for k in ("bit_speed", "bit_acceleration", "bit_torque"))
    ok = np.isfinite(w) & np.isfinite(a) & (w > 0.25 * 12.57)
    model = ident.law_.torque(w[ok], a[ok])
    fig, ax = plt.subplots(figsize=(8, 5))
    ax.plot(w, t, ".", ms=2, color="0.6", label="record (6 cycles)")
    ax.plot(w[ok], model, ".", ms=2, color="C3", label="identified model at the measured w, a")
    grid, mean = swa(w, t)
    ax.plot(grid, mean, "C0", lw=2, label=f"SWA {SWA_WIDTH} rad/s")
    ax.set(xlabel="bit speed (rad/s)", ylabel="torque on bit (N m)",
           title="record, SWA and the identified hysteretic model (slip phase)")
    ax.legend(fontsize=8)
    return save(fig, out_dir, "fig4_identified_model.png")


if __name__ == "__main__":
    main()
