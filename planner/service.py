"""Where the tick's plans come from: a one-slot buffer between the planner and the 1 kHz tick.

OCS2's MPC/MRT split: the tick hands the planner an observation and a snapshot of the belief when it
wants a new plan (``submit``), and swaps in the newest finished plan without waiting (``take``); the
plan is time-stamped with the observation it was computed from and evaluated at the tick's own clock.
One planner: no new solve starts while one is out.

- ``LockstepPlanner`` solves inside ``submit`` and releases the plan at sim time t + a modelled latency
  (runs stay bit-reproducible whatever the machine load; the default in simulation and tests).
- ``ProcessPlanner`` solves in a separate process fed through a pipe (paced real-time runs, hardware):
  the tick never blocks on it. A process, not a thread: CasADi re-takes the GIL on every qrqp iteration
  when called from the main thread, and a robot's ``readOnce`` holds it while it waits.

Every primitive decays to a safe state by itself (a tilt-pour returns upright at its stop time, a shake
or tap ends in a hold), so a late plan leaves the arm safe; a planner process that dies is replaced by
stop, once, and counted.
"""

from __future__ import annotations

import math
import multiprocessing as mp
import pickle
import time
from dataclasses import dataclass, field, fields, replace
from typing import Any, Protocol

import numpy as np

from planner.api import Belief, Observation, Plan, Planner
from planner.mpc import MPCParams
from planner.pour_model import PourModelParams
from planner.primitives import Stop

READY_TIMEOUT_S = 120.0      # the planner process imports CasADi and builds its NLPs once (2-10 s here)
HUNG_AFTER_S = 2.0           # wall time without an answer after which the planner process counts as lost


@dataclass(frozen=True)
class BeliefSnapshot:
    """The belief as the planner sees it: its K-point compression, taken at the tick that asked."""

    betas: np.ndarray
    weights: np.ndarray

    def compressed(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        return self.betas, self.weights


class PlanSource(Protocol):
    busy: bool
    times: "PlanTimes"
    deferred: bool          # submit() may wait until the tick's command is out (it only sends)

    @property
    def lost(self) -> bool: ...

    def submit(self, obs: Observation, belief: Belief) -> None: ...
    def poll(self) -> None: ...
    def take(self, t: float, receive: bool = True) -> Plan | None: ...
    def drop_pending(self) -> None: ...
    def new_pour(self) -> None: ...
    def close(self) -> None: ...


@dataclass
class PlanTimes:
    """When plans arrived: tick time from the request to the swap (s), one entry per plan taken."""

    waits_s: list[float] = field(default_factory=list)
    dropped: int = 0           # plans that arrived for a pour or an arm state that no longer holds
    lost: int = 0              # the planner process died (the tick then stops the pour)


class LockstepPlanner:
    """Solve in the calling tick; the plan takes over ``latency_s`` later, to the nearest tick."""

    deferred = False          # the solve is the tick's own: it happens where the tick asks for it

    def __init__(self, planner: Planner, latency_s: float, dt: float) -> None:
        self.planner = planner
        self.latency_s = latency_s
        self.dt = dt
        self.times = PlanTimes()
        self.lost = False                  # solved in the tick: never lost
        self._pending: tuple[float, Plan] | None = None
        self._asked_t = 0.0

    @property
    def busy(self) -> bool:
        return self._pending is not None

    def submit(self, obs: Observation, belief: Belief) -> None:
        self._asked_t = obs.t
        self._pending = (obs.t + self.latency_s, self.planner.plan(belief, obs))

    def poll(self) -> None:
        """Nothing to receive: the plan is made in the tick that asks."""

    def take(self, t: float, receive: bool = True) -> Plan | None:
        if self._pending is None or t < self._pending[0] - 0.5 * self.dt:
            return None
        plan = self._pending[1]
        self._pending = None
        self.times.waits_s.append(t - self._asked_t)
        return plan

    def drop_pending(self) -> None:
        if self._pending is not None:
            self.times.dropped += 1
        self._pending = None

    def new_pour(self) -> None:
        self.drop_pending()
        self.planner.last = None

    def close(self) -> None:
        pass


_OBSERVATION_FIELDS = tuple(f.name for f in fields(Observation))


def request_bytes(epoch: int, obs: Observation, belief: BeliefSnapshot) -> bytes:
    """A plan request as the pipe carries it: the observation's fields and the compressed belief as plain
    floats (``read_request`` rebuilds the same numbers). Pickled as an Observation and two numpy arrays it
    took ~25 us warm and ~125 us in the loop here, against ~2 us warm as plain values: numpy arrays pickle
    through their reduce protocol, whatever their size (session 22). A multiprocessing Connection's recv()
    reads it, as it reads what send() wrote."""
    values = tuple(getattr(obs, name) for name in _OBSERVATION_FIELDS)
    return pickle.dumps(("plan", epoch, values, belief.betas.tolist(), belief.weights.tolist()),
                        protocol=pickle.HIGHEST_PROTOCOL)


def read_request(msg: tuple) -> tuple[int, Observation, BeliefSnapshot]:
    """(epoch, observation, belief) from a request as ``request_bytes`` wrote it."""
    _, epoch, values, betas, weights = msg
    obs = Observation(**dict(zip(_OBSERVATION_FIELDS, values)))
    return epoch, obs, BeliefSnapshot(np.array(betas, float), np.array(weights, float))


def _serve(conn: Any, model: PourModelParams, params: MPCParams, skill_weight: float) -> None:
    """The planner process: answer ("plan", epoch, obs, belief) with (epoch, plan, planner stats, MPC counts,
    the solve times added since the last answer) until "quit". Answers stay small (a few hundred bytes):
    a pipe message above 16 kB is written in two parts, and the tick's poll() could see the first alone."""
    planner = Planner(model, params, skill_weight)
    sent = 0
    conn.send("ready")
    while True:
        try:
            msg = conn.recv()
        except EOFError:                 # the robot side is gone
            return
        if msg[0] == "quit":
            return
        if msg[0] == "forget":
            planner.last = None
            continue
        epoch, obs, belief = read_request(msg)
        plan = planner.plan(belief, obs)
        if plan.observation is not None and plan.observation.pace_sample is not None:
            # the joint sample (joint_stream_cap, ~6 kB) went one way; the robot side has the belief it came from
            plan = replace(plan, observation=replace(plan.observation, pace_sample=None))
        m = planner.mpc.stats
        counts = (m.solves, m.failures, m.not_converged)
        conn.send((epoch, plan, planner.stats, counts, m.solve_ms[sent:]))
        sent = len(m.solve_ms)


class ProcessPlanner:
    """The planner in its own process. ``stats_into``: the robot's Planner, whose stats are kept current
    with the process's (the summary reads them there); it never solves. ``deferred``: a request only
    sends (compression, pickling, the pipe: ~0.3 ms here), so the robot stack makes it after the tick's
    command is out (scenarios.robot ``RobotStack.after_tick``), off the 1 kHz deadline."""

    deferred = True

    def __init__(self, model: PourModelParams, params: MPCParams, skill_weight: float, k: int,
                 stats_into: Planner) -> None:
        ctx = mp.get_context("spawn")            # a fresh interpreter: no forked MuJoCo/OSQP state
        self._conn, child = ctx.Pipe()
        self._proc = ctx.Process(target=_serve, args=(child, model, params, skill_weight), daemon=True,
                                 name="pour-planner")
        self._proc.start()
        child.close()
        ready = self._wait_ready()
        if not ready:
            self._proc.join(1.0)
            code = self._proc.exitcode
            self.close()
            why = f"no answer within {READY_TIMEOUT_S:.0f} s" if code is None else f"it exited with code {code}"
            raise RuntimeError(f"the planner process did not start ({why}; its error, if any, is above)")
        self.k = k
        self.model = model
        self.stats_into = stats_into
        self.times = PlanTimes()
        self.busy = False
        self._epoch = 0
        self._broken = False
        self._asked_t = 0.0
        self._asked_wall = 0.0
        self._answer = None                    # an answer received by poll(), not yet taken

    def submit(self, obs: Observation, belief: Belief) -> None:
        if self.busy or self.lost:
            return
        betas, weights = belief.compressed(self.k)
        snapshot = BeliefSnapshot(np.array(betas, float), np.array(weights, float))
        self.busy = True
        self._asked_t, self._asked_wall = obs.t, time.perf_counter()
        try:
            self._conn.send_bytes(request_bytes(self._epoch, obs, snapshot))
        except (OSError, ValueError):          # the process is gone: the next take() stops the pour
            self._broken = True

    def _wait_ready(self) -> bool:
        """Wait for the process's "ready" (it imports CasADi and builds its NLPs), or for it to exit: its exit
        code is asked of the OS (waitpid), since a process that dies can leave its pipe, and its sentinel,
        open in a process it started, and the pipe alone then waited the whole timeout."""
        deadline = time.monotonic() + READY_TIMEOUT_S
        try:
            while time.monotonic() < deadline:
                if self._conn.poll(0.05):
                    return self._conn.recv() == "ready"
                if self._proc.exitcode is not None:
                    return False
        except (EOFError, OSError):
            pass
        return False

    def poll(self) -> None:
        """Receive an answer that has arrived, if any (never waits): the unpickling (~0.1 ms) then happens
        here, off the tick's deadline (``RobotStack.after_tick``), and the next ``take`` hands it over."""
        if not self.busy or self._broken or self._answer is not None or not self._conn.poll():
            return
        try:
            self._answer = self._conn.recv()
        except (EOFError, OSError):            # the process died: the next take() stops the pour
            self._broken = True

    def take(self, t: float, receive: bool = True) -> Plan | None:
        """The newest plan if one has arrived (never waits); stop, once, if the process has died (its end of
        the pipe reads as EOF) or has not answered for ``HUNG_AFTER_S`` (it is then terminated).
        ``receive``: also receive an answer now; False takes only what ``poll`` received."""
        if not self.busy:
            return None
        if receive:
            self.poll()
        if self._answer is None:
            if self._broken:
                return self._give_up(t)
            if time.perf_counter() - self._asked_wall > HUNG_AFTER_S:
                self._proc.kill()              # hung (or stopped): SIGTERM would wait for it
                return self._give_up(t)
            return None
        epoch, plan, stats, counts, solve_ms = self._answer
        self._answer = None
        self.busy = False
        self.stats_into.stats = stats
        mpc = self.stats_into.mpc.stats
        mpc.solves, mpc.failures, mpc.not_converged = counts
        mpc.solve_ms.extend(solve_ms)
        if epoch != self._epoch:               # made for a pour or an arm state that is gone
            self.times.dropped += 1
            return None
        self.times.waits_s.append(t - self._asked_t)
        return plan

    @property
    def lost(self) -> bool:
        """The process died or hung: no more solves are asked of it."""
        return self.times.lost > 0

    def _give_up(self, t: float) -> Plan:
        self.busy = False
        self.times.lost += 1
        self.stats_into.stats.fallbacks += 1
        return Plan(Stop(self.model), t, math.nan, math.nan, fallback=True)

    def drop_pending(self) -> None:
        """The plan in work no longer fits (reflex): it is discarded when it arrives."""
        if self.busy:
            self._epoch += 1

    def new_pour(self) -> None:
        self.drop_pending()
        if not self.lost:
            try:
                self._conn.send(("forget",))
            except (OSError, ValueError):
                self._broken = self.busy = True

    def close(self) -> None:
        """Ask the process to quit; terminate it, then kill it (a stopped process ignores SIGTERM)."""
        try:
            self._conn.send(("quit",))
        except (OSError, ValueError):
            pass
        self._proc.join(timeout=2.0)
        if self._proc.is_alive():
            self._proc.terminate()
            self._proc.join(timeout=1.0)
        if self._proc.is_alive():
            self._proc.kill()
            self._proc.join(timeout=1.0)
        self._conn.close()
