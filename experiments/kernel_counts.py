"""Where the C kernel's SIMD blocks spend their Newton work (issue 15): the kernel built with
``-DSTICKSLIP_COUNT`` (setup.py's flags, into a temporary directory) counts, in its blocks of
16 lanes, the vector iterations of the Newton solves, their active lanes, the iterations that
evaluate exp (a lane with |a1 w| <= 19) and how many vectors the iterations after the first
would fill if the active lanes of a block's vectors were pooled. Run
``python experiments/kernel_counts.py [seconds]`` (needs gcc or clang; AVX-512 for 8 lanes a
vector).

1. The field case with random law parameters (bench_solver's batch of 256).
2. bench_structure's batch of 64 with its own modes per realization, and with the shared
   nominal model.
"""

from __future__ import annotations

import ctypes
import json
import os
import subprocess
import sys
import sysconfig
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
NAMES = ("solves", "iterations", "lane_iterations", "exp_iterations", "exp_lanes", "pooled")


def lanes_a_vector(build: str) -> int:
    """Lanes of one vector of a kernel build (common.h's VEC_LANES): 8 with AVX-512, 4 with
    the other vector-extension builds, 1 in plain C."""
    if "vector extensions" not in build:
        return 1
    return 8 if "AVX-512" in build else 4


def build(out: Path, optimization: str = "-O3") -> Path:
    """The counting kernel; the counts are the same at -O1 and -O0 (same bits), which compile 4x and
    25x faster (the tiny test: -O0)."""
    lib = out / "_kernel_counts.so"
    cc = os.environ.get("CC", "gcc")
    subprocess.run([cc, optimization, "-ffp-contract=off", "-fno-math-errno", "-march=native", "-DSTICKSLIP_COUNT",
                    "-shared", "-fPIC", f"-I{sysconfig.get_paths()['include']}",
                    *map(str, sorted((ROOT / "src" / "stickslip" / "solver" / "csrc").glob("*.c"))), "-o", str(lib)],
                   check=True)
    return lib


def measure(duration: float, structure_batch: int = 64) -> dict:
    """In a process whose STICKSLIP_KERNEL_LIB is the counting build."""
    from stickslip.solver import kernel
    from stickslip.model.bitrock import hysteretic_law
    from stickslip.model.drillstring import field_case
    from stickslip.model.modal import modal_model
    from stickslip.solver.scheme import integrate

    lib = ctypes.CDLL(os.environ["STICKSLIP_KERNEL_LIB"])
    lib.stickslip_kernel_build.restype = ctypes.c_char_p
    W = lanes_a_vector(lib.stickslip_kernel_build().decode())  # noqa: N806 - the C name
    if W != 8:
        print(f"this build has {W} lanes a vector (RESULTS.md's figures: AVX-512, 8)")
    lib.stickslip_kernel_counts.restype = ctypes.POINTER(ctypes.c_longlong)
    last = [0] * len(NAMES)

    def counts():
        c = lib.stickslip_kernel_counts()
        now = [c[i] for i in range(len(NAMES))]
        d = dict(zip(NAMES, (a - b for a, b in zip(now, last))))
        last[:] = now
        return d

    def line(name, d):
        s = d["solves"]
        print(f"  {name:34s} vector iterations a solve {d['iterations'] / s:.3f} (a lane's "
              f"{d['lane_iterations'] / (W * s):.3f}); exp in {d['exp_iterations'] / d['iterations']:.3f} "
              f"of the vector iterations ({d['exp_lanes'] / (W * d['iterations']):.3f} of their lanes); "
              f"pooled {d['pooled'] / s:.3f}")
        return {"iterations": d["iterations"] / s, "lane_iterations": d["lane_iterations"] / (W * s),
                "exp_share": d["exp_iterations"] / d["iterations"],
                "exp_lane_share": d["exp_lanes"] / (W * d["iterations"]), "pooled": d["pooled"] / s}

    out = {}
    print(f"field case, {duration:g} s realizations, blocks of 16 lanes, kernel {kernel.BUILD} with counts")
    model = modal_model(field_case())
    rng = np.random.default_rng(256)
    law = hysteretic_law(a0=rng.uniform(4300.0, 5100.0, 256), g1=rng.uniform(1.6, 2.2, 256))
    counts()
    integrate(model, law, top_speed=12.57, duration=duration, lanes=16)
    out["random_law"] = line("random a0, g1 (256)", counts())

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from structure_bands import FIELDS, MATRICES
    from stickslip.config.parse import parse_config
    from stickslip.model.random_structure import structure_of

    config = parse_config(FIELDS + MATRICES)
    structure = structure_of(config)
    drawn = structure.sample(1, 0, structure_batch)
    slaw = config.bit.build(a0=np.linspace(0.9, 1.1, structure_batch) * config.bit.a0)
    for name, batch in ((f"own modes (bench_structure, {structure_batch})", drawn["batch"]),
                        ("shared model (same laws)", None)):
        integrate(config.modal_model(), slaw, top_speed=config.operation.top_speed, duration=duration,
                  dt=config.simulation.dt, modal_batch=batch, lanes=16)
        out[name.split(" (")[0]] = line(name, counts())
    return out


def main(duration: float = 60.0, structure_batch: int = 64, optimization: str = "-O3") -> dict:
    """Build the counting kernel and measure in a child process (the kernel is loaded at import)."""
    with tempfile.TemporaryDirectory() as tmp:
        env = {k: v for k, v in os.environ.items() if k != "STICKSLIP_KERNEL"}
        env["STICKSLIP_KERNEL_LIB"] = str(build(Path(tmp), optimization))
        run = subprocess.run([sys.executable, __file__, "--child", str(duration), str(structure_batch)],
                             env=env, capture_output=True, text=True, check=True)
    *lines, last = run.stdout.strip().splitlines()
    print("\n".join(lines))
    return json.loads(last)




if __name__ == "__main__":
    if sys.argv[1:2] == ["--child"]:
        print(json.dumps(measure(float(sys.argv[2]), int(sys.argv[3]))))
    else:
        main(float(sys.argv[1]) if len(sys.argv) > 1 else 60.0)
