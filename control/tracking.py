"""Free-motion twist tracking: how well the joints realise the commanded end-effector twist.

Two gaps per tick, both in the lip frame (LOCAL_WORLD_ALIGNED): the QP's (J dq_cmd against the twist
it was asked for: limits and the posture task cost some of it) and the servo's (J dq measured one
tick later against J dq_cmd: MuJoCo's position/velocity servo lag). Only ticks with nobody pushing
count (free motion); linear (m/s) and angular (rad/s) parts separately.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class TrackingLog:
    """Raw 6-vectors per free-motion tick; their differences, norms and statistics only when asked (not in the
    1 kHz tick: a numpy subtraction of two 6-vectors is ~0.5 us of it)."""

    asked: list[np.ndarray] = field(default_factory=list)       # the QP's twist input
    realised: list[np.ndarray] = field(default_factory=list)    # J dq_cmd, the same ticks
    _servo: list[tuple[np.ndarray, np.ndarray]] = field(default_factory=list)   # (J dq measured, J dq_cmd before)
    _pending: np.ndarray | None = None

    def measured(self, twist_meas: np.ndarray) -> None:
        """The twist the joints produced this tick (closes last tick's servo gap)."""
        if self._pending is not None:
            self._servo.append((twist_meas, self._pending))
        self._pending = None

    def commanded(self, asked: np.ndarray, realised_cmd: np.ndarray) -> None:
        """``asked``: the QP's twist input; ``realised_cmd``: J dq_cmd (call on free-motion ticks only). Both are
        kept as they are: the caller hands over fresh arrays it does not change afterwards."""
        self.asked.append(asked)
        self.realised.append(realised_cmd)
        self._pending = realised_cmd

    @property
    def qp_gap(self) -> list[np.ndarray]:
        """J dq_cmd - the twist asked, per free-motion tick."""
        return [r - a for r, a in zip(self.realised, self.asked)]

    @property
    def servo_gap(self) -> list[np.ndarray]:
        """J dq measured one tick later - J dq_cmd, per free-motion tick with a next one."""
        return [m - c for m, c in self._servo]

    def summary(self) -> dict[str, float | int]:
        out: dict[str, float | int] = {"ticks": len(self.asked)}
        asked = np.asarray(self.asked)
        gaps = {"cmd": asked, "qp": np.asarray(self.qp_gap) if self.asked else asked,
                "servo": np.asarray(self.servo_gap) if self._servo else None}
        for name, v in gaps.items():
            v = v if v is not None and len(v) else np.zeros((1, 6))
            for part, cols in (("lin", slice(0, 3)), ("ang", slice(3, 6))):
                n = np.linalg.norm(v[:, cols], axis=1)
                out[f"{name}_{part}_rms"] = round(float(np.sqrt(np.mean(n * n))), 5)
                out[f"{name}_{part}_p95"] = round(float(np.percentile(n, 95)), 5)
        return out
