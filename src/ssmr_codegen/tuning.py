"""``python -m ssmr_codegen.tuning``: the baselines' shipped default gains (peak-torque match).

The declared defaults of the baselines come from here. To tune any law's gains on a
criterion that matters (tracking error under constraints on chattering and saturation,
over Monte Carlo draws), use ``ssmr tune`` (:mod:`ssmr_codegen.tune`, docs/tuning.md).

Criterion: **the same peak torque** max_t |tau| (both sides, the whole run: summary.json's
``max_abs_torque_Nm``) as the paper's NTSMC with its printed gains on the ``paper``
scenario. Each baseline has one free bandwidth omega (1/s), found by bisection on log omega
(the peak rises with omega), with the structure of its gains fixed beforehand:

* ``computed_torque``: K_p = 2 omega, K_i = omega^2 (a critically damped double pole at
  -omega of e_z'' + K_p e_z' + K_i e_z = 0), both channels;
* ``kanayama_pi``: the same poles if the mass were exactly M0 = diag(m, I + m x_icr0^2):
  K_p = 2 omega M0_ii, K_i = omega^2 M0_ii (the law itself uses no model);
* ``smc``: lambda = omega and, inside the boundary layer, K / phi = omega (the same double
  pole); K = 1.2 times the peak of |M0^-1 rho| per channel on the NTSMC's paper run (the
  uncertainty a reaching law must dominate), phi = K / omega.

The defaults in controllers/<law>/__init__.py are these results to 4 significant figures;
``--check`` re-measures the peaks with the declared defaults (tests/test_baselines.py does).
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
from collections.abc import Callable

import numpy as np

from ssmr_codegen import build, cli
from ssmr_codegen.controllers import BASELINES, DECLARATIONS, DEFAULT
from ssmr_codegen.runtime import config, engine

Gains = dict[str, tuple[float, float]]
#: safety factor of the SMC's reaching gain over the measured uncertainty
SMC_MARGIN = 1.2
#: relative tolerance of the peak-torque match
TOLERANCE = 1e-3


def with_law(s: config.Scenario, law: str, gains: Gains | None = None) -> config.Scenario:
    """``s`` run by ``law``, with ``gains`` (field -> two channels) replacing the defaults."""
    g = dataclasses.replace(s.gains, **(gains or {}))  # type: ignore[arg-type]
    return dataclasses.replace(s, gains=g, controller=dataclasses.replace(s.controller, type=law))


def runnable_by_every_law(name: str) -> config.Scenario:
    """The scenario ``name``, if every baseline really runs on it (each loaded as the
    scenario with its controller.type, so by the loader's rules: a sampled scenario, for
    one, runs the NTSMC firmware step whatever the type); ConfigError otherwise."""
    s = config.load(name)
    for law in BASELINES:
        try:
            config.load(name, [f'controller.type="{law}"'])
        except config.ConfigError as exc:
            raise config.ConfigError(
                s.source,
                "controller.type",
                law,
                f"does not run on {s.name} ({exc.key}: {exc.allowed}); the baselines' gains are "
                "tuned on a scenario every law runs on (e.g. paper)",
            ) from None
    return s


def peak_torque(s: config.Scenario, lib: build.Library) -> float:
    """max_t |tau| (N m) over both sides; inf if the run diverges."""
    try:
        r = engine.simulate(s, lib)
    except engine.SimulationFaultError:
        return math.inf
    return float(np.abs(r.y[:, :2]).max())


def nominal_inertia(s: config.Scenario) -> tuple[float, float]:
    """diag(M0) = (m, I + m x_icr0^2), kg and kg m^2."""
    m, x0 = s.robot.m, s.nominal.x_icr0
    return m, s.robot.I + m * x0**2


def uncertainty_bound(s: config.Scenario, lib: build.Library) -> tuple[float, float]:
    """Peak |M0^-1 rho| per channel (m/s^2, rad/s^2) along the NTSMC's run of ``s``."""
    r = engine.simulate(with_law(s, DEFAULT), lib)
    m0 = nominal_inertia(s)
    return tuple(float(np.abs(r.signal(f"rho_{i + 1}")).max() / m0[i]) for i in range(2))  # type: ignore[return-value]


def family(law: str, s: config.Scenario, k_smc: tuple[float, float]) -> Callable[[float], Gains]:
    """omega -> the law's gains: its declared tuning rule (controllers/<law>/__init__.py)
    on the scenario's nominal inertia, with the reaching-gain bound ``k_smc``."""
    rule = DECLARATIONS[law].tuning
    if rule is None:
        raise ValueError(f"{law} declares no tuning rule")
    m0 = nominal_inertia(s)
    return lambda w: rule(w, m0, k_smc, s.robot)


def tune(law: str, s: config.Scenario, target: float, lib: build.Library,
         k_smc: tuple[float, float]) -> tuple[float, Gains, float]:  # fmt: skip
    """(omega, gains, peak) with peak = target to TOLERANCE, by bisection on log omega."""
    gains_of = family(law, s, k_smc)
    lo, hi = 0.01, 1000.0
    for _ in range(60):
        mid = math.sqrt(lo * hi)
        peak = peak_torque(with_law(s, law, gains_of(mid)), lib)
        if abs(peak - target) <= TOLERANCE * target:
            return mid, gains_of(mid), peak
        lo, hi = (mid, hi) if peak < target else (lo, mid)
    raise RuntimeError(f"{law}: no bandwidth in [0.01, 1000] 1/s gives peak {target:g} N m")


def main(argv: list[str] | None = None) -> int:
    """One-line errors: exit 2 for a bad input, 4 without the compiled library, 130/143
    when interrupted; it writes no file."""
    from ssmr_codegen import session

    ap = cli.Parser(prog=cli.prog("python -m ssmr_codegen.tuning"), description=__doc__)
    ap.add_argument("--config", default="paper", help="shipped scenario name or TOML file")
    ap.add_argument("--check", action="store_true", help="peaks with the declared defaults")
    try:
        args = ap.parse_args(argv)
    except SystemExit as exc:
        return int(exc.code or 0)

    def body() -> int:
        s = runnable_by_every_law(args.config)  # a bad --config first, before the library
        try:
            lib = build.load()
        except (build.BuildError, OSError) as exc:
            raise session.CommandError(str(exc).splitlines()[0], cli.EXIT_BUILD) from None
        return _run(args, s, lib)

    return session.run_command(body)


def _run(args: argparse.Namespace, s: config.Scenario, lib: build.Library) -> int:
    target = peak_torque(with_law(s, DEFAULT), lib)
    print(f"{DEFAULT}: peak torque {target:.6g} N m (the target)")
    if args.check:
        for law in BASELINES:
            peak = peak_torque(with_law(s, law), lib)
            print(f"{law}: peak torque {peak:.6g} N m with its defaults ({peak / target - 1:+.2%})")
        return 0
    bound = uncertainty_bound(s, lib)
    k_smc = (SMC_MARGIN * bound[0], SMC_MARGIN * bound[1])
    print(f"peak |M0^-1 rho| on the NTSMC run: {bound[0]:.4g} m/s^2, {bound[1]:.4g} rad/s^2")
    for law in BASELINES:
        w, gains, peak = tune(law, s, target, lib, k_smc)
        shown = ", ".join(f"{k} = [{v[0]:.4g}, {v[1]:.4g}]" for k, v in gains.items())
        print(f"{law}: omega = {w:.4g} 1/s, peak {peak:.6g} N m: {shown}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
