"""Seed Fig. 7: simulated against measured bit speed. The field-case well is simulated with the
law identified on the record; printed: the peak-speed ratio simulated / measured (the seed
reports its simulation about 20 % above the field data for some cycles)."""

import numpy as np

from seedfig_common import OUT, plt, reference, save
from stickslip.model.drillstring import field_case
from stickslip.model.modal import modal_model
from stickslip.solver.scheme import simulate
from stickslip.cycles.indicators import cycle_indicators


def main(out_dir=OUT, duration=None, sim_duration=80.0):
    record, _, _, ident = reference(duration)
    ds = simulate(modal_model(field_case()), ident.law_, top_speed=12.57, duration=sim_duration)
    keep = ds.time.values >= 20.0
    ts, ws = ds.time.values[keep] - 20.0, ds.bit_speed.values[keep]
    peak_sim = np.median(cycle_indicators(ts, ws, ds.bit_torque.values[keep], 12.57)["speed_max"])
    peak_rec = np.median(cycle_indicators(record.time.values, record.bit_speed.values,
                                          record.bit_torque.values, 12.57)["speed_max"])
    fig, ax = plt.subplots(figsize=(10, 3.8))
    sel = record.time.values <= ts[-1]
    ax.plot(record.time.values[sel], record.bit_speed.values[sel], "k", lw=1, label="record")
    ax.plot(ts, ws, "C3", lw=1, label="simulated (identified law)")
    ax.set(xlabel="time (s)", ylabel="bit speed (rad/s)",
           title=f"peak speed simulated / record = {peak_sim / peak_rec:.2f}")
    ax.legend(fontsize=8)
    print(f"median peak bit speed: simulated {peak_sim:.3g} rad/s, record {peak_rec:.3g} rad/s, "
          f"ratio {peak_sim / peak_rec:.3f}")
    return save(fig, out_dir, "fig7_simulated_vs_record.png")


if __name__ == "__main__":
    main()
