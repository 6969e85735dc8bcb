"""The README's library example runs as written."""

from __future__ import annotations

from pathlib import Path


def test_readme_python_example_runs(capsys):
    text = (Path(__file__).parents[1] / "README.md").read_text()
    start = text.index("```python", text.index("## Library API")) + len("```python")
    code = text[start:text.index("```", start)]
    exec(compile(code, "README.md", "exec"), {})
    assert capsys.readouterr().out.split()[0] in ("tilt_pour", "stop")   # it printed a plan
