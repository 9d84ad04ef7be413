"""Make ``data/field_reference_120rpm.csv``, the project's synthetic field-like record.

The recipe (model, fluctuation, noise, seed) is :mod:`stickslip.reference`; the data card
``data/field_reference_120rpm.md`` says what the file holds.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from stickslip.reference import FILENAME, SETTINGS, write_record

OUT = Path(__file__).resolve().parents[1] / "data" / FILENAME


def main(out=OUT, duration=SETTINGS["duration"]) -> Path:
    path = write_record(out, duration)
    print(f"wrote {path}: {duration:g} s at {SETTINGS['rate']:g} Hz")
    return path


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=str(OUT))
    parser.add_argument("--duration", type=float, default=SETTINGS["duration"])
    args = parser.parse_args()
    main(args.out, args.duration)
