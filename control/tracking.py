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
    """Raw 6-vectors per free-motion tick; norms and statistics only when asked (not in the 1 kHz tick)."""

    qp_gap: list[np.ndarray] = field(default_factory=list)
    servo_gap: list[np.ndarray] = field(default_factory=list)
    asked: list[np.ndarray] = field(default_factory=list)
    _pending: np.ndarray | None = None

    def measured(self, twist_meas: np.ndarray) -> None:
        """The twist the joints produced this tick (closes last tick's servo gap)."""
        if self._pending is not None:
            self.servo_gap.append(twist_meas - self._pending)
        self._pending = None

    def commanded(self, asked: np.ndarray, realised_cmd: np.ndarray) -> None:
        """``asked``: the QP's twist input; ``realised_cmd``: J dq_cmd (call on free-motion ticks only)."""
        self.qp_gap.append(realised_cmd - asked)
        self.asked.append(asked)
        self._pending = realised_cmd

    def summary(self) -> dict[str, float | int]:
        out: dict[str, float | int] = {"ticks": len(self.qp_gap)}
        for name, rows in (("cmd", self.asked), ("qp", self.qp_gap), ("servo", self.servo_gap)):
            v = np.asarray(rows) if rows else np.zeros((1, 6))
            for part, cols in (("lin", slice(0, 3)), ("ang", slice(3, 6))):
                n = np.linalg.norm(v[:, cols], axis=1)
                out[f"{name}_{part}_rms"] = round(float(np.sqrt(np.mean(n * n))), 5)
                out[f"{name}_{part}_p95"] = round(float(np.percentile(n, 95)), 5)
        return out
