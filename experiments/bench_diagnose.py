"""Diagnosis speed: a 300 s record at 50 Hz (field case, static friction hidden) through
``stickslip diagnose``; prints the wall time of the whole command (goal < 3 min on 2 cores)."""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from discrepancy_confusion import make_record


def main(duration: float = 300.0) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        record = make_record("field", {"static_ratio": 1.3}, (0.05, 30.0), seed=7, duration=duration)
        record.to_netcdf(tmp / "record.nc")
        (tmp / "well.toml").write_text("[operation]\ntop_speed = 12.57\n")
        start = time.perf_counter()
        out = subprocess.run([sys.executable, "-m", "stickslip.cli", "diagnose", str(tmp / "record.nc"),
                              "--config", str(tmp / "well.toml"), "--json", str(tmp / "d.json")],
                             capture_output=True, text=True, check=True)
        wall = time.perf_counter() - start
    print(f"{duration:g} s record at 50 Hz ({record.sizes['time']} samples): `stickslip diagnose` "
          f"took {wall:.1f} s wall (goal < 180 s)")
    print("  " + out.stdout.strip())
    return {"wall_s": wall}


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=300.0)
    main(parser.parse_args().duration)
