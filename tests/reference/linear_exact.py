"""Exact solution of the reduced model with a linear viscous bit torque T = c w.

With y = (q, v), the system is y' = A y + b, A = [[0, I], [-diag(omega^2),
-diag(2 xi omega) - c phi phi^T]], b = (0, -c Omega phi); so
y(t) = expm(A t) (y0 + A^-1 b) - A^-1 b (scipy's matrix exponential, not the solver).
"""

import numpy as np
from scipy.linalg import expm, solve


def bit_speed(model, c, top_speed, times):
    m = model.modes
    a = np.zeros((2 * m, 2 * m))
    a[:m, m:] = np.eye(m)
    a[m:, :m] = -np.diag(model.omega**2)
    a[m:, m:] = -np.diag(2 * model.damping_ratio * model.omega) - c * np.outer(model.phi_bit,
                                                                             model.phi_bit)
    b = np.concatenate([np.zeros(m), -c * top_speed * model.phi_bit])
    shift = solve(a, b)
    out = []
    for t in times:
        y = expm(a * t) @ shift - shift  # y0 = 0
        out.append(top_speed + model.phi_bit @ y[m:])
    return np.array(out)
