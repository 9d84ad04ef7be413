"""Exact natural frequencies of a continuous multi-section torsion bar, clamped at the top
and free at the bit, by transfer matrices (independent of the FEM code).

Harmonic motion theta(x) e^{i omega t} in a uniform section of length L, wave number
k = omega / c, c = sqrt(G / rho): the state (theta, T = G Ip theta') at the section's lower
end is P(L) @ state at its upper end, with

    P = [[cos kL,          sin kL / (G Ip k)],
         [-G Ip k sin kL,  cos kL           ]].

Clamped top: state (0, 1); free bit: T(L_total) = 0. The roots of T_bit(omega) are found by
scanning for sign changes on a fine grid and refining with Brent's method.
"""

import numpy as np
from scipy.optimize import brentq


def bit_torque(omega, sections, density, shear_modulus):
    c = np.sqrt(shear_modulus / density)
    state = np.array([0.0, 1.0])
    for length, outer, inner in sections:
        gip = shear_modulus * np.pi / 32 * (outer**4 - inner**4)
        k = omega / c
        ck, sk = np.cos(k * length), np.sin(k * length)
        state = np.array([[ck, sk / (gip * k)], [-gip * k * sk, ck]]) @ state
    return state[1]


def exact_frequencies_hz(sections, density, shear_modulus, count, f_max_hz=None, grid=20000):
    """First ``count`` natural frequencies (Hz) of the clamped-free multi-section bar."""
    total = sum(s[0] for s in sections)
    c = np.sqrt(shear_modulus / density)
    f_max_hz = f_max_hz or (2 * count + 1) * c / (4 * total) * 3
    omegas = np.linspace(1e-6, 2 * np.pi * f_max_hz, grid)
    values = np.array([bit_torque(w, sections, density, shear_modulus) for w in omegas])
    roots = []
    for i in np.nonzero(np.sign(values[:-1]) != np.sign(values[1:]))[0]:
        roots.append(brentq(bit_torque, omegas[i], omegas[i + 1],
                            args=(sections, density, shear_modulus), xtol=1e-14))
        if len(roots) == count:
            break
    return np.array(roots) / (2 * np.pi)
