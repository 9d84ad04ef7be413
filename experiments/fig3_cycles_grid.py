"""Seed Fig. 3: six stick-slip cycles on the regular grid (395 records over [0, 7.9] s) with the
sliding-window average: torque and speed in cycle time, torque and acceleration
against speed."""

import numpy as np

from seedfig_common import OUT, SWA_WIDTH, plt, reference, save, swa


def main(out_dir=OUT, duration=None):
    _, _, cycles, _ = reference(duration)
    six = cycles.isel(cycle=slice(1, 7))  # the first and last cycles dropped, as the seed does
    ct = six.cycle_time.values
    fig, ax = plt.subplots(2, 2, figsize=(11, 7))
    for c in range(six.sizes["cycle"]):
        ax[0, 0].plot(ct, six.bit_torque[c], lw=0.8)
        ax[0, 1].plot(ct, six.bit_speed[c], lw=0.8)
        ax[1, 0].plot(six.bit_speed[c], six.bit_torque[c], lw=0.6)
        ax[1, 1].plot(six.bit_speed[c], six.bit_acceleration[c], lw=0.6)
    for axis, values in ((ax[1, 0], six.bit_torque), (ax[1, 1], six.bit_acceleration)):
        grid, mean = swa(six.bit_speed.values, values.values)
        axis.plot(grid, mean, "k", lw=2, label=f"SWA {SWA_WIDTH} rad/s")
        axis.legend(fontsize=8)
    ax[0, 0].set(xlabel="time since breakaway (s)", ylabel="torque on bit (N m)")
    ax[0, 1].set(xlabel="time since breakaway (s)", ylabel="bit speed (rad/s)")
    ax[1, 0].set(xlabel="bit speed (rad/s)", ylabel="torque on bit (N m)")
    ax[1, 1].set(xlabel="bit speed (rad/s)", ylabel="bit acceleration (rad/s²)")
    fig.suptitle(f"{six.sizes['cycle']} cycles on a regular grid of {ct.size} records")
    assert np.isfinite(six.bit_speed.values[:, 0]).all()
    return save(fig, out_dir, "fig3_cycles_grid.png")


if __name__ == "__main__":
    main()
