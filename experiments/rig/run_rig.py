"""The laboratory record end to end (issue 13): the test-rig record of ``../shared/data/rig``
calibrated on 30-39 s (law, torque fluctuation and scales of the shaft's stiffness and of the
inertias; the structure and the drive they scale from the record's balances, since the rig's
geometry is not published; the simulations seen through the record's low-pass),
its posterior-predictive campaign over the held-out 39-48 s and the comparison report against
that window.

    python experiments/rig/run_rig.py --out DIR        # about 1 min on 2 cores

leaves ``DIR/model.toml`` (the calibrated model) and ``DIR/predictive.zarr`` (its campaign for
the held-out window), so that anyone can run::

    stickslip report DIR/predictive.zarr ../shared/data/rig/175_completo_1.mat --speed-unit rpm \\
        --start 39 --end 48 --map time=Time_Sample_175_complete ... --out DIR/report

The rig's motor is no stiff speed source (its speed swings within every cycle). By default
(``--drive pi``) the structure and the drive come from the record's momentum balances
(``stickslip.identify.momentum``: bit inertia, shaft stiffness and damping, the motor's
torque-speed line as a PI drive's kp), the hysteresis amplitude g1 from the record's least
squares (``record_hysteresis``), the record's low-pass from its spectrum (``record_low_pass``:
the simulations are seen through it, ``[sensor]``), and the calibration takes the law (on its
weakening branch, a2 < 0: the rig's slip torque falls from rest), the torque fluctuation and
the stiffness and inertia scales. ``--drive stiff`` holds the top at the record's mean top speed and calibrates
the stand-in's stiffness, inertia and damping; ``--drive measured`` makes the model's top follow
the record's top-speed channel (dropouts cleaned, 20 Hz low-pass) from 10 s (the simulations'
start-up) before each window. Both fit worse (``experiments/RESULTS.md``).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
RIG = HERE.parents[2] / "shared" / "data" / "rig" / "175_completo_1.mat"
MAP = {"time": "Time_Sample_175_complete", "bit_speed": "Bit_Speed_Sample_175_complete",
       "bit_torque": "Bit_Torque_Sample_175_complete", "top_speed": "Top_Speed_Sample_175_complete"}
CALIBRATE, HELD_OUT = (30.0, 39.0), (39.0, 48.0)


RATE = 1000.0  # Hz: the least-squares cycle's output
MAX_RATIO = 0.9  # the elastic mode's damping ratio the PI stand-in may take (modal ratios < 1)
STRUCTURE = {"pi": ("stiffness", "inertia")}  # scales calibrated beside the law (of the balances')
# 384 a round left seeds 1-8 at 7-10 of 10, the period -13 to +7 %; 768: 9-10 and -4.6 to +4.1 %
# (experiments/RESULTS.md)
PER_ROUND = 768


def pi_standin(config, record) -> tuple:
    """The stand-in rescaled to the structure the record's momentum balances give (bit inertia,
    shaft stiffness and damping: ``stickslip.identify.momentum``) under a PI drive of the motor's
    least-squares line (kp). The top's inertia is not determined (about 0 +- 5e-5 kg m2 on both
    windows): it is taken as the smallest for which the shaft's damping c stays an underdamped
    modal ratio (<= 0.9); ki (0 +- 0.04, not determined either) as kp / 1 s, a slow integral that
    holds the window's operating speed as the stiff drive does. Returns (config, facts)."""
    from stickslip.config.write import replace
    from stickslip.identify.calibration_result import structure_at
    from stickslip.identify.momentum import drive_line, shaft_balance

    shaft = shaft_balance(record)
    line = drive_line(record, shaft["inertia"])
    model = config.modal_model()
    j_b = 1.0 / float(model.phi_bit[0]) ** 2  # the stand-in's one mode: mass-normalised
    k = float(model.omega[0]) ** 2 * j_b
    reduced = (shaft["damping"] / (2 * MAX_RATIO)) ** 2 / shaft["stiffness"]
    if not (shaft["stiffness"] > 0 and 0 < reduced < shaft["inertia"]):
        raise SystemExit(f"rig: the balances' shaft (k {shaft['stiffness']:.3g} N m/rad, c "
                         f"{shaft['damping']:.3g} N m s/rad, J_b {shaft['inertia']:.3g} kg m2) "
                         f"has no top inertia with a modal damping ratio <= {MAX_RATIO}")
    inertia = max(line["inertia"], reduced * shaft["inertia"] / (shaft["inertia"] - reduced))
    mu = inertia * shaft["inertia"] / (inertia + shaft["inertia"])
    ratio = shaft["damping"] / (2 * np.sqrt(shaft["stiffness"] * mu))
    scaled = structure_at(config, {"stiffness_scale": shaft["stiffness"] / k,
                                   "inertia_scale": shaft["inertia"] / j_b})
    config = replace(config, **scaled, model={"damping_ratios": (float(ratio),)},
                     top_drive={"model": "pi", "inertia": float(inertia), "kp": line["kp"],
                                "ki": line["kp"] / 1.0}, bit=record_hysteresis(config, record))
    return config, {"shaft": shaft, "drive_line": line, "top_inertia": inertia, "damping_ratio": ratio,
                    "hysteresis": {k: config.bit.g1 if k == "g1" else config.bit.g2 for k in ("g1", "g2")}}


def record_hysteresis(config, record) -> dict:
    """The hysteresis amplitude the calibration holds (it calibrates only g1 g2): the record's
    least-squares g1 and g2 where the record determines them apart (its accelerations reach
    tanh's saturation: 95th percentile of |g2 a| above 0.3), else the config's; g2 such that
    the product keeps the config's value, which centres the calibration's prior of g1 g2. On
    the rig g1 = 0.12: the seed's 1.95 doubles the breakaway torque at the rig's accelerations.
    The best-fitting law is taken (saturation_margin 1): on 30-39 s the saturating tanh fits
    only 2 % better than the linear product (0.315 against 0.321 N m), so `stickslip identify`
    alone reports the product; the cap g1 rests on the breakaway, which the product cannot
    hold."""
    from stickslip.cycles.segmentation import segment
    from stickslip.identify.least_squares import LawIdentification

    ident = LawIdentification(law=config.bit.law, a1=config.bit.a1, per_cycle=False, n_starts=3,
                              saturation_margin=1.0).fit(
        record, segment(record, omega=config.operation.top_speed))
    if ident.kind_ != "hysteretic":
        return {}
    g1 = float(ident.parameters_["g1"])  # g2 keeps the config's product g1 g2 (its prior's scale)
    return {"g1": g1, "g2": float(config.bit.g1 * config.bit.g2) / g1}


def least_squares_cycle(config, record, top: float, figure=None) -> dict:
    """The stand-in's cycle with the law's least-squares fit on ``record`` (no fluctuation,
    20 s, the last 10 s read): bit and top speed ranges, bit torque range, period of the
    bit-speed peaks; with ``figure`` (a path) the cycles beside the record's."""
    from scipy.signal import find_peaks

    from stickslip.config.write import replace
    from stickslip.cycles.segmentation import segment
    from stickslip.identify.least_squares import LawIdentification
    from stickslip.solver.scheme import simulate

    law = config.bit.law
    fitted = LawIdentification(law=law, a1=config.bit.a1, per_cycle=False, n_starts=3,
                               saturation_margin=1.0).fit(
        record, segment(record, omega=top)).parameters_
    keys = ("a0", "a2", "a3") + (("g1", "g2") if law == "hysteretic" else ())
    config = replace(config, bit={k: float(fitted[k]) for k in keys if k in fitted})
    ds = simulate(config.modal_model(), config.bit.build(), top_speed=top, duration=20.0,
                  dt=config.simulation.dt, output_rate=RATE, effects=config.solver_effects())
    late = ds.time.values >= 10.0
    bit, top_w = ds.bit_speed.values[late], ds.top_speed.values[late]
    torque = ds.bit_torque.values[late]
    peaks, _ = find_peaks(bit, prominence=0.2 * float(np.ptp(bit)) + 1e-12)
    sensor = record_low_pass(record, ds.time.values[late], bit, torque, top)
    if figure is not None:
        _cycle_figure(record, ds.time.values[late], bit, top_w, torque, figure, sensor["cutoff"])
    return {"law": {k: float(fitted[k]) for k in keys if k in fitted}, "sensor_cutoff": sensor,
            "bit_speed": (float(bit.min()), float(bit.max())),
            "top_speed": (float(top_w.min()), float(top_w.max())),
            "bit_torque": (float(torque.min()), float(torque.max())),
            "period": float(np.median(np.diff(peaks))) / RATE if peaks.size > 2 else float("nan")}


CUTOFFS = np.geomspace(4.0, 120.0, 61)  # Hz: the low-passes tried on the record's channels


def record_low_pass(record, t, bit, torque, omega: float) -> dict:
    """The record's low-pass, estimated on its window: the cutoff (Hz, zero-phase Butterworth
    of order 4, ``stickslip.records.sensor``) at which the bit speed of the stand-in's
    least-squares cycle (``bit``, ``torque`` over ``t``, no fluctuation) falls as steeply from
    5-15 Hz to 25-35 Hz as the record's does (in decades of power: the band ratio is set by
    the cycle's kinks, where the bit stops and breaks free, and by the filter). The minimum
    bit speed and the breakaway torque, filtered and raw, against the record's are the check
    on what the estimate was not fitted to: a low-pass rounds the raw stop at 0 into a dip
    below zero and cuts the torque's peak. The torque's own fall and the cutoff it would give
    are reported beside it (one cutoff is used on both channels)."""
    from scipy.signal import welch

    from stickslip.cycles.indicators import cycle_indicators
    from stickslip.records.sensor import low_pass

    rate = 1.0 / float(np.median(np.diff(t)))

    def fall(x, fs):
        f, p = welch(x - np.mean(x), fs=fs, nperseg=min(x.size, 2048))
        band = lambda lo, hi: float(np.sum(p[(f >= lo) & (f < hi)]))  # noqa: E731
        return float(np.log10(band(5, 15) / max(band(25, 35), 1e-300)))

    def cycles(w, q, time=t):
        ind = cycle_indicators(time, w, q, omega)
        return {k: float(np.median(ind[k])) for k in ("speed_min", "breakaway_torque")}

    def matched(series, measured):  # the highest cutoff whose filtered cycle falls as steeply
        if fall(series, rate) >= measured:
            return None  # the raw cycle is already as smooth: no filter seen
        falls = np.array([fall(low_pass(series, rate, fc), rate) for fc in CUTOFFS])
        steeper = np.nonzero(falls >= measured)[0]
        return float(CUTOFFS[steeper[-1] if steeper.size else 0])  # at worst the grid's lowest

    rec_rate = float(record.attrs["sampling_rate"])
    measured = fall(record.bit_speed.values, rec_rate)
    cutoff = matched(bit, measured)
    torque_fall = fall(record.bit_torque.values, rec_rate)
    return {"cutoff": cutoff, "spectral_fall": {"record": measured, "raw": fall(bit, rate)},
            "torque": {"record_fall": torque_fall, "filtered_fall": fall(low_pass(torque, rate, cutoff), rate),
                       "cutoff": matched(torque, torque_fall)},
            "record": cycles(record.bit_speed.values, record.bit_torque.values, record.time.values),
            "raw": cycles(bit, torque),
            "filtered": cycles(low_pass(bit, rate, cutoff), low_pass(torque, rate, cutoff))}


def _cycle_figure(record, t, bit, top, torque, path, cutoff=None, span: float = 1.5) -> None:
    """Measured and simulated cycles: bit and top speed, bit torque, torque against speed; the
    stand-in's bit also as seen through the record's low-pass (``cutoff``, Hz)."""
    import matplotlib

    from stickslip.records.sensor import low_pass

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 3, figsize=(15, 4))
    tm = record.time.values
    sel, sim = tm <= tm[0] + span, t <= t[0] + span
    ax[0].plot(tm[sel] - tm[0], record.bit_speed.values[sel], "k", lw=1, label="bit, measured")
    ax[0].plot(tm[sel] - tm[0], record.top_speed.values[sel], color="0.6", lw=1, label="top, measured")
    ax[0].plot(t[sim] - t[0], bit[sim], "C3", lw=1, label="bit, PI stand-in")
    ax[0].plot(t[sim] - t[0], top[sim], "C0", lw=1, label="top, PI stand-in")
    if cutoff is not None:
        rate = 1.0 / float(np.median(np.diff(t)))
        ax[0].plot(t[sim] - t[0], low_pass(bit, rate, cutoff)[sim], "C1--", lw=1,
                   label=f"bit, stand-in through the {cutoff:.3g} Hz low-pass")
        ax[1].plot(t[sim] - t[0], low_pass(torque, rate, cutoff)[sim], "C1--", lw=1,
                   label=f"stand-in through the {cutoff:.3g} Hz low-pass")
    ax[0].set(xlabel="time (s)", ylabel="speed (rad/s)")
    ax[1].plot(tm[sel] - tm[0], record.bit_torque.values[sel], "k", lw=1, label="measured")
    ax[1].plot(t[sim] - t[0], torque[sim], "C3", lw=1, label="PI stand-in")
    ax[1].set(xlabel="time (s)", ylabel="bit torque (N m)")
    ax[2].plot(record.bit_speed.values, record.bit_torque.values, ".", color="k", ms=1, label="measured")
    ax[2].plot(bit, torque, ".", color="C3", ms=1, label="PI stand-in")
    ax[2].set(xlabel="bit speed (rad/s)", ylabel="bit torque (N m)")
    for a in ax:
        a.grid(alpha=0.3), a.legend(fontsize=7)
    fig.suptitle("Test rig, 30-39 s, against the PI stand-in with the law's least-squares fit "
                 "(no fluctuation)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _drive(config, start: float, drive: str):
    """``config`` with the top following the record's top speed from record time ``start``."""
    from stickslip.config.write import replace

    if drive in ("stiff", "pi"):
        return config
    return replace(config, top_drive={"model": "measured", "record": str(RIG), "map": dict(MAP),
                                      "speed_unit": "rpm", "start": float(start)})


def main(out="rig-out", n_jobs: int = 2, samples: int = 200, seed: int = 1, rounds: int = 6,
         per_round: int = PER_ROUND, drive: str = "pi", structure=None, low_pass: str = "record") -> dict:
    import numpy as np

    from stickslip.campaign.runner import Campaign
    from stickslip.comparison.report import build_report
    from stickslip.config.parse import load_config
    from stickslip.config.write import replace
    from stickslip.identify.calibration import Calibration
    from stickslip.identify.calibration_result import TRANSIENT
    from stickslip.records.read import load_record

    if not RIG.exists():
        print(f"rig record not found at {RIG}: skipped (the pipeline needs ../shared/data/rig)")
        return {}
    started = time.perf_counter()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    fit = load_record(RIG, mapping=MAP, speed_unit="rpm", start=CALIBRATE[0], end=CALIBRATE[1])
    test = load_record(RIG, mapping=MAP, speed_unit="rpm", start=HELD_OUT[0], end=HELD_OUT[1])
    stand_in = load_config(HERE / "rig_standin.toml")
    # the stiff drive turns at the record's mean top speed (dropouts cleaned): over many cycles
    # the bit's mean speed is the top's (8.69 and 8.75 rad/s on 30-39 s; the median, 8.26, is not)
    def mean_top_speed(window):
        return float(np.mean(load_record(RIG, mapping=MAP, speed_unit="rpm", start=window[0],
                                         end=window[1], clean=True, nan="interpolate").top_speed.values))

    top = mean_top_speed(CALIBRATE)
    config = _drive(replace(stand_in, operation={"top_speed": top}), CALIBRATE[0] - TRANSIENT, drive)
    facts = {}
    if drive == "pi":  # the structure and drive from the record's balances; the law calibrated
        cleaned = load_record(RIG, mapping=MAP, speed_unit="rpm", start=CALIBRATE[0],
                              end=CALIBRATE[1], clean=True, nan="interpolate")
        config, facts = pi_standin(config, cleaned)
        facts["least_squares_cycle"] = least_squares_cycle(config, cleaned, top,
                                                           figure=out / "pi_cycle.png")
        print(_pi_text(facts))
        sensor = facts["least_squares_cycle"]["sensor_cutoff"]
        cutoff = sensor["cutoff"] if low_pass == "record" else None if low_pass == "none" else float(low_pass)
        if cutoff is not None:
            config = replace(config, sensor={"cutoff": cutoff}, simulation={"output_rate": RATE})
        facts["sensor_low_pass_hz"] = cutoff
        print(_sensor_text(sensor, cutoff))
    cal = Calibration(config, n_jobs=n_jobs, seed=seed, max_rounds=rounds,
                      simulations_per_round=per_round, progress=False,
                      structure=structure or STRUCTURE.get(drive, ("stiffness", "inertia", "damping"))
                      ).fit(fit)
    model_path, _ = cal.write_model(out / "model.toml")
    (out / "calibration.json").write_text(json.dumps(cal.summary(), indent=1, default=str))
    store = out / "predictive.zarr"
    # the held-out window runs at its own operating speed (an input the driller sets, as the
    # measured drive follows the window's own channel): 8.57 rad/s against 8.75 on 30-39 s
    predictive = _drive(replace(load_config(model_path),
                                operation={"top_speed": mean_top_speed(HELD_OUT)}),
                        HELD_OUT[0] - TRANSIENT, drive)
    (out / "predictive.toml").write_text(predictive.text)
    Campaign(load_config(out / "predictive.toml"), store, samples=samples, seed=seed,
             n_jobs=n_jobs, progress=False).run()
    build_report(store, test, out / "report", title="Test rig: held-out 39-48 s against the "
                 "model calibrated on 30-39 s")
    comparison = json.loads((out / "report" / "comparison.json").read_text())
    rows = {r["indicator"]: r for r in comparison["indicators"]}
    inside = [n for n, r in rows.items() if r["verdict"] == "consistent"]
    period, peak = rows["period"], rows["speed_max"]
    result = {
        "inside": len(inside), "indicators": len(rows), "outside": sorted(set(rows) - set(inside)),
        "period_error": _ratio(period) - 1, "peak_speed_error": _ratio(peak) - 1, **facts,
        "top_speed": top, "held_out_top_speed": predictive.operation.top_speed, "posterior": {k: cal.posterior_[k]["median"] for k in cal.posterior_},
        "wall_s": time.perf_counter() - started}
    print(f"rig, held-out 39-48 s: {result['inside']} of {result['indicators']} indicators inside "
          f"the 95 % bands; outside: {', '.join(result['outside']) or '-'}")
    print(f"  period {period['measured']:.4g} s measured, {_ratio(period) * period['measured']:.4g} s "
          f"simulated median ({100 * result['period_error']:+.1f} %); peak bit speed {peak['measured']:.4g} "
          f"measured, {_ratio(peak) * peak['measured']:.4g} rad/s simulated ({100 * result['peak_speed_error']:+.1f} %)")
    print("  posterior medians: " + ", ".join(f"{k} {v:.4g}" for k, v in result["posterior"].items()))
    speeds = f"the windows' mean top speeds, {top:.3g} and {predictive.operation.top_speed:.3g} rad/s"
    shown = {"measured": "the record's top speed", "pi": f"a PI drive set at {speeds}"}.get(
        drive, f"held at {speeds}")
    print(f"  top: {shown}; {result['wall_s']:.0f} s; outputs in {out}")
    return result


def _ratio(row: dict) -> float:
    """Simulated median over measured (NaN where no realization gives the indicator)."""
    return float("nan") if row["simulated_median"] is None else row["simulated_median"] / row["measured"]


def _sensor_text(sensor: dict, cutoff) -> str:
    fall, rec, raw, fil = sensor["spectral_fall"], sensor["record"], sensor["raw"], sensor["filtered"]
    used = "none" if cutoff is None else f"{cutoff:.3g} Hz"
    return (f"  the record's low-pass, from its spectrum's fall from 5-15 to 25-35 Hz ({fall['record']:.2f} "
            f"decades; the stand-in's raw cycle {fall['raw']:.2f}): estimated "
            + ("none" if sensor["cutoff"] is None else f"{sensor['cutoff']:.3g} Hz") + f", in use {used}"
            + f"\n    check: minimum bit speed record {rec['speed_min']:.3g}, cycle raw {raw['speed_min']:.2g}, "
              f"filtered {fil['speed_min']:.3g} rad/s; breakaway torque record {rec['breakaway_torque']:.3g}, "
              f"raw {raw['breakaway_torque']:.3g}, filtered {fil['breakaway_torque']:.3g} N m"
            + "\n    the torque's fall: record {:.2f} decades, the cycle filtered {:.2f}; the torque alone "
              "would give {}".format(sensor["torque"]["record_fall"], sensor["torque"]["filtered_fall"],
                                     "none" if sensor["torque"]["cutoff"] is None else
                                     f"{sensor['torque']['cutoff']:.3g} Hz"))


def _pi_text(facts: dict) -> str:
    sh, ln, c = facts["shaft"], facts["drive_line"], facts["least_squares_cycle"]
    return (f"  momentum balances, 30-39 s: bit inertia {sh['inertia']:.3g} kg m2, shaft {sh['stiffness']:.3g} "
            f"N m/rad, damping {sh['damping']:.3g} N m s/rad (R2 {sh['r2']:.2f}); motor line kp "
            f"{ln['kp']:.3g} N m s/rad, no-load speed {ln['no_load_speed']:.3g} rad/s, top inertia "
            f"{ln['inertia']:.2g} kg m2, ki {ln['ki']:.2g} (R2 {ln['r2']:.2f}); PI stand-in: top "
            f"inertia {facts['top_inertia']:.3g} kg m2, elastic mode's ratio {facts['damping_ratio']:.3g}, "
            f"hysteresis g1 {facts['hysteresis']['g1']:.3g} (held)"
            + "\n  its cycle with the law's least-squares fit (no fluctuation): bit speed {:.3g} to {:.3g}, "
              "top speed {:.3g} to {:.3g} rad/s, bit torque {:.3g} to {:.3g} N m, period {:.3g} s".format(
                *c["bit_speed"], *c["top_speed"], *c["bit_torque"], c["period"]))


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="rig-out")
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--drive", choices=("stiff", "measured", "pi"), default="pi",
                        help="a PI drive and structure from the record's momentum balances "
                             "(default; the law and the stiffness and inertia scales calibrated), the top "
                             "held at the record's mean speed, or following its top-speed channel")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--rounds", type=int, default=6, help="the calibration's largest number of rounds")
    parser.add_argument("--per-round", type=int, default=PER_ROUND, help="the calibration's simulations a round")
    parser.add_argument("--structure", default=None,
                        help="structural unknowns calibrated beside the law, comma-separated "
                             "(stiffness, inertia, damping, drive_gain); default by drive")
    parser.add_argument("--low-pass", default="record",
                        help="with --drive pi, the record's channels' low-pass seen on the simulations: "
                             "'record' (estimated on 30-39 s, default), 'none', or a cutoff in Hz")
    args = parser.parse_args()
    if args.low_pass not in ("record", "none"):
        try:
            float(args.low_pass)
        except ValueError:
            parser.error(f"--low-pass must be 'record', 'none' or a cutoff in Hz, got {args.low_pass!r}")
    if args.drive != "pi" and args.low_pass != "record":
        parser.error(f"--low-pass applies with --drive pi only (got --drive {args.drive})")
    main(out=args.out, n_jobs=args.jobs, drive=args.drive, seed=args.seed, rounds=args.rounds,
         per_round=args.per_round, low_pass=args.low_pass,
         structure=tuple(args.structure.split(",")) if args.structure else None)
