"""Growth of a small perturbation of steady rotation in a direct simulation (the reference of
the linear stability boundary in stickslip.maps.stability).

The nonlinear modal equations with the reversible law (seed Eq. 11)

    q_i'' + 2 xi_i omega_i q_i' + omega_i^2 q_i = -phi_i T(Omega + phi . q')

are integrated by scipy's DOP853 (not the project's solver, not a linearisation) from the
static equilibrium ``q_i = -phi_i T(Omega) / omega_i^2`` with a velocity perturbation of mode 1.
The growth rate is the slope of log(peak |w - Omega|) per period of the least damped mode
over the second half of the run (a least-squares line through the peaks).
"""

import numpy as np
from scipy.integrate import solve_ivp


def reversible_torque(w, a0, a1, a2, a3):
    return a0 * (np.tanh(a1 * w) + a2 * w / (1.0 + a3 * w * w))


def growth_rate(model, parameters, top_speed, *, duration=300.0, perturbation=1e-4, rtol=1e-10,
                hysteretic=False):
    """Measured growth rate (1/s) of |w - Omega| from steady rotation at ``top_speed``.

    ``hysteretic``: the torque is ``T(w) (1 + g1 tanh(g2 a))`` (seed Eqs. 12-13, w > 0) with
    the bit acceleration ``a`` solved exactly at every evaluation (a scalar Newton iteration
    on ``a = phi . f - B T(w) (1 + g1 tanh(g2 a))``, ``f`` the torque-free modal forces)."""
    omega = np.asarray(model.omega, float)
    xi = np.asarray(model.damping_ratio, float)
    phi = np.asarray(model.phi_bit, float)
    m = omega.size
    p = {k: parameters[k] for k in ("a0", "a1", "a2", "a3")}
    g1, g2 = (parameters["g1"], parameters["g2"]) if hysteretic else (0.0, 0.0)
    compliance = phi @ phi
    t0 = reversible_torque(top_speed, **p)

    def rhs(_t, y):
        q, v = y[:m], y[m:]
        base = reversible_torque(top_speed + phi @ v, **p)
        free = -2 * xi * omega * v - omega**2 * q
        a = phi @ free - compliance * base
        for _ in range(50):  # Newton on g(a) = a - phi.free + B base (1 + g1 tanh(g2 a))
            th = np.tanh(g2 * a)
            g = a - phi @ free + compliance * base * (1 + g1 * th)
            a_new = a - g / (1 + compliance * base * g1 * g2 * (1 - th * th))
            if abs(a_new - a) <= 1e-15 * (1 + abs(a)):
                a = a_new
                break
            a = a_new
        torque = base * (1 + g1 * np.tanh(g2 * a))
        return np.concatenate([v, free - phi * torque])

    y0 = np.concatenate([-phi * t0 / omega**2, np.zeros(m)])
    y0[m] = perturbation  # mode 1 velocity
    times = np.linspace(0.0, duration, int(duration * 20) + 1)
    sol = solve_ivp(rhs, (0.0, duration), y0, method="DOP853", t_eval=times, rtol=rtol,
                    atol=1e-14)
    deviation = np.abs(phi @ sol.y[m:])
    period = 2 * np.pi / omega[0]
    window = int(round(period * 20))
    half = deviation[deviation.size // 2:]
    t_half = times[deviation.size // 2:]
    peaks = [(t_half[i + np.argmax(half[i:i + window])], half[i:i + window].max())
             for i in range(0, half.size - window, window)]
    t, a = np.array(peaks).T
    return float(np.polyfit(t, np.log(a), 1)[0])


def onset(values, rates):
    """The grid values between which the measured growth rate changes sign."""
    rates = np.asarray(rates)
    change = np.nonzero(np.diff(np.sign(rates)) != 0)[0]
    return [(values[i], values[i + 1]) for i in change]
