"""Shared control: how the robot's own motion gives way to the person's push.

The reference twist is ``u = yield_to_push(u_plan, u_h) + u_h`` (world-aligned, at the lip). Where the
plan opposes the push on an axis, the plan gives way on that axis, fully once the push on that axis is
firm; motion along the push, and on axes the person does not push, is kept, so a "stop" or a "more" is
obeyed at once and nothing else changes.

Axis by axis, not a projection on the push's direction: removing the plan's component along the whole
push vector subtracts ``(u_plan . u_h / |u_h|^2) u_h``, a multiple of the *entire* push, off-axis parts
included, and that multiple is large when the plan is faster than the push. Measured before this module
(population study 0.2.2, person 41): a "more" push (0.19 rad/s, with 0.04 m/s of incidental sideways
force) against a stop plan (-0.6 rad/s) became 2.3 x the person's sideways motion and swung the lip
0.7 m off the bowl.
"""

from __future__ import annotations

import numpy as np

# A push this fast on an axis is firm on that axis (m/s for the three linear axes, rad/s for the angular):
# 0.05 m/s is 3 N through the admittance's 60 N s/m, 0.1 rad/s is 0.5 N m through its 5 N m s/rad, both
# just above the deadbands (2 N, 0.25 N m), so a deliberate push is firm and a graze is not.
FIRM_TWIST = np.array([0.05, 0.05, 0.05, 0.1, 0.1, 0.1])


def yield_to_push(u_plan: np.ndarray, uh: np.ndarray) -> np.ndarray:
    """The plan's twist with every component that opposes the push scaled by (1 - firmness on that axis).

    Never adds motion: each component keeps its sign and shrinks or stays, |result_i| <= |u_plan_i|."""
    oppose = u_plan * uh < 0.0
    if not oppose.any():
        return u_plan
    firm = np.minimum(1.0, np.abs(uh) / FIRM_TWIST)
    return np.where(oppose, u_plan * (1.0 - firm), u_plan)
