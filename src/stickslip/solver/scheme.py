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
The plain lag is stable only while its loop gain ``G = B g1 g2 T_peak < 1`` (:func:`lag_gain`):
the term acts like an added bit inertia ``T g1 g2`` taken explicitly, and ``B = sum phi_i^2``
grows with the retained modes (the field case: 0.30 at 10 modes, 0.96 at 30, 1.49 at 40). Beyond
1 a period-2 oscillation grows until tanh saturates (the field case at 40 modes doubled its peak
torque). So the acceleration the factor sees is relaxed: ``a_h <- a_h + beta (a_n - a_h)`` each
step, ``beta = min(1, 2 / (1 + 2 G))`` per realization (:func:`lag_relaxation`). A perturbation
of ``a_h`` is multiplied by ``1 - beta (1 + G)`` a step, ``-G`` (the plain lag, beta = 1) below
G = 1/2 and ``-1 / (1 + 2 G)`` above: stable at every gain. ``beta`` does not depend on dt, so the
relaxation's delay ``dt (1 - beta) / beta`` vanishes with dt and the scheme stays first order in
the hysteresis. Below G = 1/2 (the field case at 10 modes) the bits are the plain lag's.

Output is sampled on the regular grid ``k / output_rate`` by linear interpolation between
steps; ``bit_acceleration`` is the per-step difference quotient of the bit speed.

Kernel
------
The step runs in C (``csrc/lanes.h``, called through :mod:`stickslip.solver.kernel`), in blocks of
one realization or of 8-32 in SIMD lanes, or without a compiler in NumPy
(:mod:`stickslip.solver.kernel_numpy`, same scheme); a realization's bits do not depend on the block
(``docs/kernel.md``).
Three things make it fast: the bit speeds that enter the implicit stages are linear in the
previous stage's torque (``wb = alpha + beta T``, constant beta), so one Newton solve follows
the other with a multiply-add between them while the modal updates overlap; each Newton
iteration costs one division (``tanh = (E - 1)/(E + 1)`` with ``E = exp(2 a1 w)`` cleared from
the denominators); and exp is a short polynomial with no branch, so eight lanes share it.
"""

from __future__ import annotations

import functools
import math
import time as _time
from datetime import datetime, timezone

import numpy as np

from stickslip import __version__
from stickslip.solver import kernel
from stickslip.model.bitrock import BitRockLaw
from stickslip.model.bitrock.laws import falling_slope, peak_excess
from stickslip.model.bitrock.effects import SolverEffects
from stickslip.errors import StickslipError, check
from stickslip.model.modal import ModalModel
from stickslip.model.random_structure import kernel_modes
from stickslip.schema import BIT_PARAMETERS, PARAMETER_NAMES, SERIES_ATTRS, Status

GAMMA = 1.0 - 1.0 / math.sqrt(2.0)
DELTA = 1.0 - 1.0 / (2.0 * GAMMA)
STATUS_ATTRS = Status.attrs(Status.OK, Status.DIVERGED)
MAX_STEPS = 10**9  # time steps of one run: about 75 s of kernel time a realization
MAX_OUTPUT_VALUES = 2 * 10**8  # realizations x output samples: 6.4 GB of the four series


def stability_limit(model: ModalModel) -> tuple[float, int]:
    """Largest dt (s) for which the explicit part is stable on every retained mode, and the
    limiting mode (1-based): ``|R(dt lambda_i)| <= 1``, ``R(z) = 1 + z + z^2/2``,
    ``lambda_i = omega_i (-xi_i + i sqrt(1 - xi_i^2))``."""
    return _stability_limit(tuple(map(float, model.omega)), tuple(map(float, model.damping_ratio)))


@functools.lru_cache(maxsize=64)  # 3 ms of bisection: once per model, not once per run
def _stability_limit(omegas: tuple, ratios: tuple) -> tuple[float, int]:
    def growth(dt, omega, xi):
        z = dt * omega * complex(-xi, math.sqrt(1.0 - xi * xi))
        return abs(1.0 + z + 0.5 * z * z) - 1.0

    best, worst_mode = math.inf, 0
    for i, (om, xi) in enumerate(zip(omegas, ratios)):
        if om == 0.0:  # a rigid rotation (free top): no explicit oscillation of its own
            continue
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
    check(_is_number(dt) and math.isfinite(dt) and dt > 0, "dt", dt, "be a finite number > 0 s")
    limit, mode = stability_limit(model)
    if limit == 0.0:
        raise StickslipError(f"damping_ratios: mode {mode} has damping ratio 0, for which every "
                             "explicit step grows; use a ratio > 0")
    if dt > limit:
        raise StickslipError(
            f"dt must be <= {limit:.4g} s, the stability limit of the {model.modes} retained modes "
            f"(mode {mode} at {model.frequencies_hz[mode - 1]:.4g} Hz), got {dt:.4g} s; "
            "reduce dt or the number of modes")
    if law_parameters is not None and np.any(too_steep_for_step(model, dt, law_parameters)):
        slope = np.max(falling_slope(law_parameters["a0"], law_parameters["a2"], law_parameters["g1"]))
        raise StickslipError(f"dt must be < {1.0 / (GAMMA * model.bit_compliance * slope):.4g} s "
                             f"for the negative friction slope of this law, got {dt:.4g} s")


def too_steep_for_step(model: ModalModel, dt: float, law_parameters: dict) -> np.ndarray:
    """Per realization, whether the law falls too steeply for ``dt``: the implicit bit equation
    stays monotone while ``1 + c H T'(w) > 0`` where the torque falls."""
    slope = falling_slope(law_parameters["a0"], law_parameters["a2"], law_parameters.get("g1", 0.0))
    return np.atleast_1d(GAMMA * dt * model.bit_compliance * slope >= 1.0)


def lag_gain(bit_compliance, law_parameters: dict) -> np.ndarray:
    """The loop gain ``B |g1 g2| T_peak`` of the hysteretic factor's one-step-lagged
    acceleration: a torque change dT moves the next acceleration by -B dT, and the factor turns
    an acceleration change da into ``T g1 g2 da`` (tanh's slope at most 1; ``T_peak = a0 (1 +
    peak_excess)``, the reversible law's largest torque)."""
    p = {k: np.asarray(law_parameters[k], float) for k in ("a0", "a2", "a3", "g1", "g2")}
    return np.asarray(bit_compliance, float) * np.abs(p["g1"] * p["g2"]) * np.abs(p["a0"]) * (
        1.0 + peak_excess(p["a2"], p["a3"]))


FREE_LAG_GAIN = 0.5  # below this loop gain the lag is left unrelaxed (beta = 1)


def lag_relaxation(bit_compliance, law_parameters: dict) -> np.ndarray:
    """``beta = min(1, 2 / (1 + 2 G))`` of the relaxed acceleration (module doc), G the loop
    gain :func:`lag_gain`; continuous in G, 1 up to :data:`FREE_LAG_GAIN`. G leaves out the
    torque fluctuation's factor: the relaxed lag stays stable up to twice the computed gain, so
    factors up to about 2 (far beyond a lognormal factor of a few per cent) are covered."""
    gain = lag_gain(bit_compliance, law_parameters)
    return np.where(gain < FREE_LAG_GAIN, 1.0, 2.0 / (1.0 + 2.0 * np.maximum(gain, FREE_LAG_GAIN)))


def _is_number(x) -> bool:
    return isinstance(x, (int, float, np.floating, np.integer)) and not isinstance(x, bool)


def step_counts(duration: float, dt: float, output_rate: float, n_realizations: int = 1):
    """Step and output counts (Python ints, so no wrap-around), refused beyond
    :data:`MAX_STEPS` steps or :data:`MAX_OUTPUT_VALUES` output values."""
    check(_is_number(dt) and math.isfinite(dt) and dt > 0, "dt", dt, "be a finite number > 0 s")
    check(_is_number(duration) and math.isfinite(duration) and duration > 0,
          "duration", duration, "be a finite number > 0 s")
    check(_is_number(output_rate) and math.isfinite(output_rate) and output_rate > 0,
          "output_rate", output_rate, "be a finite number > 0 Hz")
    check(1.0 / output_rate >= dt * (1 - 1e-9), "output_rate", output_rate,
          f"be <= 1/dt = {1.0 / dt:.6g} Hz (dt = {dt:.6g} s)")
    steps = duration / dt
    if not (math.isfinite(steps) and steps <= MAX_STEPS):
        raise StickslipError(f"duration / dt must be <= {MAX_STEPS:.0e} time steps, got "
                             f"{steps:.4g} (duration {duration:.6g} s, dt {dt:.6g} s); "
                             "use a larger dt or a shorter duration")
    n_steps = int(math.ceil(steps - 1e-9))
    n_out = int(math.floor(duration * output_rate + 1e-9)) + 1
    if n_out * max(int(n_realizations), 1) > MAX_OUTPUT_VALUES:
        raise StickslipError(f"output samples x realizations must be <= {MAX_OUTPUT_VALUES:.0e}, "
                             f"got {n_out} x {n_realizations} (duration {duration:.6g} s at "
                             f"output_rate {output_rate:.6g} Hz); lower one of them")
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
              factor_rate: float | None = None, effects: SolverEffects | dict | None = None,
              lanes: int | None = None, kernel_name: str | None = None,
              modal_batch=None, modal_state: bool = False) -> dict[str, np.ndarray]:
    """Run the kernel; arrays over (realization, time). See :func:`simulate`.

    ``effects``: the solver terms of named effects, a
    :class:`~stickslip.model.bitrock.effects.SolverEffects` (or a dict of its fields):
    per-realization ``viscous``, ``static_ratio``, ``memory_time`` and modal ``extra_damping``,
    ``extra_force`` scaled by ``extra_scale`` (``top_torque`` is then NaN: its formula does
    not include distributed torques). ``lanes`` (1, 8, 16, 24 or 32) caps the C kernel's block
    width (default :data:`stickslip.solver.kernel.BLOCK_LANES` from :data:`stickslip.solver.kernel.LANES_FROM`
    realizations on); the bits are the same. ``kernel_name`` (``"c"`` or ``"numpy"``, default
    :func:`stickslip.solver.kernel.resolve`) picks the kernel; the result names it as ``"kernel"``.
    ``modal_batch`` (a :class:`stickslip.model.random_structure.ModalBatch` of ``n``
    realizations and ``model.modes`` modes) gives each realization its own modes (structural
    uncertainty); ``model`` then only names the mode count.

    ``effects.top_drive`` (a :class:`stickslip.model.top_drive.TopDrive`) drives the top with a
    PI-controlled inertia (the run then uses ``model.with_top_inertia``: one more mode, the rigid
    rotation) or a measured speed series; ``top_speed`` is then the PI's set point (or, measured,
    only the scale of the speed limit). ``top_speed`` and ``top_torque`` (the drive's torque; NaN
    for a measured speed) are outputs. ``modal_state`` (NumPy kernel only, for checks) adds
    ``modal_q``/``modal_v`` over (realization, time, mode) and ``model`` (the modes run)."""
    check(isinstance(top_speed, (int, float)) and math.isfinite(top_speed), "top_speed",
          top_speed, "be a finite number (rad/s)")
    sizes = {np.size(v) for v in law.parameters.values()} - {1}
    check(len(sizes) <= 1, "law parameters", sorted(sizes), "be scalars or arrays of one length")
    n = n_realizations or (sizes.pop() if sizes else 1)
    n_steps, n_out = step_counts(duration, dt, output_rate, n)
    params = law.kernel_parameters(n)
    effects = SolverEffects.from_mapping(effects)
    drive, model = _drive_model(effects, model, modal_batch)
    if modal_batch is None:
        check_time_step(model, dt, params)
    modal = kernel_modes(model, modal_batch, n, dt, params, GAMMA)  # checks a batch's dt too
    drive_args = _drive_arguments(drive, model, n, dt, modal_batch)
    if speed_limit is None:
        speed_limit = 100.0 * max(abs(top_speed), 1.0)
    factor, factor_dt = _torque_factor(torque_factor, n, factor_rate or output_rate)
    per = effects.per_realization(n)
    has_extra = effects.has_extra or drive is not None or modal_state
    check(not (effects.has_extra and modal_batch is not None), "effects", "mud damping",
          "not be combined with per-realization modes (its modal matrix is the nominal model's)")
    out = {name: np.full((n, n_out), np.nan) for name in
           ("bit_speed", "bit_torque", "bit_acceleration", "top_torque")}
    out_top_speed = np.full((n, n_out) if drive is not None else (1,), np.nan)
    status = np.zeros(n, dtype=np.int8)
    p = {k: np.ascontiguousarray(params[k], dtype=float) for k in PARAMETER_NAMES}
    compliance = model.bit_compliance if modal_batch is None else modal_batch.bit_compliance
    p["lag_relax"] = np.ascontiguousarray(np.broadcast_to(lag_relaxation(compliance, params), (n,)))
    state = _modal_state_output(modal_state, kernel_name, n, n_out, model.modes)
    kernel.run(m=model.modes, n_real=n, n_steps=n_steps, n_out=n_out, n_factor=factor.shape[1],
               has_extra=int(has_extra), top_speed=float(top_speed), dt=float(dt),
               out_dt=1.0 / output_rate, factor_dt=float(factor_dt),
               speed_limit=float(speed_limit), top_bit=float(model.top_torque_bit),
               gamma=GAMMA, delta=DELTA,
               **p, factor=factor, visc=per["viscous"], static_ratio=per["static_ratio"],
               tau=per["memory_time"], **_extra_arguments(effects, model, per),
               out_speed=out["bit_speed"], out_torque=out["bit_torque"],
               out_acc=out["bit_acceleration"], out_top=out["top_torque"], status=status, lanes=lanes,
               kernel=kernel_name, out_top_speed=out_top_speed, **drive_args, **state, **modal)
    _top_outputs(out, out_top_speed, drive, effects.has_extra, top_speed)
    # a realization whose outputs hold a non-finite value has diverged, whatever the kernel said
    checked = ("bit_speed", "bit_torque", "bit_acceleration") + tuple(
        k for k in ("top_torque", "top_speed") if np.isfinite(out[k][:, 0]).all())
    finite = np.logical_and.reduce([np.isfinite(out[k]).all(axis=1) for k in checked])
    status[~finite] = Status.DIVERGED
    out["status"] = status
    out["time"] = np.arange(n_out) / output_rate
    out["parameters"] = params
    out["kernel"] = kernel.resolve(kernel_name)
    if modal_state:
        out["modal_q"] = state["out_modal"][:, :, 0]
        out["modal_v"] = state["out_modal"][:, :, 1]
        out["model"] = model
    return out


def _modal_state_output(wanted: bool, kernel_name, n: int, n_out: int, m: int) -> dict:
    """The NumPy kernel's optional (realization, time, q/v, mode) output (checks)."""
    if not wanted:
        return {}
    check(kernel.resolve(kernel_name) == "numpy", "modal_state", True,
          "be asked of the NumPy kernel (kernel_name='numpy')")
    return {"out_modal": np.full((n, n_out, 2, m), np.nan)}


def _extra_arguments(effects: SolverEffects, model: ModalModel, per: dict) -> dict:
    """The kernel's distributed (modal) terms: zeros where no effect sets them."""
    m = model.modes
    damping = np.zeros((m, m)) if effects.extra_damping is None else effects.extra_damping
    force = np.zeros(m) if effects.extra_force is None else effects.extra_force
    return {"extra_damping": np.ascontiguousarray(damping, dtype=float),
            "extra_force": np.ascontiguousarray(force, dtype=float),
            "extra_scale": per["extra_scale"]}


def _drive_model(effects: SolverEffects, model: ModalModel, modal_batch):
    """The top drive of ``effects`` (None: stiff) and the modes it runs on (a PI drive: the
    free-top modes with its inertia)."""
    drive = effects.drive
    if drive is None:
        return None, model
    carried = None if modal_batch is None else (modal_batch.phi_top if drive.model == "pi"
                                                 else modal_batch.top_drive_participation)
    if modal_batch is not None and carried is None:
        raise StickslipError(f"[top_drive] model = {drive.model!r} cannot run on per-realization "
                             "modes (structural uncertainty) that do not carry "
                             + ("a free top's modes (scaled_batch of model.with_top_inertia)"
                                if drive.model == "pi" else "the top's participation factors")
                             + ": use the stiff drive, or scaled modes (calibrate --structure)")
    if effects.has_extra:
        raise StickslipError(f"[top_drive] model = {drive.model!r} cannot run with [operation] "
                             "mud_damping > 0 (its terms assume a constant top speed): set one of "
                             "them off")
    return drive, (model.with_top_inertia(drive.inertia) if drive.model == "pi" else model)


def _top_outputs(out: dict, top_speed_out, drive, distributed: bool, top_speed: float) -> None:
    """The top torque (NaN where no formula gives it) and the top speed of a run."""
    if distributed or (drive is not None and drive.model == "measured"):
        # the mode-acceleration top torque includes neither distributed drag nor a moving top
        out["top_torque"][:] = np.nan
    if drive is None:
        out["top_speed"] = np.where(np.isfinite(out["bit_speed"]), float(top_speed), np.nan)
    else:
        out["top_speed"] = top_speed_out


def _drive_arguments(drive, model: ModalModel, n: int, dt: float, modal_batch=None) -> dict:
    """The kernel's top-drive arguments (stiff: code 0 and placeholders), the PI gains checked
    against the explicit step's stability limit."""
    from stickslip.model.top_drive import KERNEL_CODE

    one = np.zeros(1)
    if drive is None:
        return {"drive": 0, "n_drive": 1, "drive_dt": 1.0, "drive_phi": np.zeros(model.modes),
                "drive_kp": one, "drive_ki": one.copy(), "drive_speed": one.copy()}
    if drive.model == "pi":
        kp, ki = drive.gains(n)
        _check_pi_stability(drive, model, modal_batch, kp, ki, dt)
        phi = model.phi_top if modal_batch is None else modal_batch.phi_top
        return {"drive": KERNEL_CODE["pi"], "n_drive": 1, "drive_dt": 1.0,
                "drive_phi": np.ascontiguousarray(phi, float), "drive_kp": kp,
                "drive_ki": ki, "drive_speed": one.copy()}
    gamma = model.top_drive_participation if modal_batch is None else modal_batch.top_drive_participation
    check(gamma is not None, "top_drive", "measured",
          "run on a model from modal_model() (it needs the top's participation factors)")
    return {"drive": KERNEL_CODE["measured"], "n_drive": int(drive.speed.size),
            "drive_dt": 1.0 / float(drive.rate),
            "drive_phi": np.ascontiguousarray(gamma, float),
            "drive_kp": one, "drive_ki": one.copy(), "drive_speed": drive.speed}


def _check_pi_stability(drive, model: ModalModel, modal_batch, kp, ki, dt: float) -> None:
    """Refuse PI gains beyond the explicit step's stability limit (per realization with
    per-realization modes, else per distinct pair of gains)."""
    from stickslip.model.top_drive import pi_stability_limit, pi_stability_limits

    if modal_batch is not None:
        limits = pi_stability_limits(modal_batch.omega, modal_batch.damping_ratio,
                                     modal_batch.phi_top, kp, ki)
        worst = int(np.argmin(limits))
        cases = [(float(kp[worst]), float(ki[worst]), float(limits[worst]),
                  f"(realization {worst}'s scaled modes)")]
    else:
        pairs = {(float(a), float(b)) for a, b in zip(kp, ki)}
        if len(pairs) > 64:  # the corners of the gains' range
            pairs = {(float(a), float(b)) for a in (kp.min(), kp.max()) for b in (ki.min(), ki.max())}
        cases = [(a, b, pi_stability_limit(model, a, b), f"with inertia {drive.inertia:.4g}")
                 for a, b in sorted(pairs, reverse=True)]
    for a, b, limit, where in cases:
        if dt > limit:
            raise StickslipError(
                f"[top_drive] kp {a:.4g}, ki {b:.4g} {where} need "
                f"dt <= {limit:.4g} s (the explicit step's stability with the drive's feedback), "
                f"got {dt:.4g} s; lower the gains or dt")


VARIABLE_ATTRS = {k: SERIES_ATTRS[k] for k in ("bit_speed", "bit_torque", "bit_acceleration",
                                               "top_torque", "top_speed")}
PARAMETER_ATTRS = {name: p.attrs for name, p in BIT_PARAMETERS.items()}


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
        Reduced model (:func:`stickslip.model.modal.modal_model`).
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
        ``top_torque`` (N m, the drive's torque) and ``top_speed`` (rad s-1) over
        (realization, time); parameters and ``status`` over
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
               "kernel": res["kernel"],
               "wall_time_s": _time.perf_counter() - started})
    if squeeze and n == 1:
        ds = ds.isel(realization=0, drop=True)
    return ds
