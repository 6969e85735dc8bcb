"""When a "less" read through the joint pace is evidence, and at which stream (belief.pace.JointPaceParams).

The person pushes "less" at the stream they saw ~0.2 s ago; the scale shows that stream only after its time
in flight, the scale's lag and the rate filter (``wait_s``, the observer's ``measure_delay_s``), and the
push itself slows the stream meanwhile. Read at once, the rate is that of the stream before the one they
saw (measured: 2.2 g/s on the scale while 9.4 g/s left the cup). So the first reading of a "less" waits
until ``wait_s`` after its push began and is read at the fastest stream the scale showed from the onset
until then. Each waiting reading keeps its own window: a new push (or a new action within one) starts a
new window without touching the readings already waiting, and nothing else flushes them early.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field


@dataclass
class _Waiting:
    x_e: float
    due_t: float
    peak_g_s: float


@dataclass
class LessReadings:
    wait_s: float
    onset_t: float = -math.inf
    onset_peak_g_s: float = 0.0
    waiting: list[_Waiting] = field(default_factory=list)

    def onset(self, t: float, rate_g_s: float) -> None:
        """A new push (or a new action within one) began at ``t``: a new window."""
        self.onset_t, self.onset_peak_g_s = t, rate_g_s

    def see(self, t: float, rate_g_s: float) -> list[tuple[float, float]]:
        """One tick of the scale's rate; returns the readings now due, as (x_e, peak rate)."""
        if t - self.onset_t <= self.wait_s:
            self.onset_peak_g_s = max(self.onset_peak_g_s, rate_g_s)
        if not self.waiting:                  # the common tick: nothing waits (~1 us of loop set-up saved)
            return []
        due = []
        for w in self.waiting:
            w.peak_g_s = max(w.peak_g_s, rate_g_s)
            if t >= w.due_t:
                due.append(w)
        if due:
            self.waiting = [w for w in self.waiting if w not in due]
        return [(w.x_e, w.peak_g_s) for w in due]

    def read(self, t: float, x_e: float) -> float | None:
        """The first reading of a "less" at ``t``: the rate to read it at now, or None if it must wait."""
        due_t = self.onset_t + self.wait_s
        if t < due_t:
            self.waiting.append(_Waiting(x_e, due_t, self.onset_peak_g_s))
            return None
        return self.onset_peak_g_s

    def flush(self) -> list[tuple[float, float]]:
        """Every waiting reading now (a new pour begins), as (x_e, peak rate so far)."""
        out = [(w.x_e, w.peak_g_s) for w in self.waiting]
        self.waiting = []
        return out
