"""The study ledger: one SQLite database per study folder (DESIGN.md section 9).

One row per (person, policy) run, keyed by a hash of the fully resolved scenario and the package
version. Only the driver writes, one committed transaction per finished run (WAL journal), so a driver
killed at any moment leaves every finished run recorded exactly once and nothing half-written; the
primary key makes a re-recorded run replace its row instead of adding one.
"""

from __future__ import annotations

import json
import sqlite3
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

LEDGER_NAME = "ledger.sqlite"

_SCHEMA = """
CREATE TABLE IF NOT EXISTS runs (
    key TEXT PRIMARY KEY,
    person INTEGER NOT NULL,
    policy TEXT NOT NULL,
    status TEXT NOT NULL CHECK (status IN ('done', 'failed')),
    error TEXT,
    scenario_toml TEXT NOT NULL,
    summary_json TEXT,
    wall_s REAL,
    finished_at REAL NOT NULL
);
CREATE TABLE IF NOT EXISTS study (
    field TEXT PRIMARY KEY,
    value TEXT NOT NULL
);
"""


@dataclass(frozen=True)
class Row:
    key: str
    person: int
    policy: str
    status: str
    error: str | None
    scenario_toml: str
    summary: dict[str, Any] | None
    wall_s: float | None


class Ledger:
    """The runs of one study folder."""

    def __init__(self, folder: str | Path) -> None:
        self.path = Path(folder) / LEDGER_NAME
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.db = sqlite3.connect(self.path, timeout=30.0)
        self.db.execute("PRAGMA journal_mode=WAL")
        self.db.execute("PRAGMA synchronous=NORMAL")
        self.db.executescript(_SCHEMA)
        self.db.commit()

    def close(self) -> None:
        self.db.close()

    def __enter__(self) -> "Ledger":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ----------------------------------------------------------------- meta
    def set_meta(self, **fields: str) -> None:
        with self.db:
            self.db.executemany("INSERT OR REPLACE INTO study (field, value) VALUES (?, ?)", fields.items())

    def meta(self) -> dict[str, str]:
        return dict(self.db.execute("SELECT field, value FROM study").fetchall())

    # ----------------------------------------------------------------- runs
    def done_keys(self) -> set[str]:
        """Runs that need no rerun: done, or failed by their own error (deterministic for the same scenario);
        failures of the infrastructure (a dead worker, a lost scheduler) are run again on resume."""
        return {k for (k,) in self.db.execute("SELECT key FROM runs WHERE status = 'done' OR error NOT LIKE "
                                               "'infrastructure:%'")}

    def pairs(self) -> dict[tuple[int, str], str]:
        """(person, policy) -> key of every recorded run."""
        return {(p, pol): k for k, p, pol in self.db.execute("SELECT key, person, policy FROM runs")}

    def record(self, key: str, person: int, policy: str, scenario_toml: str, summary: dict | None,
               error: str | None, wall_s: float | None) -> None:
        """Store one finished run (done with its summary, or failed with its one-line error)."""
        status = "done" if error is None else "failed"
        with self.db:
            self.db.execute(
                "INSERT OR REPLACE INTO runs (key, person, policy, status, error, scenario_toml, summary_json, "
                "wall_s, finished_at) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)",
                (key, person, policy, status, error, scenario_toml,
                 None if summary is None else json.dumps(summary, sort_keys=True), wall_s, time.time()))

    def rows(self) -> list[Row]:
        cur = self.db.execute("SELECT key, person, policy, status, error, scenario_toml, summary_json, wall_s "
                              "FROM runs ORDER BY person, policy")
        return [Row(k, p, pol, st, err, toml, None if sj is None else json.loads(sj), w)
                for k, p, pol, st, err, toml, sj, w in cur]

    def count(self) -> int:
        return int(self.db.execute("SELECT COUNT(*) FROM runs").fetchone()[0])
