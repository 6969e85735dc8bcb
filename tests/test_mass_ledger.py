"""The world's mass ledger against an independent measure: MuJoCo's wrist force sensor.

The pour's ledger moves material from the cup to the stream, the bowl and the floor (sim/cup.py);
the world sets the contents body's mass in MuJoCo from it. Physics then weighs the cup: at rest, the
wrist F/T reads the weight of what hangs below it. So the force it loses over a pour, divided by g, is
the mass that left the cup, measured by the simulator's dynamics and not by the ledger's bookkeeping.
The scale, once settled, reads the bowl.

Mutations caught: the contents body not updated from the ledger (``_set_contents`` not called in
``World.step``): the F/T drop is 0 g for 150 g poured; material leaving the cup but never landing
(``state._land`` skipped): the bowl + floor fall short of the F/T drop by everything poured."""

from __future__ import annotations

import numpy as np

from control.robot_model import tilt_angle
from scenarios import schema
from scenarios.runner import build
from sim.world import FTParams

G = 9.81


def _tilt_pose(robot, q0: np.ndarray, tilt: float) -> np.ndarray:
    """A joint configuration with the cup tilted by ``tilt`` about its lip (the robot's own QP, kinematics only)."""
    q = q0.copy()
    for _ in range(20000):
        kin = robot.model.kinematics(q)
        if tilt_angle(kin.cup_rot) >= tilt:
            return q
        res = robot.qp.solve(q, kin.jacobian, np.array([0, 0, 0, 0.8, 0, 0.0]), robot.dt, cup_rot=kin.cup_rot)
        q = q + res.dq * robot.dt
    raise AssertionError("tilt not reached")


def _rest_force(world, q: np.ndarray, ticks: int = 1500) -> float:
    """|F| at the wrist averaged over the last 500 of ``ticks`` ticks holding ``q`` (N)."""
    f = []
    for i in range(ticks):
        rd = world.step(q, np.zeros(7))
        if i >= ticks - 500:
            f.append(np.linalg.norm(rd.ft[:3]))
    return float(np.mean(f))


def test_the_wrist_weighs_what_the_ledger_says_left_the_cup():
    # Nobody touches the cup: the wrist weighs only the payload.
    world, robot, _ = build(schema.load(schema.default_scenario_path()).replace("person", model="passive"))
    world.ft = FTParams(bias_n=0.0, noise_n=0.0, noise_nm=0.0)
    world.ft_bias = np.zeros(6)
    world._ft_noise = np.zeros(6)
    home = world.q
    before = _rest_force(world, home)
    tilted = _tilt_pose(robot, home, 1.5)
    for s in np.linspace(0.0, 1.0, 2000):                  # 2 s to the pour pose, hold 4 s, 2 s back
        world.step(home + s * (tilted - home), np.zeros(7))
    for _ in range(4000):
        world.step(tilted, np.zeros(7))
    for s in np.linspace(1.0, 0.0, 2000):
        world.step(home + s * (tilted - home), np.zeros(7))
    after = _rest_force(world, home, 3000)
    pour = world.pour
    left_g = 1000.0 * (pour.initial_kg - pour.cup_kg)
    assert left_g > 20.0                                    # a real pour happened
    assert pour.flight_kg == 0.0                            # everything in flight has landed by now
    np.testing.assert_allclose(1000.0 * (pour.bowl_kg + pour.spill_kg), left_g, atol=1e-6)
    weighed_g = 1000.0 * (before - after) / G
    assert abs(weighed_g - left_g) < 0.5, (weighed_g, left_g)
    scale_g = np.mean([world.step(home, np.zeros(7)).scale_g for _ in range(300)])
    assert abs(scale_g - 1000.0 * pour.bowl_kg) < 0.1
