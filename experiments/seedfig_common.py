"""Shared pieces of the seed-figure scripts (fig2_... to fig8_...): the reference record, its
cycles, the identified law, plotting set-up. Each script has ``main(out_dir, duration)``."""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from stickslip.cycles.segmentation import cycle_grids, segment, sliding_window_average  # noqa: E402
from stickslip.identify.least_squares import LawIdentification  # noqa: E402
from stickslip.records.read import load_record  # noqa: E402
from stickslip.reference import shipped_record  # noqa: E402

OUT = Path(__file__).resolve().parent / "figures"
SWA_WIDTH = 0.5  # rad/s: at 50 Hz six cycles leave ~1 sample per 0.01 rad/s window (the seed's width)


@lru_cache(maxsize=4)
def reference(duration: float | None = None):
    """(record, segmentation, cycles on the seed's 7.9 s grid, identification)."""
    record = load_record(shipped_record(), end=duration)
    seg = segment(record)
    cycles = cycle_grids(record, seg, duration=7.9)
    ident = LawIdentification(law="hysteretic", per_cycle=False).fit(record, seg)
    return record, seg, cycles, ident


def swa(speed, values, width=SWA_WIDTH):
    grid, mean, _ = sliding_window_average(np.ravel(speed), np.ravel(values), width, min_count=3)
    return grid, mean


def save(fig, out_dir, name) -> Path:
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    path = out / name
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    print(f"wrote {path}")
    return path
