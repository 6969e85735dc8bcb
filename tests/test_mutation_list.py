"""The mutation check's list (tests/mutation_check.py) still names code that exists: each entry's text occurs
exactly once in its file, so `python tests/mutation_check.py` can apply every mutation. Session 28 found two
entries (the overload reflex's) that had rotted when the reflex moved into its compiled twin, which stopped
the whole check at the sixth entry. Catches: an entry whose code was edited, moved or duplicated."""

from __future__ import annotations

import importlib.util
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_every_mutation_names_code_that_is_there_once():
    spec = importlib.util.spec_from_file_location("mutation_check", ROOT / "tests" / "mutation_check.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    counts = {name: (ROOT / path).read_text().count(old) for name, (path, old, _) in module.MUT.items()}
    assert counts and all(n == 1 for n in counts.values()), {k: n for k, n in counts.items() if n != 1}
    # each mutation changes its code (an entry whose new text equals the old would be "caught" by nothing)
    assert all(old != new for _, old, new in module.MUT.values())
