"""Time integration of the reduced drillstring model with a bit-rock law.

Equations (rotating frame, ``theta = Omega t + u``, ``u = Phi q``)::

    q_i'' + 2 xi_i omega_i q_i' + omega_i^2 q_i = -phi_i T_bit(w, a),
    w = Omega + sum_i phi_i q_i',   a = dw/dt,

with ``phi_i`` the bit-node values of the mass-normalised modes.

Scheme
------
A modified-Euler (two-stage, second-order Runge-Kutta) step for the modal forces, with the
bit torque taken implicitly: the IMEX pair ARS(2,2,2) of Ascher, Ruuth and Spiteri (1997).
Its explicit part is the member of the modified-Euler family with ``c2 = gamma = 1 - 1/sqrt(2)``
and has the same stability polynomial as Heun, ``R(z) = 1 + z + z^2/2``; its implicit part is
an L-stable SDIRK. Near zero speed the regularised Coulomb slope ``a0 a1`` (about 3.8e7 N m s/rad)
times the bit compliance ``B = sum phi_i^2`` gives a decay rate near 2e5 1/s: an explicit step
of 0.512 ms would chatter (``dt B a0 a1`` about 100 > 2), the implicit bit torque does not.
Because the torque acts on the bit node only, each implicit stage is one scalar equation for
the bit speed, ``w - w_b + c T(w) = 0`` with ``c = gamma dt B``, solved by a safeguarded Newton
iteration whose root is bracketed by 0 and ``w_b``.

Hysteresis and the acceleration loop
------------------------------------
The hysteretic factor ``H = max(0, 1 + sign(w) g1 tanh(g2 a))`` needs the bit acceleration,
which itself depends on the torque. We break the loop by lagging the acceleration by one
step: both stages of step n use the backward difference ``(w_n - w_{n-1}) / dt`` of the bit
speed (one tanh per step). ``sign(w)`` is exact in each stage (the root of the stage
equation has the sign of ``w_b``). The lag makes the hysteretic law first order in dt while
the reversible law keeps order 2; ``tests/test_solver.py`` shows both converge as dt shrinks.

Output is sampled on the regular grid ``k / output_rate`` by linear interpolation between
steps; ``bit_acceleration`` is the per-step difference quotient of the bit speed.
"""

from __future__ import annotations

import math
import time as _time
from datetime import datetime, timezone

import numba
import numpy as np

from . import __version__
from .bitrock import BitRockLaw
from .errors import StickslipError, check
from .modal import ModalModel
from .schema import SERIES_ATTRS

GAMMA = 1.0 - 1.0 / math.sqrt(2.0)
DELTA = 1.0 - 1.0 / (2.0 * GAMMA)
STATUS_OK, STATUS_DIVERGED = 0, 1
STATUS_ATTRS = {"flag_values": np.array([0, 1], dtype=np.int8), "flag_meanings": "ok diverged",
                "long_name": "realization status"}
_SATURATED = 19.0  # tanh(19) == 1.0 in double precision
STUCK_BELOW = 1e-3  # rad/s: a bit slower than this is caught by static friction


@numba.njit(cache=True, inline="always", error_model="numpy")
def _tanh(x):
    """tanh through one exp (a third of libm tanh's time), absolute error ~1e-16, which is
    all both uses need (a torque a0 tanh(a1 w) and a factor 1 + g1 tanh(g2 a))."""
    if x > _SATURATED:
        return 1.0
    if x < -_SATURATED:
        return -1.0
    return 1.0 - 2.0 / (math.exp(2.0 * x) + 1.0)


@numba.njit(cache=True, inline="always", error_model="numpy")
def _friction(w, a1, a2, a3):
    """``f(w) = tanh(a1 w) + a2 w / (1 + a3 w^2)`` and its derivative."""
    x = a1 * w
    if x > _SATURATED:
        t, dt_ = 1.0, 0.0
    elif x < -_SATURATED:
        t, dt_ = -1.0, 0.0
    else:
        t = _tanh(x)
        dt_ = a1 * (1.0 - t * t)
    inv = 1.0 / (1.0 + a3 * w * w)
    return t + a2 * w * inv, dt_ + a2 * (1.0 - a3 * w * w) * inv * inv


@numba.njit(cache=True, error_model="numpy")
def _solve_bit_speed(wb, c, guess, a1, a2, a3):
    """Root of ``w - wb + c f(w) = 0`` (``c >= 0``), bracketed by 0 and ``wb``."""
    if wb == 0.0 or c == 0.0:
        return wb
    if wb > 0.0:
        lo, hi = 0.0, wb
    else:
        lo, hi = wb, 0.0
    w = min(max(guess, lo), hi)
    for _ in range(80):
        f, df = _friction(w, a1, a2, a3)
        g = w - wb + c * f
        if g == 0.0:
            return w
        if g > 0.0:
            hi = w
        else:
            lo = w
        dg = 1.0 + c * df
        wn = w - g / dg if dg > 0.0 else 0.5 * (lo + hi)
        # Newton's error after a step s is about |g''/(2 g')| s^2. Near zero speed tanh's
        # curvature makes |g''/g'| up to ~a1 ~ 1e4: stop at |s| < 1e-11 (error ~1e-18). Where
        # tanh is saturated, g' ~ 1 and |g''| = c a0 H |f''| < 1 (the Stribeck curvature):
        # |s| < 1e-7 leaves an error below 1e-14 (1 + |w|) rad/s.
        saturated = abs(a1 * w) > _SATURATED
        if abs(wn - w) <= (1e-7 if saturated else 1e-11) * (1.0 + abs(wn)):
            return wn
        if not (lo < wn < hi):
            wn = 0.5 * (lo + hi)
        w = wn
    return w


@numba.njit(cache=True, inline="always", error_model="numpy")
def _hysteresis_factor(sign_w, g1_tanh):
    """``max(0, 1 + sign(w) g1 tanh(g2 a))`` from ``g1 tanh(g2 a)``."""
    h = 1.0 + sign_w * g1_tanh
    return h if h > 0.0 else 0.0


@numba.njit(cache=True, inline="always", error_model="numpy")
def _factor_at(factor, r, t, factor_dt):
    """Torque factor of realization r at time t (linear between samples, held at the end)."""
    n_f = factor.shape[1]
    if n_f == 1:
        return factor[r, 0]
    x = t / factor_dt
    j = int(x)
    if j >= n_f - 1:
        return factor[r, n_f - 1]
    theta = x - j
    return factor[r, j] + theta * (factor[r, j + 1] - factor[r, j])


@numba.njit(cache=True, inline="always", error_model="numpy")
def _extra_terms(out, v, damping, force, scale):
    """``out = scale * (force + damping @ v)`` per realization (columns)."""
    m, n_real = v.shape
    for i in range(m):
        for r in range(n_real):
            out[i, r] = force[i]
        for j in range(m):
            for r in range(n_real):
                out[i, r] += damping[i, j] * v[j, r]
        for r in range(n_real):
            out[i, r] *= scale[r]


@numba.njit(cache=True, inline="always", error_model="numpy")
def _sign_of_stage_root(wb, cg, mu, torque_prev):
    """The stage root's sign: that of the effective ``w_b`` (memory shifts it)."""
    x = wb - cg * (1.0 - mu) * torque_prev
    return 1.0 if x > 0.0 else (-1.0 if x < 0.0 else 0.0)


@numba.njit(cache=True, inline="always", error_model="numpy")
def _stage(wb, cg, amplitude, inv_scale, torque_prev, mu, guess_torque, a1, a2, a3):
    """Bit speed and torque of one implicit stage, ``w = wb - cg T`` with
    ``T = (1 - mu) T_prev + mu T_law(w)`` (frictional memory; mu = 1 without) and
    ``T_law = amplitude f(w) + visc w``; ``inv_scale = 1 / (1 + cg mu visc)``. Returns (w, T)."""
    wbe = (wb - cg * (1.0 - mu) * torque_prev) * inv_scale
    w = _solve_bit_speed(wbe, cg * mu * amplitude * inv_scale, wbe - cg * guess_torque,
                         a1, a2, a3)
    return w, (wb - w) / cg


@numba.njit(cache=True, error_model="numpy")  # no fastmath: results must not depend on batching
def _integrate(omega, damping_ratio, phi, top_row, top_bit, top_speed, dt, n_steps, out_dt,
               a0, a1, a2, a3, g1, g2, factor, factor_dt, speed_limit,
               visc, static_ratio, tau, extra_damping, extra_force, extra_scale, has_extra,
               out_speed, out_torque, out_acc, out_top, status):
    m = omega.size
    n_real = a0.size
    n_out = out_speed.shape[1]
    om2 = omega * omega
    txo = 2.0 * damping_ratio * omega
    bit_compliance = 0.0
    for i in range(m):
        bit_compliance += phi[i] * phi[i]
    cg = GAMMA * dt * bit_compliance
    gdt = GAMMA * dt

    q = np.zeros((m, n_real))
    v = np.zeros((m, n_real))
    q2 = np.empty((m, n_real))
    v2 = np.empty((m, n_real))
    e1v = np.empty((m, n_real))
    wb = np.empty(n_real)
    torque2 = np.empty(n_real)
    torque3 = np.empty(n_real)
    hyst = np.zeros(n_real)
    stuck = np.zeros(n_real, dtype=np.bool_)
    mu2 = np.empty(n_real)
    mu3 = np.empty(n_real)
    inv2 = np.empty(n_real)
    inv3 = np.empty(n_real)
    t_static = np.empty(n_real)
    has_static = False
    for r in range(n_real):  # static torque: ratio x the law's peak a0 (1 + a2 / (2 sqrt(a3)))
        peak = a0[r] * (1.0 + (a2[r] / (2.0 * math.sqrt(a3[r])) if a3[r] > 0.0 else 0.0))
        t_static[r] = static_ratio[r] * peak
        has_static = has_static or static_ratio[r] > 1.0
    for r in range(n_real):  # memory weights of the two stages (backward Euler over each)
        mu2[r] = gdt / (tau[r] + gdt)
        mu3[r] = (dt - gdt) / (tau[r] + dt - gdt)
        inv2[r] = 1.0 / (1.0 + cg * mu2[r] * visc[r])
        inv3[r] = 1.0 / (1.0 + cg * mu3[r] * visc[r])
    e1x = np.zeros((m, n_real))
    e2x = np.zeros((m, n_real))
    w_end = np.empty(n_real)
    top_acc = np.empty(n_real)
    w_old = np.full(n_real, top_speed)
    t_old = np.empty(n_real)
    a_old = np.zeros(n_real)
    top_old = np.empty(n_real)
    alive = np.ones(n_real, dtype=np.bool_)
    for r in range(n_real):
        f0, _ = _friction(top_speed, a1[r], a2[r], a3[r])
        t_old[r] = a0[r] * factor[r, 0] * f0 + visc[r] * top_speed
        out_speed[r, 0] = top_speed
        out_torque[r, 0] = t_old[r]
        out_acc[r, 0] = 0.0
        top_old[r] = top_bit * t_old[r]
        out_top[r, 0] = top_old[r]
        torque3[r] = t_old[r]
    k = 1

    for n in range(n_steps):
        # stage 2: explicit part to gamma dt, then the implicit bit torque
        for r in range(n_real):
            wb[r] = top_speed
            hyst[r] = g1[r] * _tanh(g2[r] * a_old[r]) if g1[r] != 0.0 else 0.0
        if has_extra:  # a full damping matrix and a constant force (mud damping), scaled
            _extra_terms(e1x, v, extra_damping, extra_force, extra_scale)
        for i in range(m):
            for r in range(n_real):
                e1v[i, r] = -om2[i] * q[i, r] - txo[i] * v[i, r] - e1x[i, r]
                q2[i, r] = q[i, r] + gdt * v[i, r]
                v2[i, r] = v[i, r] + gdt * e1v[i, r]
                wb[r] += phi[i] * v2[i, r]
        for r in range(n_real):
            if not alive[r]:
                torque2[r] = 0.0
                continue
            mu = mu2[r]
            sgn = _sign_of_stage_root(wb[r], cg, mu, torque3[r])
            h = _hysteresis_factor(sgn, hyst[r])
            h *= _factor_at(factor, r, (n + GAMMA) * dt, factor_dt)
            amp = a0[r] * h
            if stuck[r] and abs(wb[r]) <= cg * t_static[r]:  # held at rest by static friction
                w2, torque2[r] = 0.0, wb[r] / cg
            else:
                stuck[r] = False
                w2, torque2[r] = _stage(wb[r], cg, amp, inv2[r], torque3[r], mu, torque3[r],
                                        a1[r], a2[r], a3[r])
        # stage 3 (end of step): explicit combination, then the implicit bit torque
        for r in range(n_real):
            wb[r] = top_speed
        for i in range(m):
            for r in range(n_real):
                v2[i, r] -= gdt * phi[i] * torque2[r]
        if has_extra:
            _extra_terms(e2x, v2, extra_damping, extra_force, extra_scale)
        for i in range(m):
            for r in range(n_real):
                e2v = -om2[i] * q2[i, r] - txo[i] * v2[i, r] - e2x[i, r]
                q[i, r] = q[i, r] + dt * (DELTA * v[i, r] + (1.0 - DELTA) * v2[i, r])
                v[i, r] = (v[i, r] + dt * (DELTA * e1v[i, r] + (1.0 - DELTA) * e2v)
                           - dt * (1.0 - GAMMA) * phi[i] * torque2[r])
                wb[r] += phi[i] * v[i, r]
        for r in range(n_real):
            if not alive[r]:
                torque3[r] = 0.0
                continue
            mu = mu3[r]
            sgn = _sign_of_stage_root(wb[r], cg, mu, torque2[r])
            h = _hysteresis_factor(sgn, hyst[r])
            h *= _factor_at(factor, r, (n + 1) * dt, factor_dt)
            amp = a0[r] * h
            if stuck[r] and abs(wb[r]) <= cg * t_static[r]:
                w3, torque3[r] = 0.0, wb[r] / cg
            else:
                stuck[r] = False
                w3, torque3[r] = _stage(wb[r], cg, amp, inv3[r], torque2[r], mu, torque2[r],
                                        a1[r], a2[r], a3[r])
            w_end[r] = w3
            # static friction: a bit slowing to (nearly) rest is held there while the holding
            # torque stays below T_s; it breaks away when the string's torque exceeds T_s
            if has_static and static_ratio[r] > 1.0 and abs(w3) < STUCK_BELOW:
                stuck[r] = True
        for r in range(n_real):
            top_acc[r] = top_bit * torque3[r]
        for i in range(m):
            for r in range(n_real):
                v[i, r] -= gdt * phi[i] * torque3[r]
                top_acc[r] += top_row[i] * q[i, r]
        # bookkeeping: divergence check, interpolated output on the regular grid
        t_new = (n + 1) * dt
        write = k < n_out and k * out_dt <= t_new * (1.0 + 1e-12)
        for r in range(n_real):
            if not alive[r]:
                continue
            w_new = w_end[r]
            top_new = top_acc[r]
            a_new = (w_new - w_old[r]) / dt
            if not (abs(w_new) <= speed_limit and math.isfinite(a_new)):
                alive[r] = False
                status[r] = 1
                for i in range(m):
                    q[i, r] = 0.0
                    v[i, r] = 0.0
                continue
            if write:
                kk = k
                while kk < n_out and kk * out_dt <= t_new * (1.0 + 1e-12):
                    theta = (kk * out_dt - n * dt) / dt
                    out_speed[r, kk] = w_old[r] + theta * (w_new - w_old[r])
                    out_torque[r, kk] = t_old[r] + theta * (torque3[r] - t_old[r])
                    out_acc[r, kk] = a_old[r] + theta * (a_new - a_old[r])
                    out_top[r, kk] = top_old[r] + theta * (top_new - top_old[r])
                    kk += 1
            w_old[r] = w_new
            t_old[r] = torque3[r]
            a_old[r] = a_new
            top_old[r] = top_new
        if write:
            while k < n_out and k * out_dt <= t_new * (1.0 + 1e-12):
                k += 1
    return k


def stability_limit(model: ModalModel) -> tuple[float, int]:
    """Largest dt (s) for which the explicit part is stable on every retained mode, and the
    limiting mode (1-based): ``|R(dt lambda_i)| <= 1``, ``R(z) = 1 + z + z^2/2``,
    ``lambda_i = omega_i (-xi_i + i sqrt(1 - xi_i^2))``."""

    def growth(dt, omega, xi):
        z = dt * omega * complex(-xi, math.sqrt(1.0 - xi * xi))
        return abs(1.0 + z + 0.5 * z * z) - 1.0

    best, worst_mode = math.inf, 0
    for i, (om, xi) in enumerate(zip(model.omega, model.damping_ratio)):
        if xi <= 0.0:
            return 0.0, i + 1
        lo, hi = 1e-6 / om, 4.0 / om
        for _ in range(100):  # bisection: growth < 0 at lo, > 0 at hi
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if growth(mid, om, xi) <= 0.0 else (lo, mid)
        if lo < best:
            best, worst_mode = lo, i + 1
    return best, worst_mode


def check_time_step(model: ModalModel, dt: float, law_parameters: dict | None = None) -> None:
    """Refuse a dt beyond the stability limit of the retained modes (one-line error)."""
    check(isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0, "dt", dt, "be > 0 s")
    limit, mode = stability_limit(model)
    if limit == 0.0:
        raise StickslipError(f"damping_ratios: mode {mode} has damping ratio 0, for which every "
                             "explicit step grows; use a ratio > 0")
    if dt > limit:
        raise StickslipError(
            f"dt must be <= {limit:.4g} s, the stability limit of the {model.modes} retained modes "
            f"(mode {mode} at {model.frequencies_hz[mode - 1]:.4g} Hz), got {dt:.4g} s; "
            "reduce dt or the number of modes")
    if law_parameters is not None:
        # the implicit bit equation stays monotone while 1 + c H T'(w) > 0 on the Stribeck branch
        slope = np.max(np.asarray(law_parameters["a0"]) * np.asarray(law_parameters["a2"]) / 8.0
                       * (1.0 + np.asarray(law_parameters["g1"])))
        c = GAMMA * dt * model.bit_compliance
        if c * slope >= 1.0:
            raise StickslipError(f"dt must be < {1.0 / (GAMMA * model.bit_compliance * slope):.4g} s "
                                 f"for the negative friction slope of this law, got {dt:.4g} s")


def _grid(duration: float, dt: float, output_rate: float):
    check(isinstance(duration, (int, float)) and math.isfinite(duration) and duration > 0,
          "duration", duration, "be > 0 s")
    check(isinstance(output_rate, (int, float)) and math.isfinite(output_rate) and output_rate > 0,
          "output_rate", output_rate, "be > 0 Hz")
    check(1.0 / output_rate >= dt * (1 - 1e-9), "output_rate", output_rate,
          f"be <= 1/dt = {1.0 / dt:.6g} Hz")
    n_steps = int(math.ceil(duration / dt - 1e-9))
    n_out = int(math.floor(duration * output_rate + 1e-9)) + 1
    return n_steps, n_out


def _torque_factor(torque_factor, n, rate):
    """(n, n_samples) array of the multiplicative torque factor and its sample interval."""
    if torque_factor is None:
        return np.ones((n, 1)), 1.0
    factor = np.atleast_2d(np.asarray(torque_factor, dtype=float))
    if factor.shape[0] == 1 and n > 1:
        factor = np.repeat(factor, n, axis=0)
    check(factor.shape[0] == n, "torque_factor", factor.shape, f"have {n} rows (realizations)")
    check(bool(np.all(np.isfinite(factor)) and np.all(factor >= 0)), "torque_factor",
          "an array with negative or non-finite values", "be finite and >= 0")
    check(rate > 0, "factor_rate", rate, "be > 0 Hz")
    return np.ascontiguousarray(factor), 1.0 / rate


def integrate(model: ModalModel, law: BitRockLaw, *, top_speed: float, duration: float,
              dt: float = 0.512e-3, output_rate: float = 50.0, n_realizations: int | None = None,
              speed_limit: float | None = None, torque_factor=None,
              factor_rate: float | None = None, effects: dict | None = None) -> dict[str, np.ndarray]:
    """Run the compiled kernel; arrays over (realization, time). See :func:`simulate`.

    ``effects`` (see :mod:`stickslip.bitrock.effects`) may hold per-realization arrays or
    scalars ``viscous`` (N m s/rad), ``static_ratio`` (T_s / a0 >= 1), ``memory_time`` (s)
    and model-level ``extra_damping`` (m, m) and ``extra_force`` (m,) in modal coordinates,
    scaled per realization by ``extra_scale`` (``top_torque`` is then NaN: its formula does
    not include distributed torques)."""
    check(isinstance(top_speed, (int, float)) and math.isfinite(top_speed), "top_speed",
          top_speed, "be a finite number (rad/s)")
    n_steps, n_out = _grid(duration, dt, output_rate)
    sizes = {np.size(v) for v in law.parameters.values()} - {1}
    check(len(sizes) <= 1, "law parameters", sorted(sizes), "be scalars or arrays of one length")
    n = n_realizations or (sizes.pop() if sizes else 1)
    params = law.kernel_parameters(n)
    check_time_step(model, dt, params)
    if speed_limit is None:
        speed_limit = 100.0 * max(abs(top_speed), 1.0)
    factor, factor_dt = _torque_factor(torque_factor, n, factor_rate or output_rate)
    effects = effects or {}
    unknown = set(effects) - {"viscous", "static_ratio", "memory_time", "extra_damping",
                              "extra_force", "extra_scale"}
    check(not unknown, "effects", sorted(unknown), "name only viscous, static_ratio, memory_time, "
          "extra_damping, extra_force, extra_scale")
    per = {}
    for key, default, rule in (("viscous", 0.0, "be >= 0"), ("static_ratio", 1.0, "be >= 1"),
                               ("memory_time", 0.0, "be >= 0")):
        values = np.broadcast_to(np.asarray(effects.get(key, default), float), (n,)).copy()
        ok = values >= (1.0 if key == "static_ratio" else 0.0)
        check(bool(np.all(ok & np.isfinite(values))), key, values[~ok][:1].tolist() or values[:1].tolist(), rule)
        per[key] = values
    has_extra = "extra_damping" in effects or "extra_force" in effects
    extra_damping = np.ascontiguousarray(effects.get("extra_damping", np.zeros((model.modes, model.modes))),
                                         dtype=float)
    extra_force = np.ascontiguousarray(effects.get("extra_force", np.zeros(model.modes)), dtype=float)
    extra_scale = np.broadcast_to(np.asarray(effects.get("extra_scale", 1.0), float), (n,)).copy()
    out = {name: np.full((n, n_out), np.nan) for name in
           ("bit_speed", "bit_torque", "bit_acceleration", "top_torque")}
    status = np.zeros(n, dtype=np.int8)
    _integrate(model.omega, model.damping_ratio, model.phi_bit, model.top_torque_row,
               model.top_torque_bit,
               float(top_speed), float(dt), n_steps, 1.0 / output_rate,
               *(np.ascontiguousarray(params[k], dtype=float) for k in
                 ("a0", "a1", "a2", "a3", "g1", "g2")),
               factor, factor_dt, float(speed_limit), per["viscous"], per["static_ratio"],
               per["memory_time"], extra_damping, extra_force, extra_scale, has_extra, out["bit_speed"], out["bit_torque"], out["bit_acceleration"],
               out["top_torque"], status)
    if has_extra:  # the mode-acceleration top torque does not include distributed drag
        out["top_torque"][:] = np.nan
    out["status"] = status
    out["time"] = np.arange(n_out) / output_rate
    out["parameters"] = params
    return out


VARIABLE_ATTRS = {k: SERIES_ATTRS[k] for k in ("bit_speed", "bit_torque", "bit_acceleration",
                                               "top_torque")}
PARAMETER_ATTRS = {
    "a0": {"units": "N m", "long_name": "bit torque scale a0"},
    "a1": {"units": "s rad-1", "long_name": "Coulomb regularisation a1"},
    "a2": {"units": "s rad-1", "long_name": "Stribeck slope a2"},
    "a3": {"units": "s2 rad-2", "long_name": "Stribeck decay a3"},
    "g1": {"units": "1", "long_name": "hysteresis amplitude g1"},
    "g2": {"units": "s2 rad-1", "long_name": "hysteresis acceleration scale g2"},
}


def provenance(config_text: str = "", seed_entropy: str = "none") -> dict:
    """Attributes every Dataset carries."""
    return {"stickslip_version": __version__,
            "created_at": datetime.now(timezone.utc).isoformat(timespec="seconds"),
            "seed_entropy": seed_entropy, "config": config_text,
            "Conventions": "CF-1.8"}


def simulate(model: ModalModel, law: BitRockLaw, *, top_speed: float, duration: float,
             dt: float = 0.512e-3, output_rate: float = 50.0, config_text: str = "",
             seed_entropy: str = "none", squeeze: bool = True, torque_factor=None,
             factor_rate: float | None = None, effects: dict | None = None):
    """Simulate the drillstring driven at ``top_speed`` with ``law`` at the bit.

    Parameters
    ----------
    model : ModalModel
        Reduced model (:func:`stickslip.modal.modal_model`).
    law : BitRockLaw
        Reversible or hysteretic law; array parameters give one realization per element.
    top_speed : float
        Top-drive speed Omega, rad/s.
    duration : float
        Simulated time, s.
    dt : float
        Time step, s (default 0.512 ms, the seed's); refused beyond the stability limit.
    output_rate : float
        Output sampling rate, Hz (regular grid ``k / output_rate``).
    squeeze : bool
        Drop the ``realization`` dimension when there is a single realization.
    torque_factor : ndarray, shape (n_samples,) or (realization, n_samples), optional
        A multiplicative factor (>= 0) on the bit torque over time, sampled at ``factor_rate``
        (default ``output_rate``) from t = 0 and interpolated linearly between samples:
        torque-on-bit fluctuations (a random process, see ``stickslip.stochastic``).
    effects : dict, optional
        Named effects for the solver (see :func:`integrate`).

    Returns
    -------
    xarray.Dataset
        ``bit_speed`` (rad s-1), ``bit_torque`` (N m), ``bit_acceleration`` (rad s-2),
        ``top_torque`` (N m) over (realization, time); parameters and ``status`` over
        realization; provenance in the attributes.
    """
    import xarray as xr

    started = _time.perf_counter()
    res = integrate(model, law, top_speed=top_speed, duration=duration, dt=dt,
                    output_rate=output_rate, torque_factor=torque_factor, factor_rate=factor_rate,
                    effects=effects)
    n = res["status"].size
    data_vars = {name: (("realization", "time"), res[name], VARIABLE_ATTRS[name])
                 for name in VARIABLE_ATTRS}
    for key, values in res["parameters"].items():
        data_vars[key] = (("realization",), values, PARAMETER_ATTRS[key])
    data_vars["status"] = (("realization",), res["status"], STATUS_ATTRS)
    ds = xr.Dataset(
        data_vars,
        coords={"time": ("time", res["time"], {"units": "s", "long_name": "time"}),
                "realization": ("realization", np.arange(n, dtype=np.int32),
                                {"long_name": "realization index"})},
        attrs={**provenance(config_text, seed_entropy), "top_speed": float(top_speed),
               "dt": float(dt), "output_rate": float(output_rate),
               "scheme": "IMEX ARS(2,2,2): modified-Euler modal forces, implicit bit torque",
               "wall_time_s": _time.perf_counter() - started})
    if squeeze and n == 1:
        ds = ds.isel(realization=0, drop=True)
    return ds
