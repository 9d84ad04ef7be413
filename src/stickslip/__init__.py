"""stickslip: stochastic torsional dynamics of drillstrings (stick-slip).

The public API, one name a step of the data flow (``docs/architecture.md``)::

    record = load_record(path)            # records/   a measured record, checked
    cycles = segment(record)              # cycles/    its stick-slip cycles
    law = LawIdentification().fit(record) # identify/  least squares on the slip phase
    cal = Calibration(config).fit(record) # identify/  the stochastic model, simulation-based
    cal = calibrate(config, record)       # identify/  the same, again with Rayleigh damping:
                                          #            the better kept, or both pooled
    run = simulate(model, law, ...)       # solver/    one deterministic run
    Campaign(config, store, ...).run()    # campaign/  Monte Carlo over the solver
    compare(CampaignData(store), record)  # comparison/ simulation against measurement
    Diagnosis(config).fit(record)         # diagnose/  the missing physical effect
    map(config, ["operation.top_speed=5:30:11"], store, samples=64, seed=1)  # maps/

Names load on first use, so ``import stickslip`` stays fast.
"""

# the one place of the version (pyproject.toml reads it; importlib.metadata costs 70 ms a process)
__version__ = "0.1.0"

from stickslip.errors import StickslipError  # noqa: E402

_PUBLIC = {
    "Config": "stickslip.config", "load_config": "stickslip.config",
    "parse_config": "stickslip.config", "write_config": "stickslip.config",
    "example_config_path": "stickslip.config",
    "Drillstring": "stickslip.model.drillstring", "Section": "stickslip.model.drillstring",
    "modal_model": "stickslip.model.modal",
    "ReversibleLaw": "stickslip.model.bitrock", "Hysteresis": "stickslip.model.bitrock",
    "hysteretic_law": "stickslip.model.bitrock", "EFFECTS": "stickslip.model.bitrock.effects",
    "simulate": "stickslip.solver.scheme", "integrate": "stickslip.solver.scheme",
    "load_record": "stickslip.records.read", "record_from_arrays": "stickslip.records.read",
    "segment": "stickslip.cycles.segmentation", "indicators": "stickslip.cycles.indicators",
    "LawIdentification": "stickslip.identify.least_squares",
    "Calibration": "stickslip.identify.calibration",
    "calibrate": "stickslip.identify.damping_retry",
    "StochasticBitModel": "stickslip.stochastic", "PosteriorBitModel": "stickslip.stochastic",
    "Gamma": "stickslip.stochastic", "Lognormal": "stickslip.stochastic",
    "Uniform": "stickslip.stochastic", "TruncatedNormal": "stickslip.stochastic",
    "Beta": "stickslip.stochastic", "OrnsteinUhlenbeck": "stickslip.stochastic",
    "LognormalFactor": "stickslip.stochastic", "LognormalField": "stickslip.stochastic",
    "KarhunenLoeve": "stickslip.stochastic", "TorqueFluctuation": "stickslip.stochastic",
    "Campaign": "stickslip.campaign.runner", "open_store": "stickslip.campaign.store",
    "compare": "stickslip.comparison.report", "CampaignData": "stickslip.comparison.report",
    "build_report": "stickslip.comparison.report",
    "Diagnosis": "stickslip.diagnose.diagnosis",
    "StabilityMap": "stickslip.maps", "stability_map": "stickslip.maps",
    "map": ("stickslip.maps", "stability_map"), "sensitivity": "stickslip.maps",
    "linear_stability": "stickslip.maps",
}

__all__ = ["StickslipError", "__version__", *_PUBLIC]


def __getattr__(name):
    if name in _PUBLIC:
        import importlib

        module, attribute = _PUBLIC[name] if isinstance(_PUBLIC[name], tuple) else (_PUBLIC[name], name)
        value = getattr(importlib.import_module(module), attribute)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'stickslip' has no attribute {name!r}")


def __dir__():
    return sorted(__all__)
