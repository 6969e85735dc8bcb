"""The study harness: study files, population draws, the ledger under SIGKILL, executors, the report."""

from __future__ import annotations

import json
import os
import signal
import sqlite3
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import numpy as np
import pytest

from scenarios import cli
from scenarios.schema import ScenarioError, load, shipped_scenarios, validate
from scenarios.study_report import build, paired_reduction
from scenarios.study_run import run_one, run_study
from scenarios.study_spec import RunSpec, StudySpec, load as load_study, parse
from scenarios.summary import without_timing
from scenarios.toml_out import dumps
from scenarios.ledger import Ledger, Row
from sim.materials import BUILTIN

ROOT = Path(__file__).parents[1]
TINY = """
[study]
name = "tiny"
base = "rice_150g"
people = 2
seed = 3

[policies]
belief_mpc = {}
fixed = {}

[base]
duration_s = 4.0
[base.robot]
particles = 300

[vary]
"person.target_g" = { dist = "uniform", lo = 60.0, hi = 300.0, round = 1 }
"material.beverloo_c" = { dist = "uniform", lo = 0.7, hi = 1.3, times = "nominal" }
"person.hand" = { dist = "choice", values = ["ideal", "realistic"] }
"""


def _study(tmp_path: Path, text: str = TINY, name: str = "study.toml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def _pour(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "scenarios.cli", *args], capture_output=True, text=True,
                          cwd=ROOT, timeout=600)


# ------------------------------------------------------------------ scenario TOML
@pytest.mark.parametrize("path", shipped_scenarios(), ids=lambda p: p.stem)
def test_scenario_round_trips_through_toml(path):
    s = load(path)
    again = validate(tomllib.loads(dumps(s)), s.path)
    assert again.values == s.values


# -------------------------------------------------------------------- study files
BAD = {
    "unknown dist": ('"person.target_g" = { dist = "beta", lo = 1.0, hi = 2.0 }', "dist 'beta'"),
    "lo above hi": ('"person.target_g" = { dist = "uniform", lo = 300.0, hi = 100.0 }', "lo must be below hi"),
    "not a key": ('"person.mood" = { dist = "uniform", lo = 1.0, hi = 2.0 }', "'person.mood' is not a scenario key"),
    "out of the key's range": ('"person.target_g" = { dist = "uniform", lo = 0.0, hi = 100.0 }',
                               "out of range [1, 2000]"),
    "bad choice": ('"person.model" = { dist = "choice", values = ["grumpy"] }', "'grumpy' is not one of"),
    "share above 1": ('"person.noise" = { dist = "uniform", lo = 0.0, hi = 0.2, share = 1.5 }', "share 1.5"),
    "times drawn later": ('"person.change_target_g" = { dist = "uniform", lo = 0.5, hi = 1.5, times = '
                          '"person.target_g" }\n"person.target_g" = { dist = "uniform", lo = 60.0, hi = 90.0 }',
                          "needs person.target_g drawn before it"),
    "nominal before the material": ('"material.beverloo_c" = { dist = "uniform", lo = 0.7, hi = 1.3, times = '
                                    '"nominal" }\n"material.name" = { dist = "choice", values = ["rice", "beans"] }',
                                    "needs material.name drawn before it"),
    "unknown field": ('"person.target_g" = { dist = "uniform", lo = 60.0, hi = 90.0, mean = 3.0 }',
                      "unknown field 'mean'"),
    "times a key drawn only by a when": ('"person.target_g" = { dist = "uniform", lo = 0.2, hi = 0.8, times = '
                                         '"cup.fill_g" }\n[vary."material.name"]\ndist = "choice"\nvalues = '
                                         '["rice", "cereal"]\n[vary."material.name".when.cereal]\n"cup.fill_g" = 80.0',
                                         "needs cup.fill_g drawn before it"),
    "when times a later key": ('"cup.fill_g" = 400.0\n"person.target_g" = { dist = "uniform", lo = 60.0, hi = 90.0 }\n'
                               '[vary."material.name"]\ndist = "choice"\nvalues = ["rice", "water"]\n'
                               '[vary."material.name".when.water]\n"cup.fill_g" = { dist = "uniform", lo = 2.0, '
                               'hi = 3.0, times = "person.target_g" }', "needs person.target_g drawn before it"),
    "when overrides a choice with its own when": ('[vary."person.model"]\ndist = "choice"\nvalues = ["rational", '
                                                  '"noisy"]\n[vary."person.model".when.noisy]\n"person.noise" = 0.1\n'
                                                  '[vary."material.name"]\ndist = "choice"\nvalues = ["rice", '
                                                  '"cereal"]\n[vary."material.name".when.cereal]\n"person.model" = '
                                                  '"passive"', "has its own 'when' table"),
    "two identical policies": ('"person.target_g" = 100.0\n', None),
    "policy varied": ('"robot.policy" = { dist = "fixed", value = "fixed" }', "set by the study itself"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_study_file_is_one_line_and_exit_2(tmp_path, capsys, case):
    vary, expected = BAD[case]
    head = TINY.split("[vary]")[0]
    if expected is None:                         # the policies case: a second name for the same robot
        head, expected = head.replace("fixed = {}", "fixed = {}\nsame = { policy = \"fixed\" }"), "the same robot"
    path = _study(tmp_path, head + "[vary]\n" + vary + "\n")
    assert cli.main(["study", str(path), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and str(path) in err and expected in err, err
    assert not (tmp_path / "out").exists()              # nothing written


def test_bad_study_sections_and_policies(tmp_path):
    with pytest.raises(ScenarioError, match=r"\[study\] people"):
        parse(tomllib.loads(TINY.replace("people = 2", "people = 0")), "s.toml")
    with pytest.raises(ScenarioError, match=r"\[policies\] mine: not a policy name"):
        parse(tomllib.loads(TINY.replace("fixed = {}", "mine = {}")), "s.toml")
    with pytest.raises(ScenarioError, match=r"\[policies\] fixed: .*particles"):
        parse(tomllib.loads(TINY.replace("fixed = {}", "fixed = { particles = -3 }")), "s.toml")
    with pytest.raises(ScenarioError, match=r"unknown section or key 'people'"):
        parse(tomllib.loads("people = 3\n" + TINY), "s.toml")


# ---------------------------------------------------------------------- draws
DRAWS = """
[study]
name = "draws"
people = 1500
seed = 11

[base]
[base.person]
target_g = 150.0

[vary]
"person.target_g" = { dist = "uniform", lo = 40.0, hi = 350.0 }
"person.delay_s" = { dist = "normal", mean = 0.3, std = 0.5 }
"person.finish_s" = { dist = "loguniform", lo = 1.0, hi = 8.0 }
"material.beverloo_c" = { dist = "uniform", lo = 0.7, hi = 1.3, times = "nominal" }
"person.change_target_g" = { dist = "uniform", lo = 0.6, hi = 1.4, times = "person.target_g", share = 0.3, group = "change" }
"person.change_at_s" = { dist = "uniform", lo = 5.0, hi = 20.0, share = 0.3, group = "change" }

[vary."material.name"]
dist = "choice"
values = ["rice", "water", "cereal"]
weights = [2.0, 1.0, 1.0]

[vary."material.name".when.cereal]
"cup.fill_g" = 80.0
"person.target_g" = { dist = "uniform", lo = 20.0, hi = 70.0 }
"""


@pytest.fixture(scope="module")
def population():
    spec = parse(tomllib.loads(DRAWS), "draws.toml", DRAWS)
    return spec, [spec.person_scenario(i) for i in range(spec.people)]


def test_draws_follow_their_distributions(population):
    from scipy import stats

    spec, people = population
    names = np.array([p["material"]["name"] for p in people])
    for name, share in (("rice", 0.5), ("water", 0.25), ("cereal", 0.25)):
        assert abs(np.mean(names == name) - share) < 4 * np.sqrt(share * (1 - share) / len(people))
    not_cereal = names != "cereal"
    targets = np.array([p["person"]["target_g"] for p in people])
    # Uniform on [40, 350] for rice and water (a KS test against the law, not against a sample of it) ...
    assert stats.kstest(targets[not_cereal], stats.uniform(40.0, 310.0).cdf).pvalue > 1e-3
    # ... and the cereal people's own law from their `when` table, with their own fill.
    assert stats.kstest(targets[~not_cereal], stats.uniform(20.0, 50.0).cdf).pvalue > 1e-3
    assert all(p["cup"]["fill_g"] == 80.0 for p, n in zip(people, names) if n == "cereal")
    finish = np.array([p["person"]["finish_s"] for p in people])
    assert stats.kstest(np.log(finish), stats.uniform(0.0, np.log(8.0)).cdf).pvalue > 1e-3
    # Truncated to the key's schema range [0, 2]: nothing outside, the law inside.
    delay = np.array([p["person"]["delay_s"] for p in people])
    assert delay.min() >= 0.0 and delay.max() <= 2.0
    trunc = stats.truncnorm((0 - 0.3) / 0.5, (2 - 0.3) / 0.5, loc=0.3, scale=0.5)
    assert stats.kstest(delay, trunc.cdf).pvalue > 1e-3


def test_relative_shared_and_grouped_draws(population):
    spec, people = population
    for p in people:
        name = p["material"]["name"]
        c = p["material"]["beverloo_c"]
        assert 0.7 * BUILTIN[name].beverloo_c <= c <= 1.3 * BUILTIN[name].beverloo_c
        change, at = p["person"]["change_target_g"], p["person"]["change_at_s"]
        assert (change is None) == (at is None)                     # a group is drawn together
        if change is not None:
            assert 0.6 * p["person"]["target_g"] <= change <= 1.4 * p["person"]["target_g"]
    share = np.mean([p["person"]["change_at_s"] is not None for p in people])
    assert abs(share - 0.3) < 4 * np.sqrt(0.3 * 0.7 / len(people))


def test_person_draw_is_independent_of_population_size():
    small = parse(tomllib.loads(DRAWS.replace("people = 1500", "people = 3")), "d.toml")
    big = parse(tomllib.loads(DRAWS.replace("people = 1500", "people = 40")), "d.toml")
    assert [small.person_scenario(i).values for i in range(3)] == [big.person_scenario(i).values for i in range(3)]
    assert small.person_scenario(0).values != small.person_scenario(1).values


def test_runs_are_paired_on_one_seed_and_differ_only_in_the_robot(tmp_path):
    spec = load_study(_study(tmp_path))
    runs = spec.runs("0.test")
    assert len(runs) == 4 and len({r.key for r in runs}) == 4
    a, b = (tomllib.loads(r.scenario_toml) for r in runs[:2])
    assert a["seed"] == b["seed"] and a["person"] == b["person"] and a["material"] == b["material"]
    assert a.get("robot", {}).get("policy", "belief_mpc") == "belief_mpc" and b["robot"]["policy"] == "fixed"
    assert spec.runs("0.other")[0].key != runs[0].key          # the package version is part of the key


# ------------------------------------------------------------- ledger and executors
def _ledger_rows(folder: Path) -> list[tuple]:
    db = sqlite3.connect(folder / "ledger.sqlite")
    try:
        return db.execute("SELECT key, person, policy, status, summary_json FROM runs ORDER BY key").fetchall()
    finally:
        db.close()


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    """The tiny study run straight through on the process pool: the reference for resume and Dask."""
    tmp = tmp_path_factory.mktemp("ref")
    path = _study(tmp)
    res = run_study(load_study(path), tmp / "out", workers=2)
    assert res.ran == 4 and res.failed == 0
    return path, tmp / "out"


def test_study_killed_by_sigkill_resumes_to_one_row_per_run(uninterrupted, tmp_path):
    """SIGKILL the driver after its first recorded run, then a pool worker mid-run of the resumed study:
    the ledger ends with exactly one row per run, and the report equals the uninterrupted study's."""
    path, ref = uninterrupted
    out = tmp_path / "out"
    driver = subprocess.Popen([sys.executable, "-m", "scenarios.cli", "study", str(path), "--out", str(out),
                               "--workers", "1", "--quiet"], cwd=ROOT, stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        deadline = time.time() + 300
        while time.time() < deadline and (not (out / "ledger.sqlite").exists() or not _count(out)):
            time.sleep(0.2)
        os.killpg(driver.pid, signal.SIGKILL)                # the driver and its pool, mid-study
        driver.wait(timeout=30)
    finally:
        if driver.poll() is None:
            os.killpg(driver.pid, signal.SIGKILL)
    first = _count(out)
    assert 1 <= first < 4
    assert cli.main(["study", str(path), "--out", str(out)]) == 2     # no silent overwrite without --resume
    resumed = subprocess.Popen([sys.executable, "-m", "scenarios.cli", "study", str(path), "--out", str(out),
                                "--workers", "1", "--resume", "--quiet"], cwd=ROOT, stdout=subprocess.PIPE,
                               stderr=subprocess.PIPE, text=True)
    killed = _kill_one_worker(resumed.pid)
    stdout, stderr = resumed.communicate(timeout=600)
    assert resumed.returncode == 0, stderr
    rows = _ledger_rows(out)
    assert len(rows) == 4 and len({r[0] for r in rows}) == 4 and all(r[3] == "done" for r in rows), rows
    assert killed and "pool restarted" in stdout, stdout
    from scenarios.study_report import write_report

    write_report(ref)
    assert (out / "report.md").read_text() == (ref / "report.md").read_text()
    ref_rows = {r[0]: without_timing(json.loads(r[4])) for r in _ledger_rows(ref)}
    assert {r[0]: without_timing(json.loads(r[4])) for r in rows} == ref_rows


def _count(out: Path) -> int:
    try:
        db = sqlite3.connect(out / "ledger.sqlite", timeout=5)
        try:
            return int(db.execute("SELECT COUNT(*) FROM runs").fetchone()[0])
        finally:
            db.close()
    except sqlite3.OperationalError:
        return 0


def _kill_one_worker(driver_pid: int, wait_s: float = 60.0) -> bool:
    """SIGKILL one spawned pool worker of the driver (not its resource tracker) once one is running."""
    deadline = time.time() + wait_s
    while time.time() < deadline:
        for child in _children(driver_pid):
            try:
                cmd = Path(f"/proc/{child}/cmdline").read_bytes().replace(b"\0", b" ")
            except OSError:
                continue
            if b"spawn_main" in cmd and b"resource_tracker" not in cmd:
                time.sleep(1.5)                               # mid-run: after start-up, before the end
                try:
                    os.kill(child, signal.SIGKILL)
                    return True
                except ProcessLookupError:
                    return False
        time.sleep(0.1)
    return False


def _children(pid: int) -> list[int]:
    try:
        return [int(x) for x in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()]
    except OSError:
        return []


def test_dask_local_cluster_gives_the_pool_rows(uninterrupted, tmp_path):
    pytest.importorskip("dask.distributed")
    path, ref = uninterrupted
    res = run_study(load_study(path), tmp_path / "dask", workers=2, scheduler="local")
    assert res.ran == 4 and res.failed == 0
    pool = {r[0]: without_timing(json.loads(r[4])) for r in _ledger_rows(ref)}
    dask = {r[0]: without_timing(json.loads(r[4])) for r in _ledger_rows(tmp_path / "dask")}
    assert dask == pool


def test_a_failing_run_is_a_failed_row_and_the_study_goes_on(tmp_path, monkeypatch):
    spec = load_study(_study(tmp_path))
    good = spec.runs("x")[:1]
    bad = RunSpec("badkey", 9, "fixed", good[0].scenario_toml.replace("particles = 300", "particles = -5"))
    monkeypatch.setattr(StudySpec, "runs", lambda self, version: [bad, *good])
    res = run_study(spec, tmp_path / "out", workers=1)
    assert res.ran == 2 and res.failed == 1
    rows = {r.key: r for r in Ledger(tmp_path / "out").rows()}
    assert rows["badkey"].status == "failed" and "particles" in rows["badkey"].error
    assert len(rows["badkey"].error.splitlines()) == 1
    assert rows[good[0].key].status == "done" and rows[good[0].key].summary["poured_g"] >= 0


def test_run_one_never_raises():
    out = run_one("not = [valid")
    assert out["summary"] is None and out["error"].startswith("TOMLDecodeError")


# -------------------------------------------------------------------------- report
def _row(person: int, policy: str, inter: float, **extra) -> Row:
    summary = {"interaction_s": inter, "human_work_j": 1.0, "rel_error": 0.01, "spill_g": 0.0, "convergence_s": 1.0,
               "target_g": 100.0, "material": "rice", "person_model": "rational",
               "pours": [{"interaction_s": inter}], **extra}
    return Row(f"{person}{policy}", person, policy, "done", None, "", summary, 1.0)


def test_paired_reduction_against_a_hand_computed_example():
    ours = [1.0, 2.0, 0.0, 5.0, 3.0, 1.0, 2.0]
    base = [10.0, 4.0, 0.0, 4.0, 6.0, 2.0, 8.0]
    by_person = {i: {"belief_mpc": {"interaction_s": a}, "admittance_only": {"interaction_s": b}}
                 for i, (a, b) in enumerate(zip(ours, base))}
    pr = paired_reduction(by_person, "belief_mpc", "admittance_only")
    reductions = [0.9, 0.5, -0.25, 0.5, 0.5, 0.75]          # person 2 has a zero baseline: no ratio
    assert pr.pairs == 7
    assert pr.median == pytest.approx(np.median(reductions))
    assert pr.p10 == pytest.approx(np.percentile(reductions, 10))
    assert pr.worse_share == pytest.approx(1 / 7)            # person 3 only
    assert pr.median_diff_s == pytest.approx(np.median([9.0, 2.0, 0.0, -1.0, 3.0, 1.0, 6.0]))   # base - ours > 0
    zero_base = paired_reduction({0: {"belief_mpc": {"interaction_s": 2.0}, "admittance_only": {"interaction_s": 0.0}}},
                                 "belief_mpc", "admittance_only")
    assert zero_base.worse_share == 1.0 and zero_base.median is None and zero_base.median_diff_s == -2.0
    from scipy.stats import wilcoxon

    assert pr.wilcoxon_p == pytest.approx(wilcoxon([9.0, 2.0, -1.0, 3.0, 1.0, 6.0]).pvalue)


def test_report_lists_every_baseline_and_the_failures():
    rows = [_row(i, p, t) for i in range(3) for p, t in (("belief_mpc", 1.0), ("fixed", 3.0), ("point_estimate", 2.0))]
    rows.append(Row("f", 3, "fixed", "failed", "ValueError: boom", "", None, None))
    text, figures = build(rows, {"name": "t", "ours": "belief_mpc", "policies": "belief_mpc,fixed,point_estimate"})
    assert "| fixed | 3 | 66.7 %" in text and "| point_estimate | 3 | 50.0 %" in text
    assert "- person 3, fixed: ValueError: boom" in text
    assert figures["paired"]["fixed"].median == pytest.approx(2 / 3)


def test_report_safety_table_counts_what_the_runs_say():
    def safe(speed, fallbacks, hits, reflexes, guard, joint=None):
        sf = {"max_ee_speed_mps": speed, "joint_limit_hits": hits, "overload_reflexes": reflexes,
              "speed_guard_ticks": guard}
        if joint is not None:          # summaries before 0.3.6 have no measured joint speed
            sf["max_joint_speed_share"] = joint
        return {"solver": {"fallbacks": fallbacks}, "safety": sf}
    rows = [_row(0, "belief_mpc", 1.0, **safe(0.2, 0, 0, 0, 0, 0.41)), _row(1, "belief_mpc", 1.0, **safe(0.26, 3, 0, 2, 5)),
            _row(2, "belief_mpc", 1.0, **safe(0.25, 0, 4, 0, 7, 0.87))]
    text, figures = build(rows, {"name": "t", "ours": "belief_mpc", "policies": "belief_mpc"})
    assert figures["safety"]["belief_mpc"] == {"runs": 3, "with_fallback": 1, "fallback_ticks": 3,
                                               "with_joint_limit_hit": 1, "max_joint_speed_share": 0.87,
                                               "max_speed_mps": 0.26, "above_speed_limit": 1, "with_reflex": 1,
                                               "guard_ticks": 12}
    assert "| belief_mpc | 3 | 1 | 3 | 1 | 0.870 | 0.2600 | 1 | 1 | 12 |" in text


def test_a_resumed_study_with_a_new_policy_runs_only_the_new_runs(uninterrupted, tmp_path):
    """Keys are the resolved scenarios: adding a policy (or a schema key with a default) keeps the recorded
    runs; only the new policy's runs execute."""
    path, ref = uninterrupted
    out = tmp_path / "out"
    import shutil

    shutil.copytree(ref, out)
    before = {r[0]: r[4] for r in _ledger_rows(out)}
    grown = _study(tmp_path, TINY.replace("fixed = {}", "fixed = {}\npoint_estimate = {}"), "grown.toml")
    res = run_study(load_study(grown), out, workers=1, resume=True)
    assert res.skipped == 4 and res.ran == 2 and res.failed == 0
    after = {r[0]: r[4] for r in _ledger_rows(out)}
    assert len(after) == 6 and all(after[k] == v for k, v in before.items())
    other = _study(tmp_path, TINY.replace('name = "tiny"', 'name = "other"'), "other.toml")
    with pytest.raises(ScenarioError, match="belongs to study 'tiny'"):
        run_study(load_study(other), out, workers=1, resume=True)


def test_a_fixed_list_value_is_drawn_as_is():
    """A list-valued key (fault times) set by a ``fixed`` distribution: was a raw TypeError (the draw looked
    the list up among the ``when`` tables)."""
    text = TINY + '\n"faults.ft_nan_at_s" = { dist = "fixed", value = [1.0, 3.3] }\n'     # TINY ends in [vary]
    spec = parse(tomllib.loads(text), "s.toml")
    assert spec.person_scenario(0)["faults"]["ft_nan_at_s"] == [1.0, 3.3]


def test_a_slice_of_people_runs_only_them_with_the_whole_studys_keys(uninterrupted, tmp_path, capsys):
    """``--people 1-1``: the runs of person 1 only, each with the key and summary the whole study gave it (so
    slices of one population can be run apart and read together); a malformed range is a one-line error."""
    path, ref = uninterrupted
    res = run_study(load_study(path), tmp_path / "slice", workers=1, people=(1, 1))
    assert res.total == 2 and res.ran == 2 and res.failed == 0
    whole = {r[0]: without_timing(json.loads(r[4])) for r in _ledger_rows(ref) if r[1] == 1}
    part = {r[0]: without_timing(json.loads(r[4])) for r in _ledger_rows(tmp_path / "slice")}
    assert part == whole and len(part) == 2
    for bad in ("3-1", "x-2", "5", "76-", "\u00b2-3", "2-9"):     # "2-9": past the tiny study's 2 people
        assert cli.main(["study", str(path), "--out", str(tmp_path / "bad"), "--people", bad]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "--people" in err[0], err
    assert not (tmp_path / "bad").exists()
    assert cli.main(["study", str(path), "--out", str(tmp_path / "cli"), "--people", "0-0", "--quiet"]) == 0
    assert {r[1] for r in _ledger_rows(tmp_path / "cli")} == {0}          # the CLI passes the slice on
