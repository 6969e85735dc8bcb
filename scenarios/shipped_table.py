"""The README's table of the shipped scenarios, regenerated: one run of each (seeds as in the files), and
the default scenario with the hand-only baseline. ``python -m scenarios.shipped_table`` (``make figures``)."""

from __future__ import annotations

import sys

from scenarios.runner import run_episode
from scenarios.schema import default_scenario_path, load, shipped_scenarios
from scenarios.summary import summarise, version


def _row(name: str, policy: str, p: dict) -> str:
    conv = p["convergence_s"]
    conv = "–" if conv is None else ("from the start" if conv < 0.05 else f"{conv:.1f}")
    return (f"| {name} | {policy} | {p['poured_g']:.1f} / {p['target_g']:.0f} | {100 * abs(p['rel_error']):.2f} % | "
            f"{p['interaction_s']:.1f} | {conv} | {p['task_s']:.1f} |")


def rows() -> list[str]:
    out = ["| scenario | policy | poured / target (g) | rel. error | interaction (s) | belief converged (s) | task (s) |",
           "|---|---|---|---|---|---|---|"]
    default = default_scenario_path()
    runs = [(default, None), (default, "admittance_only")]
    runs += [(path, None) for path in shipped_scenarios() if path.resolve() != default.resolve()]
    for path, policy in runs:
        s = load(path)
        if policy:
            s = s.replace("robot", policy=policy)
        summary = summarise(run_episode(s))
        name = path.stem
        pours = summary["pours"]
        for p in pours:
            label = f"{name}, pour {p['pour'] + 1}" if len(pours) > 1 else name
            conv = None if policy == "admittance_only" else p["convergence_s"]
            out.append(_row(label, summary["policy"], {**p, "convergence_s": conv}))
    return out


def main() -> int:
    print(f"<!-- python -m scenarios.shipped_table (version {version()}) -->")
    print("\n".join(rows()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
