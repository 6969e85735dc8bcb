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


@pytest.mark.parametrize("argv, needle", [
    (["--size", "320x241"], "even"),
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


def test_a_run_without_a_trace_is_refused(tmp_path, capsys):
    (tmp_path / "run").mkdir()
    assert main(["render", str(tmp_path / "run"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "no scenario.toml" in err and len(err.strip().splitlines()) == 1, err
