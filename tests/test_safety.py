"""Hard limits hold on the MuJoCo joint states under random shoves and absurd planner twists.

The shove is a random wrench up to 100 N / 10 N m at the hand, new every 50 ms. The Panda's wrist joints
have a 12 N m torque limit (URDF effort, enforced by MuJoCo), so such a shove would back-drive joint 6
past its velocity limit whatever the controller commands; the robot's overload reflex
(``control.reflex``) brakes the arm then, as the real arm's collision reflex does.
"""

from __future__ import annotations

import numpy as np

from control.wbqp import QPParams
from planner.api import Plan
from planner.primitives import Shake
from scenarios.runner import build
from scenarios.schema import default_scenario_path, load


class RandomShover:
    """A 'person' who shoves the cup with a random wrench (up to ``force`` N and ``torque`` N m, new every
    50 ms) in bouts of 0.2-1 s separated by 0.6-1.2 s of rest, so the arm is shoved both while braked and
    while it runs again."""

    def __init__(self, rng: np.random.Generator, force: float = 100.0, torque: float = 10.0) -> None:
        self.rng = rng
        self.force, self.torque = force, torque
        self.w = np.zeros(6)
        self.next_t = 0.0
        self.bout_end = 0.0
        self.rest_end = 0.3                    # nobody touches the arm while it learns the sensor bias

    def wrench(self, seen, granular: bool) -> np.ndarray:
        t = seen.t
        if t < self.rest_end:
            return np.zeros(6)
        if t >= self.bout_end:                 # a new bout after the rest
            if t < self.rest_end + 1e-9 or self.bout_end <= self.rest_end:
                self.bout_end = t + self.rng.uniform(0.2, 1.0)
            else:
                self.rest_end = t + self.rng.uniform(0.6, 1.2)
                self.bout_end = self.rest_end
                return np.zeros(6)
        if t >= self.next_t:
            self.next_t = t + 0.05
            f = self.rng.normal(size=3)
            tau = self.rng.normal(size=3)
            self.w = np.concatenate([f / np.linalg.norm(f) * self.rng.uniform(0, self.force),
                                     tau / np.linalg.norm(tau) * self.rng.uniform(0, self.torque)])
        return self.w.copy()

    def target_g(self, t: float) -> float:
        return 150.0


def _run(shove: bool, seconds: float = 5.0, band: bool = True):
    s = load(default_scenario_path()).replace("", duration_s=10.0)
    world, robot, _ = build(s)
    rng = np.random.default_rng(99)
    world.person = RandomShover(rng) if shove else RandomShover(rng, 0.0, 0.0)
    model, qp, dt = robot.model, robot.qp, world.dt
    q_ref, dq_ref, tau, brake = world.q, np.zeros(7), np.zeros(7), False
    prev_dq = world.dq
    out = {"speed": 0.0, "ang": 0.0, "cmd_speed": 0.0, "cmd_ang": 0.0, "acc": np.zeros(7), "sideways": 0.0}
    crazy = np.zeros(6)
    slack = robot.cfg.tracking_band_rad
    for i in range(int(seconds / dt)):
        rd = world.step(q_ref, dq_ref, tau, brake)
        kin = model.kinematics(rd.q)
        wrench = robot.wrench_estimator.estimate(rd.ft, kin.cup_rot, kin.sensor_pos, kin.lip_pos, robot.payload(),
                                                 np.zeros(3))
        brake = robot.reflex.update(kin.jacobian, wrench)
        uh = np.zeros(6) if brake else robot.admittance.step(wrench)
        if i % 200 == 0:                       # the "planner" asks for 10x the speed limits
            crazy = rng.normal(size=6)
            crazy[:3] *= 2.5 / np.linalg.norm(crazy[:3])
            crazy[3:] *= 10.0 / np.linalg.norm(crazy[3:])
        leans = qp.band_limit.leans(kin.cup_rot)                 # from the MuJoCo state
        out["sideways"] = max(out["sideways"], float(np.abs(np.arcsin(leans)).max()))
        if brake:                              # the reflex holds the arm on its brakes
            qp.reset()
            res = qp.solve(rd.q, kin.jacobian, np.zeros(6), dt)   # (only for the finiteness check below)
            q_ref, dq_ref, tau = rd.q, np.zeros(7), np.zeros(7)
        else:
            res = qp.solve(rd.q, kin.jacobian, crazy + uh, dt, cup_rot=kin.cup_rot if band else None)
            q_ref = np.clip(q_ref + res.dq * dt, rd.q - slack, rd.q + slack)
            tau = model.feedforward_torque(rd.q, (res.dq - dq_ref) / dt)
            dq_ref = res.dq
        # Joint limits checked on what MuJoCo reports, not on the commands.
        assert np.all(rd.q >= model.q_min) and np.all(rd.q <= model.q_max), f"position limit at t={rd.t:.3f}"
        assert np.all(np.abs(rd.dq) <= model.dq_max), f"velocity limit at t={rd.t:.3f}: {rd.dq}"
        out["acc"] = np.maximum(out["acc"], np.abs(rd.dq - prev_dq) / dt)
        prev_dq = rd.dq
        v, vc = kin.jacobian @ rd.dq, kin.jacobian @ res.dq
        out["speed"] = max(out["speed"], float(np.linalg.norm(v[:3])))
        out["ang"] = max(out["ang"], float(np.linalg.norm(v[3:])))
        out["cmd_speed"] = max(out["cmd_speed"], float(np.linalg.norm(vc[:3])))
        out["cmd_ang"] = max(out["cmd_ang"], float(np.linalg.norm(vc[3:])))
        assert np.all(np.isfinite(res.dq))
    return out, robot


def test_planner_asking_10x_never_moves_the_hand_too_fast():
    out, robot = _run(shove=False)
    assert out["speed"] <= 0.25, out["speed"]
    assert out["ang"] <= 1.0, out["ang"]
    assert np.all(out["acc"] <= robot.model.ddq_max), out["acc"] / robot.model.ddq_max


def test_joint_limits_hold_under_random_100n_shoves_and_10x_twists():
    """10 s, 100 N / 10 N m bouts: joint positions and velocities stay inside their limits on the MuJoCo
    states (asserted every tick in _run) because the overload reflex brakes the arm. What no controller
    can prevent: in the 1-2 ms before the brakes bite, a 100 N shove on ~1 kg of hand and cup moves the
    hand at up to ~0.34 m/s and the joints accelerate beyond their limits; so hand speed and acceleration
    are asserted on the commands here, and on the MuJoCo states in the shove-free test above."""
    out, robot = _run(shove=True, seconds=10.0)
    assert robot.reflex.triggers >= 3
    assert out["cmd_speed"] <= 0.25 + 1e-9 and out["cmd_ang"] <= 1.0 + 1e-9
    # When a shove leaves no command inside every limit, the safe brake is sent (counted, finite).
    assert robot.qp.stats.fallbacks < 0.05 * robot.qp.stats.solves


def _lean_under_sideways_twist(band: bool) -> float:
    """Largest sideways lean (MuJoCo state) while the 'planner' asks to roll and yaw the cup for 2 s."""
    world, robot, _ = build(load(default_scenario_path()))
    qp, model, dt = robot.qp, robot.model, world.dt
    q_ref, dq_ref, tau = world.q, np.zeros(7), np.zeros(7)
    worst = 0.0
    for _ in range(2000):
        rd = world.step(q_ref, dq_ref, tau)
        kin = model.kinematics(rd.q)
        res = qp.solve(rd.q, kin.jacobian, np.array([0, 0, 0, 0, 0.8, 0.3]), dt, cup_rot=kin.cup_rot if band else None)
        q_ref = np.clip(q_ref + res.dq * dt, rd.q - 0.003, rd.q + 0.003)
        tau = model.feedforward_torque(rd.q, (res.dq - dq_ref) / dt)
        dq_ref = res.dq
        worst = max(worst, float(np.abs(np.arcsin(qp.band_limit.leans(kin.cup_rot))).max()))
    return worst


def test_pour_plane_band_holds_on_mujoco_states():
    band = QPParams().orientation_band_rad
    assert _lean_under_sideways_twist(band=False) > 3 * band       # without the limit the cup leans over
    assert _lean_under_sideways_twist(band=True) <= band + 1e-3


def test_band_holds_under_shoves_within_servo_compliance():
    out, _ = _run(shove=True)
    assert out["sideways"] <= QPParams().orientation_band_rad + 0.02


class _Puller:
    """A person who pushes the hand with one constant wrench (after the bias is learnt)."""

    mode = "none"

    def __init__(self, wrench) -> None:
        self.w = np.asarray(wrench, float)

    def wrench(self, seen, granular: bool) -> np.ndarray:
        return self.w.copy() if seen.t > 0.3 else np.zeros(6)

    def target_g(self, t: float) -> float:
        return 150.0

    def new_pour(self) -> None:
        pass


def _margins_under_a_sustained_push(wrench, seconds: float, widen: float = 0.0) -> np.ndarray:
    """Smallest distance of each joint to its URDF limit on the MuJoCo states, through the robot's own tick
    (yield, slew, hold, QP, q_ref), while a person pushes with ``wrench``; ``widen`` moves the QP's
    position limit outwards by that many rad (the mutation: no position limit)."""
    s = load(default_scenario_path()).replace("", duration_s=seconds + 1).replace("robot", policy="admittance_only")
    world, robot, _ = build(s)
    world.person = _Puller(wrench)
    pos = robot.qp.joint_limits[1]
    pos.lo_q -= widen                 # in place: the compiled tick reads the same arrays
    pos.hi_q += widen
    q_ref, dq_ref, tau, brake = world.q, np.zeros(7), np.zeros(7), False
    margin = np.full(7, np.inf)
    for _ in range(int(seconds / world.dt)):
        rd = world.step(q_ref, dq_ref, tau, brake)
        info = robot.tick(rd.t, rd.q, rd.dq, rd.ft, rd.scale_g)
        q_ref, dq_ref, tau, brake = robot.q_ref, info.dq_cmd, info.tau_ff, info.brake
        margin = np.minimum(margin, np.minimum(rd.q - robot.model.q_min, robot.model.q_max - rd.q))
    return margin


def test_a_sustained_push_drives_joints_into_their_position_limits_and_no_further():
    """25 N down for 6 s straightens the elbow (joint 4) into its limit and 25 N towards the base folds
    joint 2 into its own: both reach the limit's inner line (margin <= 0.035 rad) and stay inside the URDF
    range on the MuJoCo states. Mutations caught: with the QP's position limit widened by 1000 rad, joints 2
    and 6 go 3-6 mrad past theirs (the arm folds another way); without the q_ref clamp in RobotStack.tick
    (q_ref dragged along by the push) joint 4 went 0.18 mrad past."""
    down = _margins_under_a_sustained_push([0, 0, -25.0, 0, 0, 0], 6.0)
    assert down[3] <= 0.035 and np.all(down >= 0.0), down
    back = _margins_under_a_sustained_push([-25.0, 0, 0, 0, 0, 0], 6.0)
    assert back[1] <= 0.035 and np.all(back >= 0.0), back
    unlimited = _margins_under_a_sustained_push([0, 0, -25.0, 0, 0, 0], 6.0, widen=1000.0)
    assert unlimited.min() < -0.002, unlimited


def _largest(world, robot, seconds: float, measure) -> float:
    """Step world and robot together for ``seconds``; the largest ``measure(reading)`` on the MuJoCo states."""
    q_ref, dq_ref, tau, brake = world.q, np.zeros(7), np.zeros(7), False
    largest = 0.0
    for _ in range(int(seconds / world.dt)):
        rd = world.step(q_ref, dq_ref, tau, brake)
        info = robot.tick(rd.t, rd.q, rd.dq, rd.ft, rd.scale_g)
        q_ref, dq_ref, tau, brake = robot.q_ref, info.dq_cmd, info.tau_ff, info.brake
        largest = max(largest, float(measure(rd)))
    return largest


def _fastest_lip(world, robot, seconds: float) -> float:
    """The largest lip speed on the MuJoCo states while world and robot step together for ``seconds``."""
    return _largest(world, robot, seconds, lambda rd: np.linalg.norm(rd.lip_vel))


def _hand_speed_under_a_pull(wrench, seconds: float, guard: bool = True) -> float:
    """Largest lip speed on the MuJoCo states (the world's own lip velocity) through the robot's tick while
    a person pulls with ``wrench``; ``guard=False`` is the mutation: the speed guard passes the QP's
    command through unchanged."""
    s = load(default_scenario_path()).replace("", duration_s=seconds + 1).replace("robot", policy="admittance_only")
    world, robot, _ = build(s)
    world.person = _Puller(wrench)
    if not guard:
        robot.speed_guard.limit = lambda dq, *_: dq
        robot.speed_guard.target = lambda twist, give: twist
    return _fastest_lip(world, robot, seconds)


def test_a_hard_pull_never_carries_the_hand_past_the_speed_limit():
    """A 42 N pull (under the overload reflex's threshold at first) drives the admittance to its speed cap;
    the servo's compliance adds ~0.05 m/s the QP's command does not contain. On the MuJoCo states the lip
    stays under 0.25 m/s. Mutation caught: without the speed guard (control/speed_guard.py) the same pull
    moves the lip at 0.257 m/s."""
    assert _hand_speed_under_a_pull([0, -42.0, 0, 0, 0, 0], 1.2) <= 0.25
    assert _hand_speed_under_a_pull([0, -42.0, 0, 0, 0, 0], 1.2, guard=False) > 0.25


def _hand_speed_shaking_under_a_pull(wrench, seconds: float, shape_target: bool = True) -> float:
    """Largest lip speed on the MuJoCo states while the robot shakes (5 Hz, 8 mm: the shake's peak asks
    for about the QP's speed cap) and a person pushes along the shake with ``wrench``.
    ``shape_target=False`` is the mutation: the QP tracks the full twist and only the guard after it
    slows the command (the 0.3.4 robot)."""
    s = load(default_scenario_path()).replace("", duration_s=seconds + 1).replace("robot", policy="admittance_only")
    world, robot, _ = build(s)
    world.person = _Puller(wrench)
    robot.plan = Plan(Shake(5.0, 0.008, seconds), 0.4, 0.0, float("nan"))
    if not shape_target:
        robot.speed_guard.target = lambda twist, give: twist
    return _fastest_lip(world, robot, seconds)


def test_a_push_along_a_shaking_hand_stays_under_the_speed_limit():
    """The fuzz study's commonest excess (0.3.4: 41 of 1000 runs above 0.25 m/s, most on a shake or at
    the admittance's cap): the hand moves at the QP's speed cap while a person pushes along the motion
    (50 N sideways on a 5 Hz shake). Slowing only the QP's answer is not enough: the acceleration box lets
    the guard take one step off per tick and the QP, still tracking the full twist, puts it back the next.
    The robot therefore also shapes the QP's target by the give. Mutation caught: the target unshaped lets
    the lip reach 0.267 m/s (0.229 with it)."""
    assert _hand_speed_shaking_under_a_pull([0, -50.0, 0, 0, 0, 0], 2.0) <= 0.25
    assert _hand_speed_shaking_under_a_pull([0, -50.0, 0, 0, 0, 0], 2.0, shape_target=False) > 0.25


def _yield_to_a_steady_push(steady_share: float, seconds: float = 3.0) -> tuple[float, float, float]:
    """Braked seconds, joint-space distance moved (rad) and the largest joint speed share on the MuJoCo states
    while a person twists the cup back with a steady 7 N m (0.59 of a wrist joint's limit at the start pose:
    over the reflex's trigger, within what the motors hold)."""
    from control.reflex import ReflexParams

    s = load(default_scenario_path()).replace("", duration_s=seconds + 1).replace("robot", policy="admittance_only")
    world, robot, _ = build(s)
    world.person = _Puller([0, 0, 0, -7.0, 0, 0])
    robot.reflex.p = ReflexParams(steady_share=steady_share)
    q0 = world.q.copy()
    fastest = _largest(world, robot, seconds, lambda rd: np.max(np.abs(rd.dq) / robot.model.dq_max))
    return robot.reflex.braked_ticks * world.dt, float(np.linalg.norm(world.q - q0)), fastest


def test_a_steady_push_over_the_reflex_trigger_is_yielded_to_within_the_joint_limits():
    """The population's braked deadlocks (0.4.1: a person's 25-30 N stop push at an extended pose tripped the
    reflex and, the arm not yielding, went on for 20-60 s): a steady 7 N m twist is braked for the 0.5 s hold,
    then the admittance follows it (the cup turns back, > 1 rad in joint space in 3 s) with every joint under
    its speed limit on the MuJoCo states. Mutation caught: no steady release (steady_share = 0) keeps the arm
    braked for the whole 2.7 s of the push and it moves 0.12 rad (the brakes' creep)."""
    braked_s, moved, fastest = _yield_to_a_steady_push(0.75)
    assert 0.45 <= braked_s <= 0.55 and moved > 1.0 and fastest <= 1.0, (braked_s, moved, fastest)
    braked_s, moved, _ = _yield_to_a_steady_push(0.0)
    assert braked_s > 2.5 and moved < 0.3, (braked_s, moved)
