"""Re-run recorded study runs with the current code, into a new ledger (same keys, people and policies).

    python studies/rerun.py SRC_LEDGER[,SRC_LEDGER...] OUT_DIR [--policies A,B] [--people LO-HI]
                            [--reflex-only] [--workers N]

Rows keep the source ledgers' keys (their summaries carry today's version; the ledger's study table
records the version, the sources and the selection). Each run's scenario is the one the source ledger recorded (fully resolved: person, world, policy keys), so a
rerun is the same person, world and seed under today's robot. Lockstep runs are deterministic: a change that
cannot act in a run (``--reflex-only``: the overload reflex never triggered in it, so a change to the reflex's
release cannot alter it) leaves it identical, and only the runs it can act in need running again.
``studies/paired.py OLD,OUT_DIR/ledger.sqlite ...`` then reads the reruns in place of the old runs (later
ledgers win).
"""
from __future__ import annotations

import argparse
import json
import os
import sqlite3
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from scenarios.ledger import Ledger                          # noqa: E402
from scenarios.study_run import PoolExecutor, parse_people   # noqa: E402
from scenarios.study_spec import RunSpec                     # noqa: E402


def selected(sources: list[str], policies: set[str] | None, people: tuple[int, int],
             reflex_only: bool) -> list[RunSpec]:
    """The recorded done runs that match (the last source wins for a (person, policy) in several)."""
    runs: dict[tuple[int, str], RunSpec] = {}
    for src in sources:
        for key, person, policy, toml, sj in sqlite3.connect(src).execute(
                "SELECT key, person, policy, scenario_toml, summary_json FROM runs WHERE status = 'done'"):
            if policies is not None and policy not in policies or not people[0] <= person <= people[1]:
                continue
            if reflex_only and json.loads(sj)["safety"].get("overload_reflexes", 0) == 0:
                continue
            runs[(person, policy)] = RunSpec(key, person, policy, toml)
    return [runs[k] for k in sorted(runs)]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("sources")
    ap.add_argument("out")
    ap.add_argument("--policies", default=None)
    ap.add_argument("--people", default="0-1000000")
    ap.add_argument("--reflex-only", action="store_true")
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    a = ap.parse_args(argv)
    runs = selected(a.sources.split(","), None if a.policies is None else set(a.policies.split(",")),
                    parse_people(a.people), a.reflex_only)
    print(f"{len(runs)} runs to re-run", flush=True)
    t0 = time.perf_counter()
    from scenarios.summary import version

    with Ledger(a.out) as ledger:
        ledger.set_meta(name="rerun", version=version(), rerun_of=a.sources,
                        selection=f"policies={a.policies} people={a.people} reflex_only={a.reflex_only}")
        done = ledger.done_keys()
        todo = [r for r in runs if r.key not in done]
        executor = PoolExecutor(a.workers)
        try:
            for o in executor.run(todo, lambda r: None):
                ledger.record(o.run.key, o.run.person, o.run.policy, o.run.scenario_toml, o.summary, o.error,
                              o.wall_s)
                s = o.summary or {}
                print(f"person {o.run.person} {o.run.policy}: {o.error or s.get('interaction_s')} s", flush=True)
        finally:
            executor.close()
    print(f"{len(todo)} runs in {time.perf_counter() - t0:.0f} s", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
