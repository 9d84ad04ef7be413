"""Linear stability of steady rotation (the bit turning at the top speed).

Steady rotation is the equilibrium ``w = Omega``, ``q_i = -phi_i T(Omega) / omega_i^2`` of

    q_i'' + 2 xi_i omega_i q_i' + omega_i^2 q_i = -phi_i T_bit(w, a),   w = Omega + phi . q'.

Linearised about it, with ``k = dT/dw (Omega)`` the slope of the reversible law (seed Eq. 11;
negative on the Stribeck branch, where it pumps energy into the string), plus the viscous
effect ``c``::

    (I + J phi phi^T) dq'' + (D + E + k phi phi^T) dq' + Omega^2 dq = 0,

where ``J = T(Omega) g1 g2`` is the inertia the hysteretic factor ``1 + g1 tanh(g2 a)`` adds at
the bit (``d/da`` at ``a = 0``; 0 for the reversible law) and ``E`` the mud-damping matrix. A
frictional memory ``tau dT/dt = T_law - T`` adds one state, ``dT' = (k phi.dq' - dT) / tau``.
Steady rotation is linearly stable when every eigenvalue has a negative real part; the
largest real part is the growth rate (1/s) of a small perturbation. The torque fluctuation
(mean 1) and the static-friction effect (which acts only at rest) do not enter.

The mean parameters of a stochastic config are the means of its ``[uncertainty]`` laws (or of
its posterior draws): :func:`mean_config`.
"""

from __future__ import annotations

import math

import numpy as np

from stickslip.config.parse import RANDOM_PARAMETERS, Config
from stickslip.config.write import replace
from stickslip.stochastic import from_spec


def mean_parameters(config: Config) -> dict[str, float]:
    """The law parameters at the means of the config's uncertainty (its ``[bit]`` values
    where a parameter is fixed); with ``[uncertainty.posterior]``, the draws' column means."""
    values = {k: float(getattr(config.bit, k)) for k in RANDOM_PARAMETERS}
    posterior = config.uncertainty.get("posterior")
    if posterior is not None:
        from stickslip.campaign.batches import stochastic_model

        draws = stochastic_model(config)  # the samples file read and checked
        values.update({k: float(draws.values[:, draws.columns.index(k)].mean())
                       for k in RANDOM_PARAMETERS if k in draws.columns})
        return values
    for name, spec in config.uncertainty.items():
        if name in RANDOM_PARAMETERS:
            values[name] = float(from_spec(spec, f"[uncertainty.{name}]").mean)
    return values


def mean_config(config: Config) -> Config:
    """The deterministic config at the mean parameters: no ``[uncertainty]``, the torque
    fluctuation at its mean (1), ``[bit]`` at :func:`mean_parameters`."""
    import dataclasses

    from stickslip.config.write import write_config

    bit = dataclasses.replace(config.bit, **mean_parameters(config))
    plain = replace(config, bit=bit, uncertainty={})
    from stickslip.config.parse import parse_config

    return parse_config(write_config(plain, header="mean parameters of " + config.source),
                        config.source)


def law_slope(parameters: dict, speed: float) -> tuple[float, float]:
    """``(T(w), dT/dw)`` of the reversible law (N m, N m s/rad) at ``speed`` (rad/s)."""
    a0, a1, a2, a3 = (parameters[k] for k in ("a0", "a1", "a2", "a3"))
    w = float(speed)
    torque = a0 * (math.tanh(a1 * w) + a2 * w / (1.0 + a3 * w * w))
    sech2 = 1.0 / math.cosh(min(a1 * abs(w), 350.0)) ** 2
    slope = a0 * (a1 * sech2 + a2 * (1.0 - a3 * w * w) / (1.0 + a3 * w * w) ** 2)
    return torque, slope


def linearised_matrix(config: Config, model=None) -> np.ndarray:
    """The first-order system matrix of the linearised model (deterministic ``config``:
    its ``[bit]`` values; use :func:`mean_config` for a stochastic one)."""
    model = model if model is not None else config.modal_model()
    omega = np.asarray(model.omega, float)
    phi = np.asarray(model.phi_bit, float)
    m = omega.size
    bit = config.bit
    top = config.operation.top_speed
    torque, slope = law_slope(bit.parameters, top)
    effects = config.effects
    slope += effects["viscous"]
    inertia = torque * bit.g1 * bit.g2 if bit.law == "hysteretic" else 0.0
    damping = np.diag(2.0 * np.asarray(model.damping_ratio, float) * omega)
    if effects["mud_damping"] > 0:
        from stickslip.model.bitrock.effects import mud_damping_terms

        damping = damping + mud_damping_terms(model, effects["mud_damping"], top)[0]
    mass = np.eye(m) + inertia * np.outer(phi, phi)
    stiffness = np.diag(omega ** 2)
    tau = effects["memory_time"]
    lag = tau > 0
    n = 2 * m + int(lag)
    a = np.zeros((n, n))
    a[:m, m:2 * m] = np.eye(m)
    mass_inv = np.linalg.inv(mass)
    if lag:  # the torque is a state: dT' = (k phi.dq' - dT) / tau
        a[m:2 * m, :m] = -mass_inv @ stiffness
        a[m:2 * m, m:2 * m] = -mass_inv @ damping
        a[m:2 * m, 2 * m] = -mass_inv @ phi
        a[2 * m, m:2 * m] = slope * phi / tau
        a[2 * m, 2 * m] = -1.0 / tau
    else:
        a[m:, :m] = -mass_inv @ stiffness
        a[m:, m:] = -mass_inv @ (damping + slope * np.outer(phi, phi))
    return a


def linear_stability(config: Config, model=None) -> dict:
    """Eigenvalues of the model linearised about steady rotation at the mean parameters.

    Returns
    -------
    dict
        ``eigenvalues`` (complex ndarray, 1/s, sorted by decreasing real part),
        ``growth_rate`` (float, 1/s: the largest real part), ``frequency_hz`` (of that
        eigenvalue), ``stable`` (bool), ``slope`` (dT/dw at the top speed, N m s/rad).
    """
    deterministic = mean_config(config) if config.uncertainty else config
    values = np.linalg.eigvals(linearised_matrix(deterministic, model))
    values = values[np.argsort(-values.real)]
    _, slope = law_slope(deterministic.bit.parameters, deterministic.operation.top_speed)
    return {"eigenvalues": values, "growth_rate": float(values[0].real),
            "frequency_hz": float(abs(values[0].imag) / (2 * math.pi)),
            "stable": bool(values[0].real < 0), "slope": float(slope)}
