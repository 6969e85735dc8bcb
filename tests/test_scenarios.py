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
    # Input that used to validate and then crash or run meaninglessly (the audit of issue 13):
    (GOOD + "[faults]\nft_nan_at_s = [nan]\n", "[faults] ft_nan_at_s: expected a list of finite times"),
    (GOOD + "[faults]\nft_spike_at_s = [1.0, inf]\n", "[faults] ft_spike_at_s: expected a list of finite times"),
    (GOOD + "[material]\ndensity_kg_m3 = 0.0\n", "[material] density_kg_m3: 0.0 is out of range [50, 3000]"),
    (GOOD + "[material]\ngrain_diameter_m = 0.0\n", "[material] grain_diameter_m: 0.0 is out of range [0.0001, 0.03]"),
    (GOOD + "[material]\nrepose_deg = 9000.0\n", "[material] repose_deg: 9000.0 is out of range [5, 60]"),
    (GOOD + "[material]\nname = 'rice'\nkind = 'liquid'\n", "[material] kind: 'liquid' contradicts 'rice'"),
    (GOOD + "[robot]\nqp_backend = 'proxqp'\n", "[robot] qp_backend: 'proxqp' needs the package 'proxsuite'"),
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


def test_validate_reports_every_file_and_warns_on_a_target_outside_the_prior(tmp_path, capsys):
    bad1 = tmp_path / "a.toml"
    bad1.write_text(GOOD + "[robot]\nparticles = -1\n")
    good = tmp_path / "b.toml"
    good.write_text(GOOD + "[robot]\nprior_min_g = 150.0\nprior_max_g = 300.0\n")
    bad2 = tmp_path / "c.toml"
    bad2.write_text(GOOD + "[material]\nrepose_deg = 1.0\n")
    assert main(["validate", str(bad1), str(good), str(bad2)]) == 2
    captured = capsys.readouterr()
    err = captured.err.strip().splitlines()
    assert len(err) == 3 and str(bad1) in err[0] and "outside the robot's prior" in err[1] and str(bad2) in err[2]
    assert f"{good}: ok" in captured.out
    assert load(good).warnings and not load(_write(tmp_path, GOOD)).warnings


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


def test_bench_qp_and_tick_write_their_rows(tmp_path, monkeypatch):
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
    import gc

    from scenarios.robot import RobotStack

    collector_on = []
    tick = RobotStack.tick
    monkeypatch.setattr(RobotStack, "tick", lambda self, *a: collector_on.append(gc.isenabled()) or tick(self, *a))
    frozen = gc.get_freeze_count()
    assert main(["bench", "tick", "--steps", "400", "--json", str(out)]) == 0
    # the ticks ran with the collector held, as a paced run's, and it is given back after the rows (catches:
    # no hold, no release)
    # four loops of 400: each planner on the world's readings, then on those readings replayed
    assert len(collector_on) == 1600 and not any(collector_on)
    assert gc.isenabled() and gc.get_freeze_count() == frozen
    tick_rows = json.loads(out.read_text())["rows"]
    assert all(r["gc"] == "held" for r in tick_rows)
    names = [r["name"] for r in tick_rows]
    assert names[:7] == ["robot_tick_no_replan", "robot_tick_no_replan_replayed", "robot_tick_with_replan",
                         "robot_tick_async_all", "robot_tick_async_all_replayed", "robot_tick_async_plain",
                         "robot_after_tick_async_all"]
    # whether the planner process answered within 400 unpaced ticks depends on the machine's load
    assert set(names[7:]) <= {"robot_tick_async_sends", "robot_after_tick_async_sends", "robot_tick_async_swaps"}
    # the lockstep replay ran the same loop: its commands are the world run's bit for bit (catches a replay
    # fed the tick before's readings)
    assert tick_rows[1]["commands_identical"] is True



def test_a_run_that_mostly_falls_back_exits_nonzero_with_one_line(tmp_path, capsys, monkeypatch):
    """Every replan fails (the planner's test hook): the run still ends and writes its files, but its
    results are not the controller's, so it exits 1 with one line."""
    from scenarios import runner

    real_build = runner.build

    def failing_build(s, policy=None):
        world, robot, person = real_build(s, policy)
        robot.planner.force_failure = True
        return world, robot, person

    monkeypatch.setattr(runner, "build", failing_build)
    p = _write(tmp_path, "duration_s = 2.0\n" + GOOD + "[robot]\nparticles = 100\n[record]\nplots = false\n")
    out = tmp_path / "out"
    assert main(["run", str(p), "--out", str(out), "--quiet"]) == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "fell back to a safe action" in err
    assert (out / "summary.json").exists()
