"""Two planners in one process, their replans interleaved one by one: this tree's, and one whose MPC is
planner/mpc.py as it was at a git revision (everything else is this tree's), so both see the same phase of a
drifting VM (sequential `pour bench mpc` runs here differ by up to ~50 % from one minute to the next).

    python benchmarks/mpc_ab.py REV [REPLANS]

Prints each planner's replan median, p90 and p99 over the beliefs and observations of `pour bench mpc` (one in
four stalled, so the granular un-jam solves are in), their ratio, and whether every plan is the same (its
repr: primitive, parameters, cost, predicted amount).
"""

from __future__ import annotations

import importlib.util
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from belief.particles import ParticleBelief
from planner.api import Observation, Planner
from scenarios.robot import RobotConfig, mpc_params
from scenarios.runner import robot_pour_model
from scenarios.schema import default_scenario_path, load
from sim.cup import CupGeometry


def mpc_at(rev: str):
    """planner/mpc.py at ``rev`` as a module of its own (registered, so its dataclasses resolve)."""
    root = Path(__file__).resolve().parents[1]
    source = subprocess.run(["git", "-C", str(root), "show", f"{rev}:planner/mpc.py"], check=True,
                            capture_output=True, text=True).stdout
    path = Path(tempfile.mkdtemp()) / "mpc_at_rev.py"
    path.write_text(source)
    spec = importlib.util.spec_from_file_location("mpc_at_rev", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules["mpc_at_rev"] = module
    spec.loader.exec_module(module)
    return module


def main(rev: str, replans: int) -> None:
    model = robot_pour_model(load(default_scenario_path()), CupGeometry())
    params = mpc_params(RobotConfig())
    then, now = Planner(model, params), Planner(model, params)
    then.mpc = mpc_at(rev).PourMPC(model, params)
    rng = np.random.default_rng(0)
    beliefs = [ParticleBelief(50, 350, 500, rng) for _ in range(4)]
    observations = [Observation(0.0, x, 400.0 - x, tilt, stalled=stalled)
                    for x, tilt, stalled in ((0.0, 0.0, False), (40.0, 1.5, False), (90.0, 1.6, True),
                                             (130.0, 1.0, False))]
    times: dict[str, list[float]] = {"then": [], "now": []}
    plans: dict[str, list[str]] = {"then": [], "now": []}
    for i in range(replans + 8):
        for name, planner in (("then", then), ("now", now)):
            t0 = time.perf_counter()
            plan = planner.plan(beliefs[i % 4], observations[i % 4])
            elapsed = time.perf_counter() - t0
            if i >= 8:
                times[name].append(elapsed * 1e3)
            plans[name].append(repr((plan.name, plan.primitive, plan.cost, plan.predicted_final_g)))
    for name, label in (("then", f"{rev} "), ("now", "this tree")):
        t = np.array(times[name])
        print(f"{label:12s} median {np.median(t):.3f} ms  p90 {np.percentile(t, 90):.3f}  p99 {np.percentile(t, 99):.3f}")
    print(f"ratio of medians {np.median(times['now']) / np.median(times['then']):.3f}; "
          f"same plans: {plans['then'] == plans['now']}")


if __name__ == "__main__":
    main(sys.argv[1], int(sys.argv[2]) if len(sys.argv) > 2 else 400)
