"""The NumPy kernel against another version of kernel_numpy.py, in interleaved rounds in one
process (CPU time, best of each): bench_solver's batch (1,000 realizations of the field case,
random a0 and g1), per 60 s realization and core, the ratio other / this, and the largest
relative difference of their bit speeds.

    python experiments/bench_numpy_kernel.py --other /tmp/kernel_numpy_orig.py
"""

from __future__ import annotations

import argparse
import importlib.util
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

os.environ.setdefault("STICKSLIP_KERNEL", "numpy")

sys.path.insert(0, str(Path(__file__).parent))
from bench_solver import OMEGA, random_law  # noqa: E402

from stickslip.model.drillstring import field_case  # noqa: E402
from stickslip.model.modal import modal_model  # noqa: E402
from stickslip.solver import kernel_numpy  # noqa: E402
from stickslip.solver.scheme import integrate  # noqa: E402


def load(path: str):
    spec = importlib.util.spec_from_file_location("kernel_numpy_other", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def main(other_path: str, batch: int = 1000, duration: float = 2.0, rounds: int = 5) -> dict:
    other = load(other_path)
    mine = kernel_numpy.run
    model, law = modal_model(field_case()), random_law(batch, seed=7)
    best, speeds = {}, {}
    for _ in range(rounds):
        for which, run in (("other", other.run), ("this", mine)):
            kernel_numpy.run = run
            try:
                start = time.thread_time()
                res = integrate(model, law, top_speed=OMEGA, duration=duration, kernel_name="numpy")
                best[which] = min(best.get(which, math.inf), time.thread_time() - start)
            finally:
                kernel_numpy.run = mine
            speeds[which] = np.asarray(res["bit_speed"])
    per = {k: v / batch * 60.0 / duration for k, v in best.items()}
    diff = float(np.max(np.abs(speeds["this"] - speeds["other"]) / np.maximum(np.abs(speeds["other"]), 1.0)))
    print(f"NumPy kernel, {batch} realizations a call, {duration:g} s runs scaled to 60 s, best of {rounds} "
          f"interleaved rounds: other {per['other'] * 1e3:.2f} ms, this {per['this'] * 1e3:.2f} ms per "
          f"realization and core: other / this = {per['other'] / per['this']:.2f}; "
          f"bit speeds: max relative difference {diff:.1e}")
    return {"other_s": per["other"], "this_s": per["this"], "ratio": per["other"] / per["this"], "diff": diff}


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--other", required=True, help="another kernel_numpy.py")
    parser.add_argument("--batch", type=int, default=1000)
    parser.add_argument("--duration", type=float, default=2.0)
    parser.add_argument("--rounds", type=int, default=5)
    args = parser.parse_args()
    main(args.other, args.batch, args.duration, args.rounds)
