"""Fuzzing the scenario schema with hypothesis: every key of ``SCHEMA``, valid and invalid.

- Valid draws (every key inside its type, range and choices) either validate or fail a cross-check with
  the one-line ``ScenarioError`` naming the file; nothing else ever escapes ``validate``.
- One corrupted key (wrong type, out of range, NaN, inf, unknown key) always gives a ``ScenarioError``
  whose one line names that key.
- A few drawn valid scenarios run for 1 s of simulated time: no exception, every command finite, the
  hand inside its speed limit, every joint inside its position limit (the population-scale campaign is
  the study ``studies/fuzz.toml``).
"""

from __future__ import annotations

import math

import numpy as np
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from scenarios.runner import run_episode
from scenarios.schema import _NUM, SCHEMA, ScenarioError, validate

SKIP = {("", "name"), ("", "description"), ("", "duration_s")}


def _value(spec):
    if spec.choices is not None:
        return st.sampled_from(spec.choices)
    if spec.type is bool:
        return st.booleans()
    if spec.type is int:
        return st.integers(int(spec.lo), int(min(spec.hi, 10_000)))
    if spec.type is _NUM:
        lo = spec.lo if spec.lo is not None else 0.0
        hi = spec.hi if spec.hi is not None else 1.0
        return st.floats(lo, hi, allow_nan=False, allow_infinity=False)
    if spec.type is list:
        return st.lists(st.floats(0.0, 5.0), max_size=2)
    return st.text(max_size=5)


@st.composite
def raw_scenarios(draw, keys_per_section: int = 4):
    """A raw TOML table: name and target, plus a few drawn keys from every section."""
    raw = {"name": "fuzz", "duration_s": 1.0, "person": {"target_g": draw(st.floats(20.0, 300.0))}}
    for section, keys in SCHEMA.items():
        names = [k for k in keys if (section, k) not in SKIP and not (section == "person" and k == "target_g")]
        for key in draw(st.lists(st.sampled_from(names), max_size=keys_per_section, unique=True)):
            value = draw(_value(keys[key]))
            (raw if section == "" else raw.setdefault(section, {}))[key] = value
    return raw


@settings(max_examples=300, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(raw_scenarios())
def test_valid_draws_validate_or_fail_with_one_line(raw):
    try:
        validate(raw, "fuzz.toml")
    except ScenarioError as exc:
        msg = str(exc)
        assert msg.startswith("fuzz.toml: ") and "\n" not in msg


BAD_VALUES = st.sampled_from(["text", float("nan"), float("inf"), -1e12, 1e12, True, [1, "x"]])


@settings(max_examples=300, deadline=None, derandomize=True)
@given(st.sampled_from([(s, k) for s, ks in SCHEMA.items() for k in ks if (s, k) not in SKIP]), BAD_VALUES)
def test_one_corrupted_key_is_named_in_one_line(where, bad):
    section, key = where
    spec = SCHEMA[section][key]
    raw = {"name": "fuzz", "person": {"target_g": 100.0}}
    (raw if section == "" else raw.setdefault(section, {}))[key] = bad
    try:
        validate(raw, "fuzz.toml")
    except ScenarioError as exc:
        msg = str(exc)
        assert "\n" not in msg and key in msg, msg
        return
    # Only a value the key really allows may pass: a bool for a bool key, a number inside its range, a
    # string among its choices or free text.
    ok_bool = spec.type is bool and isinstance(bad, bool)
    ok_text = spec.type is str and isinstance(bad, str) and spec.choices is None
    ok_num = (spec.type is _NUM and isinstance(bad, float) and math.isfinite(bad)
              and (spec.lo is None or spec.lo <= bad <= spec.hi))
    assert ok_bool or ok_text or ok_num, (section, key, bad)


def test_unknown_keys_and_sections_are_named():
    for raw, needle in (({"name": "f", "person": {"target_g": 9.0, "tagret_g": 1.0}}, "tagret_g"),
                        ({"name": "f", "person": {"target_g": 9.0}, "robto": {}}, "robto")):
        try:
            validate(raw, "fuzz.toml")
        except ScenarioError as exc:
            assert needle in str(exc) and "\n" not in str(exc)
        else:
            raise AssertionError("accepted an unknown key")


@settings(max_examples=24, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(raw_scenarios(keys_per_section=3))
def test_drawn_valid_scenarios_run_safely(raw):
    raw.setdefault("record", {}).update(trace=False, plots=False)
    robot = raw.setdefault("robot", {})
    robot["particles"] = min(robot.get("particles", 500), 2000)
    try:
        s = validate(raw, "fuzz.toml")
    except ScenarioError:
        assume(False)                      # only valid draws count towards the 24 examples
    res = run_episode(s)
    rows = res.trace.rows
    assert len(rows) > 0 and np.all(np.isfinite(rows[:, 2:16]))                  # q, dq on MuJoCo states
    cmd = rows[:, 22:34]                                                            # u_h and u_r: the command
    assert np.all(np.isfinite(cmd))
    assert np.all(np.isfinite(res.robot.q_ref))
    model = res.robot.model
    q, dq = rows[:, 2:9], rows[:, 9:16]
    assert np.all(q >= model.q_min) and np.all(q <= model.q_max)
    assert np.all(np.abs(dq) <= model.dq_max)
    assert float(rows[:, 51].max()) <= 0.25                                         # collaborative hand speed
