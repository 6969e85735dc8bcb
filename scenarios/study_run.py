"""Running a study: a pure worker function, two executors, and the driver that keeps the ledger.

``run_one(scenario_toml) -> outcome`` is the only thing a worker does: parse, validate, run, summarise.
It never raises (an exception becomes a failed outcome with its one-line error), it holds no state
between calls, and it is the same function on a local process pool and on a Dask cluster, so results
are identical row for row whatever runs them. Only the driver writes the ledger.

Executors:
- ``PoolExecutor``: ``concurrent.futures.ProcessPoolExecutor`` (spawned workers, one run each at a time).
  A worker that dies (SIGKILL, out of memory) breaks the pool: the driver starts a new one and submits
  the unfinished runs again; a run that was in flight through ``MAX_ATTEMPTS`` breaks is recorded failed.
- ``DaskExecutor``: a ``dask.distributed.Client`` on a scheduler address, or on a ``LocalCluster`` for
  ``--scheduler local`` (dask re-runs work of a lost worker itself; ``KilledWorker`` becomes a failed row).
"""

from __future__ import annotations

import concurrent.futures as cf
import hashlib
import multiprocessing
import os
import re
import time
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterator

from scenarios.ledger import LEDGER_NAME, Ledger
from scenarios.schema import ScenarioError, validate
from scenarios.study_spec import RunSpec, StudySpec

MAX_ATTEMPTS = 3
INFRA = "infrastructure:"    # prefix of failures that are not the run's own (a dead worker): retried by --resume


def one_line(exc: BaseException) -> str:
    text = f"{type(exc).__name__}: {exc}".strip().splitlines()
    return text[0] if text else type(exc).__name__


def run_one(scenario_toml: str, outputs_dir: str | None = None) -> dict[str, Any]:
    """Run one resolved scenario: ``{"summary": dict | None, "error": str | None, "wall_s": float}``."""
    t0 = time.perf_counter()
    try:
        from scenarios.runner import run_episode
        from scenarios.summary import summarise

        s = validate(tomllib.loads(scenario_toml), "<study run>")
        result = run_episode(s)
        summary = summarise(result)
        if outputs_dir is not None:
            from scenarios.outputs import write_run

            write_run(result, summary, Path(outputs_dir))
        return {"summary": summary, "error": None, "wall_s": time.perf_counter() - t0}
    except Exception as exc:          # a failing run is a row, never the end of the study
        return {"summary": None, "error": one_line(exc), "wall_s": time.perf_counter() - t0}


@dataclass
class Outcome:
    run: RunSpec
    summary: dict[str, Any] | None
    error: str | None
    wall_s: float | None


def _retry_or_fail(r: RunSpec, attempts: dict[str, int], todo: list[RunSpec]) -> Iterator[Outcome]:
    """A run that died with its worker: queue it again, or after ``MAX_ATTEMPTS`` record it failed."""
    attempts[r.key] += 1
    if attempts[r.key] >= MAX_ATTEMPTS:
        yield Outcome(r, None, f"{INFRA} worker died {MAX_ATTEMPTS} times while running it", None)
    else:
        todo.insert(0, r)


class PoolExecutor:
    """A local process pool (the default; needs nothing beyond the standard library)."""

    name = "pool"

    def __init__(self, workers: int) -> None:
        self.workers = workers
        self.pool: cf.ProcessPoolExecutor | None = None
        self.restarts = 0

    def _new_pool(self) -> cf.ProcessPoolExecutor:
        return cf.ProcessPoolExecutor(max_workers=self.workers, mp_context=multiprocessing.get_context("spawn"))

    def run(self, runs: list[RunSpec], outputs: Callable[[RunSpec], str | None]) -> Iterator[Outcome]:
        """At most ``workers`` runs in flight, so a worker's death breaks only runs that were running."""
        attempts = {r.key: 0 for r in runs}
        todo = list(runs)
        while todo:
            self.pool = self._new_pool()
            in_flight: dict[cf.Future, RunSpec] = {}
            broken = False
            try:
                while (todo or in_flight) and not broken:
                    while todo and len(in_flight) < self.workers:
                        r = todo.pop(0)
                        in_flight[self.pool.submit(run_one, r.scenario_toml, outputs(r))] = r
                    done, _ = cf.wait(in_flight, return_when=cf.FIRST_COMPLETED)
                    for fut in done:
                        r = in_flight.pop(fut)
                        try:
                            res = fut.result()
                        except cf.process.BrokenProcessPool:
                            broken = True
                            yield from _retry_or_fail(r, attempts, todo)
                            continue
                        yield Outcome(r, res["summary"], res["error"], res["wall_s"])
                if broken:                      # the runs still in flight died with the pool: run them again
                    for r in in_flight.values():
                        yield from _retry_or_fail(r, attempts, todo)
                    self.restarts += 1
            finally:
                self.pool.shutdown(wait=True, cancel_futures=True)

    def close(self) -> None:
        if self.pool is not None:
            self.pool.shutdown(wait=False, cancel_futures=True)


class DaskExecutor:
    """The same worker function on a Dask cluster (``pip install 'phri-pour[cluster]'``)."""

    name = "dask"

    def __init__(self, scheduler: str, workers: int) -> None:
        try:
            from dask.distributed import Client, LocalCluster
        except ImportError:
            raise ScenarioError("--scheduler: needs dask.distributed, not installed (pip install "
                                "'phri-pour[cluster]')") from None
        self.cluster = None
        if scheduler == "local":
            self.cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                        dashboard_address=None)
            self.client = Client(self.cluster)
        else:
            try:
                self.client = Client(scheduler, timeout="20s")
            except (OSError, TimeoutError, ValueError) as exc:
                raise ScenarioError(f"--scheduler: cannot reach {scheduler!r} ({one_line(exc)})") from None
        self.restarts = 0

    def run(self, runs: list[RunSpec], outputs: Callable[[RunSpec], str | None]) -> Iterator[Outcome]:
        from dask.distributed import as_completed

        futures = {self.client.submit(run_one, r.scenario_toml, outputs(r), key=f"pour-run-{r.key}", pure=False): r
                   for r in runs}
        for fut in as_completed(list(futures)):
            r = futures[fut]
            try:
                res = fut.result()
            except Exception as exc:        # KilledWorker after dask's own retries, a lost scheduler, ...
                yield Outcome(r, None, f"{INFRA} {one_line(exc)}", None)
                continue
            yield Outcome(r, res["summary"], res["error"], res["wall_s"])

    def close(self) -> None:
        self.client.close()
        if self.cluster is not None:
            self.cluster.close()


@dataclass
class StudyResult:
    total: int
    skipped: int
    ran: int = 0
    failed: int = 0
    wall_s: float = 0.0
    restarts: int = 0
    errors: list[str] = field(default_factory=list)


def source_fingerprint() -> str:
    """A hash of the package's source files: run keys hold the version, this tells code edits within one."""
    root = Path(__file__).resolve().parents[1]
    h = hashlib.sha256()
    for pkg in ("sim", "control", "belief", "planner", "scenarios"):
        for f in sorted((root / pkg).glob("*.py")):
            h.update(f.name.encode())
            h.update(f.read_bytes())
    return h.hexdigest()[:16]


def open_ledger(spec: StudySpec, out: Path, resume: bool, version: str, runs: list[RunSpec] | None = None,
                warn: Callable[[str], None] | None = None) -> Ledger:
    """The study folder's ledger; refuses to mix studies, versions or changed runs, or to overwrite a study
    without ``--resume``; warns when the source changed within the version."""
    exists = (out / LEDGER_NAME).exists()
    ledger = Ledger(out)
    meta = ledger.meta()
    if exists and meta and not resume:
        ledger.close()
        raise ScenarioError(f"{out}: already holds the ledger of study {meta.get('name')!r}; pass --resume to "
                            f"continue it, or choose another --out")
    if meta and meta.get("name") != spec.name:
        ledger.close()
        raise ScenarioError(f"{out}: its ledger belongs to study {meta.get('name')!r}, not {spec.name!r}; choose "
                            f"another --out")
    if meta and meta.get("version") != version:
        ledger.close()
        raise ScenarioError(f"{out}: its ledger was written by version {meta.get('version')}, this is {version} "
                            f"(every run key would differ); choose another --out")
    # A resumed study may have gained people or policies: runs already recorded keep their keys (the
    # key is the resolved scenario), only the new ones run; the report follows the latest file. A run
    # whose (person, policy) is recorded under another key means the file changed what it runs: refused.
    recorded = ledger.pairs()
    for r in runs or ():
        old = recorded.get((r.person, r.policy))
        if old is not None and old != r.key:
            ledger.close()
            raise ScenarioError(f"{spec.path}: person {r.person}, {r.policy}: the study file now resolves to another "
                                f"scenario than the one recorded in {out}; choose another --out")
    fingerprint = source_fingerprint()
    if meta and meta.get("source") not in (None, fingerprint) and warn is not None:
        warn(f"{out}: the source changed since this ledger began (fingerprint {meta.get('source')} -> "
             f"{fingerprint}, same version {version}); recorded runs stand as they are")
    ledger.set_meta(source=fingerprint)
    ledger.set_meta(name=spec.name, spec=spec.text, path=spec.path, version=version, ours=spec.ours,
                    policies=",".join(spec.policies), compare=",".join(spec.compare))
    return ledger


def make_executor(scheduler: str | None, workers: int):
    return PoolExecutor(workers) if scheduler is None else DaskExecutor(scheduler, workers)


def parse_people(text: str | None) -> tuple[int, int] | None:
    """``--people LO-HI`` (inclusive, 0-based) as a pair; None when not given."""
    if text is None:
        return None
    m = re.fullmatch(r"([0-9]+)-([0-9]+)", text)
    if m is None or int(m.group(1)) > int(m.group(2)):
        raise ScenarioError(f"--people: expected LO-HI with 0 <= LO <= HI (e.g. 76-99), got {text!r}")
    return int(m.group(1)), int(m.group(2))


def run_study(spec: StudySpec, out: Path, workers: int | None = None, scheduler: str | None = None,
              resume: bool = False, limit: int | None = None, outputs: bool = False,
              people: tuple[int, int] | None = None,
              on_progress: Callable[[int, int, int], None] | None = None,
              warn: Callable[[str], None] | None = None) -> StudyResult:
    """Run every (person, policy) run not yet in the ledger (at most ``limit`` of them; only people
    ``people[0]..people[1]``, inclusive, when given: a slice of the population, the same keys as the whole)."""
    from scenarios.summary import version

    ver = version()
    runs = spec.runs(ver)
    if people is not None:
        runs = [r for r in runs if people[0] <= r.person <= people[1]]
    out.mkdir(parents=True, exist_ok=True)
    ledger = open_ledger(spec, out, resume, ver, runs, warn)
    try:
        done = ledger.done_keys()
        pending = [r for r in runs if r.key not in done]
        skipped = len(runs) - len(pending)
        if limit is not None:
            pending = pending[:limit]
        result = StudyResult(total=len(runs), skipped=skipped)
        workers = workers or os.cpu_count() or 1

        def outputs_dir(r: RunSpec) -> str | None:
            return str(out / "runs" / f"p{r.person:04d}-{r.policy}") if outputs else None

        t0 = time.perf_counter()
        if pending:
            executor = make_executor(scheduler, workers)
            try:
                for o in executor.run(pending, outputs_dir):
                    ledger.record(o.run.key, o.run.person, o.run.policy, o.run.scenario_toml, o.summary, o.error,
                                  o.wall_s)
                    result.ran += 1
                    if o.error is not None:
                        result.failed += 1
                        result.errors.append(f"person {o.run.person} {o.run.policy}: {o.error}")
                    if on_progress is not None:
                        on_progress(skipped + result.ran, len(runs), result.failed)
            finally:
                executor.close()
                result.restarts = executor.restarts
        result.wall_s = time.perf_counter() - t0
        return result
    finally:
        ledger.close()

