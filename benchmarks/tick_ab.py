"""Two robots in one process, their ticks interleaved one by one, so both see the same phase of a drifting VM
(sequential bench runs here differ by up to ~50 % from one minute to the next): A is the tree's robot as it is,
B the same robot with session 19's tick where this session's changes can be switched back one by one.

    python benchmarks/tick_ab.py [STEPS] [confirm|mass|both|none]

confirm: OSQP confirms a KKT-checked hot start (OsqpSettings.confirm_hot_start); mass: M(q) computed at the joint
command instead of beside the kinematics; none: A against A (the method's own noise). Prints each robot's tick
median, p90, p99 (replan ticks left out, as `pour bench tick`'s robot_tick_no_replan) and whether their commands
agree bit for bit (they must: both changes keep the numbers).
"""

from __future__ import annotations

import sys

import numpy as np

from control.osqp_path import OsqpSettings
from scenarios.runner import build
from scenarios.schema import default_scenario_path, load
from tree_ab import interleaved_ticks          # benchmarks/, beside this script


def main(steps: int, which: str) -> None:
    pairs = [build(load(default_scenario_path()))[:2] for _ in range(2)]
    robot_b = pairs[1][1]
    if which in ("both", "confirm"):
        robot_b.qp.osqp.s = OsqpSettings(confirm_hot_start=True)       # read at the workspace's set-up
    if which in ("both", "mass"):
        kinematics = robot_b.model.kinematics
        robot_b.model.kinematics = lambda q, mass=False: kinematics(q)
    times, same = interleaved_ticks(dict(enumerate(pairs)), steps)
    for k, name in enumerate(("A (as it is)", f"B ({which} as in session 19)")):
        t = np.array(times[k])
        print(f"{name:30s} median {np.median(t):6.1f} us  p90 {np.percentile(t, 90):6.1f}  p99 {np.percentile(t, 99):6.1f}")
    print(f"commands identical: {same}")
    for world, robot in pairs:
        robot.close()


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 6000, sys.argv[2] if len(sys.argv) > 2 else "both")
