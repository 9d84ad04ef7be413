"""Reference run of the reduced model with the reversible law by scipy's Radau (implicit,
order 5, adaptive, analytic Jacobian): an integrator independent of stickslip's kernel."""

import numpy as np
from scipy.integrate import solve_ivp


def radau_bit_speed(model, law, top_speed, times, rtol=1e-9, atol=1e-12):
    om, xi, phi = model.omega, model.damping_ratio, model.phi_bit
    a0, a1, a2, a3 = (float(law.a0), float(law.a1), float(law.a2), float(law.a3))
    m = om.size

    def torque_slope(w):
        th = np.tanh(a1 * w)
        d = 1 + a3 * w * w
        return a0 * (th + a2 * w / d), a0 * (a1 * (1 - th * th) + a2 * (1 - a3 * w * w) / d**2)

    def rhs(t, y):
        v = y[m:]
        torque, _ = torque_slope(top_speed + phi @ v)
        return np.concatenate([v, -om**2 * y[:m] - 2 * xi * om * v - phi * torque])

    def jac(t, y):
        _, slope = torque_slope(top_speed + phi @ y[m:])
        j = np.zeros((2 * m, 2 * m))
        j[:m, m:] = np.eye(m)
        j[m:, :m] = -np.diag(om**2)
        j[m:, m:] = -np.diag(2 * xi * om) - slope * np.outer(phi, phi)
        return j

    sol = solve_ivp(rhs, (0.0, times[-1]), np.zeros(2 * m), method="Radau", t_eval=times,
                    jac=jac, rtol=rtol, atol=atol)
    assert sol.status == 0, sol.message
    return top_speed + phi @ sol.y[m:]
