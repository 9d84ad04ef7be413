"""What a record with a top-speed channel says of the structure and the drive without a model
run: two momentum balances fitted by least squares on the measured channels (low-passed
zero-phase at ``cutoff_hz``), for a rig or well whose geometry or drive is not known.

- The bit's (a lumped bit inertia on a shaft; :func:`shaft_balance`)::

    J_b w_bit' + T_bit = k theta + c (w_top - w_bit) + T_0 + d t,   theta = int (w_top - w_bit) dt

  (``T_0 + d t`` absorbs the unknown initial twist and a scale mismatch of the speed sensors).
- The drive's (:func:`drive_line`): the shaft torque ``S = T_bit + J_b w_bit'`` is the motor's
  torque less the top's inertia::

    S = T_m - J_t w_top',   T_m = T_1 - kp w_top - ki int w_top dt + e t

  a P(I) speed loop or a DC motor's torque-speed line (``T_1 = kp Omega_0``).

A lag of the top-speed sensor and a damping are alike in these balances: ``lag`` shifts the
top channel earlier. docs/top_drive.md says what they determine and what not.
"""

from __future__ import annotations

import numpy as np

from stickslip.errors import check

EDGE_S = 0.2  # the zero-phase filter's ends, left out of the fits


def _channels(record, cutoff_hz: float, lag: float):
    from scipy.signal import butter, filtfilt

    source = record.attrs.get("source", "record")
    check("top_speed" in record, "record", source,
          "have a top_speed column (the momentum balances need the top's speed)")
    rate = float(record.attrs["sampling_rate"])
    check(0 < cutoff_hz < rate / 2, "cutoff_hz", cutoff_hz, f"be in (0, {rate / 2:g}) Hz")
    check(np.isfinite(lag) and lag >= 0, "lag", lag, "be a finite number >= 0 s (the top "
          "channel shifted earlier)")
    for name in ("bit_speed", "bit_torque", "top_speed"):
        check(bool(np.all(np.isfinite(record[name].values))), name, f"{source}: NaN or inf",
              "be finite (load the record with clean=True, nan='interpolate')")
    shift, edge = int(round(lag * rate)), int(round(EDGE_S * rate))
    size = record.bit_speed.size
    check(size > 4 * edge + shift and size > 30, "record", f"{size / rate:.3g} s",
          f"be longer than {max(4 * edge + shift, 31) / rate:.3g} s for a momentum balance")
    b, a = butter(4, cutoff_hz / (rate / 2))
    bit = filtfilt(b, a, record.bit_speed.values)
    top = np.roll(filtfilt(b, a, record.top_speed.values), -shift)
    torque = filtfilt(b, a, record.bit_torque.values)
    return rate, bit, top, torque, slice(edge, bit.size - edge - shift)


def _fit(x: np.ndarray, y: np.ndarray):
    coef = np.linalg.lstsq(x, y, rcond=None)[0]
    total = float(np.sum((y - y.mean()) ** 2))
    r2 = 1 - float(np.sum((y - x @ coef) ** 2)) / total if total > 0 else float("nan")
    return coef, r2


def shaft_balance(record, *, cutoff_hz: float = 20.0, lag: float = 0.0) -> dict:
    """Least-squares ``inertia`` J_b (kg m^2), ``stiffness`` k (N m/rad), ``damping`` c
    (N m s/rad) and ``r2`` of the bit's momentum balance; ``frequency_hz`` and
    ``damping_ratio`` of the bit inertia on the shaft with the top held (NaN unless k, J_b > 0)."""
    rate, bit, top, torque, inner = _channels(record, cutoff_hz, lag)
    t = np.arange(bit.size) / rate
    twist = np.cumsum(top - bit) / rate
    x = np.c_[-np.gradient(bit, 1 / rate), twist, top - bit, np.ones_like(t), t][inner]
    coef, r2 = _fit(x, torque[inner])
    inertia, stiffness, damping = (float(v) for v in coef[:3])
    physical = stiffness > 0 and inertia > 0
    return {"inertia": inertia, "stiffness": stiffness, "damping": damping, "r2": r2,
            "frequency_hz": float(np.sqrt(stiffness / inertia) / (2 * np.pi)) if physical else np.nan,
            "damping_ratio": float(damping / (2 * np.sqrt(stiffness * inertia))) if physical else np.nan}


def drive_line(record, bit_inertia: float, *, cutoff_hz: float = 20.0, lag: float = 0.0) -> dict:
    """Least-squares ``kp`` (N m s/rad), ``ki`` (N m/rad), top ``inertia`` J_t (kg m^2) and
    ``r2`` of the drive's balance, given the bit's inertia (from :func:`shaft_balance`), and
    ``no_load_speed`` ``T_1 / kp`` (rad/s): where the motor's line crosses zero torque (a
    meaning only where ki ~ 0: with an integral action it holds the integral's level too)."""
    check(np.isfinite(bit_inertia) and bit_inertia >= 0, "bit_inertia", bit_inertia,
          "be a finite number >= 0 kg m^2")
    rate, bit, top, torque, inner = _channels(record, cutoff_hz, lag)
    t = np.arange(bit.size) / rate
    shaft = torque + bit_inertia * np.gradient(bit, 1 / rate)
    angle = np.cumsum(top - np.mean(top)) / rate
    x = np.c_[-np.gradient(top, 1 / rate), -top, -angle, np.ones_like(t), t][inner]
    coef, r2 = _fit(x, shaft[inner])
    inertia, kp, ki, t1 = (float(v) for v in coef[:4])
    level = t1 + float(coef[4]) * float(t[inner].mean())  # the line's intercept mid-window
    return {"kp": kp, "ki": ki, "inertia": inertia, "r2": r2,
            "no_load_speed": level / kp if kp > 0 else np.nan}
