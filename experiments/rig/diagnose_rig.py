"""Diagnose the real test-rig record (``../shared/data/rig``, 30-48 s) against the rig stand-in
(``rig_standin.toml``) from both baselines; prints what is found. See RESULTS.md."""

from __future__ import annotations

import json
from pathlib import Path

from stickslip.config.parse import load_config
from stickslip.diagnose.diagnosis import Diagnosis
from stickslip.records.read import load_record

HERE = Path(__file__).resolve().parent
RIG = HERE.parents[2] / "shared" / "data" / "rig" / "175_completo_1.mat"
MAP = {"time": "Time_Sample_175_complete", "bit_speed": "Bit_Speed_Sample_175_complete",
       "bit_torque": "Bit_Torque_Sample_175_complete", "top_speed": "Top_Speed_Sample_175_complete"}


def main(start=30.0, end=48.0, baselines=("reversible", "hysteretic")) -> dict:
    if not RIG.exists():
        print(f"rig record not found at {RIG}: nothing to do")
        return {}
    record = load_record(RIG, mapping=MAP, speed_unit="rpm", start=start, end=end)
    config = load_config(HERE / "rig_standin.toml")
    out = {}
    for baseline in baselines:
        d = Diagnosis(config, baseline=baseline).fit(record)
        s = d.summary()
        out[baseline] = s
        print(f"baseline {baseline}: missing effect {s['missing_effect']}, effects {s['effects']}, "
              f"gap {s['gap_before']:.3g} -> {s['gap_after']:.3g}; {s['where']}")
        for c in s["candidates"]:
            print(f"    {c['effect']:18s} held-out gap {c['score']:.3g}  improvement "
                  f"{100 * c['improvement']:6.1f} %  {c['parameter']} = {c['value']:.4g}")
        print("    parts before:", json.dumps({k: round(v, 2) for k, v in s["gap_parts_before"].items()}))
    return out


if __name__ == "__main__":
    main()
