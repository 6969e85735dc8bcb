"""Writing a run's files (summary.json, trace.csv, plots) all at once or not at all.

Files go to a temporary folder beside the destination first and are moved in only when every one of
them is complete, so a failure never leaves a half-written run behind.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from pathlib import Path

from scenarios.robot_io import Recording
from scenarios.runner import EpisodeResult
from scenarios.toml_out import dumps

OPTIONAL_FILES = {"trace.csv", "sensors.npz"}


def write_run(result: EpisodeResult, summary: dict, out: Path, trace: bool = True, plots: bool = True,
              recording: Recording | None = None) -> list[str]:
    """Write the run into ``out``; returns the names written. ``recording``: the robot's sensor stream and
    commands, written as sensors.npz (for ``pour replay``)."""
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
    try:
        (tmp / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
        (tmp / "scenario.toml").write_text(dumps(result.scenario))     # what ran, to re-run or render it
        written = ["summary.json", "scenario.toml"]
        if trace:
            result.trace.write_csv(tmp / "trace.csv")
            written.append("trace.csv")
        if recording is not None:
            recording.save(tmp / "sensors.npz")
            written.append("sensors.npz")
        if plots:
            from scenarios.plots import write_plots

            written += write_plots(result, tmp)
        out.mkdir(parents=True, exist_ok=True)
        for name in written:
            os.replace(tmp / name, out / name)
        for stale in OPTIONAL_FILES - set(written):    # an earlier run's, not this one's: never left beside it
            (out / stale).unlink(missing_ok=True)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return written
