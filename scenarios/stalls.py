"""Stall episodes: each time the world's granular stream jams, who started un-jamming it and how.

The robot never sees the jam flag (it infers a stall from the scale); this record is the world's
truth, used by the summary and the tests to show that the robot learns the person's skill: on the
first stall the person shakes, on a later one the robot shakes before the person does.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass


@dataclass
class StallEpisode:
    pour: int
    start_s: float
    end_s: float | None = None
    robot_first: str | None = None       # first un-jam primitive the robot ran (shake | tap)
    robot_first_s: float | None = None   # seconds after the jam
    person_shake_s: float | None = None  # seconds after the jam when the person started shaking

    @property
    def robot_before_person(self) -> bool:
        return self.robot_first == "shake" and (self.person_shake_s is None
                                                or self.robot_first_s <= self.person_shake_s)

    def as_dict(self) -> dict:
        d = {k: (round(v, 3) if isinstance(v, float) else v) for k, v in asdict(self).items()}
        d["robot_shook_first"] = self.robot_before_person
        return d


class StallRecorder:
    """Feed it every tick; it opens an episode when the jam starts and closes it when the jam clears."""

    def __init__(self) -> None:
        self.episodes: list[StallEpisode] = []
        self._open: StallEpisode | None = None

    def tick(self, t: float, pour: int, jammed: bool, robot_primitive: str, person_mode: str) -> None:
        ep = self._open
        if jammed and ep is None:
            ep = self._open = StallEpisode(pour, t)
            self.episodes.append(ep)
        if ep is None:
            return
        if ep.robot_first is None and robot_primitive in ("shake", "tap"):
            ep.robot_first, ep.robot_first_s = robot_primitive, t - ep.start_s
        if ep.person_shake_s is None and person_mode == "shake":
            ep.person_shake_s = t - ep.start_s
        if not jammed:
            ep.end_s = t
            self._open = None
