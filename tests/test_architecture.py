"""Dependencies point one way (DESIGN.md section 3): checked on the import statements of every module."""

from __future__ import annotations

import ast
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).parents[1]
STDLIB = set(sys.stdlib_module_names)
ALLOWED = {
    # folder: third-party and first-party top-level modules it may import (besides the standard library)
    "sim": {"numpy", "mujoco", "sim"},
    "control": {"numpy", "numba",
                "llvmlite", "pinocchio", "osqp", "qpsolvers", "scipy", "example_robot_data", "control"},
    "belief": {"numpy", "belief"},
    "planner": {"numpy", "numba", "casadi", "belief", "planner", "sim.flow_laws", "sim.tilted_cylinder"},
}


def _imports(path: Path) -> set[str]:
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names |= {f"{node.module}.{a.name}" for a in node.names}      # "from sim import flow_laws" -> sim.flow_laws
    return names


@pytest.mark.parametrize("folder", sorted(ALLOWED))
def test_imports_stay_in_their_room(folder):
    allowed = ALLOWED[folder]
    for path in sorted((ROOT / folder).glob("*.py")):
        for name in _imports(path):
            top = name.split(".")[0]
            if top in STDLIB or top == "__future__":
                continue
            ok = top in allowed or name in allowed or any(name.startswith(a + ".") for a in allowed)
            if folder == "planner" and top == "sim":      # the pure-math modules only
                ok = any(name == m or name.startswith(m + ".") for m in ("sim.flow_laws", "sim.tilted_cylinder"))
            assert ok, f"{path.relative_to(ROOT)} imports {name}, outside what {folder}/ may import"


@pytest.mark.parametrize("module", ["flow_laws.py", "tilted_cylinder.py"])
def test_pure_world_math_imports_nothing_of_ours(module):
    names = _imports(ROOT / "sim" / module)
    assert all(n.split(".")[0] in STDLIB | {"__future__", "numpy"} for n in names), names


@pytest.mark.parametrize("module", ["robot.py", "sense.py", "learn.py", "plan_client.py", "command.py", "robot_io.py",
                                    "pacing.py", "less_readings.py"])
def test_the_robot_stack_imports_nothing_of_the_world(module):
    """The robot's side of scenarios/ (its stack and the hardware boundary) owns its constants: nothing
    from sim/ (the planner's pure flow laws come in through planner/ only)."""
    names = _imports(ROOT / "scenarios" / module)
    assert not any(n.split(".")[0] == "sim" for n in names), names
