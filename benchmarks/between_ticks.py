"""What runs between two robot ticks changes the tick's own time: one recording of the default scenario's
lockstep loop replayed through fresh stacks, with something different done between ticks (not timed), the
cases interleaved round by round so that all see the same phase of a drifting VM.

    python benchmarks/between_ticks.py [STEPS] [ROUNDS]

Cases: nothing (a controller's hot loop); MuJoCo's ``mj_step`` on the world's model alone; the world's
whole step (``World.step``: the person, the flow laws, the scale and ``mj_step``: what ``pour bench tick``'s
``robot_tick_no_replan`` has between ticks); a 0.5 ms sleep (the core left idle, as a controller that
blocks on its next reading). Prints each case's tick median and p99 (replan ticks left out) per round,
and the time of what ran between. Every replay's commands are checked against the recording's.
"""

from __future__ import annotations

import sys
import time

import mujoco
import numpy as np

from scenarios.bench import _drive
from scenarios.robot_io import Recording, RecordingIO, ReplayIO, SimIO


def _loop(io_of, between, steps: int) -> tuple[np.ndarray, np.ndarray]:
    """Tick times (us, no-replan ticks after the first 200) and the times of ``between`` (us)."""
    times = _drive("lockstep", steps, io_of, between)
    return np.array(times.plain[200:]) * 1e6, np.array(times.between[200:]) * 1e6


def main(steps: int = 4000, rounds: int = 2) -> int:
    recording = Recording()
    _loop(lambda world: RecordingIO(SimIO(world), recording), lambda world, k: None, steps)
    commands = list(zip(recording.q_ref, recording.dq_ref, recording.tau_ff, recording.brake))

    def world_step(world, k):               # the world's step under the recorded command before this tick
        q_ref, dq_ref, tau_ff, brake = commands[k - 1] if k else (world.q, np.zeros(7), np.zeros(7), False)
        world.step(q_ref, dq_ref, tau_ff, brake)

    cases = {"nothing": lambda world, k: None,
             "mj_step": lambda world, k: mujoco.mj_step(world.model, world.data),
             "world step": world_step,
             "sleep 0.5 ms": lambda world, k: time.sleep(5e-4)}
    for r in range(rounds):
        for name, between in cases.items():
            io = ReplayIO(recording)
            ticks, gaps = _loop(lambda world: io, between, steps)
            print(f"round {r + 1}  {name:13s} tick median {np.median(ticks):6.1f} us  p99 "
                  f"{np.percentile(ticks, 99):6.1f} us   between {np.median(gaps):6.1f} us   "
                  f"commands as recorded: {io.reproduced}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(*(int(a) for a in sys.argv[1:3])))
