"""What the test-rig record says of the rig's structure without a model run: the bit disc's
momentum balance fitted by least squares on the measured channels,

    J_b w_bit' + T_bit = k theta + c (w_top - w_bit) + T_0 + d t,   theta = int (w_top - w_bit) dt

(the shaft's torque on the disc, its twist from the two measured speeds; T_0 + d t absorbs the
unknown initial twist and a scale mismatch of the two speed sensors). All channels low-passed
at 20 Hz (zero phase), the top's dropouts cleaned. Also with the top-speed channel shifted
earlier by 10-50 ms (the record's top lags the bit by about 34 ms), since a sensor lag and a
damping are alike in this balance.

    python experiments/rig/rig_momentum.py
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
RIG = HERE.parents[2] / "shared" / "data" / "rig" / "175_completo_1.mat"
MAP = {"time": "Time_Sample_175_complete", "bit_speed": "Bit_Speed_Sample_175_complete",
       "bit_torque": "Bit_Torque_Sample_175_complete", "top_speed": "Top_Speed_Sample_175_complete"}
WINDOWS = ((30.0, 39.0), (39.0, 48.0), (37.0, 41.0))
LAGS_MS = (0, 10, 20, 34, 50)


def fit_window(record, lag_samples: int = 0) -> dict:
    """Least-squares J_b, k, c (and R^2) of the disc's momentum balance on one record."""
    from scipy.signal import butter, filtfilt

    rate = float(record.attrs["sampling_rate"])
    b, a = butter(4, 20.0 / (rate / 2))
    bit = filtfilt(b, a, record.bit_speed.values)
    top = np.roll(filtfilt(b, a, record.top_speed.values), -lag_samples)
    torque = filtfilt(b, a, record.bit_torque.values)
    t = np.arange(bit.size) / rate
    twist = np.cumsum(top - bit) / rate
    inner = slice(200, bit.size - 200 - lag_samples)  # the filter's ends and the shift left out
    x = np.c_[-np.gradient(bit, 1 / rate), twist, top - bit, np.ones_like(t), t][inner]
    y = torque[inner]
    coef = np.linalg.lstsq(x, y, rcond=None)[0]
    r2 = 1 - float(np.sum((y - x @ coef) ** 2) / np.sum((y - y.mean()) ** 2))
    inertia, stiffness, damping = (float(v) for v in coef[:3])
    zeta = damping / (2 * np.sqrt(stiffness * inertia)) if stiffness > 0 and inertia > 0 else np.nan
    freq = np.sqrt(stiffness / inertia) / (2 * np.pi) if stiffness > 0 and inertia > 0 else np.nan
    return {"inertia": inertia, "stiffness": stiffness, "damping": damping, "r2": r2,
            "damping_ratio": float(zeta), "frequency_hz": float(freq)}


def main() -> dict:
    from stickslip.records.read import load_record

    if not RIG.exists():
        print(f"rig record not found at {RIG}: skipped (needs ../shared/data/rig)")
        return {}
    out = {}
    print("disc momentum balance, least squares (J_b kg m2, k N m/rad, c N m s/rad; f and zeta "
          "of the disc on the shaft with the top held)")
    for start, end in WINDOWS:
        record = load_record(RIG, mapping=MAP, speed_unit="rpm", start=start, end=end, clean=True,
                             nan="interpolate")
        rate = float(record.attrs["sampling_rate"])
        for lag in LAGS_MS:
            r = fit_window(record, int(round(lag * 1e-3 * rate)))
            out[(start, end, lag)] = r
            print(f"  {start:g}-{end:g} s, top {lag:2d} ms earlier: J_b {r['inertia']:.3g}  "
                  f"k {r['stiffness']:.3g}  c {r['damping']:.3g}  R2 {r['r2']:.3f}  "
                  f"f {r['frequency_hz']:.3g} Hz  zeta {r['damping_ratio']:.2f}")
    return out


if __name__ == "__main__":
    main()
