"""studies/rerun.py picks the recorded runs a change can act in, and the last ledger wins."""
from __future__ import annotations

import importlib.util
from pathlib import Path

from scenarios.ledger import Ledger

ROOT = Path(__file__).resolve().parents[1]


def _rerun_module():
    spec = importlib.util.spec_from_file_location("rerun", ROOT / "studies" / "rerun.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _summary(reflexes: int) -> dict:
    return {"safety": {"overload_reflexes": reflexes}, "interaction_s": 1.0}


def test_rerun_selects_reflex_runs_by_policy_and_people_with_the_last_ledger_winning(tmp_path):
    with Ledger(tmp_path / "a") as a:
        a.record("k1", 1, "ours", "old", _summary(1), None, 1.0)
        a.record("k2", 2, "ours", "x", _summary(0), None, 1.0)      # never braked: a reflex change cannot act
        a.record("k3", 3, "base", "y", _summary(2), None, 1.0)
        a.record("k4", 90, "ours", "z", _summary(1), None, 1.0)     # outside the people asked for
        a.record("k5", 4, "ours", "w", None, "boom", 1.0)           # failed: nothing to re-run
        a.record("k6", 5, "other", "v", _summary(1), None, 1.0)     # a policy not asked for
        a.record("k7", 75, "ours", "u", _summary(1), None, 1.0)     # the range's last person
    with Ledger(tmp_path / "b") as b:
        b.record("k1", 1, "ours", "new", _summary(1), None, 1.0)
    rerun = _rerun_module()
    runs = rerun.selected([str(tmp_path / "a" / "ledger.sqlite"), str(tmp_path / "b" / "ledger.sqlite")],
                          {"ours", "base"}, (0, 75), reflex_only=True)
    assert [(r.person, r.policy, r.scenario_toml) for r in runs] == [(1, "ours", "new"), (3, "base", "y"),
                                                                      (75, "ours", "u")]
    every = rerun.selected([str(tmp_path / "a" / "ledger.sqlite")], None, (0, 100), reflex_only=False)
    assert [r.key for r in every] == ["k1", "k2", "k3", "k6", "k7", "k4"]
    some = rerun.selected([str(tmp_path / "a" / "ledger.sqlite")], None, (2, 5), reflex_only=False)
    assert [r.key for r in some] == ["k2", "k3", "k6"]
