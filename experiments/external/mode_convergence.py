"""Why `torque_range` misses on the external records: the stick phase's least torque against the
number of retained modes, at steady state, against the external chain.

Both simulators run the same well and law (no fluctuation, no sensor noise) for 400 s from rest;
the per-cycle least and greatest bit torque are taken over the cycles that start after 200 s,
when the start-up has died away (the first mode's decay time 1 / (xi omega_1) is about 135 s on
w3km, so records cut after 20 s still carry it). stickslip gets the external chain's Rayleigh
damping ratios at its own modal frequencies, so that the modal truncation is the one difference
left, and dt 0.256 ms.

    python experiments/external/mode_convergence.py [--well w3km] [--modes 10,20,40]
"""
from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from simulator import Chain, simulate as external  # noqa: E402
from wells import TRUTH_BASE, WELLS  # noqa: E402

DURATION, STEADY_FROM = 400.0, 200.0


def cycle_table(time, speed, torque, omega):
    """Per cycle (stick below 0.05 Omega, slip above 0.5 Omega): start, period, least and
    greatest torque."""
    state, starts = "slip", []
    for i, v in enumerate(speed):
        if state == "slip" and v < 0.05 * omega:
            state = "stick"
        elif state == "stick" and v > 0.5 * omega:
            state, _ = "slip", starts.append(i)
    return np.array([(time[a], time[b] - time[a], torque[a:b].min(), torque[a:b].max())
                     for a, b in zip(starts[:-1], starts[1:])])


def steady(table):
    late = table[table[:, 0] >= STEADY_FROM]
    return {"cycles": len(late), "period": np.median(late[:, 1]), "least": np.median(late[:, 2]),
            "range": np.median(late[:, 3] - late[:, 2])}


def stickslip_run(well, law, modes, rayleigh):
    from stickslip.model.bitrock import ReversibleLaw, hysteretic_law
    from stickslip.model.drillstring import Drillstring, Section
    from stickslip.model.modal import modal_model
    from stickslip.solver.scheme import simulate

    string = Drillstring(sections=tuple(Section(name=n, length=l, outer_diameter=od,
                                                inner_diameter=i) for n, l, od, i in well.sections),
                         density=well.density, shear_modulus=well.shear_modulus)
    omega = modal_model(string, elements=100, modes=modes).omega
    ratios = np.minimum(rayleigh[0] / (2 * omega) + rayleigh[1] * omega / 2, 0.99)
    model = modal_model(string, elements=100, modes=modes, damping_ratios=tuple(ratios))
    bit = ReversibleLaw(a0=law.a0, a1=law.a1, a2=law.a2, a3=law.a3)
    if law.g1 > 0:
        bit = hysteretic_law(a0=law.a0, a1=law.a1, a2=law.a2, a3=law.a3, g1=law.g1, g2=law.g2)
    run = simulate(model, bit, top_speed=well.top_speed, duration=DURATION, dt=0.256e-3,
                   output_rate=100.0)
    return run.time.values, run.bit_speed.values, run.bit_torque.values


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--well", default="w3km", choices=sorted(WELLS))
    ap.add_argument("--modes", default="10,20,40")
    args = ap.parse_args()
    well = WELLS[args.well]
    chain = Chain(well, segments=60)
    rayleigh = (chain.alpha, chain.beta)
    for kind in ("reversible", "hysteretic"):
        law = TRUTH_BASE[args.well]
        if kind == "reversible":
            law = dataclasses.replace(law, g1=1e-12)  # the external's hysteretic branch, neutral
        r = external(well, law, DURATION, dt=1e-3, rate=100.0, segments=60, transient=0.0)
        rows = [("external chain, 60 segments", steady(cycle_table(r["time"], r["bit_speed"],
                                                                  r["bit_torque"], well.top_speed)))]
        law0 = dataclasses.replace(law, g1=0.0) if kind == "reversible" else law
        for m in map(int, args.modes.split(",")):
            t, v, q = stickslip_run(well, law0, m, rayleigh)
            rows.append((f"stickslip, {m} modes", steady(cycle_table(t, v, q, well.top_speed))))
        print(f"{args.well}, {kind} law, steady cycles after {STEADY_FROM:g} s (medians):")
        for name, s in rows:
            print(f"  {name:30s} period {s['period']:.3f} s  least torque {s['least']:7.0f} N m  "
                  f"torque range {s['range']:6.0f} N m  ({s['cycles']} cycles)")


if __name__ == "__main__":
    main()
