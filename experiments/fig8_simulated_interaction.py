"""Seed Fig. 8: the simulated bit-rock interaction, and one cycle within [20, 30] s."""

import numpy as np

from seedfig_common import OUT, plt, reference, save
from stickslip.model.drillstring import field_case
from stickslip.model.modal import modal_model
from stickslip.solver.scheme import simulate


def main(out_dir=OUT, duration=None, sim_duration=60.0):
    _, _, _, ident = reference(duration)
    ds = simulate(modal_model(field_case()), ident.law_, top_speed=12.57, duration=sim_duration)
    t, w, q = ds.time.values, ds.bit_speed.values, ds.bit_torque.values
    fig, ax = plt.subplots(1, 2, figsize=(11, 4))
    ax[0].plot(w[t > 10], q[t > 10], lw=0.6)
    ax[0].set(xlabel="bit speed (rad/s)", ylabel="torque on bit (N m)", title="simulated, t > 10 s")
    one = (t >= 20) & (t <= 30)
    ax[1].plot(w[one], q[one], "C3")
    ax[1].set(xlabel="bit speed (rad/s)", ylabel="torque on bit (N m)", title="one cycle in [20, 30] s")
    assert np.isfinite(q).all()
    return save(fig, out_dir, "fig8_simulated_interaction.png")


if __name__ == "__main__":
    main()
