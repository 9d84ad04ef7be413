"""Top-drive models: how the top of the string is driven.

- ``stiff`` (default): a speed source, the top node turns at ``[operation] top_speed``.
- ``pi``: a top-drive inertia ``J`` under a PI speed controller, the model of the field
  torsional simulators: ``T_m = T_0 + kp (Omega - w_top) + ki int (Omega - w_top) dt`` acts on a
  top node that is free, with ``J`` added to its inertia; ``T_0`` is the starting bit torque
  (the integral's initial value). In the modes of the free-top string
  (:meth:`stickslip.model.modal.ModalModel.with_top_inertia`, mode 1 the rigid rotation) the
  speed error is ``-phi_top . q'`` and its integral ``-phi_top . q``, so the drive is a rank-one
  feedback ``+phi_top T_m`` on the modal accelerations.
- ``measured``: the top node follows a measured top-speed series ``w_top(t)``; on the clamped
  modes the bit speed is ``w_top(t) + phi_bit . q'`` and the modes feel ``-Gamma w_top'(t)``
  (``Gamma = phi^T (M_ff 1 + M_ft)``, :attr:`ModalModel.top_drive_participation`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from stickslip.errors import StickslipError, check

MODELS = ("stiff", "pi", "measured")
KERNEL_CODE = {"stiff": 0, "pi": 1, "measured": 2}
MAX_GAIN = 1e12


@dataclass(frozen=True)
class TopDrive:
    """A top-drive model: ``model`` (stiff, pi, measured); for ``pi`` the ``inertia``
    (kg m^2, shared by a batch) and the gains ``kp`` (N m s/rad) and ``ki`` (N m/rad), scalars or
    arrays over realizations; for ``measured`` the top ``speed`` series (rad/s) sampled at
    ``rate`` (Hz) from t = 0."""

    model: str = "stiff"
    inertia: float = 0.0
    kp: object = 0.0
    ki: object = 0.0
    speed: np.ndarray | None = None
    rate: float = 0.0
    source: str = field(default="", compare=False)  # the record a measured series came from

    def __post_init__(self):
        check(self.model in MODELS, "[top_drive] model", self.model, "be one of " + ", ".join(MODELS))
        if self.model == "pi":
            check(_positive(self.inertia), "[top_drive] inertia", self.inertia,
                  "be a number > 0 kg m^2 with model = \"pi\"")
            for key in ("kp", "ki"):
                values = np.asarray(getattr(self, key), float)
                check(values.ndim <= 1 and bool(np.all(np.isfinite(values) & (values >= 0)
                                                       & (values <= MAX_GAIN))),
                      f"[top_drive] {key}", getattr(self, key),
                      f"be a number (or array) in [0, {MAX_GAIN:g}]")
        if self.model == "measured":
            speed = None if self.speed is None else np.asarray(self.speed, float)
            check(speed is not None and speed.ndim == 1 and speed.size >= 2
                  and bool(np.all(np.isfinite(speed))), "[top_drive] speed",
                  "a missing or non-finite series" if speed is None or not np.all(np.isfinite(speed))
                  else speed.shape, "be a finite series of >= 2 samples (rad/s)")
            check(_positive(self.rate), "[top_drive] rate", self.rate, "be a number > 0 Hz")
            object.__setattr__(self, "speed", np.ascontiguousarray(speed))

    def check_covers(self, duration: float, output_rate: float | None = None) -> None:
        """Refuse a measured series that ends before a run of ``duration`` s does (the kernel
        would hold its last sample): one sample of the series or of the output, and rounding,
        allowed (a run over a whole record ends one output sample past its last sample)."""
        if self.model != "measured":
            return
        covered = (self.speed.size - 1) / self.rate
        slack = max(1.0 / self.rate, 1.0 / output_rate if output_rate else 0.0) + 1e-9 * max(1.0, duration)
        if covered + slack < duration:
            where = f" {self.source}" if self.source else ""
            raise StickslipError(
                f"[top_drive] record{where}: its top-speed channel covers {covered:.6g} s from the "
                f"run's start ({self.speed.size} samples at {self.rate:.6g} Hz), the run lasts "
                f"{duration:.6g} s; give a longer record, an earlier start or a shorter duration")

    @property
    def is_stiff(self) -> bool:
        return self.model == "stiff"

    def gains(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        """(kp, ki) as arrays of ``n`` realizations."""
        return tuple(np.ascontiguousarray(np.broadcast_to(np.asarray(v, float), (n,)))
                     for v in (self.kp, self.ki))

    def rows(self, rows) -> "TopDrive":
        """The drive of realizations ``rows`` (per-realization gains sliced)."""
        cut = {k: np.asarray(getattr(self, k))[rows] for k in ("kp", "ki")
               if np.ndim(getattr(self, k)) == 1}
        return replace(self, **cut) if cut else self


def critically_damped(inertia: float, response_time) -> TopDrive:
    """A PI drive of ``inertia`` whose speed loop (on the drive alone, ``J s^2 + kp s + ki``)
    is critically damped with time constant ``response_time`` = ``J / kp`` (s):
    ``kp = J / tau``, ``ki = J / (4 tau^2)``. ``tau -> 0`` is the stiff drive."""
    tau = np.asarray(response_time, float)
    with np.errstate(divide="ignore"):
        kp = np.where(tau > 0, inertia / np.where(tau > 0, tau, 1.0), MAX_GAIN)
        ki = np.where(tau > 0, inertia / (4.0 * np.where(tau > 0, tau, 1.0) ** 2), MAX_GAIN)
    return TopDrive(model="pi", inertia=float(inertia), kp=np.minimum(kp, MAX_GAIN),
                    ki=np.minimum(ki, MAX_GAIN))


def pi_stability_limit(model, kp: float, ki: float) -> float:
    """Largest dt for which the explicit part with the PI feedback is stable: every eigenvalue
    ``lambda`` of the linear modal system (free-top modes, modal damping, ``phi_top T_m``) has
    ``|R(dt lambda)| <= 1``, ``R(z) = 1 + z + z^2/2``; bisection on dt."""
    one = lambda x: np.asarray(x, float)[None]  # noqa: E731
    return float(pi_stability_limits(one(model.omega), one(model.damping_ratio),
                                     one(model.phi_top), np.array([kp]), np.array([ki]))[0])


def pi_stability_limits(omega, damping_ratio, phi_top, kp, ki) -> np.ndarray:
    """:func:`pi_stability_limit` of each row: modes over (realization, mode), gains over
    realization (per-realization modes, as a calibration of the structure runs)."""
    omega, zeta, psi = (np.asarray(x, float) for x in (omega, damping_ratio, phi_top))
    check(omega.ndim == 2 and zeta.shape == omega.shape == psi.shape, "modes",
          f"shapes {omega.shape}, {zeta.shape}, {psi.shape}", "be three (realization, mode) arrays")
    n, m = omega.shape
    gains = {}
    for name, x in (("kp", kp), ("ki", ki)):
        x = np.asarray(x, float)
        check(x.ndim == 0 or x.shape == (n,), name, f"shape {x.shape}", f"be a number or {n} values")
        check(bool(np.all(np.isfinite(x))), name, x.ravel()[:1].tolist(), "be finite")
        gains[name] = np.broadcast_to(x, (n,))[:, None, None]
    kp, ki = gains["kp"], gains["ki"]
    outer = psi[:, :, None] * psi[:, None, :]
    a = np.zeros((n, 2 * m, 2 * m))
    a[:, :m, m:] = np.eye(m)
    a[:, m:, :m] = -omega[:, :, None] ** 2 * np.eye(m) - ki * outer
    a[:, m:, m:] = -(2 * zeta * omega)[:, :, None] * np.eye(m) - kp * outer
    lam = np.linalg.eigvals(a)
    moving = np.abs(lam) > 1e-12
    limit = np.full(n, math.inf)
    unstable = np.any(moving & (lam.real > 1e-12), axis=1)
    limit[unstable] = 0.0
    rows = ~unstable & moving.any(axis=1)
    if not rows.any():
        return limit
    lam = np.where(moving, lam, 0.0)[rows]

    def growth(dt):
        z = dt[:, None] * lam
        return np.max(np.abs(1.0 + z + 0.5 * z * z), axis=1) - 1.0 - 1e-12

    lo, hi = np.zeros(lam.shape[0]), 4.0 / np.max(np.abs(lam), axis=1)
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        ok = growth(mid) <= 0.0
        lo, hi = np.where(ok, mid, lo), np.where(ok, hi, mid)
    limit[rows] = lo
    return limit


def _positive(x) -> bool:
    return (isinstance(x, (int, float, np.floating)) and not isinstance(x, bool)
            and math.isfinite(x) and x > 0)


def measured_drive(time, speed, *, start: float | None = None, cutoff_hz: float | None = 20.0,
                   source: str = "") -> TopDrive:
    """The measured drive of a top-speed channel (already cleaned of its dropouts, e.g. by
    ``load_record(..., clean=True)``): the samples from ``start`` (the record time at t = 0 of
    the simulation; default the first), low-passed zero-phase below ``cutoff_hz`` (the modes
    feel the series' slope: a differentiated 1 kHz channel is mostly noise; None keeps it)."""
    time, speed = np.asarray(time, float), np.asarray(speed, float)
    check(time.ndim == 1 and time.size == speed.size and time.size >= 2, "top_speed",
          f"{time.size} times and {speed.size} speeds", "be two series of one length >= 2")
    check(bool(np.all(np.isfinite(speed))), "top_speed", "a series with NaN",
          "be finite (load the record with its dropouts cleaned)")
    rate = 1.0 / float(np.median(np.diff(time)))
    if cutoff_hz is not None:
        from scipy.signal import butter, sosfiltfilt

        from stickslip.records.sensor import MIN_CUTOFF_SHARE

        low = MIN_CUTOFF_SHARE * rate  # below it the filter's design is singular
        check(_positive(cutoff_hz) and low <= cutoff_hz < rate / 2, "[top_drive] cutoff", cutoff_hz,
              f"be a number in [{low:.3g}, {rate / 2:g}) Hz (1e-5 of the record's rate to half of it)")
        if speed.size > 30:
            speed = sosfiltfilt(butter(4, cutoff_hz, fs=rate, output="sos"), speed)
    if start is None:
        start = float(time[0])
    check(start < time[-1], "[top_drive] start", start, f"lie before the record's end ({time[-1]:g} s)")
    first = int(np.searchsorted(time, start - 0.5 / rate))
    median = float(np.median(speed[first:]))
    check(median > 0, "top_speed's median" + (f" in {source}" if source else "") + " from [top_drive] start",
          median, "be > 0 rad/s: the drive turns the string forward (a channel of the other sign "
          "is mislabelled or needs its sign flipped)")
    # a start before the record: its first sample held until the record begins
    pad = np.full(max(int(round((time[0] - start) * rate)), 0), speed[0])
    return TopDrive(model="measured", speed=np.concatenate([pad, speed[first:]]), rate=rate,
                    source=source)
