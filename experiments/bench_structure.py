"""The cost of structural uncertainty (issue 17): the per-realization modal reduction against a
60 s realization's integration. Run ``python experiments/bench_structure.py``.

Times are CPU time of this process (best of ``--repeat``), per realization, on the field case
(100 elements, 10 modes, dt 0.512 ms). A batch of ``--batch`` realizations (the campaign's
default batch of 64) is:

1. integrated by the C kernel with per-realization modes in its lanes (and, for reference,
   with one shared model);
2. reduced: its fields drawn (Karhunen-Loeve, three lognormal fields), its FEM assembled and
   its first 10 modes found by the Lanczos method (``lanczos_modes``), its random reduced
   matrices drawn and re-diagonalised, its damping ratios drawn.

The issue's budget: the reduction at most 10 % of the integration.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from stickslip.config.parse import parse_config
from stickslip.model.random_structure import lanczos_modes, structure_of
from stickslip.solver import kernel
from stickslip.solver.scheme import integrate

sys.path.insert(0, str(Path(__file__).resolve().parent))
from structure_bands import FIELDS, MATRICES  # noqa: E402  (the same tables as the results figure)

TABLES = FIELDS + MATRICES


def best(fn, repeat):
    times = []
    for _ in range(repeat):
        t = time.process_time()
        out = fn()
        times.append(time.process_time() - t)
    return min(times), out


def main(duration: float = 60.0, batch: int = 64, repeat: int = 3) -> dict:
    config = parse_config(TABLES)
    structure = structure_of(config)
    model = config.modal_model()
    structure.sample(0, 0, 2)  # warm caches (KL bases are built at structure_of)
    t_sample, drawn = best(lambda: structure.sample(1, 0, batch), repeat)
    f = drawn["fields"]
    ip = np.pi / 32 * (f["outer_diameter"]**4 - structure.inner_diameter**4)
    t_lanczos, _ = best(lambda: lanczos_modes(structure.h, f["density"], f["shear_modulus"], ip, 10),
                        repeat)
    law = config.bit.build(a0=np.linspace(0.9, 1.1, batch) * config.bit.a0)
    run = lambda mb: integrate(model, law, top_speed=config.operation.top_speed,  # noqa: E731
                               duration=duration, dt=config.simulation.dt, modal_batch=mb)
    t_own, res = best(lambda: run(drawn["batch"]), repeat)
    t_shared, _ = best(lambda: run(None), repeat)
    per = lambda t: 1e3 * t / batch  # noqa: E731 - ms a realization
    out = {"kernel": kernel.resolve(), "batch": batch, "duration_s": duration,
           "integrate_own_modes_ms": per(t_own), "integrate_shared_model_ms": per(t_shared),
           "reduction_ms": per(t_sample), "lanczos_ms": per(t_lanczos),
           "ratio": t_sample / t_own, "ok": int(np.sum(res["status"] == 0))}
    print(f"field case, {duration:g} s realizations, batch {batch}, kernel {out['kernel']} "
          f"({kernel.BUILD}); CPU time per realization, best of {repeat} (a 2-core machine "
          "shared with other work)")
    print(f"  integration, per-realization modes in the lanes: {out['integrate_own_modes_ms']:.3f} ms "
          f"({out['ok']}/{batch} ok)")
    print(f"  integration, one shared model:                   {out['integrate_shared_model_ms']:.3f} ms")
    print(f"  reduction (fields, FEM, Lanczos, matrices, damping): {out['reduction_ms']:.3f} ms "
          f"(of which the Lanczos modes {out['lanczos_ms']:.3f} ms)")
    out["ratio_shared"] = t_sample / t_shared
    print(f"  ratio reduction / integration: {100 * out['ratio']:.1f} % (budget 10 %); against "
          f"the shared model's integration {100 * out['ratio_shared']:.1f} %")
    return out


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=60.0)
    parser.add_argument("--batch", type=int, default=64)
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    main(args.duration, args.batch, args.repeat)
