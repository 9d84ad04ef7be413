"""Simulation-based calibration of the stochastic bit model on a record (``stickslip calibrate``).

The model calibrated: the bit-rock law's parameters (``a0, a2, a3`` and, for the hysteretic
law, the product ``g1g2``; ``a1`` held, see :mod:`stickslip.identify.least_squares`) as unknowns whose
posterior is their uncertainty, and a multiplicative torque fluctuation inside the dynamics,
``F(t) = exp(X(t) - s^2/2)`` with ``X`` an Ornstein-Uhlenbeck process of std ``torque_std``
and correlation time ``torque_correlation_time`` (the aleatory part), jointly.

Method: Bayesian synthetic likelihood with a local regression emulator (docs/calibration.md).
Each simulated record has the measured record's length, sampling rate and sensor noise (white
noise of the std estimated from the record, after the config's ``[sensor]`` low-pass where it
names one, as the report sees simulations) after a start-up that is cut. Its summaries ``s`` (cycles, the SWA curve, the fluctuation about the SWA; see
:func:`summaries`) are modelled at fixed parameters as Gaussian, ``s | z ~ N(mu(z), Sigma)``
with ``mu`` quadratic in the transformed parameters ``z`` (fitted by kernel-weighted least
squares on the simulations near the current posterior) and ``Sigma`` the covariance of the
residuals (the simulations' own aleatory scatter). The posterior ``p(z) N(s_obs; mu(z),
Sigma)`` is sampled by many Metropolis chains at no simulation cost; the next round simulates
where that posterior lies (widened), and rounds stop when the posterior no longer moves
(else the last rounds are pooled). Summaries the model cannot reach have their variance
adjusted [4]. The least-squares fit only places the first round.

References
----------
.. [1] Wood, S. N. (2010). Statistical inference for noisy nonlinear ecological dynamic
   systems. Nature 466, 1102-1104 (synthetic likelihood).
.. [2] Price, L. F., Drovandi, C. C., Lee, A., Nott, D. J. (2018). Bayesian synthetic
   likelihood. J. Comput. Graph. Stat. 27, 1-11.
.. [3] Talts, S. et al. (2018). Validating Bayesian inference algorithms with
   simulation-based calibration. arXiv:1804.06788.
.. [4] Frazier, D. T., Drovandi, C. (2021). Robust approximate Bayesian inference with
   synthetic likelihood. J. Comput. Graph. Stat. 30, 958-976 (the variance adjustment).
"""

from __future__ import annotations

import dataclasses
import math
import time as _time
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

from stickslip.arrays import in_halves
from stickslip.errors import StickslipError, check
from stickslip.schema import SEED_VALUES, Status
from stickslip.stochastic.posterior import lognormal_ou_paths
from stickslip.identify.calibration_result import TRANSIENT, CalibrationResult, law_parameters

# prior half-widths around the config's starting values (log-uniform between v/f and v f)
PRIOR_FACTORS = {"a0": 2.0, "a2": 2.0, "a3": 2.0}
G1G2_PRIOR_MAX = 2.0  # g1g2 uniform on [0, 2 x the config's g1 g2]
FLUCTUATION_PRIOR = {"torque_std": (0.01, 0.25, False),  # (lower, upper, log-uniform)
                     "torque_correlation_time": (0.05, 3.0, True)}
LAGS = (0.1, 0.4, 1.2)  # s: autocorrelation lags of the relative torque fluctuation
SWA_BINS = 6


MIN_RATE = 100.0  # Hz: records sampled faster are read every k-th sample, down to ...
SAMPLES_PER_CYCLE = 200  # ... this many samples per median stick-slip cycle at least
SENSOR_RATE_FACTOR = 20.0  # ... and this many times a [sensor] cutoff


def calibration_step(rate: float, dt: float, period: float, cutoff: float | None = None) -> int:
    """Every how many samples the record (and so every simulation) is read: simulations
    cannot be sampled faster than 1/dt, and beyond max(100 Hz, 200 samples a cycle, 20 x a
    ``[sensor]`` cutoff) a faster rate costs memory and time without informing the summaries.
    (At 20 x its cutoff the low-pass applied at the reduced rate is the record's, applied
    before it was thinned, to about 1 %.)"""
    by_dt = math.ceil(rate * dt * (1 - 1e-9))
    by_rate = math.floor(rate / max(MIN_RATE, SAMPLES_PER_CYCLE / period,
                                    SENSOR_RATE_FACTOR * (cutoff or 0.0)))
    return max(1, by_dt, by_rate)


# ----------------------------------------------------------------------------- priors
@dataclass(frozen=True)
class Prior:
    """Independent bounded priors, uniform on ``t = log x`` (``log`` True) or on ``x``; sampled
    and explored on ``z = logit((t - t_lo) / (t_hi - t_lo))``, an unbounded scale."""

    names: tuple
    lower: np.ndarray
    upper: np.ndarray
    log: np.ndarray

    def _t(self, x):
        """log |x| where log-uniform (a negative box, a weakening law's a2: on its magnitude)."""
        x = np.asarray(x, float)
        return np.where(self.log, np.log(np.where(self.log, np.maximum(np.abs(x), 1e-300), 1.0)), x)

    @property
    def _sign(self):
        return np.where(self.log & (np.asarray(self.upper) < 0), -1.0, 1.0)

    def valid(self, x) -> np.ndarray:
        """Rows of ``x`` whose law keeps a positive torque (a2 > -2 sqrt(a3) where a2 < 0)."""
        from stickslip.model.bitrock.laws import weakening_ok

        x = np.atleast_2d(np.asarray(x, float))
        if "a2" not in self.names or not np.any(np.asarray(self.lower)[self.names.index("a2")] < 0):
            return np.ones(x.shape[0], bool)
        return weakening_ok(x[:, self.names.index("a2")], x[:, self.names.index("a3")])

    def to_z(self, x):
        lo, hi = self._t(self.lower), self._t(self.upper)
        u = np.clip((self._t(x) - lo) / (hi - lo), 1e-9, 1 - 1e-9)
        return np.log(u) - np.log1p(-u)

    def from_z(self, z):
        lo, hi = self._t(self.lower), self._t(self.upper)
        t = lo + (hi - lo) / (1.0 + np.exp(-np.asarray(z, float)))
        return np.where(self.log, self._sign * np.exp(t), t)

    def log_density_z(self, z):
        """Log prior density on the z scale (uniform on t: the logistic density)."""
        z = np.asarray(z, float)
        return np.sum(-np.abs(z) - 2.0 * np.log1p(np.exp(-np.abs(z))), axis=-1)

    def sample(self, n, rng):
        lo, hi = self._t(self.lower), self._t(self.upper)
        t = lo + (hi - lo) * rng.random((n, len(self.names)))
        return np.where(self.log, self._sign * np.exp(t), t)

    def table(self) -> dict:
        return {n: {"lower": float(lo), "upper": float(hi),
                    "law": ("log-uniform" + (" (on the magnitude)" if hi < 0 else "")) if lg else "uniform"}
                for n, lo, hi, lg in zip(self.names, self.lower, self.upper, self.log)}


UNSETTLED_POOL = 3  # rounds whose posteriors are pooled when the rounds have not settled
SETTLED_SHIFT_SD = 0.15  # settled: a round moves the posterior mean by less (posterior sd)
MISFIT_SD = 3.0  # a summary this many emulator sd from the record: its variance adjusted
EFFECT_PRIOR_FACTOR = 2.0  # effect parameters: log-uniform on [v/2, 2v] (static_ratio - 1 alike)
# structural unknowns (``Calibration(structure=...)``): log-uniform scales of the config's
# stiffness and inertia, the first elastic mode's damping ratio and a PI drive's kp within a
# factor of the config's
STRUCTURE = {"stiffness": ("stiffness_scale",), "inertia": ("inertia_scale",),
             "damping": ("damping_ratio_1",), "drive_gain": ("drive_kp",),
             "rayleigh": ("rayleigh_alpha", "rayleigh_beta")}
STRUCTURE_SCALE = 4.0
STRUCTURE_DAMPING_FACTOR = 4.0
# Rayleigh damping (every mode's ratio alpha / (2 omega) + beta omega / 2): alpha and beta
# log-uniform, each part giving the first elastic mode a ratio from next to nothing to 5 %
RAYLEIGH_PART_RATIO = (1e-4, 0.05)


def structure_names(structure) -> tuple:
    """The calibrated parameters of the structural unknowns ``structure`` (kinds)."""
    return tuple(name for kind in structure for name in STRUCTURE[kind])


def parameter_names(config, structure=()) -> tuple:
    """The parameters a calibration of ``config`` with the structural unknowns ``structure``
    calibrates, in the prior's order (default_prior)."""
    return (("a0", "a2", "a3") + (("g1g2",) if config.bit.law == "hysteretic" else ())
            + tuple(FLUCTUATION_PRIOR) + tuple(config_effects(config)) + structure_names(structure))


def config_effects(config) -> dict:
    """The named effects a config switches on, with their values (calibrated jointly)."""
    from stickslip.model.bitrock.effects import configurable

    by_key = configurable()
    return {k: float(v) for k, v in config.effects.items() if by_key[k].is_on(v)}


def default_prior(law: str, bit: dict, start: dict | None = None, effects: dict | None = None,
                  structure: tuple = (), damping_1: float = 0.005, kp: float = 1.0,
                  omega_1: float = 1.0) -> Prior:
    """The documented prior: ``a0, a2, a3`` log-uniform within a factor (``PRIOR_FACTORS``) of
    the config's values, ``g1g2`` uniform on ``[0, 2 g1 g2]``, the fluctuation as in
    ``FLUCTUATION_PRIOR``; each box widened to hold a starting estimate ``start`` within a
    further factor 1.5 (so that a config far from the record cannot exclude the truth). A
    weakening law (a2 < 0, from the config or from a start on that branch) has its a2 box on
    the magnitude, and only laws with ``a2 > -2 sqrt(a3)`` are drawn (:meth:`Prior.valid`)."""
    names, lower, upper, log = [], [], [], []
    bit = _branch_centre(bit, start)
    for name, f in PRIOR_FACTORS.items():
        v = float(bit[name])
        check(v > 0 or name == "a2" and v < 0, name, v, "be > 0 for calibration (its prior is "
              "log-uniform about it)" + (", or < 0 (a weakening law)" if name == "a2" else ""))
        names.append(name), lower.append(min(v / f, v * f)), upper.append(max(v / f, v * f))
        log.append(True)
    if law == "hysteretic":
        names.append("g1g2"), lower.append(0.0), log.append(False)
        upper.append(max(G1G2_PRIOR_MAX * float(bit["g1"]) * float(bit["g2"]), 1e-4))
    for name, (lo, hi, lg) in FLUCTUATION_PRIOR.items():
        names.append(name), lower.append(lo), upper.append(hi), log.append(lg)
    f = EFFECT_PRIOR_FACTOR
    for name, v in (effects or {}).items():
        names.append(name), log.append(name != "static_ratio")
        if name == "static_ratio":
            lower.append(1.0 + (v - 1.0) / f), upper.append(1.0 + (v - 1.0) * f)
        else:
            lower.append(v / f), upper.append(v * f)
    for kind in structure:
        if kind == "rayleigh":  # alpha / (2 omega_1) and beta omega_1 / 2 in RAYLEIGH_PART_RATIO
            lo, hi = RAYLEIGH_PART_RATIO
            names.extend(STRUCTURE[kind]), log.extend([True, True])
            lower.extend([2 * lo * omega_1, 2 * lo / omega_1])
            upper.extend([2 * hi * omega_1, 2 * hi / omega_1])
            continue
        names.append(STRUCTURE[kind][0]), log.append(True)
        f = STRUCTURE_DAMPING_FACTOR if kind == "damping" else STRUCTURE_SCALE
        v = {"damping": damping_1, "drive_gain": kp}.get(kind, 1.0)
        lower.append(v / f), upper.append(min(v * f, 0.5) if kind == "damping" else v * f)
    lower, upper = np.array(lower), np.array(upper)
    for i, name in enumerate(names):
        v = (start or {}).get(name)
        if v is None or not np.isfinite(v) or name == "g1g2" and v <= 0:
            continue
        if log[i] and lower[i] < 0:  # a weakening a2: the box on its magnitude
            lower[i], upper[i] = min(lower[i], v * 1.5), max(upper[i], v / 1.5)
            continue
        lower[i] = min(lower[i], v / 1.5) if log[i] else min(lower[i], max(0.0, v - 0.5 * abs(v)))
        upper[i] = max(upper[i], v * 1.5)
    return Prior(tuple(names), lower, upper, np.array(log))


def _first_omega(config) -> float:
    """The first elastic mode's circular frequency, rad/s (Rayleigh damping's scale)."""
    omega = config.modal_model().omega
    return float(omega[omega > 0][0])


def _branch_centre(bit: dict, start: dict | None) -> dict:
    """The values the law's prior is centred on: the config's, but the starting estimate's
    a2 and a3 where the two lie on different branches (hump a2 > 0, weakening a2 < 0: the
    record's least squares decide the branch). A negative a2's box is on its magnitude."""
    a2 = (start or {}).get("a2")
    if a2 is None or not np.isfinite(a2) or a2 == 0 or (a2 < 0) == (float(bit["a2"]) < 0):
        return bit
    return {**bit, "a2": float(a2), "a3": float(start["a3"])}


# ------------------------------------------------------------------------- summaries
@dataclass(frozen=True)
class SummarySpec:
    """What fixes the summaries: the top speed, the rate and the SWA bin centres (rad/s),
    all taken from the measured record so that every simulation is read the same way."""

    omega: float
    rate: float
    swa_centres: tuple
    lags: tuple = LAGS

    @property
    def names(self) -> list[str]:
        return (["log_period", "log_period_spectrum", "log_speed_max", "stick_fraction",
                 "log_torque_mean", "log_torque_range", "log_breakaway_torque"]
                + [f"swa_{i}" for i in range(len(self.swa_centres))]
                + ["hysteresis_slope", "log_fluctuation_std"]
                + [f"fluctuation_acf_{lag:g}s" for lag in self.lags]
                + ["log_period_spread", "log_speed_max_spread", "log_breakaway_spread"])


def summary_spec(record, omega: float) -> SummarySpec:
    from stickslip.cycles.phases import stick_mask

    w = record.bit_speed.values
    slip = ~stick_mask(w, omega) & (w > 0.25 * omega)
    centres = np.quantile(w[slip], np.linspace(0.1, 0.9, SWA_BINS)) if slip.sum() > 20 else \
        omega * np.linspace(0.4, 1.6, SWA_BINS)
    return SummarySpec(omega=float(omega), rate=float(record.attrs["sampling_rate"]),
                       swa_centres=tuple(float(c) for c in centres))


def _binned_mean(x, y, edges):
    idx = np.searchsorted(edges, x) - 1
    ok = (idx >= 0) & (idx < edges.size - 1)
    sums = np.bincount(idx[ok], y[ok], edges.size - 1)
    counts = np.bincount(idx[ok], None, edges.size - 1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return sums / counts, counts


def _fill(values):
    """NaN bins take the nearest finite bin's value (all NaN: stay NaN)."""
    good = np.isfinite(values)
    if good.all() or not good.any():
        return values
    idx = np.arange(values.size)
    return np.interp(idx, idx[good], values[good])


def summaries(speed, torque, spec: SummarySpec) -> np.ndarray:
    """Summary vector of one series (after the start-up): the names of ``spec.names``.

    Positive quantities enter as logs. Without stick-slip (fewer than two breakaways) the
    cycle summaries fall back on series quantities (spectral period, 99th percentiles, zero
    spreads), so every simulation has a finite vector."""
    from stickslip.cycles.phases import stick_mask
    from stickslip.records.read import bit_acceleration
    from stickslip.cycles.indicators import cycle_indicators, spectral_period

    w, q = np.asarray(speed, float), np.asarray(torque, float)
    omega, rate = spec.omega, spec.rate
    t = np.arange(w.size) / rate
    cyc = cycle_indicators(t, w, q, omega)
    spectral = spectral_period(w, rate)
    spectral = spectral if np.isfinite(spectral) else w.size / rate
    pos = lambda x: math.log(max(float(x), 1e-9))  # noqa: E731
    spread = lambda x: math.log(float(np.std(np.log(np.maximum(x, 1e-9)))) + 1e-3) if x.size >= 3 \
        else math.log(1e-3)  # noqa: E731
    if cyc["period"].size >= 1:
        period, speed_max = np.median(cyc["period"]), np.median(cyc["speed_max"])
        breakaway, t_range = np.median(cyc["breakaway_torque"]), np.median(cyc["torque_range"])
        stick_fraction = cyc["stick_duration"].sum() / cyc["period"].sum()
    else:
        period, speed_max = spectral, np.quantile(w, 0.99)
        breakaway, t_range = np.quantile(q, 0.99), np.quantile(q, 0.99) - np.quantile(q, 0.01)
        stick_fraction = 0.0
    slip = ~stick_mask(w, omega) & (w > 0.25 * omega)
    centres = np.asarray(spec.swa_centres)
    half = 0.5 * np.min(np.diff(centres)) if centres.size > 1 else 0.25 * omega
    swa, _ = _binned_mean(w[slip], q[slip], np.sort(np.concatenate([centres - half, centres + half]))
                          ) if slip.any() else (np.full(2 * centres.size - 1, np.nan), None)
    swa = swa[::2]  # the bins around each centre (the odd ones lie between centres)
    q_slip_mean = float(np.mean(q[slip])) if slip.any() else float(np.mean(q))
    swa = _fill(swa)
    if not np.all(np.isfinite(swa)):
        swa = np.full(centres.size, q_slip_mean)
    # fine SWA of this series for the fluctuation about it
    hysteresis, fl_std, acf = 0.0, 1e-3, np.zeros(len(spec.lags))
    if slip.sum() > 20:
        ws = w[slip]
        edges = np.quantile(ws, np.linspace(0, 1, 25))
        edges[-1] += 1e-9
        fine, _ = _binned_mean(ws, q[slip], edges)
        mids = 0.5 * (edges[1:] + edges[:-1])
        fine = _fill(fine)
        curve = np.interp(w, mids, fine)
        with np.errstate(invalid="ignore", divide="ignore"):
            rel = np.where(slip, q / curve - 1.0, 0.0)
        rel[~np.isfinite(rel)] = 0.0
        a = bit_acceleration(w, rate)
        a_s = a[slip]
        denom = float(np.sum(a_s * a_s))
        hysteresis = float(np.sum(rel[slip] * a_s) / denom) * 100.0 if denom > 0 else 0.0
        centre = rel[slip].mean()
        x = np.where(slip, rel - centre, 0.0)
        var = float(np.mean(x[slip] ** 2))
        fl_std = math.sqrt(var) + 1e-6
        run = np.cumsum(np.concatenate([[0], (slip[1:] & ~slip[:-1]).astype(int)]))
        for j, lag in enumerate(spec.lags):
            k = int(round(lag * rate))
            if 0 < k < w.size:
                pair = slip[:-k] & slip[k:] & (run[:-k] == run[k:])
                if pair.sum() > 10 and var > 0:
                    acf[j] = float(np.mean(x[:-k][pair] * x[k:][pair]) / var)
    vec = [pos(period), pos(spectral), pos(speed_max), stick_fraction, pos(np.mean(q)),
           pos(t_range), pos(breakaway), *(swa / max(abs(q_slip_mean), 1e-9)), hysteresis,
           math.log(fl_std), *acf, spread(cyc["period"]), spread(cyc["speed_max"]),
           spread(cyc["breakaway_torque"])]
    out = np.asarray(vec, float)
    out[~np.isfinite(out)] = 0.0
    return out


# ------------------------------------------------------------------------ simulator
@dataclass(frozen=True)
class SimulationSetup:
    """Everything a worker needs to turn parameter vectors into simulated records."""

    config_text: str
    law: str
    names: tuple
    held: dict  # a1, g1 and any config effect, held
    duration: float  # s, start-up included
    transient: float
    dt: float
    rate: float
    speed_noise: float
    torque_noise: float
    spec: SummarySpec
    effects: tuple = ()

    @property
    def n_times(self) -> int:
        """Samples of a simulated series (start-up included)."""
        return int(math.floor(self.duration * self.rate + 1e-9)) + 1


@lru_cache(maxsize=4)
def _model(config_text: str):
    from stickslip.config.parse import parse_config

    config = parse_config(config_text, "calibration config")
    return config, config.modal_model()


def simulate_batch(setup: SimulationSetup, theta: np.ndarray, entropy: int, keys,
                   want_series: bool = False):
    """Summaries (n, d), report indicators and (optionally) noisy series of the simulated
    records at parameter rows ``theta`` (n, k); row i draws from ``SeedSequence(entropy,
    spawn_key=keys[i])``. Realizations that fail or diverge give NaN rows."""
    from stickslip.model.bitrock import law_from_parameters
    from stickslip.solver.scheme import integrate
    from stickslip.cycles.indicators import indicators

    from stickslip.config.parse import effect_parameters

    config, model = _model(setup.config_text)
    n = theta.shape[0]
    values = {name: theta[:, i] for i, name in enumerate(setup.names)}
    effects = config.solver_effects({k: v for k, v in values.items() if k in effect_parameters()})
    if "drive_kp" in values:
        effects = dataclasses.replace(effects, top_drive=dataclasses.replace(
            effects.top_drive, kp=np.asarray(values["drive_kp"], float)))
    modal = _structure_batch(model, values, n, effects.drive)
    rngs = [np.random.default_rng(np.random.SeedSequence(entropy, spawn_key=tuple(k))) for k in keys]
    n_times = setup.n_times
    factor = lognormal_ou_paths(values["torque_std"], values["torque_correlation_time"],
                               n_times, setup.rate, rngs)
    law_values = {k: np.broadcast_to(np.asarray(v, float), (n,))
                  for k, v in law_parameters(values, setup.law, setup.held).items()}
    speed, torque = np.full((n, n_times), np.nan), np.full((n, n_times), np.nan)
    status = np.ones(n, np.int8)

    def run_rows(rows):  # the batch at once; after an error, its halves (arrays.in_halves)
        law = law_from_parameters(setup.law, **{k: v[rows] for k, v in law_values.items()})
        res = integrate(model, law, top_speed=config.operation.top_speed,
                        duration=setup.duration, dt=setup.dt, output_rate=setup.rate,
                        n_realizations=rows.size, torque_factor=factor[rows],
                        effects=effects.rows(rows),
                        modal_batch=None if modal is None else modal.rows(rows))
        speed[rows], torque[rows], status[rows] = res["bit_speed"], res["bit_torque"], res["status"]

    in_halves(n, run_rows, (StickslipError, FloatingPointError, ValueError))  # failed: NaN rows
    noisy_w, noisy_q = _seen_by_sensors(speed, torque, setup, config.sensor, rngs)
    d = len(setup.spec.names)
    out = np.full((n, d), np.nan)
    for i in range(n):
        if status[i] == Status.OK and np.all(np.isfinite(noisy_w[i])):
            out[i] = summaries(noisy_w[i], noisy_q[i], setup.spec)
    t = np.arange(noisy_w.shape[1]) / setup.rate
    ind = indicators(t, noisy_w, noisy_q, config.operation.top_speed, transient=0.0)
    bad = status != Status.OK
    for k in ind:
        ind[k][bad] = np.nan
    return out, ind, ((noisy_w, noisy_q) if want_series else None)


def _seen_by_sensors(speed, torque, setup: SimulationSetup, sensor, rngs):
    """The simulated series after the start-up as the record's sensors show them: through
    the ``[sensor]`` low-pass (where set, :mod:`stickslip.records.sensor`), then white noise
    of the record's estimated levels, row i from ``rngs[i]``."""
    from stickslip.records.sensor import seen_by_sensor

    speed, torque = seen_by_sensor(speed, torque, setup.rate, sensor)
    keep = np.arange(speed.shape[1]) / setup.rate >= setup.transient - 1e-9
    speed, torque = speed[:, keep], torque[:, keep]
    noisy_w, noisy_q = np.empty_like(speed), np.empty_like(torque)
    for i, rng in enumerate(rngs):
        noisy_w[i] = speed[i] + setup.speed_noise * rng.standard_normal(speed.shape[1])
        noisy_q[i] = torque[i] + setup.torque_noise * rng.standard_normal(torque.shape[1])
    return noisy_w, noisy_q


def _structure_batch(model, values: dict, n: int, drive=None):
    """Per-row modes for calibrated structural unknowns (None without any; a PI drive's gain
    alone needs none): the free-top modes under a PI ``drive``."""
    from stickslip.model.random_structure import calibrated_batch

    if drive is not None and drive.model == "pi":
        model = model.with_top_inertia(drive.inertia)
    return calibrated_batch(model, values, n)


# ------------------------------------------------------------------------- emulator
SIMULATIONS_PER_ROUND = 384  # Calibration's default


MIN_SIMULATIONS_PER_ROUND = 96  # a round's floor however few the parameters


def check_simulations_per_round(value, parameters: int, name: str = "simulations_per_round") -> None:
    """Refuse a round of fewer simulations than ``parameters`` unknowns need (one line naming
    the floor for them)."""
    need = max(MIN_SIMULATIONS_PER_ROUND, simulations_needed(parameters))
    check(isinstance(value, (int, np.integer)) and not isinstance(value, bool) and value >= need,
          name, value, f"be an integer >= {need}" + (
              f" for {parameters} parameters (three simulations per coefficient of the quadratic "
              "emulator)" if need > MIN_SIMULATIONS_PER_ROUND else " (the fewest a round takes)"))


def simulations_needed(parameters: int) -> int:
    """The fewest simulations a round for ``parameters`` unknowns: three per coefficient of the
    quadratic emulator."""
    return 3 * (1 + parameters + parameters * (parameters + 1) // 2)


def _features(z: np.ndarray) -> np.ndarray:
    """1, z and the products z_i z_j (i <= j): a quadratic response surface."""
    z = np.atleast_2d(z)
    i, j = np.triu_indices(z.shape[1])
    return np.hstack([np.ones((z.shape[0], 1)), z, z[:, i] * z[:, j]])


@dataclass
class Emulator:
    """``s | z ~ N(mu(z), Sigma)``, ``mu`` quadratic, fitted by weighted ridge least squares
    on standardised summaries; ``Sigma`` from the weighted residuals, shrunk 10 % towards its
    diagonal (a stable inverse with 20 summaries and a few hundred simulations)."""

    centre: np.ndarray
    scale: np.ndarray
    s_mean: np.ndarray
    s_scale: np.ndarray
    coef: np.ndarray
    precision: np.ndarray
    logdet: float
    residual_std: np.ndarray = field(default=None)

    @classmethod
    def fit(cls, z, s, weights, ridge: float = 1e-3):
        w = weights / weights.sum()
        centre = np.sum(w[:, None] * z, axis=0)
        scale = np.sqrt(np.sum(w[:, None] * (z - centre) ** 2, axis=0)) + 1e-9
        s_mean = np.sum(w[:, None] * s, axis=0)
        s_scale = np.sqrt(np.sum(w[:, None] * (s - s_mean) ** 2, axis=0))
        s_scale = np.where(s_scale > 1e-9, s_scale, 1.0)
        x = _features((z - centre) / scale)
        y = (s - s_mean) / s_scale
        xw = x * w[:, None]
        gram = x.T @ xw + ridge * np.eye(x.shape[1])
        coef = np.linalg.solve(gram, xw.T @ y)
        resid = y - x @ coef
        n_eff = 1.0 / np.sum(w * w)
        cov = (resid * w[:, None]).T @ resid * n_eff / max(n_eff - x.shape[1], 1.0)
        cov = 0.9 * cov + 0.1 * np.diag(np.diag(cov)) + 1e-6 * np.eye(cov.shape[0])
        sign, logdet = np.linalg.slogdet(cov)
        return cls(centre, scale, s_mean, s_scale, coef, np.linalg.inv(cov), float(logdet),
                   np.sqrt(np.diag(cov)))

    def mean(self, z):
        return _features((np.atleast_2d(z) - self.centre) / self.scale) @ self.coef

    def log_likelihood(self, z, s_obs):
        r = self.mean(z) - (s_obs - self.s_mean) / self.s_scale
        return -0.5 * np.einsum("ij,jk,ik->i", r, self.precision, r)

    def variance_adjusted(self, z, s_obs, limit: float | None = None):
        """The emulator with the variance of each summary that lies more than ``limit`` sd from
        the record at ``z`` raised to that distance squared (robust synthetic likelihood's
        variance adjustment, Frazier and Drovandi 2021, at its conditional mode): a summary the
        model cannot reach no longer pins the posterior. Returns (emulator, adjusted mask)."""
        limit = MISFIT_SD if limit is None else limit
        r = (self.mean(z) - (s_obs - self.s_mean) / self.s_scale)[0]
        cov = np.linalg.inv(self.precision)
        sd = np.sqrt(np.diag(cov))
        far = np.abs(r) > limit * sd
        if not far.any():
            return self, far
        cov = cov + np.diag(np.where(far, r * r - sd * sd, 0.0))
        return dataclasses.replace(self, precision=np.linalg.inv(cov),
                                   logdet=float(np.linalg.slogdet(cov)[1]),
                                   residual_std=np.sqrt(np.diag(cov))), far


def metropolis(log_post, starts: np.ndarray, steps: int, rng, scale=None):
    """Vectorised random-walk Metropolis: one chain per row of ``starts``; the proposal's
    covariance adapts to the pooled chains (Haario et al.) during the first half, which is
    discarded. Returns the kept draws (steps // 2, chains, k) and the acceptance rate."""
    x = np.array(starts, float)
    n, k = x.shape
    lp = log_post(x)
    cov = np.diag(scale ** 2) if scale is not None else np.cov(x.T) + 1e-6 * np.eye(k)
    factor = 2.38 ** 2 / k
    kept, accepted = [], 0
    for step in range(steps):
        if step and step < steps // 2 and step % 50 == 0 and kept:
            recent = np.concatenate(kept[-25:])
            cov = np.cov(recent.T) + 1e-8 * np.eye(k)
        chol = np.linalg.cholesky(factor * cov + 1e-10 * np.eye(k))
        prop = x + rng.standard_normal((n, k)) @ chol.T
        lp_prop = log_post(prop)
        take = np.log(rng.random(n)) < lp_prop - lp
        x[take], lp[take] = prop[take], lp_prop[take]
        if step >= steps // 2:
            accepted += int(take.sum())
        kept.append(x.copy())
    draws = np.stack(kept[steps // 2:])
    return draws, accepted / max(n * (steps - steps // 2), 1)


def split_rhat(draws: np.ndarray) -> np.ndarray:
    """Split-R-hat of each coordinate (Gelman et al., BDA3 11.4) of draws (steps, chains, k)."""
    half = draws.shape[0] // 2
    chains = np.concatenate([draws[:half], draws[half:2 * half]], axis=1)
    m_len = chains.shape[0]
    means = chains.mean(axis=0)
    within = chains.var(axis=0, ddof=1).mean(axis=0)
    between = m_len * means.var(axis=0, ddof=1)
    var = (m_len - 1) / m_len * within + between / m_len
    return np.sqrt(var / np.maximum(within, 1e-300))


# ---------------------------------------------------------------------- calibration
def _parallel_simulate(setup, theta, entropy, keys, n_jobs, want_series=False):
    """:func:`simulate_batch` over chunks of rows (:func:`stickslip.solver.kernel.rows_per_call`),
    on ``n_jobs`` loky workers."""
    from stickslip.solver.kernel import rows_per_call

    size = rows_per_call(theta.shape[0], n_jobs, samples=setup.n_times)
    chunks = [slice(a, min(a + size, theta.shape[0])) for a in range(0, theta.shape[0], size)]
    if n_jobs == 1 or len(chunks) == 1:
        parts = [simulate_batch(setup, theta[c], entropy, keys[c], want_series) for c in chunks]
    else:
        from joblib import Parallel, delayed

        parts = Parallel(n_jobs=n_jobs, backend="loky")(
            delayed(simulate_batch)(setup, theta[c], entropy, keys[c], want_series) for c in chunks)
    s = np.concatenate([p[0] for p in parts])
    ind = {k: np.concatenate([p[1][k] for p in parts]) for k in parts[0][1]}
    series = None
    if want_series:
        series = (np.concatenate([p[2][0] for p in parts]), np.concatenate([p[2][1] for p in parts]))
    return s, ind, series


def _weighted_moments(z, w):
    w = w / w.sum()
    mean = np.sum(w[:, None] * z, axis=0)
    cov = (z - mean).T @ ((z - mean) * w[:, None])
    return mean, cov


def _propose(r: int, n: int, z_start, mean, cov, prior: Prior, rng) -> np.ndarray:
    """Round ``r``'s parameter draws (z scale): the first about the start (a quarter from
    the prior), the later ones from the current posterior widened twofold."""
    k = len(z_start)
    chol = None if r == 0 else np.linalg.cholesky(4.0 * cov + 1e-8 * np.eye(k))

    def draw(m):
        if chol is not None:
            return mean + rng.standard_normal((m, k)) @ chol.T
        return np.vstack([z_start + 0.6 * rng.standard_normal((m - m // 4, k)),
                          prior.to_z(prior.sample(m // 4, rng))])

    z = np.clip(draw(n), -12, 12)
    for _ in range(100):  # a weakening law's draws below its edge (a2 <= -2 sqrt(a3)): drawn again
        bad = ~prior.valid(prior.from_z(z))
        if not bad.any():
            break
        z[bad] = np.clip(draw(max(int(bad.sum()), 4))[:int(bad.sum())], -12, 12)
    return z


def _emulated_posterior(z, s, weights, prior: Prior, s_obs, rng, chains: int = 32,
                        steps: int = 1600):
    """Fit the emulator to the simulations and sample ``prior x emulated likelihood`` with
    Metropolis chains started at the best simulations; a soft trust region (beyond 3 weighted
    sd of the simulations) keeps the chains where the emulator has data."""
    emulator = Emulator.fit(z, s, weights)
    t_mean, t_cov = _weighted_moments(z, weights)
    t_prec = np.linalg.inv(t_cov + 1e-9 * np.eye(z.shape[1]))

    def log_post(zz):
        d = np.sqrt(np.einsum("ij,jk,ik->i", zz - t_mean, t_prec, zz - t_mean))
        trust = -5.0 * np.maximum(d - 3.0, 0.0) ** 2
        edge = np.where(prior.valid(prior.from_z(zz)), 0.0, -np.inf)
        return prior.log_density_z(zz) + emulator.log_likelihood(zz, s_obs) + trust + edge

    starts = z[np.argsort(log_post(z))[-chains:]]
    draws, acceptance = metropolis(log_post, starts, steps, rng)
    emulator, far = emulator.variance_adjusted(draws.reshape(-1, z.shape[1]).mean(axis=0), s_obs)
    if far.any():  # summaries the model misses: sampled again with their variance adjusted
        draws, acceptance = metropolis(log_post, draws[-1], steps, rng)
    return emulator, draws, acceptance, far


def quantile_table(columns: dict) -> dict:
    """Per parameter (its draws), the posterior's mean, median and 2.5..97.5 % quantiles."""
    out = {}
    for name, v in columns.items():
        q = np.quantile(v, [0.025, 0.05, 0.25, 0.5, 0.75, 0.95, 0.975])
        out[name] = {"mean": float(v.mean()), "median": float(q[3]), "q025": float(q[0]),
                     "q975": float(q[6]), "q05": float(q[1]), "q25": float(q[2]),
                     "q75": float(q[4]), "q95": float(q[5])}
    return out


def describe(x, z_post, names, held, acceleration):
    """(posterior quantiles, correlation on the sampled scale, identifiability) of the draws
    ``x`` (their sampled-scale values ``z_post``) of parameters ``names``; ``held`` the held
    a1 and g1, ``acceleration`` the record's bit acceleration (the linear range of tanh)."""
    posterior = quantile_table({n: x[:, i] for i, n in enumerate(names)})
    correlation = np.corrcoef(z_post.T)
    ident = {}
    prior_sd = math.pi / math.sqrt(3.0)  # sd of the logistic prior on z
    for i, name in enumerate(names):
        ratio = float(np.std(z_post[:, i]) / prior_sd)
        ident[name] = ("identified" if ratio < 0.3 else
                       "weakly identified" if ratio < 0.7 else "not identified (posterior ~ prior)")
        ident[name] += f": posterior sd {100 * ratio:.0f} % of the prior's (on its sampled scale)"
    if "g1g2" in names:
        g2 = posterior["g1g2"]["median"] / held["g1"]
        g2a = float(np.percentile(np.abs(g2 * acceleration), 95))
        ident["g1g2"] += (f"; only the product g1*g2 is calibrated (g1 held at "
                          f"{held['g1']:g}, g2 = g1g2/g1): the 95th percentile of |g2 a| "
                          f"is {g2a:.3g} at the posterior median")
        ident["g1g2"] += (", so tanh is linear there and the record determines only the product"
                          if g2a < 0.3 else ", beyond tanh's linear range: g1 and g2 might be "
                          "separable, which this version does not calibrate")
    identifiability = {"parameters": ident, "held": {
        "a1": f"held at {held['a1']:g} s/rad (tanh(a1 w) = 1 over the slip phase)"},
        **correlation_tables(correlation, names)}
    return posterior, correlation, identifiability


def correlation_tables(correlation, names) -> dict:
    """The identifiability's ``strongly_correlated_pairs`` (beyond 0.8) and
    ``posterior_correlation`` of a correlation matrix over ``names``."""
    return {"strongly_correlated_pairs": [{"a": a, "b": b, "correlation": float(correlation[i, j])}
                                          for i, a in enumerate(names) for j, b in enumerate(names)
                                          if i < j and abs(correlation[i, j]) > 0.8],
            "posterior_correlation": {a: {b: float(correlation[i, j]) for j, b in enumerate(names)}
                                      for i, a in enumerate(names)}}


def predictive_check_rows(simulated: dict, measured: dict) -> list:
    """The posterior-predictive check: per report indicator, the record's value ``measured``
    against the simulated ones (NaN where a run had no cycle: left out)."""
    from stickslip.comparison.report import percentile_rank, verdict
    from stickslip.cycles.indicators import INDICATORS

    rows = []
    for name, (unit, label) in INDICATORS.items():
        sim = simulated[name][np.isfinite(simulated[name])]
        m = float(measured[name])
        pct = percentile_rank(sim, m)
        qs = np.quantile(sim, [0.025, 0.5, 0.975]) if sim.size else [np.nan] * 3
        rows.append({"indicator": name, "unit": unit, "measured": m,
                     "predictive_q025": float(qs[0]), "predictive_median": float(qs[1]),
                     "predictive_q975": float(qs[2]), "percentile": pct, "verdict": verdict(pct)})
    return rows


class Calibration:
    """Calibrate the stochastic bit model of ``config`` on a record (see module doc).

    scikit-learn style: the constructor stores settings, :meth:`fit` does the work, results
    end in ``_``.

    Parameters
    ----------
    config : stickslip.config.parse.Config
        The drillstring, operation and law family (``[bit] law``); its law values are the
        starting points and centre the prior (:func:`default_prior`).
    simulations_per_round : int
        Simulated records per round (default 384).
    max_rounds : int
        At most this many rounds (default 6); they stop earlier when the posterior settles.
    predictive : int
        Posterior-predictive simulations for the check (default 200).
    posterior_size : int
        Posterior draws kept (default 4000).
    n_jobs : int
        Worker processes (joblib loky).
    seed : int
        Entropy of every random draw (simulations, chains).
    progress : bool
        A line per round on stdout.

    Attributes
    ----------
    names_ : tuple of str
    prior_ : Prior
    start_ : dict
        The least-squares and fluctuation estimates that placed the first round.
    samples_ : ndarray, shape (posterior_size, len(names_))
        Equally weighted posterior draws (parameter units).
    posterior_ : dict
        NAME -> mean, median, q025, q975 (and q05, q25, q75, q95).
    correlation_ : ndarray
        Posterior correlations of ``names_`` (on the sampled scale).
    identifiability_ : dict
    predictive_check_ : list of dict
        Per report indicator: measured, predictive quantiles, percentile, verdict.
    simulations_ : int
    rounds_ : list of dict
    wall_time_s_ : float
    """

    def __init__(self, config, *, simulations_per_round: int = SIMULATIONS_PER_ROUND,
                 max_rounds: int = 6,
                 predictive: int = 200, posterior_size: int = 4000, n_jobs: int = 1,
                 seed: int = 0, progress: bool = True, structure: tuple = (), checkpoint=None):
        self.config = config
        self.checkpoint = checkpoint  # a file keeping the finished rounds (resume), or None
        self.structure = tuple(structure)
        self.simulations_per_round = simulations_per_round
        self.max_rounds = max_rounds
        self.predictive = predictive
        self.posterior_size = posterior_size
        self.n_jobs = n_jobs
        self.seed = seed
        self.progress = progress

    # -- set-up ------------------------------------------------------------------------
    def _check(self):
        for name, low in (("max_rounds", 1), ("predictive", 20),
                          ("posterior_size", 100), ("n_jobs", 1)):
            value = getattr(self, name)
            check(isinstance(value, (int, np.integer)) and not isinstance(value, bool)
                  and value >= low, name, value, f"be an integer >= {low}")
        check(isinstance(self.seed, (int, np.integer)) and self.seed >= 0, "seed", self.seed,
              "be an integer >= 0")
        unknown = [k for k in self.structure if k not in STRUCTURE]
        check(not unknown, "structure", ",".join(unknown), f"name only {', '.join(STRUCTURE)}")
        check(not {"damping", "rayleigh"} <= set(self.structure), "structure", "damping,rayleigh",
              "name one of them (both set the first mode's ratio)")
        from stickslip.config.parse import MUD_WITH_OWN_MODES

        modal = [k for k in self.structure if k != "drive_gain"]  # per-realization modes
        check(not modal or not self.config.has_mud_damping, "structure", ",".join(modal),
              f"not be calibrated with [operation] mud_damping > 0 ({MUD_WITH_OWN_MODES}); set "
              "mud_damping = 0 or --structure none")
        check("drive_gain" not in self.structure or self.config.top_drive.model == "pi",
              "structure", "drive_gain", "name drive_gain only with [top_drive] model = \"pi\" "
              f"(its kp; the config's drive is {self.config.top_drive.model!r})")
        check("drive_gain" not in self.structure or self.config.top_drive.kp > 0, "[top_drive] kp",
              self.config.top_drive.kp, "be > 0 with structure drive_gain (its prior is log-uniform "
              "within a factor 4 of it)")
        check_simulations_per_round(self.simulations_per_round,
                                    len(parameter_names(self.config, self.structure)))

    def _setup(self, record):
        from stickslip.cycles.noise import sensor_noise

        from stickslip.cycles.segmentation import segment

        config = self.config
        sim = config.simulation
        rate = float(record.attrs["sampling_rate"])
        period = float(np.median(segment(record, omega=config.operation.top_speed).periods))
        step = calibration_step(rate, sim.dt, period, config.sensor.cutoff)
        self.record_step_ = step
        if step > 1:
            from stickslip.records.read import record_from_arrays

            record = record_from_arrays(record.time.values[::step], record.bit_speed.values[::step],
                                        record.bit_torque.values[::step],
                                        source=record.attrs.get("source", "record"))
            rate = float(record.attrs["sampling_rate"])
        from stickslip.records.sensor import check_rate

        name = record.attrs.get("source", "the record")
        check_rate(config.sensor, rate, config.source, f"the sampling rate of {name} as the calibration "
                   f"reads it (every {step} sample{'s' if step > 1 else ''})", period=period, record=name)
        omega = config.operation.top_speed
        t = record.time.values
        length = float(t[-1] - t[0]) + 1.0 / rate
        check(length >= 5.0, "record", f"{length:.3g} s", "be at least 5 s long for calibration")
        config.drive_covering(TRANSIENT + length, rate)  # once here, not simulation by simulation
        speed_noise, torque_noise = sensor_noise(record, omega)
        spec = summary_spec(record, omega)
        held = {"a1": float(config.bit.a1), "g1": float(config.bit.g1) or SEED_VALUES["g1"]}
        names = parameter_names(config, self.structure)
        from stickslip.config.write import write_config

        # the simulations re-read the text away from the config's folder: a measured drive's
        # record path made absolute by the writer
        text = config.text if config.top_drive.model != "measured" else write_config(config)
        setup = SimulationSetup(config_text=text, law=config.bit.law, names=names,
                                held=held, duration=TRANSIENT + length, transient=TRANSIENT,
                                dt=sim.dt, rate=rate, speed_noise=speed_noise,
                                torque_noise=torque_noise, spec=spec)
        return record, setup

    def _start(self, record, law):
        """Least squares on the slip phase and the fluctuation estimate from the cycles."""
        from stickslip.cycles.segmentation import cycle_grids, cycle_statistics, segment
        from stickslip.identify.least_squares import LawIdentification
        from stickslip.stochastic import estimate_torque_fluctuation

        seg = segment(record, omega=self.config.operation.top_speed)
        # the best-fitting law as the start (its product g1 g2 too), even where tanh's
        # saturation barely improves the fit
        try:
            p = LawIdentification(law=law, a1=self.config.bit.a1, per_cycle=False, n_starts=3,
                                  saturation_margin=1.0, instruments=False).fit(record, seg).parameters_
        except StickslipError as err:  # e.g. too few samples a cycle for a fit: the config's law
            import warnings

            warnings.warn(f"no least-squares start ({err}); the config's [bit] values start the "
                          "calibration", stacklevel=2)
            p = {k: float(getattr(self.config.bit, k)) for k in ("a0", "a2", "a3", "g1", "g2")}
        start = {k: p[k] for k in ("a0", "a2", "a3")}
        start.update(config_effects(self.config))  # effects start at the config's values
        for kind in self.structure:  # the structure at the config's
            if kind == "rayleigh":  # half of the first mode's ratio from each part
                xi, omega_1 = float(self.config.modal_model().damping_ratio[0]), _first_omega(self.config)
                start.update(rayleigh_alpha=xi * omega_1, rayleigh_beta=xi / omega_1)
                continue
            start[STRUCTURE[kind][0]] = {"damping": float(self.config.modal_model().damping_ratio[0]),
                                         "drive_gain": float(self.config.top_drive.kp)}.get(kind, 1.0)
        if law == "hysteretic":
            start["g1g2"] = p["g1g2"] if "g1g2" in p else p["g1"] * p["g2"]
        try:
            fl = estimate_torque_fluctuation(cycle_statistics(cycle_grids(record, seg)))
            start["torque_std"], start["torque_correlation_time"] = fl.dispersion, fl.correlation_length
        except (StickslipError, ValueError):
            start["torque_std"], start["torque_correlation_time"] = 0.05, 0.5
        return start

    # -- the work ------------------------------------------------------------------------
    def fit(self, record):
        """Calibrate on ``record`` (a Dataset from :func:`stickslip.records.read.load_record`)."""
        from stickslip.records.read import record_fingerprint, record_span

        self.record_fingerprint_ = record_fingerprint(record)
        self.record_span_ = record_span(record)
        started = _time.perf_counter()
        self._check()
        say = print if self.progress else (lambda *a, **k: None)
        record, setup = self._setup(record)
        start = self._start(record, self.config.bit.law)
        bit = {k: getattr(self.config.bit, k) for k in ("a0", "a2", "a3", "g1", "g2")}
        prior = default_prior(self.config.bit.law, bit, start, config_effects(self.config),
                              self.structure, float(self.config.modal_model().damping_ratio[0]),
                              float(self.config.top_drive.kp), _first_omega(self.config))
        names = parameter_names(self.config, self.structure)
        if prior.names != names:  # (the floor was checked on these in _check)
            raise RuntimeError(f"the prior's parameters {prior.names} are not the calibrated ones {names}")
        s_obs = summaries(record.bit_speed.values, record.bit_torque.values, setup.spec)
        rng = np.random.default_rng(np.random.SeedSequence(self.seed, spawn_key=(10**6,)))
        self._open_checkpoint(setup, prior, s_obs, say)
        post_z = self._rounds(setup, prior, start, s_obs, rng, say)
        keep = rng.choice(post_z.shape[0], size=self.posterior_size,
                          replace=post_z.shape[0] < self.posterior_size)
        z_post = post_z[keep]
        self.names_, self.prior_, self.start_ = prior.names, prior, start
        self.samples_ = prior.from_z(z_post)
        self.summary_names_, self.observed_summaries_ = setup.spec.names, s_obs
        self.bit_acceleration_ = record.bit_acceleration.values  # the record fitted (thinned)
        self.posterior_, self.correlation_, self.identifiability_ = describe(
            self.samples_, z_post, self.names_, setup.held, self.bit_acceleration_)
        self._predictive(record, setup, rng)
        self.record_length_ = setup.duration - TRANSIENT
        self.rate_ = setup.rate
        self.sensor_noise_ = {"speed_std": setup.speed_noise, "torque_std": setup.torque_noise}
        self.wall_time_s_ = _time.perf_counter() - started
        self.result_ = CalibrationResult(
            config=self.config, names=self.names_, samples=self.samples_, posterior=self.posterior_,
            identifiability=self.identifiability_, prior=self.prior_, start=self.start_,
            rounds=self.rounds_, simulations=self.simulations_ + self.predictive,
            wall_time_s=self.wall_time_s_, record_length=self.record_length_,
            record_step=self.record_step_, rate=self.rate_, sensor_noise=self.sensor_noise_,
            predictive_check=self.predictive_check_, seed=self.seed, held=dict(setup.held),
            settled=self.settled_, pooled_rounds=self.pooled_rounds_,
            record_fingerprint=self.record_fingerprint_, record_span=self.record_span_)
        return self

    def _open_checkpoint(self, setup, prior, s_obs, say):
        from stickslip.checkpoint import RoundCache, fingerprint

        key = fingerprint(setup, prior.names, prior.lower, prior.upper, s_obs, self.seed,
                          self.simulations_per_round, self.structure)
        self._cache = RoundCache(self.checkpoint, key)
        if self._cache.rounds:
            say(f"[calibrate] {len(self._cache.rounds)} finished round(s) found in "
                f"{self.checkpoint}: reused where the rounds draw the same parameters")
        elif self._cache.stale:
            say(f"[calibrate] {self.checkpoint} holds another calibration's rounds: replaced")

    def _round_summaries(self, setup, prior, z_new, r, say):
        """Round ``r``'s summaries: kept from an interrupted run, else simulated and kept."""
        cache = getattr(self, "_cache", None)
        s_new = cache.get(r, z_new) if cache is not None else None
        if s_new is not None:
            say(f"[calibrate] round {r + 1}: its {z_new.shape[0]} simulations found done")
            return s_new
        s_new, _, _ = _parallel_simulate(setup, prior.from_z(z_new), self.seed,
                                         [(r, i) for i in range(z_new.shape[0])], self.n_jobs)
        if cache is not None:
            cache.put(r, z_new, s_new)
        return s_new

    def _rounds(self, setup, prior, start, s_obs, rng, say):
        """Simulate, emulate, sample; repeat where the posterior lies until it settles.
        Returns the last round's posterior draws on the z scale."""
        names, n = prior.names, self.simulations_per_round
        z_start = prior.to_z(np.clip([start[k] for k in names], prior.lower, prior.upper))
        mean, cov = z_start, np.eye(len(names)) * 0.6 ** 2
        z_all, s_all, self.rounds_, flats = [], [], [], []
        self.settled_ = False
        for r in range(self.max_rounds):
            z_new = _propose(r, n, z_start, mean, cov, prior, rng)
            s_new = self._round_summaries(setup, prior, z_new, r, say)
            z_all.append(z_new), s_all.append(s_new)
            z, s = np.vstack(z_all), np.vstack(s_all)
            good = np.all(np.isfinite(s), axis=1)
            z, s = z[good], s[good]
            need = simulations_needed(z.shape[1])
            if z.shape[0] < need:
                raise StickslipError(
                    f"calibration: {z.shape[0]} of {good.size} simulations succeeded, the "
                    f"emulator needs {need}; most laws near the start diverge or fail (check "
                    "the config's drillstring, top speed and [bit] values against the record)")
            if r == 0:
                weights = np.ones(z.shape[0])
            else:  # the neighbourhood of the current posterior (3 sd) weighs most
                d2 = np.einsum("ij,jk,ik->i", z - mean, np.linalg.inv(cov), z - mean)
                weights = np.exp(-0.5 * d2 / 9.0) + 1e-12
            self.emulator_, draws, acceptance, far = _emulated_posterior(z, s, weights, prior,
                                                                         s_obs, rng)
            flat = draws.reshape(-1, len(names))
            new_mean, new_cov = flat.mean(axis=0), np.cov(flat.T)
            shift = float(np.max(np.abs(new_mean - mean) / np.sqrt(np.diag(new_cov))))
            ratio = float(np.max(np.abs(np.log(np.sqrt(np.diag(new_cov) / np.diag(cov))))))
            failed = int(np.sum(~np.all(np.isfinite(s_new), axis=1)))  # diverged or failed: left out
            self.rounds_.append({"round": r, "simulations": int(n), "failed": failed,
                                 "acceptance": float(acceptance),
                                 "mean_shift_sd": shift, "log_sd_ratio": ratio,
                                 "rhat_max": float(np.max(split_rhat(draws))),
                                 "variance_adjusted": [k for k, f in zip(setup.spec.names, far) if f],
                                 "posterior_mean": dict(zip(names, prior.from_z(new_mean).tolist()))})
            shown = ", ".join(f"{k} {v:.4g}" for k, v in self.rounds_[-1]["posterior_mean"].items())
            say(f"[calibrate] round {r + 1}: {z.shape[0]} simulations"
                + (f" ({failed} of this round's failed, left out)" if failed else "")
                + f", posterior mean {shown}")
            mean, cov = new_mean, new_cov
            flats.append(flat)
            if r >= 2 and shift < SETTLED_SHIFT_SD and ratio < 0.2:
                self.settled_ = True
                break
        self.simulations_ = int(sum(len(x) for x in z_all))
        # not settled: the rounds' posteriors still move by SETTLED_SHIFT_SD of their spread or more, so
        # the last rounds are pooled (the emulator's uncertainty about where the posterior lies)
        self.pooled_rounds_ = 1 if self.settled_ else min(UNSETTLED_POOL, len(flats))
        return np.vstack(flats[-self.pooled_rounds_:])

    def _predictive(self, record, setup, rng):
        from stickslip.cycles.indicators import indicators

        rows = rng.choice(self.samples_.shape[0], size=self.predictive, replace=True)
        theta = self.samples_[rows]
        keys = [(10**6 + 1, i) for i in range(self.predictive)]
        _, ind, series = _parallel_simulate(setup, theta, self.seed, keys, self.n_jobs, True)
        t = record.time.values
        measured = indicators(t, record.bit_speed.values, record.bit_torque.values,
                              setup.spec.omega, transient=t[0])
        self.measured_indicators_ = {name: float(v[0]) for name, v in measured.items()}
        self.predictive_check_ = predictive_check_rows(ind, self.measured_indicators_)
        self.predictive_series_ = (series[0][:20], series[1][:20])
        self.predictive_indicators_ = ind

    # -- outputs ---------------------------------------------------------------------------
    # -- outputs (identify/calibration_result.py) -----------------------------------------
    def summary(self) -> dict:
        """The JSON of ``stickslip calibrate`` (DESIGN.md section 5); no NaN. With
        ``damping_retry_`` (identify/damping_retry.py) its ``damping_retry`` key."""
        summary = self.result_.summary()
        if getattr(self, "damping_retry_", None):
            summary["damping_retry"] = self.damping_retry_
        return summary

    def posterior_table(self):
        return self.result_.posterior_table()

    def model_config(self, samples_name: str):
        return self.result_.model_config(samples_name)

    def forget_checkpoint(self) -> None:
        """Remove the file of finished rounds (once every output is written)."""
        cache = getattr(self, "_cache", None)
        if cache is not None:
            cache.remove()

    def write_model(self, path) -> tuple:
        return self.result_.write_model(path)

    def posterior_dataset(self):
        return self.result_.posterior_dataset()
