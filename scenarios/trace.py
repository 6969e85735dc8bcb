"""One row per control tick: the robot's view and the world's truth, written as CSV."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from planner.primitives import PRIMITIVE_CODES

AXES = ("vx", "vy", "vz", "wx", "wy", "wz")
COLUMNS = (["t", "pour"] + [f"q{i}" for i in range(7)] + [f"dq{i}" for i in range(7)]
           + ["fx", "fy", "fz", "tx", "ty", "tz"] + [f"uh_{a}" for a in AXES] + [f"ur_{a}" for a in AXES]
           + ["scale_g", "bowl_g", "cup_g", "spill_g", "tilt_rad", "primitive", "belief_mean_g", "belief_p05_g",
              "belief_p95_g", "ess", "person_pushing", "person_fx", "person_fy", "person_fz", "person_tx",
              "person_ty", "person_tz", "ee_speed_mps", "qp_fallback", "push_class"])
COL = {c: i for i, c in enumerate(COLUMNS)}
PRIMITIVE_NAMES = {v: k for k, v in PRIMITIVE_CODES.items()}
# The robot's reading of a push, on the ticks it became evidence ("none" elsewhere; resume = "more" with no
# stream flowing).
PUSH_CLASSES = ("none", "more", "less", "stop", "resume", "shake", "tap")
PUSH_CODES = {name: i for i, name in enumerate(PUSH_CLASSES)}
TEXT_COLUMNS = {"primitive": PRIMITIVE_CODES, "push_class": PUSH_CODES}


class Trace:
    """Preallocated float table; belief summaries refreshed every ``summary_every`` ticks."""

    def __init__(self, capacity: int, summary_every: int = 10) -> None:
        self.data = np.zeros((capacity, len(COLUMNS)))
        # Written once now: np.zeros' pages are mapped on first touch, and a first touch of a 2 MB huge page in
        # the middle of a paced run stalled one tick by ~2 ms here (what a real-time controller's mlockall does).
        self.data.fill(0.0)
        self.n = 0
        self.summary_every = summary_every
        self._summary = np.zeros(4)

    def add(self, t: float, pour: int, rd, info, robot, touching: bool) -> None:
        if self.n >= len(self.data):
            return
        if self.n % self.summary_every == 0:
            s = robot.belief.summary()
            self._summary = np.array([s.mean, s.p05, s.p95, s.ess])
        row = self.data[self.n]
        self.n += 1
        row[0], row[1] = t, pour
        row[2:9], row[9:16] = rd.q, rd.dq
        # F/T in world axes at the sensor (what the robot's kinematics says the sensor frame is).
        rot = robot.model.cup_rotation
        row[16:19], row[19:22] = rot @ rd.ft[:3], rot @ rd.ft[3:]
        row[22:28], row[28:34] = info.uh, info.ur
        row[34:38] = rd.scale_g, rd.bowl_g, rd.cup_g, rd.spill_g
        row[38], row[39] = info.tilt, info.primitive
        row[40:44] = self._summary
        row[44] = float(touching)
        row[45:51] = rd.person_wrench
        row[51] = float(np.linalg.norm(rd.lip_vel))
        row[52] = float(info.fallback)
        row[53] = PUSH_CODES.get(info.pushing_action or "none", 0)

    @property
    def rows(self) -> np.ndarray:
        return self.data[: self.n]

    def column(self, name: str) -> np.ndarray:
        return self.rows[:, COL[name]]

    def write_csv(self, path: Path) -> None:
        rows = self.rows
        prim, push = COL["primitive"], COL["push_class"]
        ints = {COL["pour"], COL["person_pushing"], COL["qp_fallback"]}
        with open(path, "w") as fh:
            fh.write(",".join(COLUMNS) + "\n")
            for r in rows:
                cells = []
                for j, v in enumerate(r):
                    if j == prim:
                        cells.append(PRIMITIVE_NAMES[int(v)])
                    elif j == push:
                        cells.append(PUSH_CLASSES[int(v)])
                    elif j in ints:
                        cells.append(str(int(v)))
                    else:
                        cells.append(f"{v:.6g}")
                fh.write(",".join(cells) + "\n")


def read_csv(path: Path) -> dict[str, np.ndarray]:
    """A written trace.csv back as columns (the text columns as their codes). Raises ValueError naming the
    file and the column if a column this version writes is missing."""
    path = Path(path)
    with open(path) as fh:
        header = fh.readline().strip().split(",")
        missing = [c for c in ("t", "q0", "bowl_g", "tilt_rad") if c not in header]
        if missing:
            raise ValueError(f"{path}: not a trace (no column {missing[0]!r})")
        text = {header.index(c): codes for c, codes in TEXT_COLUMNS.items() if c in header}
        conv = {j: (lambda cell, codes=codes: float(codes.get(cell, 0))) for j, codes in text.items()}
        rows = [[conv[j](c) if j in conv else float(c) for j, c in enumerate(line.rstrip("\n").split(","))]
                for line in fh if line.strip()]
    data = np.array(rows, dtype=float).reshape(len(rows), len(header))
    return {c: data[:, j] for j, c in enumerate(header)}
