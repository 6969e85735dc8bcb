"""Paced real-time runs: hold a loop to the wall clock at its period and count the deadlines it misses.

Tick i is due by start + (i + 1) * dt. A tick that ends later than that is a deadline miss (a 1 kHz
controller would have sent no command in that period); the loop then runs on without sleeping until it
has caught up, so sim time stays tied to the wall clock. The wait sleeps to within ``SPIN_S`` of the
deadline and spins the rest (Linux sleeps overshoot by 50-100 us).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

SPIN_S = 2e-4


@dataclass
class Pacer:
    dt: float
    ticks: int = 0
    misses: int = 0
    max_late_s: float = 0.0
    busy_s: list[float] = field(default_factory=list)     # compute time of each tick (before the wait)
    _start: float | None = None
    _tick_began: float = 0.0

    def begin(self) -> None:
        """Call at the top of every tick (the first call starts the clock)."""
        now = time.perf_counter()
        if self._start is None:
            self._start = now
        self._tick_began = now

    def end(self) -> None:
        """Call at the bottom of every tick: count a miss or wait for the tick's deadline."""
        now = time.perf_counter()
        self.busy_s.append(now - self._tick_began)
        self.ticks += 1
        deadline = self._start + self.ticks * self.dt
        late = now - deadline
        if late > 0.0:
            self.misses += 1
            self.max_late_s = max(self.max_late_s, late)
            return
        if deadline - now > SPIN_S:
            time.sleep(deadline - now - SPIN_S)
        while time.perf_counter() < deadline:
            pass

    def summary(self) -> dict[str, Any]:
        busy = np.array(self.busy_s) * 1e6
        pct = (lambda q: round(float(np.percentile(busy, q)), 1)) if len(busy) else (lambda q: None)
        return {"paced": True, "ticks": self.ticks, "deadline_misses": self.misses,
                "miss_share": round(self.misses / max(self.ticks, 1), 6),
                "max_late_ms": round(1e3 * self.max_late_s, 3),
                "tick_median_us": pct(50), "tick_p99_us": pct(99), "tick_p999_us": pct(99.9)}
