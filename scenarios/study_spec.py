"""Study files: a population of people x policies, drawn from distributions over scenario keys.

A study file (TOML)::

    [study]
    name = "quick"
    base = "../scenarios/rice_150g.toml"   # optional base scenario (relative to this file, or a shipped name)
    people = 24                             # population size
    seed = 1                                # seed of the population draw
    ours = "belief_mpc"                     # the policy compared against every other one in the report
    compare = ["belief_mpc"]                # optional: more policies (variants of ours) to pair likewise

    [policies]                              # name = robot keys; a name that is a [robot] policy value needs none
    belief_mpc = {}
    belief_mpc_grid = { policy = "belief_mpc", belief = "grid" }
    admittance_only = {}

    [base]                                  # any scenario keys, applied over the base file
    duration_s = 45.0
    [base.robot]
    particles = 2000

    [vary]                                  # "section.key" (or a top-level key) = a distribution
    "person.target_g" = { dist = "uniform", lo = 40.0, hi = 350.0 }
    "person.model" = { dist = "choice", values = ["rational", "noisy"], weights = [0.8, 0.2] }
    "material.beverloo_c" = { dist = "uniform", lo = 0.7, hi = 1.3, times = "nominal" }

Distributions: ``uniform`` (lo, hi), ``loguniform`` (lo, hi > 0), ``normal`` (mean, std; truncated to
the key's range and to optional lo/hi), ``choice`` (values, optional weights), ``fixed`` (value). Any of
them may add ``share`` (probability that the key is set at all; otherwise the base value stays),
``group`` (keys of one group share that draw: set together or not at all), ``times`` (the draw
multiplies a reference: ``"nominal"`` = the built-in value of a [material] key for the material drawn,
or an earlier key such as ``"person.target_g"``) and ``round`` (decimals). A ``choice`` may add
``when.<value>`` tables of further distributions that replace the top-level ones for people who drew
that value (e.g. a smaller fill and lower targets for cereal); keys with ``when`` tables are drawn first,
then the others in file order (a ``times`` reference must be drawn before the key that uses it). TOML
inline tables are closed, so a key with a ``when`` is written as a table: ``[vary."material.name"]``
then ``[vary."material.name".when.cereal]``.

Every person gets a seed of their own and is run with every policy on that seed (paired design). A
drawn person whose scenario does not validate (e.g. a target above the fill) is drawn again, up to
``MAX_REDRAWS`` times: the population is the distribution conditioned on a runnable scenario.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from scenarios.schema import SCHEMA, Scenario, ScenarioError, _check, read_toml, shipped_scenarios, validate
from scenarios.toml_out import dumps
from sim.materials import BUILTIN

DISTS = ("uniform", "loguniform", "normal", "choice", "fixed")
DIST_KEYS = {"uniform": {"lo", "hi"}, "loguniform": {"lo", "hi"}, "normal": {"mean", "std", "lo", "hi"},
             "choice": {"values", "weights", "when"}, "fixed": {"value"}}
COMMON_KEYS = {"dist", "share", "group", "times", "round"}
REQUIRED_KEYS = {"uniform": {"lo", "hi"}, "loguniform": {"lo", "hi"}, "normal": {"mean", "std"},
                 "choice": {"values"}, "fixed": {"value"}}
STUDY_KEYS = {"name", "base", "people", "seed", "ours", "compare", "description"}
MAX_REDRAWS = 50


def _err(path: str, where: str, msg: str) -> ScenarioError:
    return ScenarioError(f"{path}: {where}: {msg}")


def split_key(path: str, where: str, dotted: str) -> tuple[str, str]:
    """'person.target_g' -> ('person', 'target_g'); 'seed' -> ('', 'seed'), checked against the schema."""
    section, _, key = dotted.rpartition(".")
    if section not in SCHEMA or key not in SCHEMA[section]:
        raise _err(path, where, f"{dotted!r} is not a scenario key (see 'pour schema'; write section.key)")
    if (section, key) in (("", "name"), ("robot", "policy")):
        raise _err(path, where, f"{dotted!r} is set by the study itself, it cannot vary")
    return section, key


@dataclass(frozen=True)
class Dist:
    """One distribution over one scenario key."""

    section: str
    key: str
    kind: str
    args: dict[str, Any]
    share: float = 1.0
    group: str | None = None
    times: str | None = None
    round: int | None = None
    when: dict[Any, tuple["Dist", ...]] = field(default_factory=dict)

    @property
    def dotted(self) -> str:
        return f"{self.section}.{self.key}" if self.section else self.key

    def draw(self, rng: np.random.Generator) -> Any:
        a, spec = self.args, SCHEMA[self.section][self.key]
        if self.kind == "fixed":
            return a["value"]
        if self.kind == "choice":
            values = a["values"]
            return values[int(rng.choice(len(values), p=a.get("weights")))]
        if self.kind == "uniform":
            v = float(rng.uniform(a["lo"], a["hi"]))
        elif self.kind == "loguniform":
            v = float(math.exp(rng.uniform(math.log(a["lo"]), math.log(a["hi"]))))
        else:                                   # truncated normal by rejection, then clipped
            lo = max(a.get("lo", -math.inf), spec.lo if spec.lo is not None and self.times is None else -math.inf)
            hi = min(a.get("hi", math.inf), spec.hi if spec.hi is not None and self.times is None else math.inf)
            v = float(rng.normal(a["mean"], a["std"]))
            for _ in range(100):
                if lo <= v <= hi:
                    break
                v = float(rng.normal(a["mean"], a["std"]))
            v = min(max(v, lo), hi)
        return v


def _parse_dist(path: str, dotted: str, raw: Any, in_when: bool = False) -> Dist:
    where = f"[vary] {dotted}"
    section, key = split_key(path, where, dotted)
    spec = SCHEMA[section][key]
    if not isinstance(raw, dict):                     # a plain value: fixed
        raw = {"dist": "fixed", "value": raw}
    kind = raw.get("dist")
    if kind not in DISTS:
        raise _err(path, where, f"dist {kind!r} is not one of {', '.join(DISTS)}")
    unknown = set(raw) - COMMON_KEYS - DIST_KEYS[kind]
    if unknown:
        raise _err(path, where, f"unknown field {sorted(unknown)[0]!r} for dist {kind} (allowed: "
                                f"{', '.join(sorted(COMMON_KEYS | DIST_KEYS[kind]))})")
    missing = REQUIRED_KEYS[kind] - set(raw)
    if missing:
        raise _err(path, where, f"dist {kind} needs {', '.join(sorted(missing))}")
    times = raw.get("times")
    numeric = spec.type in ((int, float), int)
    for f in ("lo", "hi", "mean", "std", "share"):
        if f in raw and (not isinstance(raw[f], (int, float)) or isinstance(raw[f], bool)
                         or not math.isfinite(raw[f])):
            raise _err(path, where, f"{f} must be a finite number, got {raw[f]!r}")
    if kind in ("uniform", "loguniform", "normal") and not numeric:
        raise _err(path, where, f"dist {kind} needs a numeric key ({dotted} is {spec.type.__name__})")
    if kind in ("uniform", "loguniform") and not raw["lo"] < raw["hi"]:
        raise _err(path, where, f"lo must be below hi ({raw['lo']:g} >= {raw['hi']:g})")
    if kind == "loguniform" and raw["lo"] <= 0:
        raise _err(path, where, f"loguniform needs lo > 0, got {raw['lo']:g}")
    if kind == "normal" and raw["std"] <= 0:
        raise _err(path, where, f"std must be > 0, got {raw['std']:g}")
    if times is None and kind in ("uniform", "loguniform"):
        for f in ("lo", "hi"):
            _check(path, "vary", f"{dotted} {f}", raw[f], spec)
    if times is None and kind == "fixed":
        _check(path, "vary", f"{dotted} value", raw["value"], spec)
    if kind == "choice":
        values = raw["values"]
        if not isinstance(values, list) or not values:
            raise _err(path, where, "values must be a non-empty list")
        if times is None:
            for v in values:
                _check(path, "vary", f"{dotted} values", v, spec)
        w = raw.get("weights")
        if w is not None:
            if (not isinstance(w, list) or len(w) != len(values) or any(not isinstance(x, (int, float))
                                                                         or isinstance(x, bool) or x < 0 for x in w)
                    or sum(w) <= 0):
                raise _err(path, where, f"weights must be {len(values)} numbers >= 0 with a positive sum")
            raw = {**raw, "weights": [x / sum(w) for x in w]}
    share = raw.get("share", 1.0)
    if not 0.0 <= share <= 1.0:
        raise _err(path, where, f"share {share:g} is out of range [0, 1]")
    if times is not None:
        if not numeric:
            raise _err(path, where, "times needs a numeric key")
        if times == "nominal":
            if section != "material":
                raise _err(path, where, "times = 'nominal' is for [material] keys only")
        else:
            split_key(path, f"{where} times", times)
    rnd = raw.get("round")
    if rnd is not None and (not isinstance(rnd, int) or isinstance(rnd, bool) or not 0 <= rnd <= 12):
        raise _err(path, where, f"round must be an integer in [0, 12], got {rnd!r}")
    group = raw.get("group")
    if group is not None and not isinstance(group, str):
        raise _err(path, where, f"group must be a string, got {group!r}")
    when: dict[Any, tuple[Dist, ...]] = {}
    if "when" in raw:
        if in_when:
            raise _err(path, where, "a 'when' table cannot hold another 'when'")
        if not isinstance(raw["when"], dict):
            raise _err(path, where, "when must be a table of value = {key = distribution}")
        for value, table in raw["when"].items():
            match = [v for v in raw["values"] if str(v) == value]
            if not match:
                raise _err(path, f"{where} when.{value}", f"{value!r} is not one of the values")
            if not isinstance(table, dict):
                raise _err(path, f"{where} when.{value}", "must be a table of key = distribution")
            when[match[0]] = tuple(_parse_dist(path, k, v, in_when=True) for k, v in table.items())
    args = {k: raw[k] for k in DIST_KEYS[kind] if k in raw and k != "when"}
    return Dist(section, key, kind, args, share=share, group=group, times=times, round=rnd, when=when)


@dataclass(frozen=True)
class RunSpec:
    """One (person, policy) run: its fully resolved scenario and the ledger key."""

    key: str
    person: int
    policy: str
    scenario_toml: str


@dataclass(frozen=True)
class StudySpec:
    path: str
    name: str
    people: int
    seed: int
    ours: str
    compare: tuple[str, ...]
    policies: dict[str, dict[str, Any]]
    base_raw: dict[str, Any]
    dists: tuple[Dist, ...]
    text: str

    # --------------------------------------------------------------- people
    def person_scenario(self, i: int) -> Scenario:
        """Person ``i``'s scenario (policy as in the base): drawn from its own stream, independent of N."""
        rng = np.random.default_rng(np.random.SeedSequence([self.seed, i]))
        last: ScenarioError | None = None
        for _ in range(MAX_REDRAWS):
            raw = _deep_copy(self.base_raw)
            raw["name"] = f"{self.name}-p{i:04d}"
            raw["seed"] = int(rng.integers(0, 2**31 - 1))
            self._draw_into(raw, rng)
            try:
                return validate(raw, f"{self.path} (person {i})")
            except ScenarioError as exc:
                last = exc
        raise ScenarioError(f"{self.path}: person {i}: no valid scenario in {MAX_REDRAWS} draws; last: "
                            f"{str(last).split(': ', 1)[-1]}")

    def _draw_into(self, raw: dict[str, Any], rng: np.random.Generator) -> None:
        """Draw every key into ``raw``: keys with ``when`` tables first (their choice decides which laws the
        rest follow), then the others in file order."""
        group_on: dict[str, bool] = {}
        overrides: dict[str, Dist] = {}
        first = [d for d in self.dists if d.when]
        order = first + [d for d in self.dists if not d.when]
        queue = list(order)
        drawn: set[str] = set()
        while queue:
            d = queue.pop(0)
            d = overrides.get(d.dotted, d)
            if d.dotted in drawn:
                continue
            drawn.add(d.dotted)
            if d.group is not None:
                if d.group not in group_on:
                    group_on[d.group] = bool(rng.random() < d.share)
                on = group_on[d.group]
            else:
                on = bool(rng.random() < d.share) if d.share < 1.0 else True
            if not on:
                continue
            value = d.draw(rng)
            if d.times is not None:
                value = float(value) * self._reference(raw, d)
            spec = SCHEMA[d.section][d.key]
            if d.round is not None and isinstance(value, float):
                value = round(value, d.round)
            if spec.type is int and isinstance(value, float):
                value = int(round(value))
            _section(raw, d.section)[d.key] = value
            for extra in (d.when.get(value, ()) if d.when else ()):     # a list value (fixed) has no when
                overrides[extra.dotted] = extra
                if all(q.dotted != extra.dotted for q in queue):
                    queue.append(extra)

    def _reference(self, raw: dict[str, Any], d: Dist) -> float:
        if d.times == "nominal":
            name = raw.get("material", {}).get("name", SCHEMA["material"]["name"].default)
            return float(getattr(BUILTIN[name], d.key))
        section, key = d.times.rpartition(".")[0], d.times.rpartition(".")[2]
        value = _section(raw, section).get(key, SCHEMA[section][key].default)
        if value is None:
            raise ScenarioError(f"{self.path}: [vary] {d.dotted}: times = {d.times!r} has no value")
        return float(value)

    # ----------------------------------------------------------------- runs
    def runs(self, version: str) -> list[RunSpec]:
        """Every (person, policy) run, person-major, with its ledger key."""
        out = []
        for i in range(self.people):
            person = self.person_scenario(i)
            for name, robot in self.policies.items():
                s = person.replace("", name=f"{person.name}-{name}").replace("robot", **robot)
                text = dumps(s)
                out.append(RunSpec(run_key(text, version), i, name, text))
        return out


def run_key(scenario_toml: str, version: str) -> str:
    """The ledger key of a run: a hash of the fully resolved scenario and the package version."""
    return hashlib.sha256(f"{version}\n{scenario_toml}".encode()).hexdigest()[:24]


def _section(raw: dict[str, Any], section: str) -> dict[str, Any]:
    if not section:
        return raw
    return raw.setdefault(section, {})


def _deep_copy(raw: dict[str, Any]) -> dict[str, Any]:
    return {k: (_deep_copy(v) if isinstance(v, dict) else list(v) if isinstance(v, list) else v)
            for k, v in raw.items()}


def _base_path(study_path: Path, base: str) -> Path:
    p = (study_path.parent / base)
    if p.exists():
        return p
    for s in shipped_scenarios():
        if base in (s.name, s.stem):
            return s
    raise ScenarioError(f"{study_path}: [study] base: {base!r} is neither a file next to the study nor a "
                        f"shipped scenario ({', '.join(s.stem for s in shipped_scenarios())})")


def _merge(into: dict[str, Any], over: dict[str, Any]) -> None:
    for k, v in over.items():
        if isinstance(v, dict):
            _merge(into.setdefault(k, {}), v)
        else:
            into[k] = v


def parse(raw: dict[str, Any], path: str, text: str = "") -> StudySpec:
    """Validate a parsed study table (one-line ``ScenarioError`` naming file, key and what is allowed)."""
    for k in raw:
        if k not in ("study", "policies", "base", "vary"):
            raise ScenarioError(f"{path}: unknown section or key {k!r} (allowed: [study], [policies], [base], "
                                f"[vary])")
    st = raw.get("study")
    if not isinstance(st, dict):
        raise ScenarioError(f"{path}: [study]: missing (needs name and people)")
    for k in st:
        if k not in STUDY_KEYS:
            raise ScenarioError(f"{path}: [study] {k}: unknown key (allowed: {', '.join(sorted(STUDY_KEYS))})")
    name = st.get("name")
    if not isinstance(name, str) or not name:
        raise ScenarioError(f"{path}: [study] name: required, a non-empty string")
    people = st.get("people")
    if not isinstance(people, int) or isinstance(people, bool) or not 1 <= people <= 100_000:
        raise ScenarioError(f"{path}: [study] people: expected an integer in [1, 100000], got {people!r}")
    seed = st.get("seed", 0)
    if not isinstance(seed, int) or isinstance(seed, bool) or not 0 <= seed < 2**32:
        raise ScenarioError(f"{path}: [study] seed: expected an integer in [0, 2^32), got {seed!r}")
    base_raw: dict[str, Any] = {}
    if "base" in st:
        if not isinstance(st["base"], str):
            raise ScenarioError(f"{path}: [study] base: expected a path string, got {st['base']!r}")
        base_raw = read_toml(_base_path(Path(path), st["base"]))[1]
    over = raw.get("base", {})
    if not isinstance(over, dict):
        raise ScenarioError(f"{path}: [base]: must be a table of scenario keys")
    _merge(base_raw, over)
    base_raw.setdefault("name", name)
    base_raw.setdefault("person", {}).setdefault("target_g", 150.0)
    base = validate(base_raw, f"{path} [base]")             # the base alone must be a valid scenario
    pol = raw.get("policies", {"belief_mpc": {}})
    if not isinstance(pol, dict) or not pol:
        raise ScenarioError(f"{path}: [policies]: must be a non-empty table of name = {{robot keys}}")
    policies: dict[str, dict[str, Any]] = {}
    choices = SCHEMA["robot"]["policy"].choices
    for pname, keys in pol.items():
        if not isinstance(keys, dict):
            raise ScenarioError(f"{path}: [policies] {pname}: must be a table of [robot] keys")
        keys = dict(keys)
        if "policy" not in keys:
            if pname not in choices:
                raise ScenarioError(f"{path}: [policies] {pname}: not a policy name ({', '.join(choices)}); "
                                    f"add policy = \"...\"")
            keys["policy"] = pname
        try:
            base.replace("robot", **keys)
        except ScenarioError as exc:
            raise ScenarioError(f"{path}: [policies] {pname}: {str(exc).split(': ', 1)[-1]}") from None
        for other, okeys in policies.items():
            if base.replace("robot", **okeys).values["robot"] == base.replace("robot", **keys).values["robot"]:
                raise ScenarioError(f"{path}: [policies] {pname}: the same robot as {other} (every run would be "
                                    f"run twice)")
        policies[pname] = keys
    ours = st.get("ours", "belief_mpc")
    if ours not in policies:
        raise ScenarioError(f"{path}: [study] ours: {ours!r} is not one of the policies ({', '.join(policies)})")
    compare = st.get("compare", [ours])
    if not isinstance(compare, list) or any(c not in policies for c in compare) or ours not in compare:
        raise ScenarioError(f"{path}: [study] compare: a list of policy names that includes ours ({ours!r}), "
                            f"got {compare!r}")
    vary = raw.get("vary", {})
    if not isinstance(vary, dict):
        raise ScenarioError(f"{path}: [vary]: must be a table of \"section.key\" = distribution")
    dists = tuple(_parse_dist(path, k, v) for k, v in vary.items())
    _check_draw_order(path, dists)
    spec = StudySpec(path=path, name=name, people=people, seed=seed, ours=ours, compare=tuple(compare),
                     policies=policies,
                     base_raw=base_raw, dists=dists, text=text)
    spec.person_scenario(0)                          # fail now, not in the middle of a study
    return spec


def _check_draw_order(path: str, dists: tuple[Dist, ...]) -> None:
    """Every key is drawn after what it refers to, in the order ``_draw_into`` uses: keys with ``when``
    tables first, then the others in file order, then keys that only ``when`` tables set. A ``when`` may
    not override a key that has its own ``when`` or that is drawn before the choice deciding it."""
    order = [d for d in dists if d.when] + [d for d in dists if not d.when]
    pos = {d.dotted: i for i, d in enumerate(order)}
    late = len(order)
    extras = [(d, value, e) for d in order for value, es in d.when.items() for e in es]
    for d, value, e in extras:
        if e.dotted not in pos:
            pos[e.dotted] = late
            late += 1
    def need(where: str, ref: str | None, at: int) -> None:
        if ref is None:
            return
        if ref in pos and pos[ref] >= at:
            raise ScenarioError(f"{path}: [vary] {where}: times = {ref!r} (or its material) needs {ref} drawn "
                                f"before it (list {ref} earlier, or give it a 'when' table)")
    for d in order:
        need(d.dotted, "material.name" if d.times == "nominal" else d.times, pos[d.dotted])
    for d, value, e in extras:
        where = f"{d.dotted} when.{value} {e.dotted}"
        if any(x.dotted == e.dotted and x.when for x in dists):
            raise ScenarioError(f"{path}: [vary] {where}: {e.dotted} has its own 'when' table; a 'when' cannot "
                                f"override it")
        if pos[e.dotted] < pos[d.dotted]:
            raise ScenarioError(f"{path}: [vary] {where}: {e.dotted} is drawn before {d.dotted}; list it after")
        need(where, "material.name" if e.times == "nominal" else e.times, pos[e.dotted])


def load(path: str | Path) -> StudySpec:
    """Read and validate a study file."""
    text, raw = read_toml(path)
    return parse(raw, str(path), text)
