"""Solver speed and memory (issues: core, kernel). Prints its figures; run
``python experiments/bench_solver.py``.

Times are the CPU time of the calling thread (the kernels run on it), best of several runs:
on a shared machine this is steadier than wall time and is the cost per core.

1. One 60 s realization of the field case (10 modes, dt 0.512 ms): the compiled kernel against a
   straightforward per-step NumPy loop of the same equations (same scheme), timed in this run.
2. The C kernel's block widths (8 to 32 lanes, batch of 256): the default width
   (``stickslip.solver.kernel.BLOCK_LANES``) is the one this prints fastest.
3. Batched realizations (random parameters, as in a campaign): time per 60 s realization on
   one core for several batch sizes.
4. The NumPy kernel (the fallback without a compiler): 1,000 realizations a call and one
   realization, and its ratios to the C kernel on the same runs.
5. A 3,600 s run at 50 Hz output: peak resident memory of a fresh process.
6. With ``--against LIB`` (another build of the C kernel, e.g. of an older commit's
   ``csrc/*.c`` with setup.py's flags): that build and this one timed in interleaved rounds
   in this process (batch of 256 in 16 lanes, 64 in 8 lanes, one realization), their ratios,
   and whether their results are bit-identical.
"""

from __future__ import annotations

import argparse
import ctypes
import hashlib
import importlib.util
import math
import subprocess
import sys
import time

import numpy as np

from stickslip.solver import kernel
from stickslip.model.bitrock import hysteretic_law
from stickslip.model.drillstring import field_case
from stickslip.model.modal import modal_model
from stickslip.solver.scheme import DELTA, GAMMA, integrate

OMEGA = 12.57


def numpy_loop(model, law, top_speed, duration, dt=0.512e-3):
    """The same ARS(2,2,2) step as the kernel, one NumPy vector operation at a time.
    Returns the bit speed at every step (for the agreement check)."""
    p = {k: float(np.asarray(v)[0]) for k, v in law.kernel_parameters(1).items()}
    om2, txo, phi = model.omega**2, 2 * model.damping_ratio * model.omega, model.phi_bit
    cg = GAMMA * dt * float(phi @ phi)
    q, v = np.zeros(model.modes), np.zeros(model.modes)

    def tanh(x):
        return 1.0 if x > 19.0 else (-1.0 if x < -19.0 else 1.0 - 2.0 / (math.exp(2.0 * x) + 1.0))

    def f(w):
        x = p["a1"] * w
        t = tanh(x)
        slope = 0.0 if abs(x) > 19.0 else p["a1"] * (1 - t * t)
        inv = 1.0 / (1 + p["a3"] * w * w)
        return t + p["a2"] * w * inv, slope + p["a2"] * (1 - p["a3"] * w * w) * inv * inv

    last = {"w": top_speed, "wb": top_speed, "scale": 0.0, "inv_slope": 1.0}  # the last solve

    def solve(wb, c, scale):
        # the guess: a Newton step from the last root w0 on this equation (c = scale H), with
        # the last slope and c f(w0) ~ (scale / scale_old) (wb_old - w0), as the kernel does
        w0 = last["w"]
        ratio = scale / last["scale"] if last["scale"] != 0.0 else 0.0
        guess = w0 - ((w0 - wb) + ratio * (last["wb"] - w0)) * last["inv_slope"]
        last.update(wb=wb, scale=scale)
        if wb == 0.0 or c == 0.0:
            last.update(w=wb, inv_slope=1.0)
            return wb
        lo, hi = (0.0, wb) if wb > 0 else (wb, 0.0)
        w = min(max(guess, lo), hi)
        last["inv_slope"] = 1.0
        for _ in range(80):
            val, slope = f(w)
            g = w - wb + c * val
            if g == 0.0:
                last["w"] = w
                return w
            lo, hi = (lo, w) if g > 0 else (w, hi)
            dg = 1 + c * slope
            wn = w - g / dg if dg > 0 else 0.5 * (lo + hi)
            last["inv_slope"] = 1 / dg if dg > 0 else 1.0
            tol = 1e-7 if abs(p["a1"] * w) > 19.0 else 1e-11
            if abs(wn - w) <= tol * (1.0 + abs(wn)):
                last["w"] = wn
                return wn
            if not lo < wn < hi:
                wn = 0.5 * (lo + hi)
            w = wn
        last["w"] = w
        return w

    def factor(wb, g1_tanh):
        return max(1 + np.sign(wb) * g1_tanh, 0.0)

    n_steps = int(math.ceil(duration / dt - 1e-9))
    speeds = np.empty(n_steps + 1)
    speeds[0] = w_old = top_speed
    torque3 = p["a0"] * f(top_speed)[0]
    acc_old = 0.0
    for n in range(n_steps):
        hyst = p["g1"] * tanh(p["g2"] * acc_old) if p["g1"] != 0.0 else 0.0
        e1v = -om2 * q - txo * v
        q2 = q + GAMMA * dt * v
        v2 = v + GAMMA * dt * e1v
        wb = top_speed + phi @ v2
        w2 = solve(wb, cg * p["a0"] * factor(wb, hyst), cg * p["a0"])
        torque2 = (wb - w2) / cg
        v2 = v2 - GAMMA * dt * phi * torque2
        e2v = -om2 * q2 - txo * v2
        q = q + dt * (DELTA * v + (1 - DELTA) * v2)
        v = v + dt * (DELTA * e1v + (1 - DELTA) * e2v) - dt * (1 - GAMMA) * phi * torque2
        wb = top_speed + phi @ v
        w3 = solve(wb, cg * p["a0"] * factor(wb, hyst), cg * p["a0"])
        torque3 = (wb - w3) / cg
        v = v - GAMMA * dt * phi * torque3
        acc_old = (w3 - w_old) * (1 / dt)
        w_old = w3
        speeds[n + 1] = w_old
    return speeds


KERNEL = "c" if "c" in kernel.available() else "numpy"  # what is measured as "the kernel"


def time_kernel(model, law, duration, repeats=3, output_rate=50.0, lanes=None, kernel_name=None):
    """Best CPU time (s) of ``repeats`` runs."""
    best = math.inf
    for _ in range(repeats):
        start = time.thread_time()
        integrate(model, law, top_speed=OMEGA, duration=duration, output_rate=output_rate,
                  lanes=lanes, kernel_name=kernel_name or KERNEL)
        best = min(best, time.thread_time() - start)
    return best


def random_law(size, seed=None):
    rng = np.random.default_rng(size if seed is None else seed)  # random parameters, as in a campaign
    return hysteretic_law(a0=rng.uniform(4300.0, 5100.0, size), g1=rng.uniform(1.6, 2.2, size))


def peak_memory_mb(duration: float) -> tuple[float, float]:
    """Peak RSS (MB) of a fresh process after imports and a 1 s run, and after the long run: the
    process's own high-water mark (Linux's VmHWM; ru_maxrss elsewhere, which Linux carries over
    from the parent through vfork and exec: after this bench's NumPy runs it read the parent's
    227 MB)."""
    code = ("import resource, sys; from stickslip.model.bitrock import hysteretic_law;"
            "from stickslip.model.drillstring import field_case; from stickslip.model.modal import modal_model;"
            "from stickslip.solver.scheme import simulate;"
            "import os;"
            "hwm = lambda: [int(l.split()[1]) / 1024 for l in open('/proc/self/status') if l.startswith('VmHWM')][0];"
            "rss = hwm if os.path.exists('/proc/self/status') else "
            "(lambda: resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / (1024 ** 2 if sys.platform == 'darwin' "
            "else 1024));"
            f"model = modal_model(field_case()); simulate(model, hysteretic_law(), top_speed={OMEGA},"
            " duration=1.0); before = rss();"
            f"ds = simulate(model, hysteretic_law(), top_speed={OMEGA}, duration={duration});"
            "print(before, rss())")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    before, after = out.stdout.split()
    return float(before), float(after)


def against(other_lib: str, duration: float = 20.0, rounds: int = 10) -> dict:
    """This build against another build of the C kernel, in interleaved rounds (best of each):
    time per 60 s realization, the ratio other / this, and whether the outputs are identical."""
    other = ctypes.CDLL(other_lib)
    other.stickslip_integrate.argtypes = [ctypes.POINTER(kernel.KernelArgs), ctypes.c_int]
    other.stickslip_integrate.restype = ctypes.c_int
    mine = kernel._LIB  # the experiment swaps the kernel module's library between the runs
    model = modal_model(field_case())
    cases = {"256 realizations, 16 lanes": (random_law(256), 16, duration),
             "64 realizations, 8 lanes": (random_law(64), 8, duration),
             "1 realization": (hysteretic_law(), None, 60.0)}  # 60 s: the call's overhead diluted
    out = {}
    print(f"  against {other_lib} (CPU time, best of {rounds} interleaved rounds, runs of {duration:g} s "
          "(one realization: 60 s) scaled to 60 s):")
    for name, (law, lanes, seconds) in cases.items():
        best, digest = {}, {}
        for _ in range(rounds):
            for which, lib in (("other", other), ("this", mine)):
                kernel._LIB = lib
                try:
                    start = time.thread_time()
                    res = integrate(model, law, top_speed=OMEGA, duration=seconds, lanes=lanes, kernel_name="c")
                    best[which] = min(best.get(which, math.inf), time.thread_time() - start)
                finally:
                    kernel._LIB = mine
                digest.setdefault(which, hashlib.sha1(b"".join(
                    np.ascontiguousarray(res[k]).tobytes() for k in
                    ("bit_speed", "bit_torque", "bit_acceleration", "top_torque", "status"))).hexdigest())
        n = res["bit_speed"].shape[0]
        per = {k: v / n * 60.0 / seconds for k, v in best.items()}
        same = digest["other"] == digest["this"]
        out[name] = {"other_s": per["other"], "this_s": per["this"], "ratio": per["other"] / per["this"],
                     "identical": same}
        print(f"    {name:28s}: other {per['other'] * 1e3:6.3f} ms, this {per['this'] * 1e3:6.3f} ms "
              f"per realization: other / this = {per['other'] / per['this']:.2f}; "
              f"{'bit-identical' if same else 'DIFFERENT BITS'}")
    return out


def main(duration: float = 60.0, numpy_duration: float | None = None,
         batches=(1, 8, 64, 256), memory_duration: float = 3600.0, widths=(8, 16, 24, 32),
         width_batch: int = 256, numpy_batch: int = 1000, numpy_batch_duration: float | None = None,
         against_lib: str | None = None) -> dict:
    model = modal_model(field_case())
    law = hysteretic_law()
    integrate(model, law, top_speed=OMEGA, duration=0.1, kernel_name=KERNEL)  # warm up
    n_steps = int(math.ceil(duration / 0.512e-3))
    numpy_duration = duration if numpy_duration is None else numpy_duration
    per_60 = 60.0 / duration  # figures are per 60 s realization

    print(f"kernel measured: {KERNEL} ({kernel.BUILD or 'no compiled kernel in this install'}); "
          "CPU time of this thread, best of N")
    # best of several runs for both sides of the ratio, the kernel's taken before, between and
    # after the NumPy runs: this machine is shared, and its slow phases last seconds
    single = time_kernel(model, law, duration, repeats=10)
    numpy_time = math.inf
    for _ in range(2):
        start = time.thread_time()
        speeds = numpy_loop(model, law, OMEGA, numpy_duration)
        numpy_time = min(numpy_time, (time.thread_time() - start) * duration / numpy_duration)
        single = min(single, time_kernel(model, law, duration, repeats=10))
    kernel_speed = integrate(model, law, top_speed=OMEGA, duration=numpy_duration,
                             output_rate=1 / 0.512e-3, kernel_name=KERNEL)["bit_speed"][0]
    agreement = float(np.max(np.abs(kernel_speed[:speeds.size] - speeds[:kernel_speed.size])))

    print(f"field case, {model.modes} modes, dt 0.512 ms, {duration:g} s = {n_steps} steps")
    print(f"  {KERNEL} kernel, 1 realization     : {single * 1e3:8.2f} ms  (best of 30) "
          f"({single / n_steps * 1e9:6.1f} ns/step)   (goal: no slower than 8.8 ms)")
    print(f"  NumPy per-step loop            : {numpy_time * 1e3:8.1f} ms  (best of 2)  "
          f"({numpy_time / n_steps * 1e9:6.0f} ns/step)"
          + ("" if numpy_duration == duration else f"  [timed on {numpy_duration:g} s, scaled]"))
    print(f"  speed-up kernel vs NumPy loop  : {numpy_time / single:8.0f} x   (goal >= 250)")
    print(f"  max |kernel - NumPy loop| bit speed: {agreement:.2e} rad/s (same equations)")

    by_width = {}
    if KERNEL == "c" and widths:
        wide_law = random_law(width_batch)
        for _ in range(5):  # interleaved rounds: the machine's slow phases hit every width
            for lanes in widths:
                t = time_kernel(model, wide_law, duration, repeats=1, lanes=lanes) / width_batch
                by_width[lanes] = min(by_width.get(lanes, math.inf), t)
        fastest = min(by_width, key=by_width.get)
        print(f"  block width, batch of {width_batch} (ms per 60 s realization, best of 5): "
              + ", ".join(f"{w} lanes {t * per_60 * 1e3:.3f}" for w, t in by_width.items()))
        print(f"  fastest: {fastest} lanes; default kernel.BLOCK_LANES = {kernel.BLOCK_LANES}; "
              f"8 lanes (the previous kernel's block) / default = "
              f"{by_width.get(8, math.nan) / by_width.get(kernel.BLOCK_LANES, math.nan):.2f}")
    batched = {}
    for size in batches:
        per = time_kernel(model, random_law(size), duration, repeats=5) / size
        batched[size] = per
        print(f"  batch of {size:4d}: {per * per_60 * 1e3:7.3f} ms per 60 s realization per core "
              f"({per / n_steps * 1e9:5.1f} ns per step and realization)   (goal <= 1.2 ms from 256)")

    # the NumPy kernel: a batch of numpy_batch and one realization, on whole runs (a step costs
    # more once the lanes stick and slip: 60 s cost 1.4x what 6 s scaled to 60 s do), against the
    # C kernel on the very same runs
    numpy_kernel = {}
    big = random_law(numpy_batch, seed=7)
    numpy_batch_duration = duration if numpy_batch_duration is None else numpy_batch_duration
    scale = 60.0 / numpy_batch_duration
    t_np = time_kernel(model, big, numpy_batch_duration, repeats=2, kernel_name="numpy") / numpy_batch
    numpy_kernel["batch_s"] = t_np * scale
    timed = ("" if numpy_batch_duration == 60.0 else f", timed on {numpy_batch_duration:g} s, scaled")
    line = (f"  NumPy kernel, {numpy_batch} realizations a call: {t_np * scale * 1e3:7.2f} ms per 60 s "
            f"realization per core (best of 2{timed})   (goal <= 20 ms)")
    if KERNEL == "c":
        t_c = time_kernel(model, big, numpy_batch_duration, repeats=3, kernel_name="c") / numpy_batch
        numpy_kernel["ratio_batch"] = t_np / t_c
        line += f"\n    C kernel on the same batch: {t_c * scale * 1e3:.3f} ms: NumPy / C = {t_np / t_c:.1f}"
    print(line)
    one_duration = numpy_batch_duration
    t_np1 = time_kernel(model, law, one_duration, repeats=2, kernel_name="numpy")
    numpy_kernel["single_s"] = t_np1 * 60.0 / one_duration
    timed = ("" if one_duration == 60.0 else f" (timed on {one_duration:g} s, scaled)")
    line = (f"  NumPy kernel, 1 realization: {t_np1 * 60.0 / one_duration * 1e3:8.1f} ms per 60 s{timed}")
    if KERNEL == "c":
        numpy_kernel["ratio_single"] = t_np1 * 60.0 / one_duration / (single * per_60)
        line += f": NumPy / C = {numpy_kernel['ratio_single']:.0f}"
    print(line)

    compared = against(against_lib) if against_lib and KERNEL == "c" else None

    before, memory = peak_memory_mb(memory_duration)
    print(f"  {memory_duration:g} s run at 50 Hz output: peak resident {memory:.0f} MB in a fresh "
          f"process; {before:.0f} MB of it before the run (imports: numpy, xarray/pandas), "
          f"so the run itself adds {memory - before:.0f} MB (goal < 100 MB)")
    if importlib.util.find_spec("dask") is not None:
        print("  (dask is installed here: xarray imports it, and it scipy, when it builds a Dataset, "
              "about 25 MB; a plain `pip install -e .` has no dask)")
    return {"single_s": single, "numpy_s": numpy_time, "ratio": numpy_time / single,
            "batched_s": batched, "by_width_s": by_width, "numpy_kernel": numpy_kernel,
            "memory_mb": memory, "agreement": agreement, "kernel": KERNEL, "against": compared}


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=60.0)
    parser.add_argument("--numpy-duration", type=float, default=None,
                        help="simulated seconds for the slow NumPy loop (scaled to --duration)")
    parser.add_argument("--against", default=None, metavar="LIB",
                        help="another build of the C kernel (a .so) to time against this one")
    parser.add_argument("--numpy-batch-duration", type=float, default=None,
                        help="simulated seconds of the NumPy kernel's runs (default: --duration; "
                             "shorter runs are scaled, and understate: the start-up slides)")
    args = parser.parse_args()
    if args.numpy_batch_duration is not None and not args.numpy_batch_duration > 0:
        parser.error(f"--numpy-batch-duration {args.numpy_batch_duration:g}: must be > 0 s")
    main(args.duration, args.numpy_duration, against_lib=args.against,
         numpy_batch_duration=args.numpy_batch_duration)
