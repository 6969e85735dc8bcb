"""Paced real-time runs: hold a loop to the wall clock at its period and count the deadlines it misses.

Tick i of a pour is due by start + (i + 1) * dt, the clock starting at the pour's first tick (a refill
between pours is not a deadline). The run's very first tick is start-up, not a deadline: it pays the
one-time set-up (numba's compiled functions loaded from cache, OSQP's first factorisation, the planner's
first answer: ~0.8 s here), which a real controller does before it enters its 1 kHz loop; the clock
starts when it ends and its duration is reported apart (``startup_ms``). A tick that ends later than that is a deadline miss (a 1 kHz
controller would have sent no command in that period); the loop then runs on without sleeping until it
has caught up, so sim time stays tied to the wall clock. The wait sleeps to within ``SPIN_S`` of the
deadline and spins the rest (Linux sleeps overshoot by 50-100 us). The robot's own share of each tick
(``RobotStack.tick``, what a real controller would run) is timed apart from the loop's (which also
steps the simulated world and writes the trace).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

SPIN_S = 2e-4


@dataclass
class Pacer:
    dt: float
    clock: Callable[[], float] = time.perf_counter
    sleep: Callable[[float], None] = time.sleep
    ticks: int = 0
    misses: int = 0
    max_late_s: float = 0.0
    loop_s: list[float] = field(default_factory=list)      # compute time of each loop tick (before the wait)
    robot_s: list[float] = field(default_factory=list)     # of the robot's tick alone
    startup_s: float | None = None                         # the run's first tick (start-up, not a deadline)
    _start: float | None = None
    _in_pour: int = 0
    _tick_began: float = 0.0

    def new_pour(self) -> None:
        """The next tick starts the clock afresh."""
        self._start = None

    def begin(self) -> None:
        """Call at the top of every tick."""
        now = self.clock()
        if self._start is None:
            self._start, self._in_pour = now, 0
        self._tick_began = now

    def robot_took(self, seconds: float) -> None:
        self.robot_s.append(seconds)

    def end(self) -> None:
        """Call at the bottom of every tick: count a miss, or wait for the tick's deadline."""
        now = self.clock()
        self.ticks += 1
        if self.startup_s is None:              # start-up done: the deadlines count from here
            self.startup_s = now - self._tick_began
            self._start, self._in_pour = now, 0
            self.robot_s.clear()                 # its robot share is start-up too, not a loop tick's
            return
        self.loop_s.append(now - self._tick_began)
        self._in_pour += 1
        deadline = self._start + self._in_pour * self.dt
        late = now - deadline
        if late > 0.0:
            self.misses += 1
            self.max_late_s = max(self.max_late_s, late)
            return
        if deadline - now > SPIN_S:
            self.sleep(deadline - now - SPIN_S)
        while self.clock() < deadline:
            pass

    def summary(self) -> dict[str, Any]:
        def pct(samples: list[float], q: float) -> float | None:
            return round(float(np.percentile(np.array(samples) * 1e6, q)), 1) if samples else None

        return {"paced": True, "ticks": self.ticks, "deadline_misses": self.misses,
                "miss_share": round(self.misses / max(len(self.loop_s), 1), 6),     # over the deadline ticks
                "max_late_ms": round(1e3 * self.max_late_s, 3),
                "startup_ms": None if self.startup_s is None else round(1e3 * self.startup_s, 1),
                "loop_median_us": pct(self.loop_s, 50), "loop_p99_us": pct(self.loop_s, 99),
                "loop_p999_us": pct(self.loop_s, 99.9),
                "robot_tick_median_us": pct(self.robot_s, 50), "robot_tick_p99_us": pct(self.robot_s, 99),
                "robot_tick_p999_us": pct(self.robot_s, 99.9)}
