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

Two exceptions, each a robot config key (the cup's motion under them: the SharedControl stage in
scenarios/command.py). ``hold_against_more`` (``hold_pour_tilt``, off by default): while a tilt-pour pours, a
push that tilts the cup further than the plan's pour tilt is yielded to only within ``PUSH_BAND_RAD`` of it
(only the tilt rate is cancelled, so with the push read about the grip the lip's share of the push stays: a
held push slides the cup ~2 cm down until released; not fixed, off by default). Tilting further is the one
irreversible direction (a stream cannot be taken back), a person reacting to what they saw a moment ago keeps
pushing after the stream has grown (population 0.4.3, person 25: 0.27 rad past the plan, 44 g in 1.4 s for a
10 g gap), and the push has already said what it means: it is read as evidence and the plan moves. "Less" and
"stop" are always yielded to.

``hold_lip_near`` (``hold_lip``, on by default for ours since 0.4.4): a push moves the lip freely within
``LIP_FREE_M`` of its pour point, and the part of it that carries the lip further away is cancelled in
full ``LIP_BAND_M`` beyond that. A real hand's tilt push comes with sideways force (sim.hand); held for
seconds it carried the lip off the bowl faster than the hold twist (0.1 m/s) brings it back, and the
robot, which reads the contents as fill minus scale, cannot see the spill (population 0.4.2 person 33:
98 g; 0.4.4-hold person 51: the whole cup, the person pushing "more" at a bowl that did not fill).
"""

from __future__ import annotations

import math

import numpy as np

# A push this fast on an axis is firm on that axis (m/s for the three linear axes, rad/s for the angular):
# 0.05 m/s is 3 N through the admittance's 60 N s/m, 0.1 rad/s is 0.5 N m through its 5 N m s/rad, both
# just above the deadbands (2 N, 0.25 N m), so a deliberate push is firm and a graze is not.
FIRM_TWIST = np.array([0.05, 0.05, 0.05, 0.1, 0.1, 0.1])
# How far past the plan's pour tilt a push to tilt further still moves the cup (rad), yielded to in full at
# the pour tilt and not at all this far past it. Chosen a priori: 0.05 rad (3 deg) is about a tenth of the
# planner's span of pour tilts (0.45 rad above the onset), a small fraction of a stream's growth from
# trickle to the fastest cap; not fitted to any population or scenario.
PUSH_BAND_RAD = 0.05
TILT = 3                 # the tilt axis's index in a world-aligned twist (rotation about world x)
# How far a push moves the lip from its pour point freely (m), and over how much more the part that carries
# it further away is cancelled. Chosen a priori: free beyond a shake push's swing through the admittance
# (~1.3 cm at 3 Hz) and a tilt push's swing of the lip about the grip (~2 cm), held in full at 5 cm, about
# half the radius of the shipped bowl; not fitted to any population or scenario.
LIP_FREE_M = 0.03
LIP_BAND_M = 0.02


def yield_to_push(u_plan: np.ndarray, uh: np.ndarray) -> np.ndarray:
    """The plan's twist with every component that opposes the push scaled by (1 - firmness on that axis).

    Never adds motion: each component keeps its sign and shrinks or stays, |result_i| <= |u_plan_i|."""
    oppose = u_plan * uh < 0.0
    if not oppose.any():
        return u_plan
    firm = np.minimum(1.0, np.abs(uh) / FIRM_TWIST)
    return np.where(oppose, u_plan * (1.0 - firm), u_plan)


def hold_against_more(uh: np.ndarray, tilt: float, pour_tilt: float | None) -> np.ndarray:
    """The twist that cancels the share of a push to tilt further that lies past the plan's pour tilt:
    0 at or below ``pour_tilt``, -u_h's tilt component from ``PUSH_BAND_RAD`` past it on (the cup holds
    there while the push lasts). Zero when there is no pour tilt (not pouring) or the push tilts back."""
    out = np.zeros(6)
    if pour_tilt is None or not uh[TILT] > 0.0:        # "not >": a NaN push is never held (nor passed on)
        return out
    share = min(1.0, max(0.0, (tilt - pour_tilt) / PUSH_BAND_RAD))
    out[TILT] = -share * uh[TILT]
    return out


def hold_lip_near(uh: np.ndarray, lip_pos: np.ndarray, pour_point: np.ndarray) -> np.ndarray:
    """The twist that cancels the horizontal part of a push that carries the lip away from its pour point,
    by a share from 0 at ``LIP_FREE_M`` to 1 at ``LIP_FREE_M + LIP_BAND_M`` (horizontal distance). Motion
    towards the pour point, around it, vertical and angular motion are left as they are."""
    out = np.zeros(6)
    dx, dy = float(lip_pos[0] - pour_point[0]), float(lip_pos[1] - pour_point[1])   # scalars: it runs every tick
    dist = math.hypot(dx, dy)
    if dist <= LIP_FREE_M:
        return out
    nx, ny = dx / dist, dy / dist
    outward = float(uh[0]) * nx + float(uh[1]) * ny
    if not outward > 0.0:                             # "not >": a NaN push is never held (nor passed on)
        return out
    cancel = min(1.0, (dist - LIP_FREE_M) / LIP_BAND_M) * outward
    out[0], out[1] = -cancel * nx, -cancel * ny
    return out
