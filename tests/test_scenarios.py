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
    (GOOD + "[material]\nname = 'cereal'\n[cup]\nfill_g = 400.0\n", "[cup] fill_g: 400 g of cereal does not fit"),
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


SUMMARY_KEYS = {"name", "seed", "policy", "person_model", "target_g", "poured_g", "abs_error_g", "rel_error",
                "spill_g", "interaction_s", "human_work_j", "convergence_s", "task_s", "pours", "solver", "safety",
                "realtime_factor", "version"}
SOLVER_KEYS = {"qp_median_us", "qp_p99_us", "mpc_median_ms", "mpc_p99_ms", "qp_failures", "mpc_failures",
               "fallbacks"}
SAFETY_KEYS = {"max_ee_speed_mps", "speed_clamps", "joint_limit_hits"}
TRACE_COLUMNS = (["t", "pour"] + [f"q{i}" for i in range(7)] + [f"dq{i}" for i in range(7)]
                 + ["fx", "fy", "fz", "tx", "ty", "tz"] + [f"uh_{a}" for a in ("vx", "vy", "vz", "wx", "wy", "wz")]
                 + [f"ur_{a}" for a in ("vx", "vy", "vz", "wx", "wy", "wz")]
                 + ["scale_g", "bowl_g", "cup_g", "spill_g", "tilt_rad", "primitive", "belief_mean_g",
                    "belief_p05_g", "belief_p95_g", "ess", "person_pushing"])


def test_run_writes_the_documented_files(tmp_path):
    import csv
    import json

    from scenarios.schema import default_scenario_path

    src = default_scenario_path().read_text().replace("duration_s = 60.0", "duration_s = 3.0")
    p = _write(tmp_path, src + "\n[faults]\nscale_dropout = 0.2\nft_nan_at_s = [1.0]\n")
    out = tmp_path / "run"
    assert main(["run", str(p), "--out", str(out), "--quiet"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert SUMMARY_KEYS <= set(summary) and SOLVER_KEYS <= set(summary["solver"])
    assert SAFETY_KEYS <= set(summary["safety"])
    assert summary["safety"]["scale_dropouts"] > 0 and summary["safety"]["ft_samples_rejected"] == 1
    with open(out / "trace.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert set(TRACE_COLUMNS) <= set(rows[0]) and len(rows) == 3000
    assert all(r["primitive"] in {"hold", "tilt_pour", "shake", "tap", "stop"} for r in rows)
    for name in ("amount.png", "belief.png", "wrench.png", "primitives.png"):
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not [f for f in tmp_path.iterdir() if f.name.startswith(".run")]     # no temporary folder left


def test_flowplot_writes_a_png(tmp_path):
    out = tmp_path / "flow.png"
    assert main(["flowplot", "--out", str(out)]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_bench_compare_flags_a_slower_median(tmp_path):
    import json

    old = {"rows": [{"name": "a", "median_us": 10.0, "p95_us": 12.0, "p99_us": 20.0, "n": 5},
                    {"name": "b", "median_us": 10.0, "p95_us": 12.0, "p99_us": 20.0, "n": 5}]}
    new = {"rows": [{"name": "a", "median_us": 10.5, "p95_us": 12.0, "p99_us": 21.0, "n": 5},
                    {"name": "b", "median_us": 13.0, "p95_us": 12.0, "p99_us": 30.0, "n": 5}]}
    (tmp_path / "old.json").write_text(json.dumps(old))
    (tmp_path / "new.json").write_text(json.dumps(new))
    assert main(["compare", str(tmp_path / "old.json"), str(tmp_path / "new.json")]) == 1     # b is 30 % slower
    assert main(["compare", str(tmp_path / "old.json"), str(tmp_path / "old.json")]) == 0
    (tmp_path / "bad.json").write_text("[]")
    assert main(["compare", str(tmp_path / "bad.json"), str(tmp_path / "old.json")]) == 2


def test_bench_qp_and_tick_write_their_rows(tmp_path):
    """A short `pour bench qp` / `pour bench tick` run writes the documented rows and keys (no timing is
    asserted: speed figures live in benchmarks/, not in tests)."""
    import json

    out = tmp_path / "bench.json"
    assert main(["bench", "qp", "--steps", "60", "--json", str(out)]) == 0
    rows = {r["name"]: r for r in json.loads(out.read_text())["rows"]}
    assert set(rows) == {"qp_step_osqp", "qp_step_osqp_bindings", "qp_step_daqp", "qp_step_osqp_saturating",
                         "qp_step_pink_daqp"}
    for r in rows.values():
        assert {"median_us", "p95_us", "p99_us", "n"} <= set(r) and r["n"] == 60
    assert rows["qp_step_osqp"]["c_api"] and not rows["qp_step_osqp_bindings"]["c_api"]
    assert rows["qp_step_osqp"]["fallbacks"] == 0 and "x_faster_than_pink" in rows["qp_step_osqp"]
    assert main(["bench", "tick", "--steps", "400", "--json", str(out)]) == 0
    names = [r["name"] for r in json.loads(out.read_text())["rows"]]
    assert names == ["robot_tick_no_replan", "robot_tick_with_replan"]
