"""Are the retained modes enough? The config's nominal run against one with more modes.

The stick phase's torque comes from the ringing of the string just after the bit sticks, which
every mode takes part in: where the modes lie close together (long strings) the example's 10
modes miss a tenth to a fifth of the torque range (experiments/external/mode_convergence.py).
:func:`mode_convergence` runs the config's nominal law without fluctuation at its own modes and
at ``CHECK_MODES`` (or 2x, fewer where the config's dt would be beyond the explicit part's
stability limit) and returns how far the report's indicators move. The added modes take the
config's own damping rule (the last of ``damping_ratios`` holds for further modes), as they
would if the config asked for them.
"""

from __future__ import annotations

import numpy as np

CHECK_MODES = 40  # the finer model: within 2.5 % of an unreduced chain's torque range on w3km
CHECKED = ("period", "speed_max", "torque_range", "breakaway_torque")
NOTE_CHANGE = 0.05  # a relative change of an indicator beyond which the modes are too few
CHECK_DURATION = (60.0, 120.0)  # s after the start-up: at least, at most
DT_HALVINGS = 2  # where the finer model's run refuses the config's dt: at dt/2, then dt/4


def _finer_modes(config) -> int:
    from stickslip.config.write import replace
    from stickslip.solver.scheme import stability_limit

    m = config.model.modes
    target = min(max(CHECK_MODES, 2 * m), config.model.elements)
    while target > m:
        limit, _ = stability_limit(replace(config, model={"modes": target}).modal_model())
        if config.simulation.dt <= limit:
            return target
        target = m + (target - m) // 2
    return m


def mode_convergence(config) -> dict | None:
    """``{"modes": m, "finer": M, "dt": dt, "changes": {indicator: relative change from m to M
    modes}}`` of the config's nominal run (both at the config's dt, or at a half or a quarter of
    it where the finer run refuses it), or None where it cannot tell (no finer model, no two
    stick-slip cycles, a config the run refuses, or only the NumPy kernel)."""
    from stickslip.config.write import replace
    from stickslip.cycles.indicators import indicators
    from stickslip.errors import StickslipError
    from stickslip.solver import kernel
    from stickslip.solver.scheme import simulate

    if kernel.resolve() != "c":  # 2 runs of 60-120 s would cost the NumPy kernel 10-40 s
        return None
    sim = config.simulation
    duration = sim.start_up + min(max(sim.duration - sim.start_up, CHECK_DURATION[0]),
                                  CHECK_DURATION[1])

    def nominal(c):
        ds = simulate(c.modal_model(), c.bit.build(), top_speed=c.operation.top_speed,
                      duration=duration, dt=c.simulation.dt, output_rate=sim.output_rate,
                      effects=c.solver_effects())
        ind = indicators(ds.time.values, ds.bit_speed.values, ds.bit_torque.values,
                         c.operation.top_speed, sim.start_up)
        return {k: float(ind[k][0]) for k in CHECKED}

    for halving in range(DT_HALVINGS + 1):  # a finer model the dt refuses: both at a smaller dt
        dt = sim.dt / 2**halving
        try:  # e.g. a finer model beyond the banded solve's size, or the law's dt limit
            coarse = replace(config, simulation={"dt": dt}) if halving else config
            finer = _finer_modes(coarse)
            if finer <= config.model.modes:
                continue
            values = [nominal(coarse), nominal(replace(coarse, model={"modes": finer}))]
        except StickslipError:
            continue
        break
    else:
        return None
    changes = {k: (values[1][k] - values[0][k]) / abs(values[0][k]) for k in CHECKED
               if np.isfinite(values[0][k]) and np.isfinite(values[1][k]) and values[0][k] != 0}
    return ({"modes": config.model.modes, "finer": finer, "dt": dt, "changes": changes}
            if changes else None)


def mode_note(config) -> str | None:
    """One line where an indicator moves by more than NOTE_CHANGE with more modes, else None."""
    check = mode_convergence(config)
    if check is None:
        return None
    moved = {k: v for k, v in check["changes"].items() if abs(v) > NOTE_CHANGE}
    if not moved:
        return None
    shown = ", ".join(f"{k} {100 * v:+.1f} %" for k, v in moved.items())
    at = ("" if check["dt"] == config.simulation.dt else
          f", both at dt = {check['dt']:.4g} s, which {check['finer']} modes need")
    return (f"[model] modes = {check['modes']} is too few for this well: with {check['finer']} "
            f"modes the nominal run's {shown} (a deterministic run at [bit]{at}); raise [model] modes "
            f"(the time grows with them: on the field case 40 modes cost about 1.6x the time of 10)")
