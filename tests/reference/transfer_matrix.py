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


def bit_residual(omega, sections, tip_inertia=0.0):
    """``T(L) - J omega^2 theta(L)`` of the clamped bar of ``sections`` (length, outer, inner,
    shear modulus, density) with a disc of inertia ``J`` at the bit (its equation
    ``J theta'' = -T(L)``); zero at a natural frequency."""
    state = np.array([0.0, 1.0])
    for length, outer, inner, shear_modulus, density in sections:
        gip = shear_modulus * np.pi / 32 * (outer**4 - inner**4)
        k = omega / np.sqrt(shear_modulus / density)
        ck, sk = np.cos(k * length), np.sin(k * length)
        state = np.array([[ck, sk / (gip * k)], [-gip * k * sk, ck]]) @ state
    return state[1] - tip_inertia * omega**2 * state[0]


def frequencies_with_materials_hz(sections, tip_inertia, count, f_max_hz, grid=40000):
    """First ``count`` natural frequencies (Hz) of :func:`bit_residual`'s bar."""
    omegas = np.linspace(1e-6, 2 * np.pi * f_max_hz, grid)
    values = np.array([bit_residual(w, sections, tip_inertia) for w in omegas])
    roots = []
    for i in np.nonzero(np.sign(values[:-1]) != np.sign(values[1:]))[0]:
        a, b = omegas[i], omegas[i + 1]
        if abs(values[i]) + abs(values[i + 1]) > 1e6 * (abs(values).mean() + 1):
            continue  # a pole of the residual (theta(L) and T(L) both large), not a root
        roots.append(brentq(bit_residual, a, b, args=(sections, tip_inertia), xtol=1e-14))
        if len(roots) == count:
            break
    return np.array(roots) / (2 * np.pi)
