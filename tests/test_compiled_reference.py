"""The reference twist's one compiled call (scenarios/compiled_reference.py) and its log3 twin
(control.compiled_stages.rotation_log) against their readable definitions, bit for bit: Pinocchio's log3 and
``SharedControl.step(plan.twist(...))``."""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest

from control import compiled_stages
from scenarios.command import HoldGains, SharedControl
from tests.test_compiled_primitives import _plans, _ticks
from tests.test_compiled_stages import _kin, _pose, exact_here, same_bits


def _rotations(rng: np.random.Generator, n: int):
    """Rotations the hold's error can be handed and beyond: arbitrary, within 1e-12-1e-1 rad of the identity
    and of a half turn (inside Pinocchio's near-pi branch, ~3.5e-3 rad, and outside it), exact half turns
    about each axis, the identity, off orthonormal by 1e-9 (a product of rotations is), in C, Fortran and
    strided layout."""
    for k in range(n):
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        kind = k % 6
        angle = [rng.uniform(0.0, math.pi), 10.0 ** rng.uniform(-12, -1), math.pi - 10.0 ** rng.uniform(-12, -1),
                 math.pi - 10.0 ** rng.uniform(-4, -2), math.pi, 0.0][kind]
        if kind == 4:
            axis = np.eye(3)[k % 3]
        rot = pin.exp3(axis * angle)
        if k % 4 == 0:
            rot = rot + rng.normal(size=(3, 3)) * 1e-9
        layout = k % 3
        if layout == 1:
            rot = np.asfortranarray(rot)
        elif layout == 2:
            wide = np.zeros((4, 4))
            wide[:3, :3] = rot
            rot = wide[:3, :3]
        yield rot


def test_the_log3_twin_is_pinocchios_bit_for_bit():
    """Catches (each tried once): the trace summed left to right (1 ULP apart on ~10 % of rotations); the
    renormalisation skipped; the near-pi axis read off the first column always; the expansion near the
    identity dropped (theta / sin(theta) at theta = 0 is NaN)."""
    rng = np.random.default_rng(26)
    out = np.empty(3)
    for k, rot in enumerate(_rotations(rng, 6000)):
        compiled_stages.rotation_log(rot, out)
        ref = pin.log3(rot)
        assert ref.tobytes() == out.tobytes(), (k, rot, ref, out)
    bad = np.eye(3)
    bad[1, 1] = np.nan
    compiled_stages.rotation_log(bad, out)
    assert np.all(np.isnan(out)) == np.all(np.isnan(pin.log3(bad)))


def test_the_log3_probe_refuses_a_twin_that_rounds_otherwise(monkeypatch):
    """The probe is what keeps the fused call off where the twin is not Pinocchio's: a twin one ULP off on
    some rotations only (the near-identity ones) makes it False; the real twin makes it True."""
    def one_ulp_off(rot, out):
        out[:] = pin.log3(rot)
        if np.linalg.norm(out) < 0.1:
            out[:] = np.nextafter(out, np.inf)

    monkeypatch.setattr(compiled_stages, "rotation_log", one_ulp_off)
    monkeypatch.setattr(compiled_stages, "_LOG3_AGREES", None)
    assert compiled_stages.log3_agrees_with_pinocchio() is False
    monkeypatch.undo()
    monkeypatch.setattr(compiled_stages, "_LOG3_AGREES", None)
    assert compiled_stages.log3_agrees_with_pinocchio() is True


@exact_here
@pytest.mark.parametrize("hold_lip", [False, True])
def test_step_plan_is_step_of_the_plans_twist_bit_for_bit(hold_lip):
    """The fused call against the readable path (the plan's twist in Python, SharedControl.step in Python),
    over plans of every kind, the tick's times, tilts and contents, pushes and lip poses inside and beyond the
    lip's free zone; plans switched every few ticks as the tick swaps them in. Catches: the plan's time taken
    as the primitive's own (t0 not subtracted); the cached packing kept across a plan swap; the rotation
    error's first component not zeroed (the hold leaves the tilt free)."""
    rng = np.random.default_rng(1224)
    gains = HoldGains(lin=2.0, rot=2.0, speed_max=0.1, slew_lin=2.0, slew_rot=4.0)
    home = _pose(rng)
    fast = SharedControl(gains, home[:3, 3].copy(), home[:3, :3].copy(), 0.001, compiled=True)
    slow = SharedControl(gains, home[:3, 3].copy(), home[:3, :3].copy(), 0.001, compiled=False)
    assert fast.fused and not slow.fused
    ticks = 0
    for plan in _plans(rng)[:120]:
        for t, tilt, cup_kg in _ticks(rng, plan, 12):
            h = home.copy()
            h[:3, 3] += rng.normal(size=3) * (0.06 if ticks % 2 else 0.01)
            h[:3, :3] = pin.exp3(rng.normal(size=3) * 0.3) @ h[:3, :3]
            kin = _kin(h)
            uh = rng.normal(size=6) * 0.1 if ticks % 3 else np.zeros(6)
            a = fast.step_plan(plan, t, cup_kg, uh, kin, tilt, None, hold_lip).copy()
            b = slow.step_plan(plan, t, cup_kg, uh, kin, tilt, None, hold_lip).copy()
            assert same_bits(a, b), (ticks, plan.primitive, t, tilt, cup_kg)
            ticks += 1
    assert ticks == 120 * 12 and fast._packed[1] is not None


@exact_here
def test_a_pour_tilt_hold_or_an_uncovered_plan_takes_the_readable_path(monkeypatch):
    """With a pour tilt to hold against (hold_pour_tilt) or a plan the twin does not cover, step_plan does
    what step does with the plan's Python twist (the fused call is never made)."""
    import scenarios.command as command

    monkeypatch.setattr(command, "reference_tick", lambda *a: pytest.fail("the fused call was made"))
    rng = np.random.default_rng(5)
    gains = HoldGains(lin=2.0, rot=2.0, speed_max=0.1, slew_lin=2.0, slew_rot=4.0)
    home = _pose(rng)
    fast = SharedControl(gains, home[:3, 3].copy(), home[:3, :3].copy(), 0.001, compiled=True)
    slow = SharedControl(gains, home[:3, 3].copy(), home[:3, :3].copy(), 0.001, compiled=False)
    plan = _plans(rng)[0]
    kin, uh = _kin(home), np.full(6, 0.05)
    for k in range(50):
        a = fast.step_plan(plan, plan.t0 + 0.01 * k, 0.2, uh, kin, 0.8, 0.9, True).copy()
        b = slow.step(plan.twist(plan.t0 + 0.01 * k, 0.8, 0.2), uh, kin, 0.8, 0.9, True).copy()
        assert same_bits(a, b)
    monkeypatch.setattr(command, "pack_plan", lambda plan: None)
    fast._packed = (None, None, None, None)
    a = fast.step_plan(plan, plan.t0, 0.2, uh, kin, 0.8, None, True)
    assert same_bits(a, slow.step(plan.twist(plan.t0, 0.8, 0.2), uh, kin, 0.8, None, True))
