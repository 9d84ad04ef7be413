"""What a calibration leaves: the posterior draws and their description, and the outputs made
from them (the JSON summary, the draws' table, the posterior-predictive MODEL.toml)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from stickslip.model.bitrock.effects import configurable
from stickslip.model.bitrock.laws import weakening_ok
from stickslip.schema import BIT_PARAMETERS, SEED_VALUES, finite

TRANSIENT = 10.0  # s cut at the start of every simulation (the report's transient)
FLUCTUATION_UNITS = {"torque_std": "1", "torque_correlation_time": "s"}


def law_parameters(theta: dict, law: str, held: dict) -> dict:
    """Kernel law parameters from calibrated values (``g1g2`` split as ``g1`` held)."""
    out = {"a0": theta["a0"], "a1": held["a1"], "a2": theta["a2"], "a3": theta["a3"]}
    if law == "hysteretic":
        out["g1"] = np.full_like(np.asarray(theta["a0"], float), held["g1"])
        out["g2"] = np.asarray(theta["g1g2"], float) / held["g1"]
    return out


@dataclass
class CalibrationResult:
    """The result of :meth:`stickslip.identify.calibration.Calibration.fit`."""

    config: object
    names: tuple
    samples: np.ndarray  # (draw, parameter), in ``names`` order
    posterior: dict
    identifiability: dict
    prior: object
    start: dict
    rounds: list
    simulations: int  # the rounds' and the predictive check's
    wall_time_s: float
    record_length: float
    record_step: int
    rate: float
    sensor_noise: dict
    predictive_check: list
    seed: int
    held: dict | None = None  # a1 and g1 as the calibration held them (default: the config's)
    settled: bool = True  # whether the rounds' posterior stopped moving
    pooled_rounds: int = 1  # rounds whose draws make the posterior (> 1 where not settled)
    record_fingerprint: str = ""  # of the calibration record (records.read.record_fingerprint)
    record_span: dict | None = None  # its file and times (records.read.record_span)
    # draws pooled from the config's damping (their Rayleigh cells NaN) and Rayleigh damping
    pooled_damping: bool = False

    def summary(self) -> dict:
        """The JSON of ``stickslip calibrate`` (DESIGN.md section 5); no NaN."""
        consistent = sum(r["verdict"] == "consistent" for r in self.predictive_check)
        return finite({
            "law": self.config.bit.law,
            "method": "Bayesian synthetic likelihood with a local quadratic emulator "
                      "(docs/calibration.md)",
            "posterior": self.posterior,
            "identifiability": self.identifiability,
            "prior": self.prior.table(),
            "start": self.start,
            "simulations": self.simulations,
            "rounds": self.rounds,
            "settled": self.settled,
            "pooled_rounds": self.pooled_rounds,
            "wall_time_s": self.wall_time_s,
            "record_length_s": self.record_length,
            "sampling_rate": self.rate,
            "record_read_every": self.record_step,
            "sensor_noise": self.sensor_noise,
            "predictive_check": self.predictive_check,
            "predictive_consistent": f"{consistent} of {len(self.predictive_check)}",
            "discrepancy": self.discrepancy(),
        })

    def discrepancy(self) -> dict:
        """``[discrepancy]`` of MODEL.toml and SUMMARY.json (:func:`discrepancy_of`)."""
        return discrepancy_of(self.predictive_check, self.record_fingerprint,
                              self.config.operation.top_speed, self.record_span)

    def _held(self) -> dict:
        if self.held is not None:
            return {"a1": float(self.held["a1"]), "g1": float(self.held["g1"])}
        return {"a1": float(self.config.bit.a1), "g1": float(self.config.bit.g1) or SEED_VALUES["g1"]}

    def posterior_table(self):
        """Posterior draws as a DataFrame with every kernel parameter (a1, g1, g2 held/split)."""
        import pandas as pd

        x = {n: self.samples[:, i] for i, n in enumerate(self.names)}
        law = law_parameters(x, self.config.bit.law, self._held())
        cols = {k: np.broadcast_to(np.asarray(v, float), (self.samples.shape[0],))
                for k, v in law.items()}
        for name in self.names:
            if name not in ("a0", "a2", "a3", "g1g2"):
                cols[name] = x[name]  # the fluctuation and any calibrated effect
        return pd.DataFrame(cols)

    def model_config(self, samples_name: str):
        """The posterior-predictive config: the well of ``config``, ``[bit]`` at the posterior
        medians, ``[simulation]`` as long as the record after the start-up, at its rate, and
        ``[uncertainty.posterior]`` naming the samples file ``samples_name``."""
        from stickslip.config.parse import BitSettings
        from stickslip.config.write import replace

        med = {n: v["median"] for n, v in self.posterior.items()}
        if not weakening_ok(med["a2"], med["a3"]):  # medians of a weakening law beyond its edge
            med.update(self._central_draw("a2", "a3"))
        bit = {"a0": med["a0"], "a2": med["a2"], "a3": med["a3"]}
        if "g1g2" in med:
            g1 = self._held()["g1"]
            bit.update(g1=g1, g2=med["g1g2"] / g1)
        bit = BitSettings(**{**{f: getattr(self.config.bit, f) for f in
                                ("law", "a0", "a1", "a2", "a3", "g1", "g2")}, **bit})
        effects = {k: med[k] for k in self.config.effects if k in med}
        if self.pooled_damping:  # the point model keeps the config's damping, as its draws do
            med = {k: v for k, v in med.items() if k not in ("rayleigh_alpha", "rayleigh_beta")}
        structure = structure_at(self.config, med)
        return replace(self.config, bit=bit, effects=effects, **structure,
                       discrepancy=self.discrepancy(),
                       simulation={"duration": round(TRANSIENT + self.record_length, 6),
                                   # 10 digits: no float noise (100.0, not 100.0000000000199)
                                   "output_rate": float(f"{self.rate:.10g}"), "transient": TRANSIENT},
                       uncertainty={"posterior": {"samples": samples_name}})

    def _central_draw(self, *names) -> dict:
        """The values of ``names`` in the posterior draw nearest the medians (in posterior sd)."""
        cols = np.array([self.samples[:, self.names.index(n)] for n in names]).T
        spread = np.std(cols, axis=0)
        d = np.sum(((cols - np.median(cols, axis=0)) / np.where(spread > 0, spread, 1.0)) ** 2, axis=1)
        return dict(zip(names, cols[int(np.argmin(d))].tolist()))

    def write_model(self, path) -> tuple:
        """Write MODEL.toml and its samples file ``<stem>.posterior.csv`` beside it; returns
        both paths. ``stickslip campaign MODEL.toml`` then runs the posterior predictive."""
        from stickslip.config.write import write_config

        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        samples = path.with_name(path.stem + ".posterior.csv")
        self.posterior_table().to_csv(samples, index=False, float_format="%.17g")
        config = self.model_config(samples.name)
        header = (f"made by `stickslip calibrate` ({self.config.bit.law} law, "
                  f"{self.simulations} simulations); each realization of a "
                  f"campaign draws one row of {samples.name}")
        path.write_text(write_config(config, header), encoding="utf-8")
        return path, samples

    def posterior_dataset(self):
        """The posterior draws as an xarray Dataset over ``draw`` (for ``--posterior``)."""
        import xarray as xr

        table = self.posterior_table()
        units = {**{n: p.unit for n, p in BIT_PARAMETERS.items()}, **FLUCTUATION_UNITS,
                 **{k: e.unit for k, e in configurable().items()}}
        ds = xr.Dataset({c: ("draw", table[c].to_numpy(), {"units": units.get(c, "1"),
                                                           "long_name": f"posterior draws of {c}"})
                         for c in table.columns},
                        coords={"draw": np.arange(len(table))})
        ds.attrs.update({"method": "Bayesian synthetic likelihood, local quadratic emulator",
                         "simulations": self.simulations,
                         "seed_entropy": str(self.seed), "config": self.config.text})
        return ds


def discrepancy_of(predictive_check: list, fingerprint: str = "", top_speed: float | None = None,
                   span: dict | None = None) -> dict:
    """The model discrepancy measured on the calibration record: per indicator, the record's
    value minus the posterior-predictive median (``[discrepancy]`` of MODEL.toml). It is kept
    for every indicator, not only where the record lies outside its band: a record at the
    band's edge is as much evidence of a gap as one beyond it, and a new record's band must
    hold the gap's uncertainty either way (docs/calibration.md, "Model discrepancy"). It
    names the record (``fingerprint``; ``span``, its file and times) and the top speed it was
    measured at."""
    gaps = {r["indicator"]: float(r["measured"] - r["predictive_median"]) for r in predictive_check
            if np.isfinite(r["measured"]) and np.isfinite(r["predictive_median"])}
    if not gaps:
        return {}
    return {"records": 1, **({"record": fingerprint} if fingerprint else {}), **(span or {}),
            **({"top_speed": float(top_speed)} if top_speed else {}), **gaps}


def structure_at(config, values: dict) -> dict:
    """``drillstring`` and ``model`` settings of ``config`` with calibrated structural unknowns
    applied (``stiffness_scale`` on every shear modulus, ``inertia_scale`` on every density and
    the bit inertia and a PI drive's inertia, ``damping_ratio_1`` as the first elastic mode's
    ratio, ``drive_kp`` as the PI drive's kp, ``rayleigh_alpha`` and ``rayleigh_beta`` as every
    mode's ratio); {} without any."""
    import dataclasses

    out = {}
    s_k, s_j = values.get("stiffness_scale"), values.get("inertia_scale")
    if s_k is not None or s_j is not None:
        s_k, s_j = float(s_k or 1.0), float(s_j or 1.0)
        ds = config.drillstring
        sections = tuple(dataclasses.replace(
            sec, shear_modulus=None if sec.shear_modulus is None else sec.shear_modulus * s_k,
            density=None if sec.density is None else sec.density * s_j) for sec in ds.sections)
        out["drillstring"] = dataclasses.replace(ds, sections=sections,
                                                 shear_modulus=ds.shear_modulus * s_k,
                                                 density=ds.density * s_j,
                                                 bit_inertia=ds.bit_inertia * s_j)
    td = config.top_drive
    if td.model == "pi" and (s_j is not None or "drive_kp" in values):
        out["top_drive"] = {"model": "pi", "inertia": td.inertia * float(s_j or 1.0),
                            "kp": float(values.get("drive_kp", td.kp)), "ki": td.ki}
    if "damping_ratio_1" in values:
        ratios = list(config.model.damping_ratios)
        if len(ratios) == 1:
            ratios = ratios * 2  # the rest keep the one value
        ratios[0] = float(values["damping_ratio_1"])
        out["model"] = {"damping_ratios": tuple(ratios)}
    if "rayleigh_alpha" in values:  # every retained mode's ratio, written out
        out["model"] = {"damping_ratios": _rayleigh_at(config, values, out)}
    return out


def _rayleigh_at(config, values: dict, settings: dict) -> tuple:
    """The retained elastic modes' Rayleigh ratios, at the frequencies of the string as
    calibrated (its stiffness and inertia scales; a PI drive's free top) as its runs had them."""
    from stickslip.config.write import replace
    from stickslip.model.random_structure import rayleigh_ratios

    model = replace(config, **{k: v for k, v in settings.items() if k != "top_drive"}).modal_model()
    if config.top_drive.model == "pi":
        model = model.with_top_inertia(settings.get("top_drive", {}).get("inertia",
                                                                          config.top_drive.inertia))
    omega = model.omega[model.omega > 0]
    return tuple(float(r) for r in rayleigh_ratios(omega, values["rayleigh_alpha"],
                                                   values["rayleigh_beta"]))


def posterior_line(summary: dict) -> str:
    """A calibration summary's posterior as one line, ``name median [q025, q975]``; a pooled
    calibration's Rayleigh parameters are marked as their half's (the config's draws have none)."""
    pooled = (summary.get("damping_retry") or {}).get("kept") == "pooled"
    return ", ".join(f"{k}{' (Rayleigh half)' if pooled and k.startswith('rayleigh_') else ''} "
                     f"{v['median']:.4g} [{v['q025']:.4g}, {v['q975']:.4g}]"
                     for k, v in summary["posterior"].items())

