"""Scenario files: shipped ones validate; bad ones fail with one line naming file, key and range."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from scenarios.cli import main
from scenarios.schema import ScenarioError, load, shipped_scenarios

GOOD = """name = "t"
[person]
target_g = 100.0
"""


def _write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "s.toml"
    p.write_text(text)
    return p


def test_shipped_scenarios_validate():
    names = {p.name for p in shipped_scenarios()}
    assert {"rice_150g.toml", "rice_250g.toml", "water_200ml.toml", "beans_100g.toml",
            "session_rice_two_pours.toml"} <= names
    for p in shipped_scenarios():
        load(p)


@pytest.mark.parametrize("text, needle", [
    (GOOD + "[robot]\nparticle = 5\n", "[robot] particle: unknown key"),
    (GOOD + "[robot]\nparticles = 'many'\n", "[robot] particles: expected int"),
    (GOOD + "[robot]\nparticles = 3\n", "[robot] particles: 3 is out of range [10, 1e+06]"),
    (GOOD + "[material]\nname = 'gravel'\n", "[material] name: 'gravel' is not one of"),
    (GOOD.replace("100.0", "5000.0"), "[person] target_g: 5000.0 is out of range"),
    ("seed = 1\n[person]\ntarget_g = 1.0\n", "name: required key is missing"),
    (GOOD + "[robots]\nx = 1\n", "unknown section [robots]"),
    (GOOD + "[robot]\nprior_min_g = 300.0\nprior_max_g = 200.0\n", "prior_min_g: must be below prior_max_g"),
    ("name = \n", "not valid TOML"),
])
def test_bad_files_name_file_key_and_range(tmp_path, text, needle):
    p = _write(tmp_path, text)
    with pytest.raises(ScenarioError) as err:
        load(p)
    msg = str(err.value)
    assert needle in msg and str(p) in msg and "\n" not in msg


def test_cli_bad_file_one_line_nonzero_and_nothing_written(tmp_path, capsys):
    p = _write(tmp_path, GOOD + "[robot]\nparticles = -1\n")
    out = tmp_path / "out"
    assert main(["run", str(p), "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "particles" in err and str(p) in err
    assert not out.exists()
    assert main(["validate", str(p)]) == 2


def test_console_script_exit_code(tmp_path):
    p = _write(tmp_path, "duration_s = 0.1\n" + GOOD)
    r = subprocess.run([sys.executable, "-m", "scenarios.cli", "validate", str(p)], capture_output=True, text=True)
    assert r.returncode == 2 and "duration_s" in r.stderr and "[1, 600]" in r.stderr
