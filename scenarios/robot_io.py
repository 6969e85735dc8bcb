"""The hardware boundary: what the robot reads and writes each tick, and three things behind it.

``RobotIO`` is the whole contract between the robot stack and a robot: ``read()`` returns one
``SensorFrame`` (time, joint positions and velocities, the raw wrist wrench in the sensor frame, the scale's
reading), ``write()`` takes one ``Command`` (the joint position and velocity references, the feed-forward
torque, the brakes). Behind it:

- ``SimIO``: the MuJoCo world. ``read()`` steps the world with the last command written and keeps the
  world's full readout (truth for the metrics, never given to the robot) in ``truth``; ``advance()`` takes
  that step as soon as the command is written (a paced run steps its world off the controller's
  deadline, as a real arm moves while its controller waits), the next ``read()`` then returns its frame.
- ``RecordingIO``: wraps another IO and records every frame and command (``Recording``, saved as .npz).
- ``ReplayIO``: feeds a recording's frames back and compares each command written with the recorded one,
  bit for bit: the robot stack is a deterministic function of its sensor stream (a replayed run that
  differs means the stack read a clock, a global random state or the world).

A pylibfranka backend would implement the same two calls: ``read()`` from ``robot.readOnce()`` (``q``,
``dq``, ``O_F_ext_hat_K`` negated into the sensor frame: libfranka reports the wrench the robot exerts
on the environment, the stack wants the one applied to the hand), ``write()`` through the joint-velocity
control loop of ``start_joint_velocity_control`` (``dq_ref``; position references and feed-forward torque
are then the controller's own). Not built or run: no robot here.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import numpy as np


@dataclass(frozen=True)
class SensorFrame:
    """One tick of what the robot may read."""

    t: float
    q: np.ndarray
    dq: np.ndarray
    ft: np.ndarray           # [f; tau] in the sensor frame, as the sensor reports it (NaN on a fault)
    scale_g: float


@dataclass(frozen=True)
class Command:
    """One tick of what the robot sends."""

    q_ref: np.ndarray
    dq_ref: np.ndarray
    tau_ff: np.ndarray
    brake: bool


class RobotIO(Protocol):
    def read(self) -> SensorFrame: ...

    def write(self, command: Command) -> None: ...


class SimIO:
    """The MuJoCo world behind the boundary: a read steps it with the last command written. The frame's
    time is the controller's clock, start + ticks * dt from the pour's start (as a real controller counts
    its 1 kHz ticks), not the world's own accumulated time."""

    def __init__(self, world, start_t: float = 0.0) -> None:
        self.world = world
        self.truth = None                      # the world's full readout of the last read (metrics only)
        self.reset(start_t)

    def reset(self, start_t: float) -> None:
        """A new pour at ``start_t``: the world was refilled at its start pose; nothing held, nothing moving."""
        self.command = Command(self.world.q, np.zeros(7), np.zeros(7), False)
        self._start, self._n = start_t, 0
        self._ahead = None                     # the readout of a step advance() took, not yet read

    def read(self) -> SensorFrame:
        rd = self._step() if self._ahead is None else self._ahead
        self._ahead = None
        self.truth = rd
        self._n += 1
        return SensorFrame(self._start + self._n * self.world.dt, rd.q, rd.dq, rd.ft, rd.scale_g)

    def write(self, command: Command) -> None:
        self.command = command

    def advance(self) -> None:
        """Step the world with the command written now instead of in the next ``read()``: the same steps in
        the same order, so the same frames, but taken while the controller has nothing to send. Only when
        another tick of this pour follows (a step taken here is the next read's)."""
        if self._ahead is None:
            self._ahead = self._step()

    def _step(self):
        c = self.command
        return self.world.step(c.q_ref, c.dq_ref, c.tau_ff, c.brake)


@dataclass
class Recording:
    """A robot's sensor stream and its commands, tick by tick, plus the pour starts (tick index, time,
    fill, joint positions) the runner told the robot about."""

    t: list = field(default_factory=list)
    q: list = field(default_factory=list)
    dq: list = field(default_factory=list)
    ft: list = field(default_factory=list)
    scale_g: list = field(default_factory=list)
    q_ref: list = field(default_factory=list)
    dq_ref: list = field(default_factory=list)
    tau_ff: list = field(default_factory=list)
    brake: list = field(default_factory=list)
    pour_starts: list = field(default_factory=list)      # (tick, t, fill_g, q (7,))
    version: str = ""                                     # the package version that recorded it

    FRAME = ("t", "q", "dq", "ft", "scale_g")
    COMMAND = ("q_ref", "dq_ref", "tau_ff", "brake")

    @property
    def ticks(self) -> int:
        return len(self.t)

    def save(self, path: str | Path) -> None:
        """Write as .npz (float64 arrays; pour starts as one row per pour: tick, t, fill_g, q0..q6)."""
        arrays = {k: np.asarray(getattr(self, k), float) for k in self.FRAME + self.COMMAND}
        arrays["pour_starts"] = np.array([[k, t, fill, *q] for k, t, fill, q in self.pour_starts], float).reshape(-1, 10)
        arrays["version"] = np.array(self.version)
        tmp = Path(path).with_suffix(".tmp.npz")
        np.savez_compressed(tmp, **arrays)
        tmp.replace(path)                     # nothing half-written is left under the final name

    @classmethod
    def load(cls, path: str | Path) -> "Recording":
        """Read a saved recording; ValueError (naming the key) if it is not a whole one."""
        with np.load(path) as z:
            missing = [k for k in cls.FRAME + cls.COMMAND + ("pour_starts",) if k not in z.files]
            if missing:
                raise ValueError(f"no {missing[0]!r} array")
            lengths = {k: len(z[k]) for k in cls.FRAME + cls.COMMAND}
            if len(set(lengths.values())) != 1:
                raise ValueError("arrays of unequal length (" + ", ".join(f"{k} {n}" for k, n in lengths.items()) + ")")
            rec = cls(**{k: list(z[k]) for k in cls.FRAME + cls.COMMAND})
            rec.brake = [bool(b) for b in z["brake"]]
            rec.pour_starts = [(int(r[0]), float(r[1]), float(r[2]), r[3:].copy()) for r in z["pour_starts"]]
            rec.version = str(z["version"]) if "version" in z.files else ""
        return rec


class RecordingIO:
    """Another IO, with every frame read and every command written recorded."""

    def __init__(self, inner, recording: Recording | None = None) -> None:
        self.inner = inner
        self.recording = recording or Recording()

    def read(self) -> SensorFrame:
        f = self.inner.read()
        r = self.recording
        r.t.append(f.t), r.q.append(np.array(f.q)), r.dq.append(np.array(f.dq))
        r.ft.append(np.array(f.ft)), r.scale_g.append(f.scale_g)
        return f

    def write(self, command: Command) -> None:
        r = self.recording
        r.q_ref.append(np.array(command.q_ref)), r.dq_ref.append(np.array(command.dq_ref))
        r.tau_ff.append(np.array(command.tau_ff)), r.brake.append(bool(command.brake))
        self.inner.write(command)


class ReplayIO:
    """A recording's frames fed back; each command written is compared with the recorded one bit for bit
    (NaN equal to NaN). ``mismatches`` counts ticks that differ, ``first_mismatch`` is the first one,
    ``compared`` how many were compared (``reproduced``: every recorded command compared, none different)."""

    def __init__(self, recording: Recording) -> None:
        self.rec = recording
        self.k = -1
        self.mismatches = 0
        self.compared = 0
        self.first_mismatch: int | None = None

    @property
    def reproduced(self) -> bool:
        """Whether every recorded command was written again, bit for bit (a replay cut short, or one whose
        commands never reached ``write``, has not reproduced the run)."""
        return self.mismatches == 0 and self.compared == self.rec.ticks

    def read(self) -> SensorFrame:
        self.k += 1
        r, k = self.rec, self.k
        return SensorFrame(float(r.t[k]), np.array(r.q[k]), np.array(r.dq[k]), np.array(r.ft[k]),
                           float(r.scale_g[k]))

    def write(self, command: Command) -> None:
        r, k = self.rec, self.k
        same = (bool(command.brake) == bool(r.brake[k])
                and all(np.array_equal(np.asarray(a, float), np.asarray(b, float), equal_nan=True)
                        for a, b in ((command.q_ref, r.q_ref[k]), (command.dq_ref, r.dq_ref[k]),
                                     (command.tau_ff, r.tau_ff[k]))))
        self.compared += 1
        if not same:
            self.mismatches += 1
            if self.first_mismatch is None:
                self.first_mismatch = k


def command_of(robot, info) -> Command:
    """The command a robot stack sends after a tick (the stack replaces q_ref each tick, never edits it in
    place: no copy needed; RecordingIO keeps its own)."""
    return Command(robot.q_ref, info.dq_cmd, info.tau_ff, bool(info.brake))


def replay(robot, recording: Recording) -> ReplayIO:
    """Feed ``recording`` through ``robot`` (a freshly built stack for the same scenario), telling it about
    each pour start where the recorded run did; the returned IO holds the comparison."""
    io = ReplayIO(recording)
    starts = {k: (t, fill, q) for k, t, fill, q in recording.pour_starts}
    for k in range(recording.ticks):
        if k in starts and k > 0:
            t, fill, q = starts[k]
            robot.new_pour(t, fill, q)
        f = io.read()
        info = robot.tick(f.t, f.q, f.dq, f.ft, f.scale_g)
        io.write(command_of(robot, info))
    return io
