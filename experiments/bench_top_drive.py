"""The cost of the top-drive models (issue 13): a step of the PI and measured drives against the
stiff drive's, in one process. Prints its figures; run ``python experiments/bench_top_drive.py``.

Field case, 10 modes (11 with the PI drive's rigid rotation), 60 s at dt 0.512 ms, 50 Hz output;
CPU time of the calling thread (the kernels run on it), best of ``--repeats``:

1. batches of 256 realizations (random a0, as in a campaign), C kernel;
2. one realization, C kernel;
3. a drive whose dynamics are the stiff drive's (a PI drive of 10^7 kg m^2, a constant measured
   speed), so that the ratio is the cost of a step and not of other dynamics.

With ``--numpy`` the NumPy kernel instead: its folded drive step against its coupled one (the
path mud damping runs, which ran the drives before the fold) in one process, and the largest
difference of their bit speeds.

With ``--against LIB`` (another build of the C kernel, e.g. a copy of an older commit's
``_kernel*.so``) the two builds run in interleaved rounds in one process (the 2-core machine is
shared: only ratios taken together are trustworthy): each drive's time in both, their ratio
and each build's ratio to its own stiff drive.
"""

from __future__ import annotations

import argparse
import ctypes
import time

import numpy as np

from stickslip.config.parse import Config
from stickslip.model.bitrock.effects import SolverEffects
from stickslip.model.top_drive import TopDrive, critically_damped
from stickslip.solver import kernel
from stickslip.solver.scheme import integrate

OMEGA = 12.57


def cases():
    return (("stiff", None),
            ("measured, constant speed", TopDrive("measured", speed=np.full(61, OMEGA), rate=1.0)),
            ("PI, 1e7 kg m2 (stiff dynamics)", critically_damped(1e7, 0.01)),
            ("PI, Well A (2900 kg m2, 38e3, 100e3)", TopDrive("pi", inertia=2900.0, kp=38e3, ki=100e3)))


def _seconds(model, law, n, drive, duration):
    """CPU seconds of one call (the kernel runs on the calling thread) and its bit speeds."""
    started = time.thread_time()
    res = integrate(model, law, top_speed=OMEGA, duration=duration, n_realizations=n,
                    effects=SolverEffects(top_drive=drive))
    return time.thread_time() - started, res["bit_speed"]


def against(other_lib: str, rounds: int = 5, duration: float = 20.0, batch: int = 256) -> dict:
    """This build against ``other_lib`` in interleaved rounds (best of each), CPU ms per 60 s
    realization; one realization runs 60 s (its call overhead diluted). Also the largest
    difference of the two builds' bit speeds, relative to their largest."""
    other = ctypes.CDLL(other_lib)
    other.stickslip_integrate.argtypes = [ctypes.POINTER(kernel.KernelArgs), ctypes.c_int]
    other.stickslip_integrate.restype = ctypes.c_int
    mine = kernel._LIB  # swapped between the runs
    config = Config()
    model = config.modal_model()
    law = config.bit.build(a0=4705.8 * np.random.default_rng(0).gamma(100.0, 0.01, batch))
    sizes = ((f"{batch} a call", law, batch, duration), ("1 a call", config.bit.build(), 1, 60.0))
    best, speeds = {}, {}
    for _ in range(rounds):
        for name, drive in cases():
            for size, lw, n, seconds in sizes:
                for which, lib in (("other", other), ("this", mine)):
                    kernel._LIB = lib
                    try:
                        t, speeds[(name, size, which)] = _seconds(model, lw, n, drive, seconds)
                    finally:
                        kernel._LIB = mine
                    key = (name, size, which)
                    best[key] = min(best.get(key, np.inf), t / n * 60.0 / seconds)
    print(f"against {other_lib}: CPU ms per 60 s realization, best of {rounds} interleaved rounds "
          f"(batches of {duration:g} s runs); x stiff: the drive's cost over the same build's stiff drive")
    print(f"{'drive':40s} {'size':>10s} {'other':>7s} {'this':>7s} {'other/this':>10s} "
          f"{'x stiff':>8s} {'(other)':>8s} {'bit speeds':>10s}")
    stiff = cases()[0][0]
    for name, _ in cases():
        for size, *_ in sizes:
            o, t = best[(name, size, "other")], best[(name, size, "this")]
            a, b = speeds[(name, size, "other")], speeds[(name, size, "this")]
            differ = np.max(np.abs(a - b)) / np.max(np.abs(a))
            print(f"{name:40s} {size:>10s} {1e3 * o:7.2f} {1e3 * t:7.2f} {o / t:10.2f} "
                  f"{t / best[(stiff, size, 'this')]:8.2f} {o / best[(stiff, size, 'other')]:8.2f} "
                  f"{'same bits' if np.array_equal(a, b) else f'{differ:9.1e}':>10s}")
    return best


def best_time(model, law, n, drive, repeats, duration, kernel_name=None):
    best = np.inf
    for _ in range(repeats):
        started = time.process_time()
        res = integrate(model, law, top_speed=OMEGA, duration=duration, n_realizations=n,
                        effects=SolverEffects(top_drive=drive), kernel_name=kernel_name)
        best = min(best, time.process_time() - started)
    return best / n, res["bit_speed"]


def numpy_part(repeats: int = 2, duration: float = 6.0, batch: int = 256) -> dict:
    """The NumPy kernel's drives: the folded step against the coupled one (mud damping's path,
    which ran the drives before the fold), in one process, CPU ms per 60 s realization (runs of
    ``duration`` s scaled; one realization alone on 3 s)."""
    from stickslip.solver import kernel_numpy

    config = Config()
    model = config.modal_model()
    law = config.bit.build(a0=4705.8 * np.random.default_rng(0).gamma(100.0, 0.01, batch))
    one = config.bit.build()
    folded_route = kernel_numpy._coupled
    coupled_route = lambda a: bool(a["has_extra"])  # noqa: E731 (the routing before the fold)
    print(f"NumPy kernel: CPU ms per 60 s realization, best of {repeats} ({duration:g} s runs of "
          f"{batch} a call, 3 s runs of 1, scaled); folded against coupled in one process")
    print(f"{'drive':40s} {f'{batch} a call':>11s} {'x stiff':>8s} {'coupled':>8s} {'ratio':>6s} "
          f"{'1 a call':>9s} {'x stiff':>8s} {'coupled':>8s} {'ratio':>6s} {'bit speeds':>10s}")
    out, base = {}, None
    for name, drive in cases():
        row, speeds = [], []
        for lw, n, seconds in ((law, batch, duration), (one, 1, 3.0)):
            for route in (folded_route, coupled_route):
                kernel_numpy._coupled = route
                try:
                    t, speed = best_time(model, lw, n, drive, repeats, seconds, "numpy")
                finally:
                    kernel_numpy._coupled = folded_route
                row.append(1e3 * t * 60.0 / seconds)
                speeds.append(speed)
        base = base or row
        out[name] = row
        differ = max(np.max(np.abs(speeds[0] - speeds[1])) / np.max(np.abs(speeds[1])),
                     np.max(np.abs(speeds[2] - speeds[3])) / np.max(np.abs(speeds[3])))
        print(f"{name:40s} {row[0]:11.2f} {row[0] / base[0]:8.2f} {row[1]:8.2f} {row[1] / row[0]:6.2f} "
              f"{row[2]:9.1f} {row[2] / base[2]:8.2f} {row[3]:8.1f} {row[3] / row[2]:6.2f} {differ:10.1e}")
    return out


def main(repeats: int = 3, duration: float = 60.0, batch: int = 256) -> dict:
    if "c" not in kernel.available():
        print("the compiled kernel is not built: nothing to measure")
        return {}
    config = Config()
    model = config.modal_model()
    rng = np.random.default_rng(0)
    law = config.bit.build(a0=4705.8 * rng.gamma(100.0, 0.01, batch))
    one = config.bit.build()
    out = {}
    print(f"kernel: {kernel.BUILD}; {duration:g} s field-case realizations, CPU ms per "
          f"realization (best of {repeats})")
    print(f"{'drive':40s} {f'{batch} a call':>11s} {'ratio':>6s} {'1 a call':>9s} {'ratio':>6s}")
    base = None
    for name, drive in cases():
        many = 1e3 * best_time(model, law, batch, drive, repeats, duration)[0]
        single = 1e3 * best_time(model, one, 1, drive, repeats, duration)[0]
        base = base or (many, single)
        out[name] = (many, single)
        print(f"{name:40s} {many:11.2f} {many / base[0]:6.2f} {single:9.2f} {single / base[1]:6.2f}")
    return out


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--against", default=None, metavar="LIB",
                        help="another build of the C kernel (a .so) to time against this one")
    parser.add_argument("--numpy", action="store_true",
                        help="the NumPy kernel's drives instead: the folded step against the coupled one")
    args = parser.parse_args()
    if args.numpy:
        numpy_part(max(args.repeats - 1, 1))
    elif args.against and "c" in kernel.available():
        against(args.against, max(args.repeats, 5))
    else:
        main(args.repeats)
