"""`pour view` driven headless: a stand-in display drags the cup the way MuJoCo's viewer does (a selected
body, a reference point, ``mjv_applyPerturbForce``), and the robot treats the drag as a person's push."""

from __future__ import annotations

import argparse
import json

import mujoco
import numpy as np
import pytest

from scenarios.cli import _view, main
from scenarios.schema import default_scenario_path, load
from scenarios.trace import PUSH_CODES, read_csv
from scenarios.viewer import MousePush, read_mouse

DRAG = (8.5, 9.5)           # s: the user pulls the cup up (a "stop") once ~100 g are in the bowl


class ScriptedDisplay:
    """Stands in for mujoco.viewer's handle: on each sync, while the script says so, the cup is selected and
    its reference point is held 0.25 m above the grabbed point (a Ctrl + right drag upwards)."""

    def __init__(self, model, data, close_at_s: float | None = None) -> None:
        self.model, self.data = model, data
        self.perturb = mujoco.MjvPerturb()
        self.user_scn = mujoco.MjvScene(model, maxgeom=50)
        self.texts, self.syncs, self.closed = [], 0, False
        self.close_at_s = close_at_s
        self.cup = model.body("cup").id

    def is_running(self) -> bool:
        return self.close_at_s is None or self.data.time < self.close_at_s

    def sync(self) -> None:
        self.syncs += 1
        p = self.perturb
        if DRAG[0] <= self.data.time < DRAG[1]:
            if not p.active:
                p.select = self.cup
                p.localpos[:] = 0.0
                scn = mujoco.MjvScene(self.model, maxgeom=1000)        # the viewer's own scene, camera set
                mujoco.mjv_updateScene(self.model, self.data, mujoco.MjvOption(), None, mujoco.MjvCamera(),
                                       int(mujoco.mjtCatBit.mjCAT_ALL), scn)
                mujoco.mjv_initPerturb(self.model, self.data, scn, p)  # as the viewer does on a click
                p.active = int(mujoco.mjtPertBit.mjPERT_TRANSLATE)
            up = np.array([0.0, 0.0, 0.25])      # the dragged point (the body origin: localpos 0) held above it
            p.refpos[:] = self.data.xipos[self.cup] + up
            p.refselpos[:] = self.data.xpos[self.cup] + up
        else:
            p.active, p.select = 0, 0

    def set_texts(self, texts) -> None:
        self.texts.append(texts)

    def close(self) -> None:
        self.closed = True


def _args(tmp_path, person="mouse"):
    return argparse.Namespace(out=str(tmp_path / "view"), person=person, fast=True, quiet=True)


@pytest.fixture(scope="module")
def scenario():
    return load(default_scenario_path()).replace("", duration_s=11.0)


def test_a_mouse_drag_is_a_push_the_robot_yields_to_and_learns_from(scenario, tmp_path):
    displays = []

    def factory(model, data):
        displays.append(ScriptedDisplay(model, data))
        return displays[0]

    assert _view(scenario, _args(tmp_path), factory) == 0
    d = displays[0]
    assert d.closed and d.syncs > 11.0 * 1000 / 16 * 0.9 and len(d.texts) == d.syncs
    out = tmp_path / "view"
    assert {"summary.json", "scenario.toml", "trace.csv"} <= {p.name for p in out.iterdir()}
    summary = json.loads((out / "summary.json").read_text())
    tr = read_csv(out / "trace.csv")
    t = tr["t"]
    during = (t >= DRAG[0] + 0.2) & (t < DRAG[1])
    before = (t >= 1.0) & (t < DRAG[0])
    # The drag is what the world applies to the cup (the simulated person is silent: nothing before it).
    assert np.all(tr["person_fz"][before] == 0.0)
    assert np.median(tr["person_fz"][during]) > 5.0
    # The robot yields: its admittance twist follows the pull upwards.
    assert np.median(tr["uh_vz"][during]) > 0.02
    # The push is read and learnt from: a stop during the drag, and the belief's band moved.
    read = tr["push_class"][(t >= DRAG[0]) & (t < DRAG[1] + 0.5)]
    assert PUSH_CODES["stop"] in set(read.astype(int)), set(read.astype(int))
    assert summary["belief"]["updates"] >= 1
    band_before = tr["belief_p95_g"][before][-1] - tr["belief_p05_g"][before][-1]
    band_after = tr["belief_p95_g"][-1] - tr["belief_p05_g"][-1]
    assert band_after < 0.5 * band_before, (band_before, band_after)
    # What the user is shown: the read push and the mouse's force while dragging, the material drawn.
    last_left, last_right = d.texts[-1][2], d.texts[-1][3]
    assert "last push" in last_left and last_right.splitlines()[3].startswith("stop")
    forces = [float(t[3].splitlines()[4].split()[0]) for t in d.texts]
    assert max(forces) > 5.0 and forces[-1] == 0.0
    assert d.user_scn.ngeom >= 2                       # bowl contents, cup contents (the stream when it runs)


def test_closing_the_window_ends_the_run_and_writes_it(scenario, tmp_path):
    assert _view(scenario, _args(tmp_path), lambda m, d: ScriptedDisplay(m, d, close_at_s=2.0)) == 0
    tr = read_csv(tmp_path / "view" / "trace.csv")
    assert 1.9 < tr["t"][-1] < 2.1


def test_the_live_run_is_paced_to_the_wall_clock(scenario, tmp_path):
    """Without --fast, 1.5 s of simulation take at least 1.5 s of wall time (the sim never runs ahead)."""
    import time

    args = argparse.Namespace(out=str(tmp_path / "paced"), person="sim", fast=False, quiet=True)
    t0 = time.perf_counter()
    assert _view(scenario, args, lambda m, d: ScriptedDisplay(m, d, close_at_s=1.5)) == 0
    assert time.perf_counter() - t0 >= 1.5


def test_ctrl_c_ends_the_run_and_keeps_it(scenario, tmp_path):
    """SIGINT during a live run ends it like closing the window: the run so far is written."""
    import os
    import signal

    class Interrupting(ScriptedDisplay):
        def sync(self) -> None:
            super().sync()
            if self.syncs == 60:                   # ~1 s in
                os.kill(os.getpid(), signal.SIGINT)

    # The handler the viewer must restore is whatever was there before: set it here, since a pytest-xdist
    # worker may run with SIGINT ignored (found when the suite ran on two workers in a clean clone).
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        assert _view(scenario, _args(tmp_path), lambda m, d: Interrupting(m, d)) == 0
        tr = read_csv(tmp_path / "view" / "trace.csv")
        assert 0.9 < tr["t"][-1] < 1.1
        assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
    finally:
        signal.signal(signal.SIGINT, previous)


def test_the_mouse_reads_zero_unless_the_cup_is_dragged():
    """read_mouse against MuJoCo's own perturbation force: the cup's xfrc_applied when the cup is dragged,
    zero for a drag on the arm (the wrist sensor does not see it) and when nothing is dragged."""
    from scenarios.runner import build

    world, _, _ = build(load(default_scenario_path()))
    m, d = world.model, world.data
    disp = ScriptedDisplay(m, d)
    d.time = DRAG[0]
    disp.sync()
    w = read_mouse(m, d, disp.perturb, disp.cup)
    ref = np.zeros_like(d.xfrc_applied)
    d.xfrc_applied[:] = 0.0
    mujoco.mjv_applyPerturbForce(m, d, disp.perturb)
    assert np.allclose(w, d.xfrc_applied[disp.cup]) and w[2] > 5.0
    disp.perturb.select = m.body("panda_link5").id
    assert np.all(read_mouse(m, d, disp.perturb, disp.cup) == 0.0)
    disp.perturb.active = 0
    assert np.all(read_mouse(m, d, disp.perturb, disp.cup) == 0.0) and np.all(d.xfrc_applied == ref)


def test_mouse_push_modes():
    class Sim:
        def wrench(self, seen, granular):
            return np.ones(6)

        def target_g(self, t):
            return 120.0

    p = MousePush(Sim(), "both")
    p.mouse = np.full(6, 2.0)
    assert np.all(p.wrench(None, True) == 3.0)
    p.kind = "mouse"
    assert np.all(p.wrench(None, True) == 2.0)
    p.kind = "sim"
    assert np.all(p.wrench(None, True) == 1.0) and p.target_g(0.0) == 120.0


def test_view_without_a_display_is_one_line_exit_2(monkeypatch, capsys):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    assert main(["view"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "display" in err, err
    import ctypes.util

    if ctypes.util.find_library("X11") is None:    # pragma: no cover - the check needs libX11
        pytest.skip("no libX11 here to check a display with")
    monkeypatch.setenv("DISPLAY", ":93")           # set, but no X server there
    assert main(["view"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "DISPLAY=:93" in err, err
