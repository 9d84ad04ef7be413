"""External check of stickslip's statistics on records from an independent simulator.

For each well (wells.py) and truth seed: draw a truth near the seed's law, make record A
(calibration) and record B (held out: same truth, another fluctuation path and sensor noise)
with simulator.py, then run the chain through the CLI as a user would:

    stickslip identify A --law hysteretic --json
    stickslip calibrate A --config WELL.toml --out MODEL.toml --json SUMMARY.json
    stickslip campaign MODEL.toml --samples 100 --jobs 2 --seed S --out P.zarr
    stickslip report --campaign P.zarr --record B --out DIR      (and on A, in-sample)
    stickslip diagnose A --config WELL.toml --json D.json

Every step is skipped when its output exists (rerun = resume); each command's stdout, stderr,
exit code and wall time go to RUN/log.jsonl. The table is printed and saved to results.txt.

    python run_chain.py --wells w3km --seeds 1            # one pair end to end
    python run_chain.py --wells w3km,w2km --seeds 1-4     # the study
    python run_chain.py --table-only                      # re-print from what is on disk
"""
from __future__ import annotations

import argparse
import json
import math
import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from simulator import Law, add_noise, simulate, stick_slip_stats, write_csv  # noqa: E402
from wells import WELLS  # noqa: E402

STICKSLIP = str(Path(sys.executable).with_name("stickslip"))


def draw_truth(well_key: str, seed: int) -> dict:
    rng = np.random.default_rng([seed, 7 + list(WELLS).index(well_key)])
    return {"a0": float(rng.uniform(4000, 6000)), "a1": 8000.0,
            "a2": float(rng.uniform(3.0, 5.0)), "a3": float(rng.uniform(3.0, 5.0)),
            "g1": float(rng.uniform(1.0, 2.0)), "g2": float(rng.uniform(2.5e-3, 3.5e-3)),
            "torque_std": float(rng.uniform(0.05, 0.10)),
            "torque_corr_time": float(rng.uniform(0.7, 1.3)),
            "speed_noise": float(rng.uniform(0.05, 0.10)),
            "torque_noise_frac": float(rng.uniform(0.01, 0.02))}


def make_records(run: Path, well_key: str, seed: int, duration: float, rate: float, dt: float):
    truth_path = run / "truth.json"
    if (run / "A.csv").exists() and (run / "B.csv").exists() and truth_path.exists():
        return json.loads(truth_path.read_text())
    tr = draw_truth(well_key, seed)
    well = WELLS[well_key]
    law = Law(tr["a0"], tr["a1"], tr["a2"], tr["a3"], tr["g1"], tr["g2"])
    info = {}
    for name, sub in (("A", 0), ("B", 1)):
        t0 = time.time()
        res = simulate(well, law, duration, dt=dt, rate=rate, fluct_std=tr["torque_std"],
                       fluct_time=tr["torque_corr_time"], rng=[seed, sub, 11])
        v, tq, sig_t = add_noise(res, tr["speed_noise"], tr["torque_noise_frac"], [seed, sub, 12])
        write_csv(run / f"{name}.csv", res["time"], v, tq)
        st = stick_slip_stats(res["time"], res["bit_speed"], well.top_speed)
        st.update(torque_noise_std=sig_t, mean_torque=float(np.mean(res["bit_torque"])),
                  wall_s=time.time() - t0)
        info[name] = st
    tr.update(well=well_key, seed=seed, duration=duration, rate=rate, dt=dt,
              g1g2=tr["g1"] * tr["g2"], records=info)
    truth_path.write_text(json.dumps(tr, indent=1))
    return tr


def run_cmd(run: Path, tag: str, args: list, outputs: list):
    if all((run / o).exists() for o in outputs):
        return None
    t0 = time.time()
    p = subprocess.run([STICKSLIP] + args, cwd=run, capture_output=True, text=True)
    entry = {"tag": tag, "cmd": "stickslip " + " ".join(args), "rc": p.returncode,
             "wall_s": round(time.time() - t0, 1), "stdout": p.stdout[-4000:],
             "stderr": p.stderr[-4000:]}
    with open(run / "log.jsonl", "a") as f:
        f.write(json.dumps(entry) + "\n")
    print(f"  [{tag}] rc={p.returncode} {entry['wall_s']} s"
          + ("" if p.returncode == 0 else f"  stderr: {p.stderr.strip()[-600:]}"), flush=True)
    return entry


def well_config(run: Path, well_key: str, modes: int | None) -> str:
    """The well's config, or a copy in the run folder with ``[model] modes`` set to ``modes``."""
    source = HERE / "configs" / f"{well_key}.toml"
    if modes is None:
        return str(source)
    text = re.sub(r"(?m)^modes = \d+", f"modes = {modes}", source.read_text())
    (run / "config.toml").write_text(text)
    return str(run / "config.toml")


def chain(run: Path, well_key: str, seed: int, samples: int, jobs: int, structure=None,
          diagnose=True, modes=None):
    cfg = well_config(run, well_key, modes)
    extra = ["--structure", structure] if structure else []
    run_cmd(run, "identify", ["identify", "A.csv", "--law", "hysteretic", "--json", "identify.json"],
            ["identify.json"])
    run_cmd(run, "calibrate", ["calibrate", "A.csv", "--config", cfg, "--out", "model.toml",
                               "--json", "summary.json", "--jobs", str(jobs), "--seed", str(seed),
                               "--quiet"] + extra, ["summary.json", "model.toml"])
    if (run / "model.toml").exists():
        run_cmd(run, "campaign", ["campaign", "model.toml", "--samples", str(samples), "--jobs",
                                  str(jobs), "--seed", str(seed), "--out", "P.zarr"], ["P.zarr"])
    if (run / "P.zarr").exists():
        run_cmd(run, "report B", ["report", "--campaign", "P.zarr", "--record", "B.csv", "--out",
                                  "report_B"], ["report_B/comparison.json"])
        run_cmd(run, "report A", ["report", "--campaign", "P.zarr", "--record", "A.csv", "--out",
                                  "report_A"], ["report_A/comparison.json"])
    if diagnose:
        run_cmd(run, "diagnose", ["diagnose", "A.csv", "--config", cfg, "--json", "diagnose.json"],
                ["diagnose.json"])


def load(p: Path):
    try:
        return json.loads(p.read_text())
    except Exception:
        return None


def fmt(x, nd=4):
    if x is None:
        return "-"
    if isinstance(x, float):
        return f"{x:.{nd}g}"
    return str(x)


def table(runs: list, out=sys.stdout):
    lines = []
    p = lambda s="": lines.append(s)
    tot_in = tot_n = 0
    per_well = {}
    cover = {}
    p("== held-out coverage (report on B; in-sample report on A) ==")
    p(f"{'run':<12} {'cycles A/B':>10} {'period A':>8} {'B inside':>9} {'A inside':>9}  outside on B (percentile)")
    for run in runs:
        tr = load(run / "truth.json")
        if tr is None:
            continue
        cB = load(run / "report_B" / "comparison.json")
        cA = load(run / "report_A" / "comparison.json")
        rec = tr["records"]
        def inside(c):
            if c is None:
                return None, None, []
            ind = c["indicators"]
            ok = [i for i in ind if i.get("verdict") == "consistent"]
            bad = [f"{i['indicator']}({fmt(i.get('percentile'), 3)})" for i in ind
                   if i.get("verdict") != "consistent"]
            return len(ok), len(ind), bad
        kB, nB, badB = inside(cB)
        kA, nA, _ = inside(cA)
        if nB:
            tot_in += kB
            tot_n += nB
            w = per_well.setdefault(tr["well"], [0, 0])
            w[0] += kB
            w[1] += nB
        p(f"{run.name:<12} {rec['A']['cycles']:>4}/{rec['B']['cycles']:<5} "
          f"{rec['A']['period_median']:>8.3f} {fmt(kB)}/{fmt(nB):<6} {fmt(kA)}/{fmt(nA):<6}  {', '.join(badB)}")
    for w, (k, n) in per_well.items():
        p(f"  well {w}: {k}/{n} = {100 * k / n:.0f} % of held-out indicators inside the 95 % bands")
    if tot_n:
        p(f"  overall: {tot_in}/{tot_n} = {100 * tot_in / tot_n:.0f} %")
    p()
    p("== calibrated posterior 95 % intervals vs truth (summary.json) ==")
    names = [("a0", "a0"), ("a2", "a2"), ("a3", "a3"), ("g1g2", "g1g2"), ("torque_std", "torque_std"),
             ("torque_correlation_time", "torque_corr_time")]
    p(f"{'run':<12} " + " ".join(f"{n:>30}" for n, _ in names))
    for run in runs:
        tr = load(run / "truth.json")
        sm = load(run / "summary.json")
        if tr is None or sm is None:
            continue
        cells = []
        for n, tkey in names:
            post = sm.get("posterior", {}).get(n)
            truth = tr.get(tkey)
            if post is None:
                cells.append(f"{'-':>30}")
                continue
            ok = post["q025"] <= truth <= post["q975"]
            if n != "torque_correlation_time":
                c = cover.setdefault(n, [0, 0])
                c[0] += ok
                c[1] += 1
            cells.append(f"{fmt(truth, 3)} in [{fmt(post['q025'], 3)},{fmt(post['q975'], 3)}]"
                         f"{'' if ok else ' OUT'}".rjust(30))
        p(f"{run.name:<12} " + " ".join(cells))
    for n, (k, m) in cover.items():
        p(f"  {n}: truth inside the 95 % interval {k}/{m}")
    p("  (torque_correlation_time: the project's OU time vs this simulator's integral time of a"
      " Gaussian-correlated process: not the same quantity, not counted)")
    p()
    p("== identify (least squares on A) vs truth ==")
    ci_cov = {}
    p(f"{'run':<12} {'a0 est/truth':>18} {'a2 est/truth':>14} {'a3 est/truth':>14} {'g1g2 est/truth':>22} {'g1':>7} {'g2':>9}  branch / notes")
    for run in runs:
        tr = load(run / "truth.json")
        idj = load(run / "identify.json")
        if tr is None or idj is None:
            continue
        pr = idj.get("parameters", {})
        g1g2 = pr.get("g1g2", (pr.get("g1") or 0) * (pr.get("g2") or 0) if pr.get("g1") is not None else None)
        ci = idj.get("confidence_intervals_95", {})
        def mark(n):
            c = ci.get(n)
            if not c:
                return ""
            ok = c[0] <= tr[n] <= c[1]
            ci_cov.setdefault(n, [0, 0])
            ci_cov[n][0] += ok
            ci_cov[n][1] += 1
            return "" if ok else "*"
        p(f"{run.name:<12} {fmt(pr.get('a0'))+'/'+fmt(tr['a0'])+mark('a0'):>18} {fmt(pr.get('a2'), 3)+'/'+fmt(tr['a2'], 3)+mark('a2'):>14} "
          f"{fmt(pr.get('a3'), 3)+'/'+fmt(tr['a3'], 3)+mark('a3'):>14} {fmt(g1g2, 3)+'/'+fmt(tr['g1g2'], 3)+mark('g1g2'):>22} "
          f"{fmt(pr.get('g1'), 3):>7} {fmt(pr.get('g2'), 3):>9}  {idj.get('branch', '')}")
    p("  (* = truth outside identify's 95 % confidence interval) " + ", ".join(
        f"{n} {k}/{m} inside" for n, (k, m) in ci_cov.items()))
    p()
    p("== diagnose A --config WELL.toml ==")
    p(f"{'run':<12} {'missing_effect':>18} {'explained':>9} {'gap_before':>10} {'gap_after':>9}  effects")
    for run in runs:
        d = load(run / "diagnose.json")
        if d is None:
            continue
        p(f"{run.name:<12} {fmt(d.get('missing_effect')):>18} {fmt(d.get('explained')):>9} "
          f"{fmt(d.get('gap_before')):>10} {fmt(d.get('gap_after')):>9}  {d.get('effects')}")
    p()
    p("== wall time per step (s) ==")
    for run in runs:
        lg = run / "log.jsonl"
        if not lg.exists():
            continue
        ents = [json.loads(l) for l in lg.read_text().splitlines() if l.strip()]
        p(f"{run.name:<12} " + ", ".join(f"{e['tag']} {e['wall_s']}" + ("" if e["rc"] == 0 else f" (rc {e['rc']})")
                                        for e in ents))
    text = "\n".join(lines)
    print(text, file=out)
    return text


def parse_seeds(s: str):
    out = []
    for part in s.split(","):
        if "-" in part:
            a, b = part.split("-")
            out += list(range(int(a), int(b) + 1))
        else:
            out.append(int(part))
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--wells", default="w3km,w2km")
    ap.add_argument("--seeds", default="1-4")
    ap.add_argument("--duration", type=float, default=250.0, help="record length, s")
    ap.add_argument("--rate", type=float, default=100.0, help="record sampling rate, Hz")
    ap.add_argument("--dt", type=float, default=1.0e-3, help="simulator step, s")
    ap.add_argument("--samples", type=int, default=100)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--out", default=str(HERE / "runs"))
    ap.add_argument("--records-only", action="store_true")
    ap.add_argument("--table-only", action="store_true")
    ap.add_argument("--structure", help="calibrate's --structure (e.g. damping); records are taken "
                    "from --records-from where they exist there")
    ap.add_argument("--records-from", default=str(HERE / "runs"))
    ap.add_argument("--no-diagnose", action="store_true")
    ap.add_argument("--modes", type=int, help="run the chain on the well's config with this many "
                    "[model] modes (what a user following calibrate's modes note does)")
    ap.add_argument("--results", default=str(HERE / "results.txt"))
    args = ap.parse_args(argv)
    root = Path(args.out)
    runs = []
    for w in args.wells.split(","):
        for s in parse_seeds(args.seeds):
            run = root / f"{w}_s{s}"
            runs.append(run)
            if args.table_only:
                continue
            run.mkdir(parents=True, exist_ok=True)
            source = Path(args.records_from) / run.name
            for name in ("A.csv", "B.csv", "truth.json"):
                if (source / name).exists() and not (run / name).exists() and source != run:
                    shutil.copyfile(source / name, run / name)
            print(f"{run.name}: records", flush=True)
            tr = make_records(run, w, s, args.duration, args.rate, args.dt)
            print(f"  truth a0 {tr['a0']:.0f} a2 {tr['a2']:.2f} a3 {tr['a3']:.2f} g1 {tr['g1']:.2f} "
                  f"g2 {tr['g2']:.2e} std {tr['torque_std']:.3f}; A: {tr['records']['A']}", flush=True)
            if not args.records_only:
                chain(run, w, s, args.samples, args.jobs, args.structure, not args.no_diagnose,
                      args.modes)
    text = table([r for r in runs if r.exists()])
    if not args.records_only:
        Path(args.results).write_text(text + "\n")


if __name__ == "__main__":
    main()
