"""Video files from RGB frames: GIF through Pillow (no extra), MP4 through imageio-ffmpeg (``[video]`` extra).

Frames go to a temporary file beside the destination, renamed into place by ``close()``; ``abort()`` (or an
error) removes it, so a failed render leaves nothing half-written.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import numpy as np

FORMATS = (".gif", ".mp4")


class VideoError(ValueError):
    """The output cannot be written (format, missing package): one line for the CLI."""


class _Writer:
    def __init__(self, out: Path, fps: float, size: tuple[int, int]) -> None:
        self.out, self.fps, self.size = out, fps, size
        out.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{out.stem}.", suffix=out.suffix, dir=out.parent)
        os.close(fd)
        self.tmp = Path(tmp)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(self.tmp, 0o666 & ~umask)          # a normal file once in place, not mkstemp's 0600
        self.frames = 0

    def _check(self, frame: np.ndarray) -> np.ndarray:
        w, h = self.size
        if frame.shape != (h, w, 3) or frame.dtype != np.uint8:
            raise ValueError(f"frame {self.frames}: {frame.shape} {frame.dtype}, expected ({h}, {w}, 3) uint8")
        self.frames += 1
        return frame

    def abort(self) -> None:
        self.tmp.unlink(missing_ok=True)


class GifWriter(_Writer):
    """Each frame quantised to its own 128-colour palette (fast octree) as it comes: ~w*h bytes a frame."""

    def __init__(self, out: Path, fps: float, size: tuple[int, int]) -> None:
        super().__init__(out, fps, size)
        self._frames = []

    def append(self, frame: np.ndarray) -> None:
        from PIL import Image

        img = Image.fromarray(self._check(frame))
        self._frames.append(img.quantize(colors=128, method=Image.Quantize.FASTOCTREE))

    def durations_ms(self) -> list[int]:
        """Frame delays: GIF stores hundredths of a second, so the delays alternate (e.g. 30, 40, 30 ms at
        30 fps) and their running sum stays within 10 ms of the video's clock."""
        ends = [10 * round((k + 1) * 100.0 / self.fps) for k in range(len(self._frames))]
        return [b - a for a, b in zip([0] + ends[:-1], ends)]

    def close(self) -> None:
        if not self._frames:
            raise VideoError(f"{self.out}: no frames")
        first, rest = self._frames[0], self._frames[1:]
        first.save(self.tmp, format="GIF", save_all=True, append_images=rest, loop=0,
                   duration=self.durations_ms(), optimize=False, disposal=1)
        os.replace(self.tmp, self.out)


class Mp4Writer(_Writer):
    """H.264 (yuv420p, plays everywhere) through the ffmpeg binary imageio-ffmpeg ships."""

    def __init__(self, out: Path, fps: float, size: tuple[int, int]) -> None:
        try:
            import imageio_ffmpeg
        except ImportError:
            raise VideoError(f"{out}: .mp4 needs imageio-ffmpeg: pip install 'phri-pour[video]' "
                             f"(or write a .gif, which needs nothing more)") from None
        super().__init__(out, fps, size)
        try:
            self._gen = imageio_ffmpeg.write_frames(str(self.tmp), size, fps=fps, codec="libx264",
                                                    pix_fmt_in="rgb24", pix_fmt_out="yuv420p", macro_block_size=1,
                                                    quality=7, ffmpeg_log_level="error")
            self._gen.send(None)
        except Exception as e:
            self.tmp.unlink(missing_ok=True)
            raise VideoError(f"{out}: ffmpeg would not start ({type(e).__name__}: {e})".splitlines()[0]) from None

    def append(self, frame: np.ndarray) -> None:
        self._gen.send(np.ascontiguousarray(self._check(frame)).tobytes())

    def close(self) -> None:
        self._gen.close()
        os.replace(self.tmp, self.out)

    def abort(self) -> None:
        try:
            self._gen.close()
        finally:
            super().abort()


GIF_MAX_FPS = 50.0          # GIF delays are whole hundredths; below 20 ms browsers play frames at 100 ms


def check_output(out: Path, fps: float) -> None:
    """Refuse, before anything is drawn or created, an output that cannot be written (one line)."""
    if not str(out) or out.name in ("", ".", ".."):
        raise VideoError(f"--out {str(out)!r} is not a file name")
    if out.suffix.lower() not in FORMATS:
        raise VideoError(f"{out}: unknown video format {out.suffix or '(none)'!r} (allowed: {', '.join(FORMATS)})")
    if out.is_dir():
        raise VideoError(f"{out}: is a directory (give a file name ending in .gif or .mp4)")
    for parent in out.parents:
        if parent.exists():
            if not parent.is_dir():
                raise VideoError(f"{out}: {parent} is a file, not a directory")
            break
    if out.suffix.lower() == ".gif" and fps > GIF_MAX_FPS:
        raise VideoError(f"{out}: a GIF plays at most {GIF_MAX_FPS:g} fps (--fps {fps:g}); use .mp4 or a lower --fps")


def open_writer(out: Path, fps: float, size: tuple[int, int]):
    """A writer for ``out`` by its suffix (.gif or .mp4)."""
    check_output(out, fps)
    suffix = out.suffix.lower()
    if suffix == ".gif":
        return GifWriter(out, fps, size)
    if suffix == ".mp4":
        return Mp4Writer(out, fps, size)
    raise VideoError(f"{out}: unknown video format {out.suffix or '(none)'!r} (allowed: {', '.join(FORMATS)})")
