"""This tree's robot against the whole robot of a git revision, in one process, their ticks interleaved one by
one, so both see the same phase of a drifting VM (sequential `pour bench tick` runs here differ by up to ~50 %
from one minute to the next, and two processes on the two cores by as much: each vCPU drifts on its own).

    python benchmarks/tree_ab.py REV [STEPS]

The revision's packages are extracted once to ``$TMPDIR/phri-pour-at-<sha>`` (numba's cache then lives there
too: the first run compiles) and imported a second time under their own names: every module of that copy
sees only that copy, so the comparison is whole trees, whatever changed between them. Each robot runs its own
world on the default scenario; prints each robot's tick median, p90, p99 (replan ticks left out, as
`pour bench tick`'s robot_tick_no_replan), their ratio, and whether their commands agree bit for bit.
"""

from __future__ import annotations

import io
import subprocess
import sys
import tarfile
import tempfile
import time
from pathlib import Path

import numpy as np

PACKAGES = ("belief", "control", "planner", "scenarios", "sim")
ROOT = Path(__file__).resolve().parents[1]


def extract(rev: str) -> Path:
    """The revision's packages and scenarios on disk (once per commit)."""
    sha = subprocess.run(["git", "-C", str(ROOT), "rev-parse", rev], check=True, capture_output=True,
                         text=True).stdout.strip()
    where = Path(tempfile.gettempdir()) / f"phri-pour-at-{sha[:12]}"
    if not where.is_dir():                       # extracted beside it, then renamed: never half there
        archive = subprocess.run(["git", "-C", str(ROOT), "archive", sha, *PACKAGES], check=True,
                                 capture_output=True).stdout
        part = Path(tempfile.mkdtemp(dir=where.parent, prefix=where.name + ".part-"))
        with tarfile.open(fileobj=io.BytesIO(archive)) as tar:
            tar.extractall(part)
        part.rename(where)
    return where


def _ours(name: str) -> bool:
    return name.split(".")[0] in PACKAGES


def import_tree(root: Path) -> dict:
    """scenarios.runner and scenarios.schema as found under ``root``, with every project module they import
    taken from there too; the process's own project modules are put back afterwards."""
    saved = {name: module for name, module in sys.modules.items() if _ours(name)}
    for name in saved:
        del sys.modules[name]
    sys.path.insert(0, str(root))
    try:
        import scenarios.runner as runner
        import scenarios.schema as schema
        strays = [name for name, module in sys.modules.items() if _ours(name)
                  and not Path(getattr(module, "__file__", None) or root).resolve().is_relative_to(root.resolve())]
        if strays:                               # a module the copy lacks came from this tree (its install)
            raise RuntimeError(f"{root} lacks {', '.join(sorted(strays))}: not a whole tree")
        return {"build": runner.build, "load": schema.load, "scenario": schema.default_scenario_path()}
    finally:
        sys.path.remove(str(root))
        for name in [name for name in sys.modules if _ours(name)]:
            del sys.modules[name]
        sys.modules.update(saved)


def interleaved_ticks(pairs: dict, steps: int) -> tuple[dict[str, list[float]], bool]:
    """Tick each (world, robot) of ``pairs`` in turn, ``steps`` times, the order rotated each step (the robot
    ticked first had the worse tail: p99 388 against 356 us for the same two trees, 305 against 342 with
    the order swapped, session 23): each robot's tick times (us; replan ticks and the first 300 left out)
    and whether every tick's commands agreed bit for bit."""
    state = {name: [world.q, np.zeros(7), np.zeros(7), False] for name, (world, _) in pairs.items()}
    times: dict[str, list[float]] = {name: [] for name in pairs}
    names = list(pairs)
    same = True
    for i in range(steps):
        commands = []
        for name in names[i % len(names):] + names[:i % len(names)]:
            world, robot = pairs[name]
            q_ref, dq_ref, tau_ff, brake = state[name]
            reading = world.step(q_ref, dq_ref, tau_ff, brake)
            replans = robot.counters.replans
            t0 = time.perf_counter()
            info = robot.tick((i + 1) * world.dt, reading.q, reading.dq, reading.ft, reading.scale_g)
            elapsed = time.perf_counter() - t0
            robot.after_tick()
            if robot.counters.replans == replans and i >= 300:
                times[name].append(elapsed * 1e6)
            state[name] = [robot.q_ref, info.dq_cmd, info.tau_ff, info.brake]
            commands.append(info.dq_cmd.tobytes() + info.tau_ff.tobytes())
        same &= all(c == commands[0] for c in commands)
    return times, same


def main(rev: str, steps: int) -> None:
    import scenarios.runner as runner
    import scenarios.schema as schema

    trees = {"now": {"build": runner.build, "load": schema.load, "scenario": schema.default_scenario_path()},
             "then": import_tree(extract(rev))}
    pairs = {name: tree["build"](tree["load"](tree["scenario"]))[:2] for name, tree in trees.items()}
    times, same = interleaved_ticks(pairs, steps)
    for name, label in (("then", rev), ("now", "this tree")):
        t = np.array(times[name])
        print(f"{label:12s} median {np.median(t):6.1f} us  p90 {np.percentile(t, 90):6.1f}  "
              f"p99 {np.percentile(t, 99):6.1f}")
    print(f"ratio of medians {np.median(times['now']) / np.median(times['then']):.3f}; "
          f"commands identical: {same}")
    for _, robot in pairs.values():
        robot.close()


if __name__ == "__main__":
    main(sys.argv[1], int(sys.argv[2]) if len(sys.argv) > 2 else 6000)
