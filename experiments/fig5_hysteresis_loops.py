"""Seed Fig. 5: the hysteretic behaviour of the model over a regular grid: the identified law
along the record's mean cycle (speed and acceleration), against its reversible part."""

import numpy as np

from seedfig_common import OUT, plt, reference, save


def main(out_dir=OUT, duration=None):
    _, _, cycles, ident = reference(duration)
    w = np.nanmean(cycles.bit_speed.values, axis=0)
    a = np.nanmean(cycles.bit_acceleration.values, axis=0)
    ok = np.isfinite(w) & np.isfinite(a) & (w > 0.05)
    law = ident.law_
    base = getattr(law, "base", law)
    fig, ax = plt.subplots(figsize=(8, 5))
    ax.plot(w[ok], law.torque(w[ok], a[ok]), "C3", label="hysteretic model along the mean cycle")
    ax.plot(w[ok], base.torque(w[ok]), "k--", label="reversible part (Coulomb, Stribeck, viscous)")
    ax.set(xlabel="bit speed (rad/s)", ylabel="torque on bit (N m)",
           title="hysteresis of the identified model over the regular grid")
    ax.legend(fontsize=8)
    return save(fig, out_dir, "fig5_hysteresis_loops.png")


if __name__ == "__main__":
    main()
