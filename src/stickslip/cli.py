"""The ``stickslip`` command line: one verb per step, one-line errors (``--debug`` for a traceback)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from .errors import StickslipError


def _write_json(path, payload) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(payload, indent=2) + "\n", encoding="utf-8")


def cmd_modes(args) -> None:
    from .config import load_config
    from .fem import elements_per_section
    from .solver import stability_limit

    config = load_config(args.config)
    model = config.modal_model()
    limit, mode = stability_limit(model)
    payload = {
        "frequencies_hz": model.frequencies_hz.tolist(),
        "damping_ratios": model.damping_ratio.tolist(),
        "bit_mode_values": model.phi_bit.tolist(),
        "bit_compliance": model.bit_compliance,
        "stability_limit_dt": limit,
        "stability_limiting_mode": mode,
        "elements_per_section": elements_per_section(config.drillstring, config.model.elements),
    }
    _write_json(args.json, payload)
    freqs = ", ".join(f"{f:.4g}" for f in model.frequencies_hz[:5])
    print(f"{model.modes} modes, first frequencies {freqs} Hz; wrote {args.json}")


def cmd_simulate(args) -> None:
    from .config import load_config
    from .solver import simulate

    config = load_config(args.config)
    sim = config.simulation
    duration = sim.duration if args.duration is None else args.duration
    dt = sim.dt if args.dt is None else args.dt
    ds = simulate(config.modal_model(), config.bit.build(), top_speed=config.operation.top_speed,
                  duration=duration, dt=dt, output_rate=sim.output_rate, config_text=config.text)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    ds.to_netcdf(out)
    w = ds.bit_speed.values
    status = "ok" if int(ds.status) == 0 else "diverged"
    print(f"wrote {out}: {duration:g} s at {sim.output_rate:g} Hz ({ds.sizes['time']} samples), "
          f"bit speed {w.min():.3g} to {w.max():.3g} rad/s, status {status}, "
          f"{ds.attrs['wall_time_s']:.2f} s wall")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="stickslip", description=__doc__)
    parser.add_argument("--debug", action="store_true", help="show tracebacks on errors")
    sub = parser.add_subparsers(dest="verb", required=True, metavar="VERB")

    p = sub.add_parser("modes", help="natural frequencies of the config's drillstring")
    p.add_argument("config", help="TOML config (DESIGN.md section 5)")
    p.add_argument("--json", required=True, help="output JSON: {'frequencies_hz': [...], ...}")
    p.set_defaults(run=cmd_modes)

    p = sub.add_parser("simulate", help="one deterministic run of the config -> netCDF")
    p.add_argument("config", help="TOML config")
    p.add_argument("--out", required=True, help="output netCDF (bit_speed, bit_torque, ...)")
    p.add_argument("--duration", type=float, help="override [simulation] duration, s")
    p.add_argument("--dt", type=float, help="override [simulation] dt, s")
    p.set_defaults(run=cmd_simulate)
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        args.run(args)
    except (StickslipError, OSError) as err:
        if args.debug:
            raise
        message = str(err).splitlines()[0] if str(err) else type(err).__name__
        print(f"stickslip {args.verb}: error: {message}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
