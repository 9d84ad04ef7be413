"""The discrepancy workflow on records with known hidden effects: confusion table and gap shrink.

Records are made by the project's own simulator (300 s at 50 Hz, white sensor noise) on two
wells and top speeds, with each named effect hidden at two magnitudes, no-effect controls
(half of them used to calibrate the significance threshold, half to test it) and two-effect
records. Every record is diagnosed from the reversible baseline. Printed: the calibration,
the confusion table (hidden x named), the gap before/after per record, the time per diagnosis.

    python experiments/discrepancy_confusion.py            # the full set (~10 min on 2 cores)
"""

from __future__ import annotations

import argparse
import time
from collections import Counter

import numpy as np
from joblib import Parallel, delayed

from stickslip.model.bitrock import ReversibleLaw, hysteretic_law
from stickslip.model.bitrock.effects import EFFECTS, mud_damping_terms
from stickslip.config.parse import parse_config
from stickslip.demo import drillstring_toml
from stickslip.diagnose.diagnosis import (LAW_SIGNIFICANCE, LINE_LIMIT, NULL_FACTOR,
                                          SIGNIFICANCE, TREND_LIMIT, Diagnosis)
from stickslip.model.drillstring import Drillstring, Section, field_case
from stickslip.records.read import record_from_arrays
from stickslip.solver.scheme import integrate

WELLS = {
    "field": (field_case(), 12.57, 4705.80),
    "short": (Drillstring(sections=(Section(name="drill pipe", length=2500.0, outer_diameter=0.127,
                                            inner_diameter=0.1086),
                                    Section(name="BHA", length=250.0, outer_diameter=0.171,
                                            inner_diameter=0.071))), 10.0, 3000.0),
}
MAGNITUDES = {
    "hysteresis": ({"g1": 1.95, "g2": 3.0e-3}, {"g1": 1.0, "g2": 3.0e-3}),
    "viscous_friction": ({"viscous": 40.0}, {"viscous": 20.0}),
    "frictional_memory": ({"memory_time": 0.2}, {"memory_time": 0.1}),
    "static_friction": ({"static_ratio": 1.3}, {"static_ratio": 1.15}),
    "mud_damping": ({"mud": 0.01}, {"mud": 0.005}),
    # a PI top drive (inertia / string inertia, kp / J, ki / J): Aarsnes and Shor's Well A
    # (2900 kg m2, kp 38e3, ki 100e3 on a string of ~900 kg m2 here) and a softer one; neither
    # is in the catalogue's one-parameter family (inertia 2x, critically damped)
    "top_drive_compliance": ({"drive": (1.5, 5.0, 6.0)}, {"drive": (3.2, 13.1, 34.5)}),
}
# effects outside the catalogue (the diagnosis must say it cannot explain them): kinds that no
# catalogued effect makes, written as what the record's simulator does differently
UNKNOWN = {
    "bit bounce (2 Hz torque)": {"factor": ("sine", 0.3, 2.0)},
    "rock change (a0 ramp)": {"factor": ("ramp", 0.75, 1.25)},
    "stiffer string (G x 1.3)": {"shear_scale": 1.3},
    "damped mode 1 (xi x 8)": {"damping_ratios": (0.04, 0.03, 0.03, 0.005)},
}
NOISE = ((0.05, 30.0), (0.15, 100.0))
FLUCTUATIONS = ((0.05, 0.5), (0.10, 0.2))  # relative std, correlation time (s) of a random torque
MARGIN = 1.25  # threshold and floor: this much above the largest value on the calibration controls
CONTROL_REPEATS = 2  # controls per (well, noise, role): 8 calibrate the threshold, 8 test it


def config_for(well):
    drillstring, omega, _ = WELLS[well]
    return parse_config(drillstring_toml(drillstring) + f"\n[operation]\ntop_speed = {omega}\n", well)


def make_record(well, hidden: dict, noise, seed, duration=300.0):
    from stickslip.model.modal import modal_model

    import dataclasses

    from stickslip.model.modal import DEFAULT_DAMPING_RATIOS

    drillstring, omega, a0 = WELLS[well]
    hidden = dict(hidden)
    if "shear_scale" in hidden:
        drillstring = dataclasses.replace(drillstring, shear_modulus=drillstring.shear_modulus
                                          * hidden.pop("shear_scale"))
    model = modal_model(drillstring, damping_ratios=hidden.pop("damping_ratios", DEFAULT_DAMPING_RATIOS))
    factor = None
    if "fluctuation" in hidden:  # a random torque factor 1 + x, x a Gauss-Markov process
        std, tau = hidden.pop("fluctuation")
        steps = int((duration + 20.0) * 50) + 1
        phi, kick = np.exp(-1.0 / (50.0 * tau)), np.random.default_rng(seed + 1000).standard_normal(steps)
        x = np.zeros(steps)
        for i in range(1, steps):
            x[i] = phi * x[i - 1] + np.sqrt(1 - phi**2) * std * kick[i]
        factor = 1.0 + x
    if "factor" in hidden:
        kind, x, y = hidden.pop("factor")
        t = np.arange(int((duration + 20.0) * 50) + 1) / 50.0
        factor = (1.0 + x * np.sin(2 * np.pi * y * t) if kind == "sine"
                  else np.interp(t, [20.0, duration + 20.0], [x, y]))
    law_kw = {k: hidden.pop(k) for k in ("g1", "g2") if k in hidden}
    law = hysteretic_law(a0=a0, **law_kw) if law_kw else ReversibleLaw(a0=a0)
    if "mud" in hidden:
        damping, force = mud_damping_terms(model, hidden.pop("mud"), omega)
        hidden.update(extra_damping=damping, extra_force=force)
    if "drive" in hidden:
        from stickslip.model.bitrock.effects.top_drive import string_inertia
        from stickslip.model.top_drive import TopDrive

        ratio, kp, ki = hidden.pop("drive")
        inertia = ratio * string_inertia(model)
        hidden["top_drive"] = TopDrive("pi", inertia=inertia, kp=kp * inertia, ki=ki * inertia)
    out = integrate(model, law, top_speed=omega, duration=duration + 20.0, effects=hidden,
                    torque_factor=factor, factor_rate=50.0)
    rng = np.random.default_rng(seed)
    keep = out["time"] >= 20.0
    n = int(keep.sum())
    w = out["bit_speed"][0, keep] + noise[0] * rng.standard_normal(n)
    q = out["bit_torque"][0, keep] + noise[1] * rng.standard_normal(n)
    # a compliant drive's record carries its top speed (a sensor as noisy as the bit's)
    top = (out["top_speed"][0, keep] + noise[0] * rng.standard_normal(n)
           if "top_drive" in hidden else omega)
    return record_from_arrays(out["time"][keep] - 20.0, w, q, top, source=f"{well}:{seed}")


def diagnose_one(case, significance, duration, law_significance=LAW_SIGNIFICANCE, gap_floor=None):
    label, well, truth, hidden, noise, seed = case
    record = make_record(well, hidden, noise, seed, duration)
    start = time.perf_counter()
    d = Diagnosis(config_for(well), significance=significance, law_significance=law_significance,
                  gap_floor=gap_floor).fit(record)
    best = d.candidates_[0] if d.candidates_ else {"effect": None, "improvement": np.nan}
    return {"label": label, "well": well, "truth": truth, "named": d.effects_,
            "explained": d.explained_, "structure": d.structure_,
            "gap_before": d.gap_before_, "gap_after": d.gap_after_, "best": best["effect"],
            "floor": d.gap_floor_, "null_gaps": d.null_gaps_, "verdict_floor": d.explained_floor_,
            "random_torque": d.fluctuation_[0],
            "null_gaps_before": d.history_null_[0] if d.history_null_ else [],
            "best_improvement": best["improvement"], "seconds": time.perf_counter() - start,
            "first_round": {c["effect"]: c["improvement"] for c in d.candidates_ or []},
            "first_round_law": {c["effect"]: c["law_improvement"] for c in d.candidates_ or []}}


def cases(tiny=False):
    out = []
    if tiny:
        return [("static 1.3", "field", ["static_friction"], {"static_ratio": 1.3}, NOISE[0], 1),
                ("control (test)", "field", [], {}, NOISE[0], 2),
                ("bit bounce (2 Hz torque)", "field", ["unknown"], UNKNOWN["bit bounce (2 Hz torque)"],
                 NOISE[0], 3)]
    seed = 10
    for effect, magnitudes in MAGNITUDES.items():
        for m, hidden in enumerate(magnitudes):
            for w, well in enumerate(WELLS):
                seed += 1
                out.append((f"{effect} #{m + 1}", well, [effect], hidden, NOISE[(m + w) % 2], seed))
    for k, well in enumerate(WELLS):
        for noise in NOISE:
            for role in ("calibration", "test") * CONTROL_REPEATS:
                seed += 1
                out.append((f"control ({role})", well, [], {}, noise, seed))
    for k, (name, hidden) in enumerate(UNKNOWN.items()):
        for w, well in enumerate(WELLS):
            out.append((name, well, ["unknown"], hidden, NOISE[0], 101 + 2 * k + w))
    # no missing effect, but a random torque (the seed's stochastic model; a real record's, or
    # another simulator's): the diagnosis's replicates are deterministic
    for k, (std, tau) in enumerate(FLUCTUATIONS):
        for w, well in enumerate(WELLS):
            out.append((f"fluctuation {100 * std:g} % {tau:g} s", well, [], {"fluctuation": (std, tau)},
                        NOISE[0], 121 + 2 * k + w))
    # catalogued effects in records with a random torque (5 %, 0.5 s): the search's floor is the
    # deterministic replicates', the verdict's is measured under the record's random torque
    for k, (effect, magnitude) in enumerate(MAGNITUDES.items()):
        well = list(WELLS)[k % 2]
        out.append((f"{effect} + random torque", well, [effect],
                    {**magnitude[1 if k % 3 else 0], "fluctuation": FLUCTUATIONS[0]},
                    NOISE[k % 2], 131 + k))
    out.append(("static 1.3 + viscous 20", "field", ["static_friction", "viscous_friction"],
                {"static_ratio": 1.3, "viscous": 20.0}, NOISE[0], 91))
    out.append(("memory 0.2 + mud 0.005", "short", ["frictional_memory", "mud_damping"],
                {"memory_time": 0.2, "mud": 0.005}, NOISE[0], 92))
    out.append(("static 1.3 + soft PI drive", "field", ["static_friction", "top_drive_compliance"],
                {"static_ratio": 1.3, "drive": (1.5, 5.0, 6.0)}, NOISE[0], 93))
    return out


def main(tiny: bool = False, n_jobs: int = 2, significance: float = SIGNIFICANCE,
         duration: float = 300.0, law_significance: float = LAW_SIGNIFICANCE,
         gap_floor: float | None = None) -> dict:
    todo = cases(tiny)
    results = Parallel(n_jobs=n_jobs)(delayed(diagnose_one)(c, significance, duration if not tiny
                                                            else 150.0, law_significance, gap_floor)
                                      for c in todo)
    calibration = [r for r in results if r["label"] == "control (calibration)"]
    if calibration:
        worst = max(r["best_improvement"] for r in calibration)
        print(f"calibration on {len(calibration)} no-effect records: largest improvement of any "
              f"candidate {worst:.3f}; threshold in use {significance:.3f}")
        floor = max(r["gap_before"] for r in calibration)
        print(f"  rule (x{MARGIN} margin): significance {MARGIN * worst:.3f}, gap floor "
              f"{MARGIN * floor:.3f} (largest calibration gap {floor:.3f})")
        per = {e: max(r["first_round"].get(e, -np.inf) for r in calibration) for e in EFFECTS}
        print("  largest improvement per candidate: "
              + ", ".join(f"{e} {v:.3f}" for e, v in per.items()))
        law_names = [e for e in EFFECTS if EFFECTS[e].level == "law"]
        law_worst = max(r["first_round_law"].get(e, -np.inf) for r in calibration for e in law_names)
        print(f"  largest law-residual improvement of a law-level candidate {law_worst:.3f}: "
              f"law significance by the rule {MARGIN * law_worst:.3f}, in use {law_significance:.3f}")
        ratio = lambda rows: max((r["gap_before"] / np.median(r["null_gaps_before"])  # noqa: E731
                                  for r in rows if r["null_gaps_before"]), default=np.nan)
        tests = [r for r in results if r["label"] == "control (test)"]
        print(f"  gap floor in use: each record's own, {NULL_FACTOR:g} x the median gap of the "
              "records its baseline makes of itself; largest ratio of a control's gap to that "
              f"median: calibration {ratio(calibration):.3f} (rule x{MARGIN}: "
              f"{MARGIN * ratio(calibration):.3f}), test {ratio(tests):.3f}")
        known = [r for r in results if r["truth"] and r["truth"] != ["unknown"]]
        for label, rows in (("calibration controls", calibration), ("known-effect records", known)):
            line = max(r["structure"]["line_ratio"] for r in rows)
            trend = max(abs(r["structure"]["trend_t"]) for r in rows)
            print(f"  residual structure on {label}: largest line ratio {line:.3g}, largest "
                  f"|trend t| {trend:.3g} (limits in use {LINE_LIMIT:g}, {TREND_LIMIT:g})")
    print(f"\n{'record':28s} {'well':6s} {'hidden':38s} {'named':38s} {'gap before':>10s} "
          f"{'after':>7s} {'floor':>7s} {'verdict':>7s} {'rand.':>6s} {'explained':>9s} {'line':>8s} "
          f"{'trend t':>8s} {'s':>5s}")
    for r in results:
        print(f"{r['label']:28s} {r['well']:6s} {','.join(r['truth']) or '-':38s} "
              f"{','.join(r['named']) or '-':38s} {r['gap_before']:10.3f} {r['gap_after']:7.3f} "
              f"{r['floor']:7.3f} {r['verdict_floor']:7.3f} {r['random_torque']:6.3f} "
              f"{str(r['explained']):>9s} {r['structure']['line_ratio']:8.3g} "
              f"{r['structure']['trend_t']:8.3g} {r['seconds']:5.0f}")
    names = list(EFFECTS) + ["none"]
    table = Counter()
    for r in results:
        if (len(r["truth"]) <= 1 and r["truth"] != ["unknown"] and "fluctuation" not in r["label"]
                and "random torque" not in r["label"]):
            table[(r["truth"][0] if r["truth"] else "none", r["named"][0] if r["named"] else "none")] += 1
    print("\nconfusion (rows hidden, columns named first; single-effect records and controls)")
    print(" " * 18 + "".join(f"{n[:10]:>11s}" for n in names))
    for h in names:
        print(f"{h[:18]:18s}" + "".join(f"{table[(h, n)]:11d}" for n in names))
    unknown = [r for r in results if r["truth"] == ["unknown"]]
    results_known = [r for r in results if r["truth"] != ["unknown"]]
    single = [r for r in results_known if len(r["truth"]) == 1 and "random torque" not in r["label"]]
    loaded = [r for r in results_known if "random torque" in r["label"]]
    correct = sum(r["named"][:1] == r["truth"] for r in single)
    controls = [r for r in results if not r["truth"] and "test" in r["label"]]
    false_pos = sum(bool(r["named"]) for r in controls)
    named = [r for r in results if r["named"]]
    halved = sum(r["gap_after"] < 0.5 * r["gap_before"] for r in named)
    pairs = [r for r in results if len(r["truth"]) == 2]
    print(f"\nnamed correctly: {correct}/{len(single)} single-effect records; false positives on "
          f"test controls: {false_pos}/{len(controls)}; gap_after < gap_before/2 when named: "
          f"{halved}/{len(named)}; two-effect records with both found: "
          f"{sum(set(r['named']) == set(r['truth']) for r in pairs)}/{len(pairs)}; "
          f"time per {duration:g} s record: median {np.median([r['seconds'] for r in results]):.0f} s, "
          f"max {max(r['seconds'] for r in results):.0f} s (1 core each)")
    every_control = [r for r in results if r["label"].startswith("control")]
    random = [r for r in results if "fluctuation" in r["label"]]
    if random:
        print(f"no missing effect, a random torque: explained = true on "
              f"{sum(r['explained'] for r in random)}/{len(random)}, named anyway: "
              f"{sum(bool(r['named']) for r in random)}")
    if loaded:
        print(f"catalogued effects with a random torque: named correctly "
              f"{sum(r['named'][:1] == r['truth'] for r in loaded)}/{len(loaded)}, explained = true "
              f"{sum(r['explained'] for r in loaded)}/{len(loaded)}")
    over = sum(r["gap_before"] >= r["floor"] for r in every_control)
    print(f"no-effect records whose gap reaches their own floor: {over}/{len(every_control)}")
    said = sum(not r["explained"] for r in unknown)
    print(f"effects outside the catalogue: explained = false on {said}/{len(unknown)} records "
          f"(named anyway: {sum(bool(r['named']) for r in unknown)}); single-effect and control "
          f"records with explained = true: {sum(r['explained'] for r in single + controls)}/"
          f"{len(single) + len(controls)}")
    return {"results": results, "correct": correct, "single": len(single), "false_positives": false_pos,
            "unknown_unexplained": said, "unknown": len(unknown)}


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--significance", type=float, default=SIGNIFICANCE)
    parser.add_argument("--law-significance", type=float, default=LAW_SIGNIFICANCE)
    parser.add_argument("--duration", type=float, default=300.0,
                        help="record length, s (300: the table in RESULTS.md)")
    parser.add_argument("--gap-floor", type=float, default=None,
                        help="a fixed gap floor instead of each record's own (0.54: the rule "
                             "before the records' own floors)")
    args = parser.parse_args()
    main(n_jobs=args.jobs, significance=args.significance, law_significance=args.law_significance,
         duration=args.duration, gap_floor=args.gap_floor)
