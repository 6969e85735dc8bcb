"""Write a validated scenario back to TOML, canonically (the study ledger hashes this text).

Canonical means: top-level keys first, then the sections in schema order, keys in schema order,
``None`` (unset) and values equal to the schema default omitted (so a new key with a default does not
change the hash of any existing scenario; a changed default is a behaviour change, which bumps the
package version, which is part of the key), floats written with ``repr`` (round-trips exactly). Only the value types the
schema allows occur: str, bool, int, float and lists of numbers.
"""

from __future__ import annotations

import json
import math
from typing import Any

from scenarios.schema import SCHEMA, Scenario


def _value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if not math.isfinite(v):
            raise ValueError(f"cannot write a non-finite number {v!r} to a scenario")
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)           # a JSON string is a valid TOML basic string
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {type(v).__name__} {v!r} to a scenario")


def dumps(s: Scenario) -> str:
    """The scenario as TOML text; ``schema.validate(tomllib.loads(dumps(s)))`` gives ``s`` back."""
    def keep(section: str, key: str) -> bool:
        v = s[section].get(key)
        return v is not None and not (v == SCHEMA[section][key].default and type(v) is type(SCHEMA[section][key].default))

    lines = [f"{k} = {_value(s[''][k])}" for k in SCHEMA[""] if keep("", k)]
    for section, keys in SCHEMA.items():
        if not section:
            continue
        body = [f"{k} = {_value(s[section][k])}" for k in keys if keep(section, k)]
        if body:
            lines += ["", f"[{section}]", *body]
    return "\n".join(lines) + "\n"
