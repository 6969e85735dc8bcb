"""The tick's reference twist as one compiled call (numba): the plan's twist, then shared control.

``SharedControl.step_plan`` without the pour-tilt hold: ``Plan.twist`` (the twin
``planner.compiled_primitives.plan_twist`` on the plan packed once), the hold's rotation error (the twins
``control.compiled_stages.hold_rotation`` and ``rotation_log``, Pinocchio's log3 step by step) and the yield,
hold and slew (``shared_step``): the same operations in the same order as the readable path, equal to it bit
for bit (tests/test_compiled_reference.py). In Python and three smaller calls they were ~20 us of the tick's
flow (a timer between RobotStack.tick's lines, session 26: plan glue, twist and shared control).

It spans two rooms (planner's primitives, control's shared step), so it lives here and its disk cache is
stamped with both files (scenarios.numba_cache).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from control import compiled_stages
from control.compiled_stages import hold_rotation, rotation_log, shared_step
from planner import compiled_primitives
from planner.compiled_primitives import plan_twist
from scenarios.numba_cache import cached_with


def _reference_tick(plan, onset_fill, onset_tilt, t, tilt, cup_kg, uh, lip_pos, cup_rot, home_lip, home_rot,
                    lin_gain, rot_gain, speed_max, firm_twist, hold_lip, lip_free, lip_band, step, ur) -> None:
    """u_r into ``ur`` (6,; the last tick's u_r on entry): the packed ``plan``'s twist at ``t``, yielded to the
    push ``uh``, plus the hold twist, [plus the lip's hold,] slew-limited by ``step``."""
    twist = np.empty(6)
    plan_twist(plan, onset_fill, onset_tilt, t, tilt, cup_kg, twist)
    rot = np.empty((3, 3))
    hold_rotation(tilt, home_rot, cup_rot, rot)
    err = np.empty(3)
    rotation_log(rot, err)
    shared_step(twist, uh, lip_pos, home_lip, err, lin_gain, rot_gain, speed_max, firm_twist, hold_lip, lip_free,
                lip_band, step, ur)


reference_tick = cached_with(njit(error_model="numpy")(_reference_tick), compiled_stages, compiled_primitives)
