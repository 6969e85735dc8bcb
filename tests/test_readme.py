"""The README's library example runs as written."""

from __future__ import annotations

from pathlib import Path


def test_readme_python_example_runs(capsys):
    text = (Path(__file__).parents[1] / "README.md").read_text()
    start = text.index("```python", text.index("## Library API")) + len("```python")
    code = text[start:text.index("```", start)]
    exec(compile(code, "README.md", "exec"), {})
    assert capsys.readouterr().out.split()[0] in ("tilt_pour", "stop")   # it printed a plan


def test_readme_replay_example_runs():
    """The hardware-boundary example: record a run, replay it through a fresh stack (it asserts itself)."""
    text = (Path(__file__).parents[1] / "README.md").read_text()
    start = text.index("```python", text.index("scenarios.robot_io.RobotIO")) + len("```python")
    code = text[start:text.index("```", start)]
    assert "replay(robot, rec).mismatches == 0" in code
    exec(compile(code, "README.md", "exec"), {})


def test_readme_default_run_figures_match_a_fresh_run():
    """The README's printed default run (poured, target, interaction, human work) is what `pour run` gives
    now: the runs are seeded and bit-reproducible, so a figure typed by hand or left from an older version
    fails here."""
    import re

    from scenarios.runner import run_episode
    from scenarios.schema import default_scenario_path, load
    from scenarios.summary import summarise

    text = (Path(__file__).parents[1] / "README.md").read_text()
    m = re.search(r"rice-150g \[belief_mpc, person rational\]: poured ([\d.]+) g of ([\d.]+) g .*?\n"
                  r"\s+interaction ([\d.]+) s, human work ([\d.]+) J", text)
    assert m, "the README's default run block is missing"
    s = summarise(run_episode(load(default_scenario_path())))
    fresh = (f"{s['poured_g']:.1f}", f"{s['target_g']:.1f}", f"{s['interaction_s']:.2f}", f"{s['human_work_j']:.2f}")
    assert m.groups() == fresh, (m.groups(), fresh)


def test_readme_scenario_table_is_the_regenerated_one():
    """The README's shipped-scenario table is docs/shipped_runs.md, which `make figures` rewrites from fresh
    runs (python -m scenarios.shipped_table)."""
    root = Path(__file__).parents[1]
    rows = [line for line in (root / "docs" / "shipped_runs.md").read_text().splitlines() if line.startswith("|")]
    assert len(rows) >= 10
    assert "\n".join(rows) in (root / "README.md").read_text()
