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
    qp_lin: list[float] = field(default_factory=list)
    qp_ang: list[float] = field(default_factory=list)
    servo_lin: list[float] = field(default_factory=list)
    servo_ang: list[float] = field(default_factory=list)
    cmd_lin: list[float] = field(default_factory=list)
    cmd_ang: list[float] = field(default_factory=list)
    _pending: np.ndarray | None = None

    def measured(self, twist_meas: np.ndarray) -> None:
        """The twist the joints produced this tick (closes last tick's servo gap)."""
        if self._pending is not None:
            e = twist_meas - self._pending
            self.servo_lin.append(float(np.linalg.norm(e[:3])))
            self.servo_ang.append(float(np.linalg.norm(e[3:])))
        self._pending = None

    def commanded(self, asked: np.ndarray, realised_cmd: np.ndarray, free: bool) -> None:
        """``asked``: the QP's twist input; ``realised_cmd``: J dq_cmd. Only free-motion ticks count."""
        if not free:
            return
        e = realised_cmd - asked
        self.qp_lin.append(float(np.linalg.norm(e[:3])))
        self.qp_ang.append(float(np.linalg.norm(e[3:])))
        self.cmd_lin.append(float(np.linalg.norm(asked[:3])))
        self.cmd_ang.append(float(np.linalg.norm(asked[3:])))
        self._pending = realised_cmd.copy()

    def summary(self) -> dict[str, float | int]:
        def stats(name: str, v: list[float]) -> dict[str, float]:
            a = np.asarray(v) if v else np.zeros(1)
            return {f"{name}_rms": round(float(np.sqrt(np.mean(a * a))), 5),
                    f"{name}_p95": round(float(np.percentile(a, 95)), 5)}

        out: dict[str, float | int] = {"ticks": len(self.qp_lin)}
        for name in ("cmd_lin", "cmd_ang", "qp_lin", "qp_ang", "servo_lin", "servo_ang"):
            out.update(stats(name, getattr(self, name)))
        return out
