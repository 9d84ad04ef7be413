"""Seed Fig. 6: the record's mean cycle against the hysteretic model over the regular grid."""

import numpy as np

from seedfig_common import OUT, plt, reference, save


def main(out_dir=OUT, duration=None):
    _, _, cycles, ident = reference(duration)
    ct = cycles.cycle_time.values
    w = np.nanmean(cycles.bit_speed.values, axis=0)
    a = np.nanmean(cycles.bit_acceleration.values, axis=0)
    t = np.nanmean(cycles.bit_torque.values, axis=0)
    slip = w > 0.25 * 12.57
    fig, ax = plt.subplots(1, 2, figsize=(11, 4))
    ax[0].plot(w, t, "k", label="record, mean cycle")
    ax[0].plot(w[slip], ident.law_.torque(w[slip], a[slip]), "C3", label="model (slip phase)")
    ax[0].set(xlabel="bit speed (rad/s)", ylabel="torque on bit (N m)")
    ax[1].plot(ct, t, "k", label="record, mean cycle")
    ax[1].plot(ct[slip], ident.law_.torque(w[slip], a[slip]), "C3", label="model (slip phase)")
    ax[1].set(xlabel="time since breakaway (s)", ylabel="torque on bit (N m)")
    for axis in ax:
        axis.legend(fontsize=8)
    fig.suptitle("mean cycle of the record against the identified hysteretic model")
    return save(fig, out_dir, "fig6_mean_cycle.png")


if __name__ == "__main__":
    main()
