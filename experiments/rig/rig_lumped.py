"""The test rig as three lumped equations, integrated by scipy (independent of the project's
solver): a top inertia J_t under the motor's line ``T_m = kp (W_0 - w_top)``, a shaft
(k, dashpot c) and the bit inertia J_b under the seed law fitted by least squares to 30-39 s,

    J_t w_top' = T_m - S,   J_b w_bit' = S - T(w_bit),   S = k theta + c (w_top - w_bit),
    theta' = w_top - w_bit,

with the momentum balances' values (``rig_momentum.py``). How much the cycle depends on the
top's inertia, which the record does not determine (about 0 +- 5e-5 kg m2):

    python experiments/rig/rig_lumped.py
"""

from __future__ import annotations

import numpy as np

K, J_BIT, C, KP, NO_LOAD = 2.54, 0.00165, 0.0697, 0.194, 19.2  # rig_momentum.py, 30-39 s
LAW = {"a0": 0.483, "a1": 8105.7, "a2": 3.096, "a3": 0.0903}  # stickslip identify, reversible
TOP_INERTIAS = (1e-5, 1e-4, 3e-4, 1e-3, 3e-3)


def law(w):
    p = LAW
    return p["a0"] * (np.tanh(p["a1"] * w) + p["a2"] * w / (1 + p["a3"] * w * w))


def cycle(top_inertia: float, duration: float = 16.0) -> dict:
    from scipy.integrate import solve_ivp
    from scipy.signal import find_peaks

    def rhs(t, y):
        theta, w_top, w_bit = y
        shaft = K * theta + C * (w_top - w_bit)
        return [w_top - w_bit, (KP * (NO_LOAD - w_top) - shaft) / top_inertia,
                (shaft - law(w_bit)) / J_BIT]

    t = np.arange(0.0, duration, 1e-3)
    sol = solve_ivp(rhs, (0.0, duration), [2.0 / K, 8.0, 8.0], method="LSODA", t_eval=t,
                    rtol=1e-8, atol=1e-10, max_step=1e-3)
    late = t >= 8.0
    bit, top = sol.y[2][late], sol.y[1][late]
    peaks, _ = find_peaks(bit, prominence=2.0)
    return {"bit": (bit.min(), bit.max()), "top": (top.min(), top.max()),
            "period": float(np.median(np.diff(t[late][peaks]))) if peaks.size > 2 else np.nan}


def main() -> dict:
    out = {}
    print("lumped rig (k 2.54, c 0.07, J_b 0.00165, kp 0.194, no-load 19.2 rad/s, seed law's fit)")
    for j in TOP_INERTIAS:
        r = out[j] = cycle(j)
        print(f"  J_t {j:.0e} kg m2: bit speed {r['bit'][0]:.2f} to {r['bit'][1]:.2f}, top "
              f"{r['top'][0]:.2f} to {r['top'][1]:.2f} rad/s, period {r['period']:.3f} s")
    print("  measured (39-40 s): bit -0.2 to 19.4, top about 4 to 14.5 rad/s, period 0.37 s")
    return out


if __name__ == "__main__":
    main()
