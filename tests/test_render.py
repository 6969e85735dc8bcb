"""`pour render`: a video of a finished run from its trace, frame count, frames that show something and move.

The run is the default scenario cut to 6 s (the arm starts tilting after the F/T bias is learnt); the clip is
its fifth second, while the cup tips towards the bowl.
"""

from __future__ import annotations

import os

import numpy as np
import pytest

from scenarios.cli import main
from scenarios.schema import default_scenario_path, load
from scenarios.toml_out import dumps


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    import mujoco

    try:
        mujoco.Renderer(mujoco.MjModel.from_xml_string("<mujoco/>"), 8, 8).close()
    except Exception as e:                      # pragma: no cover - depends on the machine's OpenGL
        pytest.skip(f"no offscreen OpenGL here (MUJOCO_GL={os.environ.get('MUJOCO_GL')}): {e}")
    root = tmp_path_factory.mktemp("render")
    scenario = root / "short.toml"
    scenario.write_text(dumps(load(default_scenario_path()).replace("", duration_s=6.0, name="short")))
    assert main(["run", str(scenario), "--out", str(root / "run"), "--no-plots", "--quiet"]) == 0
    return root / "run"


def _gif_frames(path) -> np.ndarray:
    from PIL import Image, ImageSequence

    with Image.open(path) as im:
        return np.stack([np.asarray(f.convert("RGB")) for f in ImageSequence.Iterator(im)])


def _check_frames(frames: np.ndarray, expected: int, size=(320, 240)) -> None:
    assert abs(len(frames) - expected) <= 1, len(frames)
    assert frames.shape[1:] == (size[1], size[0], 3)
    view = frames[:, : size[1] - 52].astype(float)               # the 3-D view above the caption strip
    assert np.all(view.reshape(len(frames), -1).var(axis=1) > 100.0)   # not blank
    moved = np.abs(view[-1] - view[0]).mean(axis=2) > 20.0
    assert moved.mean() > 0.002, moved.mean()  # the arm moved: 0.004 here; 0.0007 (the stream alone)
    # with the arm frozen at the first row (the mutation: joint angles not replayed)


def test_gif_of_a_one_second_clip(run_dir, tmp_path):
    out = tmp_path / "clip.gif"
    assert main(["render", str(run_dir), "--out", str(out), "--start", "4", "--end", "5", "--fps", "20",
                 "--size", "320x240", "--quiet"]) == 0
    _check_frames(_gif_frames(out), 20)
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]      # no temporary left


def test_mp4_of_a_one_second_clip(run_dir, tmp_path):
    imageio_ffmpeg = pytest.importorskip("imageio_ffmpeg")
    out = tmp_path / "clip.mp4"
    assert main(["render", str(run_dir), "--out", str(out), "--start", "4", "--end", "5", "--fps", "30",
                 "--size", "320x240", "--quiet"]) == 0
    reader = imageio_ffmpeg.read_frames(str(out))
    meta = next(reader)
    frames = np.stack([np.frombuffer(f, np.uint8).reshape(meta["size"][1], meta["size"][0], 3) for f in reader])
    # H.264 is lossy: the same checks, the colour thresholds still far above its error.
    _check_frames(frames, 30)


def test_caption_follows_the_trace(run_dir):
    """The strip's poured bar grows with the bowl's contents: a frame later in the pour has more of it."""
    from pathlib import Path

    from scenarios.render import FrameRenderer, RenderOptions, RunReplay

    replay = RunReplay.load(Path(run_dir))
    fr = FrameRenderer(replay, RenderOptions(width=320, height=240))
    try:
        early, late = fr.caption(fr.row_at(1.0)), fr.caption(fr.row_at(5.9))
    finally:
        fr.close()
    yellow = lambda img: int(np.sum((img[:, :, 0] > 200) & (img[:, :, 1] > 170) & (img[:, :, 2] < 130)))
    poured = replay.trace["bowl_g"][[fr.row_at(1.0), fr.row_at(5.9)]]
    assert poured[1] > poured[0] + 5.0
    assert yellow(late) > yellow(early)


def test_gif_delays_keep_the_clock_and_speed_shortens_the_clip(run_dir, tmp_path):
    """GIF delays are hundredths: at 30 fps they alternate so their sum is the clip's length (1 s of run
    at speed 1); --speed 2 plays 2 s of run in 1 s of video, 30 frames."""
    from PIL import Image, ImageSequence

    out = tmp_path / "fast.gif"
    assert main(["render", str(run_dir), "--out", str(out), "--start", "3", "--end", "5", "--speed", "2",
                 "--size", "160x120", "--quiet"]) == 0
    with Image.open(out) as im:
        delays = [f.info["duration"] for f in ImageSequence.Iterator(im)]
    assert abs(len(delays) - 30) <= 1 and abs(sum(delays) - 1000) <= 10, (len(delays), sum(delays))
    assert set(delays) <= {30, 40}


def test_the_material_is_drawn_from_the_state():
    """scene_art: the bowl's contents, the cup's and the stream are added as geoms; no stream when nothing
    flows, no contents when the bowl is empty."""
    import mujoco

    from scenarios.scene_art import PourArt, add_pour_geoms
    from sim.scene import SceneLayout

    scn = mujoco.MjvScene(mujoco.MjModel.from_xml_string("<mujoco/>"), maxgeom=10)
    art = PourArt.for_scene("rice", SceneLayout(), (0.5, 0.0))
    lip, centre = np.array([0.5, 0.0, 0.8]), np.array([0.5, 0.05, 0.85])
    assert add_pour_geoms(scn, art, lip, centre, np.eye(3), 100.0, 300.0, 20.0) == 3
    stream = scn.geoms[2]
    assert stream.type == mujoco.mjtGeom.mjGEOM_CAPSULE and stream.pos[2] < lip[2]
    scn.ngeom = 0
    assert add_pour_geoms(scn, art, lip, centre, np.eye(3), 0.0, 300.0, 0.0) == 1       # the cup's only
    assert art.bowl_level_z(200.0) - art.bowl_level_z(100.0) == pytest.approx(
        0.1 / art.density_kg_m3 / (np.pi * (0.95 * art.bowl_radius_m) ** 2))


@pytest.mark.parametrize("argv, needle", [
    (["--size", "320x241"], "even"),
    (["--start", "nan"], "finite"),
    (["--fps", "60"], "at most 50 fps"),
    (["--out", ""], "not a file name"),
    (["--size", "big"], "WIDTHxHEIGHT"),
    (["--fps", "0"], "--fps"),
    (["--out", "clip.avi"], "unknown video format"),
    (["--start", "50"], "leave nothing"),
    (["--camera", "nowhere"], "--camera"),
])
def test_bad_render_options_one_line_exit_2_nothing_written(run_dir, tmp_path, capsys, argv, needle):
    argv = [a if a != "clip.avi" else str(tmp_path / "clip.avi") for a in argv]
    out = ["--out", str(tmp_path / "x.gif")] if "--out" not in argv else []
    assert main(["render", str(run_dir), *out, *argv, "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and needle in err, err
    assert list(tmp_path.iterdir()) == []


def test_outputs_that_cannot_be_written_are_refused_before_drawing(run_dir, tmp_path, capsys):
    (tmp_path / "adir.gif").mkdir()
    (tmp_path / "afile").write_text("")
    for out, needle in ((tmp_path / "adir.gif", "is a directory"), (tmp_path / "afile" / "x.gif", "is a file")):
        assert main(["render", str(run_dir), "--out", str(out), "--quiet"]) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and needle in err, err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["adir.gif", "afile"]


def test_a_missing_run_folder_and_a_trace_missing_a_column(run_dir, tmp_path, capsys):
    import shutil

    assert main(["render", str(tmp_path / "nowhere"), "--quiet"]) == 2
    assert "no such run folder" in capsys.readouterr().err
    broken = tmp_path / "broken"
    shutil.copytree(run_dir, broken)
    lines = (broken / "trace.csv").read_text().splitlines()
    header = lines[0].split(",")
    j = header.index("cup_g")
    (broken / "trace.csv").write_text("\n".join(",".join(c for k, c in enumerate(line.split(",")) if k != j)
                                                 for line in lines) + "\n")
    assert main(["render", str(broken), "--out", str(tmp_path / "b.gif"), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert "no column 'cup_g'" in err and len(err.splitlines()) == 1, err


def test_a_run_without_a_trace_is_refused(tmp_path, capsys):
    (tmp_path / "run").mkdir()
    assert main(["render", str(tmp_path / "run"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "no scenario.toml" in err and len(err.strip().splitlines()) == 1, err
