"""`pour render RUN_DIR`: a video of a finished run, replayed from its trace (no re-simulation).

The run's ``scenario.toml`` rebuilds the scene (cup, bowl, material); each frame sets the arm's joint angles
from the trace row nearest the frame's time, draws the material (``scenarios.scene_art``) and adds a caption
strip: time, poured / target, the belief's 5-95 % band, the primitive and the robot's reading of the last
push. Offscreen OpenGL only (``scenarios.gl``): no display needed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from scenarios.trace import PUSH_CLASSES, read_csv
from planner.primitives import PRIMITIVE_CODES

STRIP_PX = 52                     # caption strip under the 3-D view
NEEDED_COLUMNS = ("t", "pour", *(f"q{j}" for j in range(7)), "bowl_g", "cup_g", "primitive", "belief_p05_g",
                  "belief_p95_g", "person_pushing")      # push_class is optional (traces before 0.3.2)
PRIMITIVE_NAMES = {v: k for k, v in PRIMITIVE_CODES.items()}
# Free-camera presets: (azimuth deg, elevation deg, distance m, lookat offset from the bowl's rim centre, m).
CAMERAS = {
    "overview": (120.0, -20.0, 1.1, (0.0, 0.10, 0.15)),     # the arm, the cup and the bowl
    "side": (180.0, -8.0, 0.75, (0.0, 0.10, 0.15)),         # along the tilt axis: the tilt reads best here
    "front": (90.0, -15.0, 0.9, (0.0, 0.10, 0.15)),         # facing the spout: the stream and the bowl
}


class RenderError(ValueError):
    """A run that cannot be rendered, or an option out of range (one line, for the CLI)."""


@dataclass(frozen=True)
class RenderOptions:
    fps: float = 30.0
    width: int = 640
    height: int = 480
    camera: str = "overview"
    start_s: float = 0.0
    end_s: float | None = None          # None: the end of the trace
    speed: float = 1.0                  # playback speed: 2 plays the run twice as fast

    def check(self) -> None:
        if not (math.isfinite(self.fps) and 1.0 <= self.fps <= 120.0):
            raise RenderError(f"--fps {self.fps:g} is out of range (1-120)")
        if not (64 <= self.width <= 3840 and STRIP_PX + 48 <= self.height <= 2160):
            raise RenderError(f"--size {self.width}x{self.height} is out of range (64-3840 x {STRIP_PX + 48}-2160)")
        if self.width % 2 or self.height % 2:
            raise RenderError(f"--size {self.width}x{self.height}: width and height must be even (video codecs)")
        if not (math.isfinite(self.speed) and 0.05 <= self.speed <= 50.0):
            raise RenderError(f"--speed {self.speed:g} is out of range (0.05-50)")
        for flag, value in (("--start", self.start_s), ("--end", self.end_s)):
            if value is not None and not math.isfinite(value):
                raise RenderError(f"{flag} {value} is not a finite number of seconds")


def parse_size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(x) for x in text.lower().split("x"))
    except ValueError:
        raise RenderError(f"--size {text!r} is not WIDTHxHEIGHT (e.g. 640x480)") from None
    return w, h


@dataclass
class RunReplay:
    """A finished run's scenario and trace, ready to draw."""

    run_dir: Path
    scenario: object
    trace: dict[str, np.ndarray]

    @classmethod
    def load(cls, run_dir: Path) -> "RunReplay":
        from scenarios.schema import ScenarioError, load

        run_dir = Path(run_dir)
        if not run_dir.is_dir():
            raise RenderError(f"{run_dir}: {'no such run folder' if not run_dir.exists() else 'not a folder'} "
                              f"(give the folder pour run wrote)")
        for name in ("scenario.toml", "trace.csv"):
            if not (run_dir / name).is_file():
                raise RenderError(f"{run_dir}: no {name} (pour run writes it; a run without a trace cannot be "
                                  f"rendered: record.trace = true)")
        try:
            scenario = load(run_dir / "scenario.toml")
        except ScenarioError as e:
            raise RenderError(str(e)) from None
        try:
            trace = read_csv(run_dir / "trace.csv")
        except ValueError as e:
            raise RenderError(str(e)) from None
        missing = [c for c in NEEDED_COLUMNS if c not in trace]
        if missing:
            raise RenderError(f"{run_dir / 'trace.csv'}: no column {missing[0]!r} (a trace of pour run >= 0.3.2 "
                              f"has it)")
        if len(trace["t"]) < 2:
            raise RenderError(f"{run_dir / 'trace.csv'}: fewer than 2 rows")
        return cls(run_dir, scenario, trace)

    def outflow_g_s(self, window_s: float = 0.05) -> np.ndarray:
        """What leaves the cup (g/s) over the last ``window_s``, per row (0 across a refill)."""
        t, cup = self.trace["t"], self.trace["cup_g"]
        k = max(1, int(round(window_s / max(float(np.median(np.diff(t))), 1e-6))))
        rate = np.zeros_like(cup)
        rate[k:] = (cup[:-k] - cup[k:]) / (t[k:] - t[:-k])
        return np.maximum(rate, 0.0)


def frame_times(replay: RunReplay, opts: RenderOptions) -> np.ndarray:
    """Trace times of the frames: ``fps / speed`` frames per second of the run, from start to end."""
    t = replay.trace["t"]
    t0, t_end = float(t[0]), float(t[-1])
    start = max(t0, opts.start_s)
    end = t_end if opts.end_s is None else min(t_end, opts.end_s)
    if end <= start:
        raise RenderError(f"--start {opts.start_s:g} / --end {opts.end_s} leave nothing of the run "
                          f"({t0:.3f}-{t_end:.3f} s)")
    n = max(1, int(round((end - start) * opts.fps / opts.speed)))
    return start + np.arange(n) * opts.speed / opts.fps


class FrameRenderer:
    """Draws frames of one run offscreen: the MuJoCo scene at a trace row, plus the caption strip."""

    def __init__(self, replay: RunReplay, opts: RenderOptions) -> None:
        import mujoco

        from control.robot_model import panda_urdf_path
        from sim.cup import CupGeometry
        from sim.scene import ARM_JOINTS, SceneLayout, build_spec, home_cup_position
        from scenarios.scene_art import PourArt

        s = replay.scenario
        c = s["cup"]
        self.layout = SceneLayout(cup=CupGeometry(radius_m=c["radius_m"], height_m=c["height_m"],
                                                  empty_mass_kg=c["empty_mass_kg"], head_model=c["head_model"]))
        urdf = panda_urdf_path()
        spec = build_spec(urdf, self.layout, home_cup_position(urdf, self.layout))
        spec.compiler.discardvisual = False          # keep the sky texture below (no geom uses it)
        spec.add_texture(name="sky", type=mujoco.mjtTexture.mjTEXTURE_SKYBOX,          # drawing only
                         builtin=mujoco.mjtBuiltin.mjBUILTIN_GRADIENT, rgb1=[0.62, 0.70, 0.82],
                         rgb2=[0.18, 0.19, 0.24], width=256, height=256)
        self.model = spec.compile()
        self.model.vis.global_.offwidth = max(self.model.vis.global_.offwidth, opts.width)
        self.model.vis.global_.offheight = max(self.model.vis.global_.offheight, opts.height)
        self.data = mujoco.MjData(self.model)
        mujoco.mj_resetDataKeyframe(self.model, self.data, 0)
        mujoco.mj_forward(self.model, self.data)
        self.mujoco = mujoco
        self.qadr = np.array([self.model.joint(n).qposadr[0] for n in ARM_JOINTS])
        self.lip = self.model.site("cup_lip").id
        self.center = self.model.site("cup_center").id
        rim = self.data.site_xpos[self.model.site("bowl_rim").id].copy()
        density = s["material"].get("density_kg_m3")
        self.art = PourArt.for_scene(s["material"]["name"], self.layout, rim[:2], density)
        self.replay, self.opts = replay, opts
        self.view_h = opts.height - STRIP_PX
        self.camera = self._camera(opts.camera, rim)
        try:
            self.renderer = mujoco.Renderer(self.model, height=self.view_h, width=opts.width)
        except Exception as e:           # no usable OpenGL context
            raise RenderError(f"offscreen OpenGL failed ({type(e).__name__}: {e}); set MUJOCO_GL=egl or "
                              f"osmesa (needs libEGL / libOSMesa)") from None
        self.outflow = replay.outflow_g_s()
        tr = replay.trace
        self._push_rows = np.nonzero(tr["push_class"] > 0)[0] if "push_class" in tr else np.zeros(0, int)
        self.target_g = float(s["person"]["target_g"])
        self.scale_g = max(float(s["robot"]["prior_max_g"]), self.target_g) * 1.1    # the bar's full width

    def _camera(self, name: str, rim: np.ndarray):
        mujoco = self.mujoco
        if name in CAMERAS:
            az, el, dist, off = CAMERAS[name]
            cam = mujoco.MjvCamera()
            cam.type = mujoco.mjtCamera.mjCAMERA_FREE
            cam.azimuth, cam.elevation, cam.distance = az, el, dist
            cam.lookat[:] = rim + np.array(off)
            return cam
        if mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_CAMERA, name) >= 0:
            return name
        raise RenderError(f"--camera {name!r} is not a camera (presets: {', '.join(CAMERAS)})")

    def row_at(self, t: float) -> int:
        tt = self.replay.trace["t"]
        return int(min(len(tt) - 1, np.searchsorted(tt, t)))

    def frame(self, t: float) -> np.ndarray:
        """The frame at trace time ``t``: (height, width, 3) uint8."""
        from scenarios.scene_art import add_pour_geoms

        mujoco, tr = self.mujoco, self.replay.trace
        i = self.row_at(t)
        self.data.qpos[self.qadr] = [tr[f"q{j}"][i] for j in range(7)]
        mujoco.mj_kinematics(self.model, self.data)
        self.renderer.update_scene(self.data, camera=self.camera)
        add_pour_geoms(self.renderer.scene, self.art, self.data.site_xpos[self.lip].copy(),
                       self.data.site_xpos[self.center].copy(), self.data.site_xmat[self.center].reshape(3, 3),
                       float(tr["bowl_g"][i]), float(tr["cup_g"][i]), float(self.outflow[i]))
        view = self.renderer.render()
        return np.concatenate([view, self.caption(i)], axis=0)

    def caption(self, i: int) -> np.ndarray:
        """The strip under the view: text and a bar from 0 g (belief band blue, poured yellow, target red)."""
        from PIL import Image, ImageDraw

        tr, w = self.replay.trace, self.opts.width
        img = Image.new("RGB", (w, STRIP_PX), (24, 24, 28))
        d = ImageDraw.Draw(img)
        prim = PRIMITIVE_NAMES.get(int(tr["primitive"][i]), "?")
        k = np.searchsorted(self._push_rows, i, side="right") - 1
        push = PUSH_CLASSES[int(tr["push_class"][self._push_rows[k]])] if k >= 0 else "-"
        pushing = " (pushed)" if tr["person_pushing"][i] > 0 else ""
        d.text((6, 3), f"t {tr['t'][i]:6.2f} s  pour {int(tr['pour'][i]) + 1}   poured {tr['bowl_g'][i]:6.1f} g / "
                       f"target {self.target_g:.0f} g   {prim}   push: {push}{pushing}", fill=(235, 235, 235))
        lo, hi = 0.0, self.scale_g
        x = lambda g: int(6 + (w - 12) * (min(max(g, lo), hi) - lo) / (hi - lo))
        y0, y1 = 24, 44
        d.rectangle([x(lo), y0, x(hi), y1], outline=(90, 90, 100))
        d.rectangle([x(tr["belief_p05_g"][i]), y0 + 3, max(x(tr["belief_p95_g"][i]), x(tr["belief_p05_g"][i]) + 1),
                     y1 - 3], fill=(70, 120, 200))
        d.rectangle([x(lo), y1 - 5, x(tr["bowl_g"][i]), y1 - 2], fill=(230, 200, 90))
        d.line([x(self.target_g), y0 - 2, x(self.target_g), y1 + 2], fill=(230, 80, 80), width=2)
        d.text((x(hi) - 170, y0 + 4), f"belief 5-95 % {tr['belief_p05_g'][i]:.0f}-{tr['belief_p95_g'][i]:.0f} g",
               fill=(200, 210, 230))
        return np.asarray(img)

    def close(self) -> None:
        self.renderer.close()


def render_run(run_dir: Path, out: Path, opts: RenderOptions,
               progress: Callable[[int, int], None] | None = None) -> int:
    """Render a finished run into ``out`` (.gif or .mp4); returns the number of frames written. The file
    appears complete or not at all."""
    from scenarios.video import check_output, open_writer

    opts.check()
    check_output(Path(out), opts.fps)
    replay = RunReplay.load(run_dir)
    times = frame_times(replay, opts)
    frames = FrameRenderer(replay, opts)            # checks the camera before any file or folder is made
    try:
        writer = open_writer(Path(out), opts.fps, (opts.width, opts.height))
        try:
            for k, t in enumerate(times):
                writer.append(frames.frame(float(t)))
                if progress is not None:
                    progress(k + 1, len(times))
            writer.close()
        except BaseException:
            writer.abort()
            raise
    finally:
        frames.close()
    return len(times)
