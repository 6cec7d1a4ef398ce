"""``wheelrail-monitor run``: the demo and the node graph entry point.

With ``--physics-only`` it runs the ROS-free core in lockstep (simulator and traction
controller) and prints one line per simulated second.
"""

from __future__ import annotations

import argparse
import sys
from typing import TextIO

from wheelrail_monitor.control import TractionController
from wheelrail_monitor.paths import config_path
from wheelrail_monitor.params import WheelsetParams, load_params
from wheelrail_monitor.scenario import Scenario, load_scenario, scenario_from_mapping, single_curve
from wheelrail_monitor.simulate import Simulator

__all__ = ["cmd_run", "scenario_from_args", "physics_table"]


def scenario_from_args(args: argparse.Namespace) -> Scenario:
    """The scenario of ``--scenario`` / ``--curve`` / ``--duration`` (default: the demo scenario)."""
    if args.scenario and args.curve:
        from wheelrail_monitor.errors import ConfigError

        raise ConfigError("--scenario and --curve exclude each other")
    if args.curve:
        return single_curve(args.curve, duration=args.duration or 20.0)
    sc = load_scenario(args.scenario or config_path("scenario_default.yaml"))
    if args.duration:
        sc = scenario_from_mapping({"speed": sc.speed, "seed": sc.seed,
                                    "segments": [{"start": s.start, "curve": s.curve}
                                                 for s in sc.segments if s.start < args.duration],
                                    "curves": {n: {"peak_adhesion": c.peak_adhesion, "c_s": c.c_s}
                                               for n, c in sc.curves.items() if not n.startswith("C_")}},
                                   duration=args.duration)
    return sc


def physics_table(params: WheelsetParams, scenario: Scenario, out: TextIO = sys.stdout) -> None:
    """Simulate the scenario with the traction controller; print one line per simulated second."""
    sim = Simulator(params, scenario)
    ctl = TractionController(params)
    out.write(f"{'t [s]':>6} {'curve':>8} {'true mu':>8} {'torque [kN m]':>14} {'T/(W r0)':>9} "
              f"{'creep %':>8} {'speed':>7} {'mode':>8}\n")
    every = int(round(1.0 / sim.dt))
    for s in sim.run(lambda s: ctl.update(s.t, s.omega_R, s.omega_L, s.speed)):
        if sim.k % every == 0:
            out.write(f"{s.t:6.1f} {s.curve:>8} {s.true_adhesion:8.3f} {s.torque / 1e3:14.2f} "
                      f"{params.torque_ratio(s.torque):9.3f} {100 * s.creep:8.2f} {s.speed:7.2f} "
                      f"{ctl.mode.value:>8}\n")
            out.flush()


def cmd_run(args: argparse.Namespace) -> int:
    """Entry of ``wheelrail-monitor run``."""
    params = load_params()
    scenario = scenario_from_args(args)
    physics_table(params, scenario)
    return 0
