"""What the test-rig record says of the rig's structure without a model run
(``stickslip.identify.momentum``): the bit disc's momentum balance fitted by least squares on
the measured channels,

    J_b w_bit' + T_bit = k theta + c (w_top - w_bit) + T_0 + d t,   theta = int (w_top - w_bit) dt

(the shaft's torque on the disc, its twist from the two measured speeds; T_0 + d t absorbs the
unknown initial twist and a scale mismatch of the two speed sensors). All channels low-passed
at 20 Hz (zero phase), the top's dropouts cleaned. Also with the top-speed channel shifted
earlier by 10-50 ms (the record's top lags the bit by about 34 ms), since a sensor lag and a
damping are alike in this balance. Then the drive's: the shaft torque against the motor's
P(I) line and the top's inertia.

    python experiments/rig/rig_momentum.py
"""

from __future__ import annotations

from pathlib import Path


HERE = Path(__file__).resolve().parent
RIG = HERE.parents[2] / "shared" / "data" / "rig" / "175_completo_1.mat"
MAP = {"time": "Time_Sample_175_complete", "bit_speed": "Bit_Speed_Sample_175_complete",
       "bit_torque": "Bit_Torque_Sample_175_complete", "top_speed": "Top_Speed_Sample_175_complete"}
WINDOWS = ((30.0, 39.0), (39.0, 48.0), (37.0, 41.0))
LAGS_MS = (0, 10, 20, 34, 50)


def main() -> dict:
    from stickslip.identify.momentum import drive_line, shaft_balance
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
        for lag in LAGS_MS:
            r = shaft_balance(record, lag=lag * 1e-3)
            out[(start, end, lag)] = r
            print(f"  {start:g}-{end:g} s, top {lag:2d} ms earlier: J_b {r['inertia']:.3g}  "
                  f"k {r['stiffness']:.3g}  c {r['damping']:.3g}  R2 {r['r2']:.3f}  "
                  f"f {r['frequency_hz']:.3g} Hz  zeta {r['damping_ratio']:.2f}")
        line = drive_line(record, out[(start, end, 0)]["inertia"])
        out[(start, end, "drive")] = line
        print(f"  {start:g}-{end:g} s, the drive's balance: kp {line['kp']:.3g}  ki {line['ki']:.2g}  "
              f"J_t {line['inertia']:.2g}  no-load speed {line['no_load_speed']:.3g} rad/s  R2 {line['r2']:.3f}")
    return out


if __name__ == "__main__":
    main()
