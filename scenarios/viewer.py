"""`pour view`: the run in MuJoCo's passive viewer, paced to the wall clock, with the mouse as the person.

Drag the cup with the mouse (double-click it to select, then Ctrl + right drag to pull it, Ctrl + left drag
to turn it): MuJoCo's perturbation force is the person's push. It reaches the cup where the simulated
person's does (``data.xfrc_applied`` of the cup body), so the wrist F/T sensor measures it, the admittance
yields to it, the classifier reads it and the belief learns from it, exactly as from the simulated person.
The hidden target comes from the scenario or ``--target`` and is shown only when the run ends; closing the
window ends the run, which is written like ``pour run``'s (summary.json, scenario.toml, trace.csv, plots).

The display is anything with ``is_running()``, ``sync()``, ``close()``, a ``perturb`` (mjvPerturb), a
``user_scn`` (mjvScene) and ``set_texts()``: MuJoCo's viewer handle, or a stand-in (the headless test).
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass, field
from typing import Callable

import mujoco
import numpy as np

from scenarios.runner import EpisodeHooks, EpisodeResult, run_episode
from scenarios.scene_art import PourArt, add_pour_geoms

PERSON_MODES = ("mouse", "sim", "both")
SYNC_EVERY_TICKS = 16          # ~60 Hz of display and mouse reading for the 1 kHz loop
# The drag's spring (MuJoCo's vis.map.stiffness, default 100): force = stiffness x selected mass x drag
# distance. At 100 a 3 cm drag of the cup already trips the overload reflex (~120 N at 30 cm, measured);
# at 20 a push of 5-30 N takes a drag of 5-30 cm, which a hand on a mouse can hold. Drawing and input
# only: no run without the viewer reads it.
MOUSE_STIFFNESS = 20.0


class NoDisplayError(RuntimeError):
    """No screen to open a window on (one line for the CLI)."""


def require_display() -> None:
    """Raise NoDisplayError unless an X11 or Wayland display is there to draw on. An X display that is set
    but does not answer is caught here too (GLFW would end the process with a C++ error instead)."""
    if os.environ.get("WAYLAND_DISPLAY"):
        return
    display = os.environ.get("DISPLAY")
    if not display:
        raise NoDisplayError("pour view needs a display (DISPLAY is not set): on a headless machine use "
                             "`pour render RUN_DIR` for a video, or run under xvfb-run")
    if not _x_display_answers():
        raise NoDisplayError(f"pour view cannot open the display DISPLAY={display} (no X server answers there)")


def _x_display_answers() -> bool:
    import ctypes
    import ctypes.util

    name = ctypes.util.find_library("X11")
    if name is None:
        return True                    # cannot check without libX11: let the viewer try
    xlib = ctypes.CDLL(name)
    xlib.XOpenDisplay.restype = ctypes.c_void_p
    xlib.XOpenDisplay.argtypes = [ctypes.c_char_p]
    xlib.XCloseDisplay.argtypes = [ctypes.c_void_p]
    handle = xlib.XOpenDisplay(None)
    if not handle:
        return False
    xlib.XCloseDisplay(handle)
    return True


class MousePush:
    """The world's person for a live session: the mouse's drag on the cup, plus (``both``) the simulated
    person's own push; ``sim`` shows the simulated person alone (drags are ignored)."""

    def __init__(self, simulated, mode: str) -> None:
        if mode not in PERSON_MODES:
            raise ValueError(f"--person {mode!r} (allowed: {', '.join(PERSON_MODES)})")
        self.simulated, self.kind = simulated, mode
        self.mouse = np.zeros(6)

    def wrench(self, seen, granular: bool) -> np.ndarray:
        sim = self.simulated.wrench(seen, granular)    # always asked: its timing and state stay the person's
        if self.kind == "sim":
            return sim
        return self.mouse.copy() if self.kind == "mouse" else self.mouse + sim

    def target_g(self, t: float) -> float:
        return self.simulated.target_g(t)


def read_mouse(model: mujoco.MjModel, data: mujoco.MjData, perturb: mujoco.MjvPerturb, cup_body: int) -> np.ndarray:
    """The mouse's wrench on the cup (world frame, at the cup body's centre of mass), computed the way the
    viewer applies it (``mjv_applyPerturbForce``); zero unless the cup is selected and being dragged. Every
    body's ``xfrc_applied`` is cleared first, so a drag on another body (the arm) lasts only while held."""
    data.xfrc_applied[:] = 0.0
    if perturb.select > 0 and perturb.active:
        mujoco.mjv_applyPerturbForce(model, data, perturb)
    wrench = data.xfrc_applied[cup_body].copy()
    return wrench if perturb.select == cup_body else np.zeros(6)


@dataclass
class LiveSession:
    """The hooks a live run is driven by: pacing, display sync, the mouse, the overlay."""

    display_factory: Callable[[mujoco.MjModel, mujoco.MjData], object]
    person_mode: str = "mouse"
    realtime: bool = True
    display: object = None
    person: MousePush | None = None
    art: PourArt | None = None
    pushes: int = 0
    last_push: str = "-"
    wall0: float = field(default_factory=time.perf_counter)
    t0: float = 0.0
    interrupted: bool = False          # Ctrl-C: end the run like a closed window (it is still written)

    def on_build(self, world, robot, person) -> None:
        self.person = MousePush(world.person, self.person_mode)
        world.person = self.person
        self.cup = world.model.body("cup").id
        self.lip_site, self.center_site = world.model.site("cup_lip").id, world.model.site("cup_center").id
        world.model.vis.map.stiffness = MOUSE_STIFFNESS
        self.art = PourArt.for_scene(world.material.name, world.layout, world.bowl_center,
                                     world.material.density_kg_m3)
        self.display = self.display_factory(world.model, world.data)
        self.wall0, self.t0 = time.perf_counter(), world.t

    def on_tick(self, world, robot, rd, info) -> bool:
        if info.pushing_action is not None:
            self.pushes += 1
            self.last_push = info.pushing_action
        if world.tick % SYNC_EVERY_TICKS:
            return True
        if self.interrupted or not self.display.is_running():
            return False
        if self.realtime:                                   # sim time never runs ahead of the wall clock
            ahead = (world.t - self.t0) - (time.perf_counter() - self.wall0)
            if ahead > 0:
                time.sleep(ahead)
        self._draw(world, robot, rd)
        self.display.sync()
        self.person.mouse = read_mouse(world.model, world.data, self.display.perturb, self.cup)
        return True

    def _draw(self, world, robot, rd) -> None:
        scn = self.display.user_scn
        scn.ngeom = 0
        d = world.data
        add_pour_geoms(scn, self.art, d.site_xpos[self.lip_site].copy(), d.site_xpos[self.center_site].copy(),
                       d.site_xmat[self.center_site].reshape(3, 3), rd.bowl_g, rd.cup_g,
                       1000.0 * max(rd.flow.rate_kg_s, 0.0))
        s = robot.belief.summary()
        left = "poured\nbelief (5-95 %)\nprimitive\nlast push\nmouse force"
        right = (f"{rd.bowl_g:.1f} g\n{s.mean:.0f} g ({s.p05:.0f}-{s.p95:.0f})\n{robot.plan.name}\n"
                 f"{self.last_push} ({self.pushes} read)\n{np.linalg.norm(self.person.mouse[:3]):.1f} N")
        self.display.set_texts((mujoco.mjtFontScale.mjFONTSCALE_150, mujoco.mjtGridPos.mjGRID_TOPLEFT, left,
                                right))

    def close(self) -> None:
        if self.display is not None:
            self.display.close()


def passive_viewer(model: mujoco.MjModel, data: mujoco.MjData):
    """MuJoCo's own passive viewer window (needs a display), looking at the cup and bowl like
    ``pour render``'s overview camera."""
    import mujoco.viewer

    from scenarios.render import CAMERAS

    handle = mujoco.viewer.launch_passive(model, data, show_left_ui=False, show_right_ui=False)
    az, el, dist, off = CAMERAS["overview"]
    with handle.lock():
        handle.cam.azimuth, handle.cam.elevation, handle.cam.distance = az, el, dist
        handle.cam.lookat[:] = data.site_xpos[model.site("bowl_rim").id] + np.array(off)
    return handle


def run_live(scenario, session: LiveSession, progress=None) -> EpisodeResult:
    """Run ``scenario`` with ``session``'s display and person; the display is closed however it ends, and
    Ctrl-C ends the run as closing the window does (what was run is kept)."""
    import signal

    def interrupt(signum, frame) -> None:
        session.interrupted = True

    previous = signal.signal(signal.SIGINT, interrupt)
    try:
        return run_episode(scenario, progress=progress,
                           hooks=EpisodeHooks(on_build=session.on_build, on_tick=session.on_tick))
    finally:
        signal.signal(signal.SIGINT, previous)
        session.close()


def hidden_target_line(result: EpisodeResult) -> str:
    p = result.pours[-1] if result.pours else None
    if p is None or math.isnan(p.target_g):
        return "no pour finished"
    return f"the hidden target was {p.target_g:.1f} g; poured {p.poured_g:.1f} g"
