"""Paced real-time runs: hold a loop to the wall clock at its period and count the deadlines it misses.

Tick i of a pour is due by start + (i + 1) * dt, the clock starting at the pour's first tick (a refill
between pours is not a deadline). The deadline is the command's: a tick whose command goes out later than
that is a miss (a 1 kHz controller would have sent no command in that period). What follows the command
in the same tick (the planner request, the trace, the simulated world's next step) has no deadline of its
own, as a real controller's logging runs beside its control loop and a real arm moves while its controller
waits; if it runs past the deadline, the next tick starts late and its command is the one that may miss.
Loop ends past their deadline are counted apart (``late_loop_ends``). A tick that does not say when its
command went out (``commanded``) is timed at its end. The run's very first tick is start-up, not a
deadline: it pays the one-time set-up (numba's compiled functions loaded from cache, OSQP's first
factorisation, the planner's first answer: ~0.8 s here), which a real controller does before it enters
its 1 kHz loop; the clock starts when it ends and its duration is reported apart (``startup_ms``). Late,
the loop runs on without sleeping until it has caught up, so sim time stays tied to the wall clock. The
wait spins: it sleeps only to within ``SPIN_S`` (2 ms) of the deadline, which a 1 kHz tick never is. A
sleep's wake-up came up to 2-5 ms late here (a VM's timer), and with sleeps to within 0.2 ms of each deadline
0.13-0.39 % of the default run's commands were late against 0.04-0.09 % spinning (3 runs each,
interleaved); the price is the loop's core, busy for the whole run. With one CPU to run on, the spin would
starve the planner process, so the wait then sleeps to within ``SLEEP_MARGIN_S`` (0.2 ms) instead.
The robot's own share of each tick (``RobotStack.tick``, what a real controller would run) is timed apart
from the loop's (which also steps the simulated world and writes the trace).

Python's cyclic garbage collector is held while a pour is paced (``hold_gc``): a full collection took
49-57 ms and a middle one 0.8-2.9 ms here, at any tick, which no 1 ms deadline survives; reference
counting still frees everything that is not in a cycle. The objects that survive start-up are frozen, and
the collector runs between pours (a refill is not a deadline) and when the run ends (``release``); what
it finds at start-up and between pours is reported (``gc_collected``).

The BLAS library's thread pool is held to one thread while a run is paced (``hold_blas``, threadpoolctl):
with two, a paced default run's robot tick stalled 2.4-3.9 ms once or twice a run (4 runs of 6, ~3-4.4 s and
~17 s in), with the planner process on the other core: an OpenBLAS call that wakes its second thread
waits for a core (session 27, a timer on each part of the loop: with one thread in the robot's process, no
tick stalled in 10 runs; with one in the planner's process alone, a tick stalled in each of 4 runs). Which
call wakes it was not found (the tick's own products are far below OpenBLAS's threading sizes); the limit
covers whatever does. Given back by ``release``.
"""

from __future__ import annotations

import gc
import math
import os
import time
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np
from threadpoolctl import threadpool_limits

SPIN_S = 2e-3
SLEEP_MARGIN_S = 2e-4


def _cpus(cgroup: str = "/sys/fs/cgroup") -> int:
    """CPUs this process may run on: its affinity, capped by a CPU quota of its cgroup (a container limited
    to one CPU's time by quota still sees every core in its affinity). cgroup v2's cpu.max, or v1's
    cpu.cfs_quota_us over cpu.cfs_period_us; no quota ("max", -1) or none readable: the affinity alone."""
    try:
        cpus = len(os.sched_getaffinity(0))
    except AttributeError:             # not on Linux
        cpus = os.cpu_count() or 1
    quota = _cgroup_quota(cgroup)
    return max(1, min(cpus, math.ceil(quota))) if quota is not None else cpus


def _cgroup_quota(root: str) -> float | None:
    """The cgroup's CPU quota in CPUs (e.g. 1.5), or None when there is none or it cannot be read."""
    def read(name: str) -> str | None:
        try:
            with open(os.path.join(root, name)) as f:
                return f.read().strip()
        except OSError:
            return None

    v2 = read("cpu.max")                               # "max 100000" or "150000 100000"
    if v2 is not None:
        quota, _, period = v2.partition(" ")
        pair = (quota, period or "100000")
    else:
        pair = (read("cpu/cpu.cfs_quota_us"), read("cpu/cpu.cfs_period_us"))   # "-1" when unlimited
    try:
        quota_us, period_us = float(pair[0]), float(pair[1])
    except (TypeError, ValueError):                    # "max", missing or unreadable
        return None
    return quota_us / period_us if quota_us > 0 and period_us > 0 else None


def hold_gc() -> tuple[bool, int]:
    """Hold the cyclic collector for a 1 kHz loop: collect once, freeze what survives (never scanned again),
    disable. Returns whether it was enabled and what the collection found (``release_gc`` undoes it)."""
    was_enabled = gc.isenabled()
    collected = gc.collect()
    gc.freeze()
    gc.disable()
    return was_enabled, collected


def release_gc(was_enabled: bool) -> int:
    """Give the collector back as ``hold_gc`` found it and let it run once; returns what it found."""
    gc.unfreeze()
    if was_enabled:
        gc.enable()
    return gc.collect()


@dataclass
class Pacer:
    dt: float
    clock: Callable[[], float] = time.perf_counter
    sleep: Callable[[float], None] = time.sleep
    hold_gc: bool = True
    hold_blas: bool = True                                 # BLAS held to one thread while paced
    spin: bool = field(default_factory=lambda: _cpus() >= 2)    # spin the wait (else sleep to SLEEP_MARGIN_S)
    ticks: int = 0
    misses: int = 0                                        # commands later than their deadline
    max_late_s: float = 0.0
    late_loop_ends: int = 0                                # loop ticks that ended past their deadline
    loop_s: list[float] = field(default_factory=list)      # compute time of each loop tick (before the wait)
    command_s: list[float] = field(default_factory=list)   # from the tick's start to its command
    robot_s: list[float] = field(default_factory=list)     # of the robot's tick alone
    startup_s: float | None = None                         # the run's first tick (start-up, not a deadline)
    _start: float | None = None
    _in_pour: int = 0
    _tick_began: float = 0.0
    _commanded: bool = False
    gc_collected: int = 0                                  # cyclic garbage found at start-up and between pours
    _gc_was_enabled: bool | None = None
    _blas_limits: Any = None                               # threadpoolctl's limits while held

    def new_pour(self) -> None:
        """The next tick starts the clock afresh (and the collector runs, if it is held: no deadline now)."""
        self._start = None
        if self._gc_was_enabled is not None:
            self.gc_collected += gc.collect()

    def _hold_for_the_loop(self) -> None:
        """From the start-up tick on: the collector held, BLAS at one thread (where the settings say so)."""
        if self.hold_gc and self._gc_was_enabled is None:
            self._gc_was_enabled, collected = hold_gc()
            self.gc_collected += collected
        if self.hold_blas and self._blas_limits is None:
            self._blas_limits = threadpool_limits(limits=1, user_api="blas")

    def release(self) -> None:
        """The run is over: give the collector back as it was, and let it run once; BLAS's threads back."""
        if self._blas_limits is not None:
            self._blas_limits.restore_original_limits()
            self._blas_limits = None
        if self._gc_was_enabled is not None:
            self.gc_collected += release_gc(self._gc_was_enabled)
            self._gc_was_enabled = None

    def begin(self) -> None:
        """Call at the top of every tick."""
        now = self.clock()
        if self._start is None:
            self._start, self._in_pour = now, 0
        self._tick_began = now
        self._commanded = False

    def _deadline(self) -> float:
        """When this tick's command is due: the pour's start + (ticks of the pour so far + 1) dt."""
        return self._start + (self._in_pour + 1) * self.dt

    def commanded(self) -> None:
        """Call when the tick's command is out: later than the tick's deadline is a miss."""
        self._commanded = True
        if self.startup_s is None:              # the start-up tick has no deadline
            return
        now = self.clock()
        self.command_s.append(now - self._tick_began)
        late = now - self._deadline()
        if late > 0.0:
            self.misses += 1
            self.max_late_s = max(self.max_late_s, late)

    def robot_took(self, seconds: float) -> None:
        self.robot_s.append(seconds)

    def end(self) -> None:
        """Call at the bottom of every tick: wait for the tick's deadline (none if it is past)."""
        if not self._commanded:
            self.commanded()
        now = self.clock()
        self.ticks += 1
        if self.startup_s is None:              # start-up done: the deadlines count from here
            self.startup_s = now - self._tick_began
            self._hold_for_the_loop()
            self._start, self._in_pour = self.clock(), 0
            self.robot_s.clear()                 # its robot share is start-up too, not a loop tick's
            return
        self.loop_s.append(now - self._tick_began)
        deadline = self._deadline()
        self._in_pour += 1
        if now > deadline:
            self.late_loop_ends += 1
            return
        margin = SPIN_S if self.spin else SLEEP_MARGIN_S
        if deadline - now > margin:
            self.sleep(deadline - now - margin)
        while self.clock() < deadline:
            pass

    def summary(self) -> dict[str, Any]:
        def pct(samples: list[float], q: float) -> float | None:
            return round(float(np.percentile(np.array(samples) * 1e6, q)), 1) if samples else None

        return {"paced": True, "ticks": self.ticks, "deadline_misses": self.misses,
                "gc": "held" if self.hold_gc else "on", "gc_collected": self.gc_collected,
                "blas_threads": "one" if self.hold_blas else "library's",
                "wait": "spin" if self.spin else "sleep",
                "miss_share": round(self.misses / max(len(self.loop_s), 1), 6),     # over the deadline ticks
                "max_late_ms": round(1e3 * self.max_late_s, 3), "late_loop_ends": self.late_loop_ends,
                "startup_ms": None if self.startup_s is None else round(1e3 * self.startup_s, 1),
                "loop_median_us": pct(self.loop_s, 50), "loop_p99_us": pct(self.loop_s, 99),
                "loop_p999_us": pct(self.loop_s, 99.9),
                "command_median_us": pct(self.command_s, 50), "command_p99_us": pct(self.command_s, 99),
                "command_p999_us": pct(self.command_s, 99.9),
                "robot_tick_median_us": pct(self.robot_s, 50), "robot_tick_p99_us": pct(self.robot_s, 99),
                "robot_tick_p999_us": pct(self.robot_s, 99.9)}
