"""Exact natural frequencies of a torsion bar given element by element (each element a uniform
bar of its own length, shear modulus, density and polar moment), clamped at the top and free
at the bit, by transfer matrices: the continuous string whose properties are the sampled
piecewise-constant fields, independent of the FEM and of the modal reduction.

In element e (length L, wave speed c = sqrt(G / rho), k = omega / c) the state
(theta, T = G Ip theta') at the lower end is [[cos kL, sin kL / (G Ip k)],
[-G Ip k sin kL, cos kL]] @ the state at the upper end; clamped top: (0, 1); the roots of the
bit torque T(omega) are bracketed on a grid and refined with Brent's method. The grid is
vectorised over omega (one pass over the elements for all grid points).
"""

import numpy as np
from scipy.optimize import brentq


def _bit_torque(omegas, lengths, shear, density, polar):
    omegas = np.atleast_1d(omegas).astype(float)
    theta = np.zeros_like(omegas)
    torque = np.ones_like(omegas)
    for length, g, rho, ip in zip(lengths, shear, density, polar):
        k = omegas / np.sqrt(g / rho)
        gipk = g * ip * k
        ck, sk = np.cos(k * length), np.sin(k * length)
        theta, torque = ck * theta + sk / gipk * torque, -gipk * sk * theta + ck * torque
        scale = np.maximum(np.abs(theta) * gipk, np.abs(torque))  # keep the state's size ~1
        theta, torque = theta / scale, torque / scale
    return torque


def exact_frequencies_hz(lengths, shear, density, polar, count, f_max_hz, grid=40000):
    """First ``count`` natural frequencies (Hz) of the element-wise bar."""
    omegas = np.linspace(1e-4, 2 * np.pi * f_max_hz, grid)
    values = _bit_torque(omegas, lengths, shear, density, polar)
    f = lambda w: _bit_torque(w, lengths, shear, density, polar)[0]  # noqa: E731
    roots = []
    for i in np.nonzero(np.sign(values[:-1]) != np.sign(values[1:]))[0]:
        roots.append(brentq(f, omegas[i], omegas[i + 1], xtol=1e-13))
        if len(roots) == count:
            break
    return np.array(roots) / (2 * np.pi)
