"""What the paper's law and the corrected design do on another plant.

Usage: ``python -m ssmr_codegen.on_plant [--plant slip] [--T 50] [--set KEY=VALUE ...]
[--json FILE]``

Runs the ``paper`` and ``corrected`` scenarios on the chosen plant from the paper's start
(2.2 m off the reference) and from a start on the reference at rest, and prints one line
each: how the run ended, the tracking error after the transient, the torques against what
a side can transmit (mu_traction N r), and the X_ICR that emerged. The controllers keep
their nominal model (the paper's plant); only the simulated plant changes.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np

from ssmr_codegen import build, cli
from ssmr_codegen.runtime import config, engine

SCENARIOS = ("paper", "corrected")
STARTS = {"paper": [], "reference": ["initial.q=[0, 0, 0]", "initial.eta=[0, 0]"]}


def run_one(scenario: str, start: str, plant: str, T: float, extra: list[str],
            lib: build.Library) -> dict[str, Any]:  # fmt: skip
    """One run's figures (SI units); ``stopped_at_s`` is None when the run finished."""
    overrides = [f'plant.model="{plant}"', f"simulation.T={T:g}", *STARTS[start], *extra]
    s = config.load(scenario, overrides)
    out: dict[str, Any] = {"scenario": scenario, "start": start, "plant": plant}
    kept: list[engine.Block] = []

    def keep(b: engine.Block) -> None:
        kept.append(engine.Block(b.k0, b.t.copy(), b.x.copy(), b.y.copy(), b.w.copy(),
                                 None, None if b.plant is None else b.plant.copy(),
                                 b.plant_names))  # fmt: skip

    try:
        engine.run(s, lib, keep)
        out["stopped_at_s"] = None
        out["stop_reason"] = ""
    except engine.SimulationFaultError as exc:
        out["stopped_at_s"] = exc.t
        out["stop_reason"] = f"{exc.signal} = {exc.value:.3g}"
        # the same deterministic run again, ending before the fault, for the figures
        kept.clear()
        steps = max(1, math.floor(exc.t / s.simulation.dt) - 2)
        engine.run(config.load(scenario, [*overrides, f"simulation.T={steps * s.simulation.dt!r}"]),
                   lib, keep)  # fmt: skip
    t = np.concatenate([b.t for b in kept])
    err = np.concatenate([np.hypot(b.signal("e_x"), b.signal("e_y")) for b in kept])
    tau = np.concatenate([np.stack([b.signal("tau_left"), b.signal("tau_right")], 1)
                          for b in kept])  # fmt: skip
    after = t >= s.simulation.transient
    out["rms_error_after_transient_m"] = (
        float(np.sqrt(np.mean(err[after] ** 2))) if after.any() else math.nan
    )
    out["final_error_m"] = float(err[-1])
    out["tau_at_start_Nm"] = [float(tau[0, 0]), float(tau[0, 1])]
    out["max_abs_tau_Nm"] = float(np.abs(tau).max())
    r = s.robot
    out["side_traction_limit_Nm"] = s.plant.mu_traction * s.plant.mass * r.g / 2 * r.r  # type: ignore[operator]
    if kept[0].plant is not None:
        xi = np.concatenate([b.signal("x_icr_emergent") for b in kept])
        om = np.concatenate([b.state("omega") for b in kept])
        turning = after & (np.abs(om) > 0.05)
        out["x_icr_median_m"] = float(np.median(xi[turning])) if turning.any() else math.nan
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m ssmr_codegen.on_plant", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    ap.add_argument("--plant", default="slip", help='[plant] model (default "slip")')
    ap.add_argument("--T", type=float, default=50.0, help="seconds per run (default 50)")
    ap.add_argument("--json", type=Path, help="also write the figures to this JSON file")
    cli.add_overrides(ap, 'extra scenario overrides for every run, e.g. plant.tyre="pacejka"')
    args = ap.parse_args(argv)
    try:
        lib = build.load()
        rows = [run_one(sc, st, args.plant, args.T, list(args.overrides), lib)
                for sc in SCENARIOS for st in STARTS]  # fmt: skip
    except config.ConfigError as exc:
        cli.error(str(exc))
        return cli.EXIT_CONFIG
    except build.BuildError as exc:
        cli.error(str(exc).splitlines()[0])
        return cli.EXIT_BUILD
    print(f"the paper's law and the corrected design on the {args.plant} plant ({args.T:g} s):")
    for r in rows:
        end = "finished" if r["stopped_at_s"] is None else (
            f"stopped at {r['stopped_at_s']:.2f} s ({r['stop_reason']})")  # fmt: skip
        xi = ""
        if not math.isnan(r.get("x_icr_median_m", math.nan)):
            xi = f", X_ICR median {r['x_icr_median_m']:+.3f} m while turning"
        rms = r["rms_error_after_transient_m"]
        rms_text = "-" if math.isnan(rms) else f"{rms:.3f} m"
        print(
            f"  {r['scenario']:9s} from the {r['start']:9s} start: {end}; RMS error after "
            f"transient {rms_text}, final {r['final_error_m']:.3f} m;"
            f" tau(0) = [{r['tau_at_start_Nm'][0]:.0f}, {r['tau_at_start_Nm'][1]:.0f}] N m, "
            f"max |tau| {r['max_abs_tau_Nm']:.0f} N m (a side transmits "
            f"{r['side_traction_limit_Nm']:.0f}){xi}"
        )
    if args.json is not None:
        args.json.write_text(json.dumps(rows, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
