"""The study report: a pure function of the ledger (``DIR/report.md`` and PNGs).

Per policy and per material: interaction time (s the person's hand was on the cup), human work,
final error, spill, convergence and the effort of later pours in a session. Paired against every
baseline, per person: the reduction of ours in interaction time (base - ours) / base, its median,
p10 and p90, the share of people worse off (more interaction under ours), and the Wilcoxon
signed-rank p-value of the paired differences (scipy). Nothing time- or machine-dependent is
written, so a resumed study reports exactly what an uninterrupted one does.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from scenarios.ledger import Ledger, Row

CDF_PNG = "interaction_cdf.png"
SCATTER_PNG = "effort_vs_target.png"


@dataclass(frozen=True)
class Paired:
    baseline: str
    pairs: int
    median: float | None
    p10: float | None
    p90: float | None
    worse_share: float
    median_diff_s: float
    wilcoxon_p: float | None


def _q(values: list[float], q: float) -> float | None:
    v = [x for x in values if x is not None and math.isfinite(x)]
    return float(np.percentile(v, q)) if v else None


def _fmt(x: float | None, digits: int = 2, pct: bool = False) -> str:
    if x is None:
        return "–"
    return f"{100 * x:.{digits}f} %" if pct else f"{x:.{digits}f}"


def later_pours_interaction(summary: dict[str, Any]) -> list[float]:
    return [p["interaction_s"] for p in summary["pours"][1:]]


def paired_reduction(by_person: dict[int, dict[str, dict]], ours: str, base: str) -> Paired:
    """Per person with both runs done: reduction (base - ours) / base of interaction time."""
    red, diffs, worse, n = [], [], 0, 0
    for runs in by_person.values():
        if ours not in runs or base not in runs:
            continue
        a, b = runs[ours]["interaction_s"], runs[base]["interaction_s"]
        n += 1
        diffs.append(b - a)
        worse += a > b
        if b > 0:
            red.append((b - a) / b)
    p = None
    nonzero = [d for d in diffs if d != 0]
    if len(nonzero) >= 6:
        from scipy.stats import wilcoxon

        p = float(wilcoxon(nonzero).pvalue)
    return Paired(base, n, _q(red, 50), _q(red, 10), _q(red, 90), worse / n if n else 0.0,
                  float(np.median(diffs)) if diffs else 0.0, p)


def _policy_table(rows: list[dict], title: str) -> list[str]:
    out = [f"| {title} | runs | interaction s, median [p10, p90] | human work J | error, median [p90] | "
           f"spill g | converged | later pours: no push | later pours s |",
           "|---|---|---|---|---|---|---|---|---|"]
    groups: dict[str, list[dict]] = {}
    for r in rows:
        groups.setdefault(r["_label"], []).append(r)
    for label, g in groups.items():
        inter = [r["interaction_s"] for r in g]
        later = [x for r in g for x in later_pours_interaction(r)]
        conv = [r["convergence_s"] is not None for r in g]
        nopush = f"{100 * np.mean([x == 0 for x in later]):.0f} % of {len(later)}" if later else "–"
        out.append(f"| {label} | {len(g)} | {_fmt(_q(inter, 50), 1)} [{_fmt(_q(inter, 10), 1)}, "
                   f"{_fmt(_q(inter, 90), 1)}] | {_fmt(_q([r['human_work_j'] for r in g], 50), 1)} | "
                   f"{_fmt(_q([r['rel_error'] for r in g], 50), 2, True)} "
                   f"[{_fmt(_q([r['rel_error'] for r in g], 90), 2, True)}] | "
                   f"{_fmt(_q([r['spill_g'] for r in g], 50), 1)} | {100 * np.mean(conv):.0f} % | {nopush} | "
                   f"{_fmt(_q(later, 50), 2) if later else '–'} |")
    return out


SPEED_LIMIT_MPS = 0.25


def _safety_table(done: list[Row], policies: list[str], figures: dict[str, Any]) -> list[str]:
    """Per policy: what the limits and fallbacks did on the MuJoCo states (summary.json's solver/safety)."""
    lines = ["## Safety (MuJoCo states; fallbacks as counted by the robot)", "",
             "| policy | runs | with a fallback | fallback ticks | with a joint-limit hit | joint speed max / limit | "
             f"hand speed max m/s | above {SPEED_LIMIT_MPS} m/s | with an overload reflex | speed-guard ticks |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    figures["safety"] = {}
    for p in policies:
        sums = [r.summary for r in done if r.policy == p]
        if not sums:
            continue
        safety = [x.get("safety", {}) for x in sums]
        fallbacks = [x.get("solver", {}).get("fallbacks", 0) for x in sums]
        speeds = [sf.get("max_ee_speed_mps", 0.0) for sf in safety]
        joint = [sf["max_joint_speed_share"] for sf in safety if "max_joint_speed_share" in sf]   # since 0.3.6
        row = {"runs": len(sums), "with_fallback": sum(f > 0 for f in fallbacks), "fallback_ticks": sum(fallbacks),
               "with_joint_limit_hit": sum(sf.get("joint_limit_hits", 0) > 0 for sf in safety),
               "max_joint_speed_share": max(joint) if joint else None,
               "max_speed_mps": max(speeds), "above_speed_limit": sum(v > SPEED_LIMIT_MPS for v in speeds),
               "with_reflex": sum(sf.get("overload_reflexes", 0) > 0 for sf in safety),
               "guard_ticks": sum(sf.get("speed_guard_ticks", 0) for sf in safety)}
        figures["safety"][p] = row
        lines.append(f"| {p} | {row['runs']} | {row['with_fallback']} | {row['fallback_ticks']} | "
                     f"{row['with_joint_limit_hit']} | "
                     f"{'-' if row['max_joint_speed_share'] is None else format(row['max_joint_speed_share'], '.3f')} | "
                     f"{row['max_speed_mps']:.4f} | {row['above_speed_limit']} | "
                     f"{row['with_reflex']} | {row['guard_ticks']} |")
    return lines + [""]


def build(rows: list[Row], meta: dict[str, str]) -> tuple[str, dict[str, Any]]:
    """report.md text and the figures it holds (for tests and the README)."""
    ours = meta.get("ours", "belief_mpc")
    policies = meta.get("policies", "").split(",") if meta.get("policies") else sorted({r.policy for r in rows})
    done = [r for r in rows if r.status == "done"]
    failed = [r for r in rows if r.status == "failed"]
    by_person: dict[int, dict[str, dict]] = {}
    for r in done:
        by_person.setdefault(r.person, {})[r.policy] = r.summary
    people = sorted({r.person for r in rows})
    lines = [f"# Study {meta.get('name', '?')}", "",
             f"{len(people)} people, {len(rows)} runs recorded ({len(done)} done, {len(failed)} failed), "
             f"policies: {', '.join(policies)}; ours = {ours}. Package version {meta.get('version', '?')}. "
             f"Regenerate: `pour study-report DIR`.", ""]
    labelled = [{**r.summary, "_label": r.policy} for p in policies for r in done if r.policy == p]
    lines += ["## Per policy", "", *_policy_table(labelled, "policy"), ""]
    figures: dict[str, Any] = {"paired": {}, "paired_by": {}, "policies": {}}
    for p in policies:
        inter = [r.summary["interaction_s"] for r in done if r.policy == p]
        figures["policies"][p] = {"runs": len(inter), "interaction_median_s": _q(inter, 50)}
    compare = meta.get("compare", "").split(",") if meta.get("compare") else [ours]
    for mine in compare:
        lines += [f"## {mine} against each other policy (paired, same person and seed)", "",
                  f"Reduction of interaction time per person, (other - {mine}) / other, over people whose "
                  f"other run had any interaction; 'worse off': more interaction under {mine}.", "",
                  "| other | pairs | reduction median | p10 | p90 | worse off | median saved s | Wilcoxon p |",
                  "|---|---|---|---|---|---|---|---|"]
        for base in policies:
            if base == mine:
                continue
            pr = paired_reduction(by_person, mine, base)
            figures["paired_by"].setdefault(mine, {})[base] = pr
            if mine == ours:
                figures["paired"][base] = pr
            lines.append(f"| {base} | {pr.pairs} | {_fmt(pr.median, 1, True)} | {_fmt(pr.p10, 1, True)} | "
                         f"{_fmt(pr.p90, 1, True)} | {100 * pr.worse_share:.0f} % | {pr.median_diff_s:.2f} | "
                         f"{'–' if pr.wilcoxon_p is None else f'{pr.wilcoxon_p:.2g}'} |")
        lines.append("")
    lines.append("")
    for key, title in (("material", "material"), ("person_model", "person model")):
        values = sorted({r.summary[key] for r in done})
        if len(values) < 2:
            continue
        lines += [f"## Per {title}", ""]
        sub = [{**r.summary, "_label": f"{r.summary[key]} · {r.policy}"}
               for v in values for p in policies for r in done if r.policy == p and r.summary[key] == v]
        lines += _policy_table(sub, f"{title} · policy")
        lines.append("")
        base = "admittance_only" if "admittance_only" in policies and ours != "admittance_only" else None
        if base:
            lines += [f"Reduction vs {base} by {title}:", "", "| " + title + " | pairs | median | p10 | p90 | "
                      "worse off |", "|---|---|---|---|---|---|"]
            for v in values:
                subset = {i: runs for i, runs in by_person.items() if ours in runs and runs[ours][key] == v}
                pr = paired_reduction(subset, ours, base)
                lines.append(f"| {v} | {pr.pairs} | {_fmt(pr.median, 1, True)} | {_fmt(pr.p10, 1, True)} | "
                             f"{_fmt(pr.p90, 1, True)} | {100 * pr.worse_share:.0f} % |")
            lines.append("")
    lines += _safety_table(done, policies, figures)
    lines += ["## Plots", "", f"![interaction time CDF]({CDF_PNG})", "", f"![effort vs target]({SCATTER_PNG})", ""]
    lines += ["## Failed runs", ""]
    lines += [f"- person {r.person}, {r.policy}: {r.error}" for r in failed] or ["none"]
    lines.append("")
    return "\n".join(lines), figures


def plot(rows: list[Row], meta: dict[str, str], out: Path) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    done = [r for r in rows if r.status == "done"]
    policies = meta.get("policies", "").split(",") if meta.get("policies") else sorted({r.policy for r in done})
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    for p in policies:
        x = np.sort([r.summary["interaction_s"] for r in done if r.policy == p])
        if len(x):
            ax.step(np.concatenate([[0.0], x]), np.linspace(0.0, 1.0, len(x) + 1), where="post", label=p)
    ax.set_xlabel("interaction time per person (s)")
    ax.set_ylabel("share of people")
    ax.set_title(f"{meta.get('name', '')}: interaction time CDF")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / CDF_PNG, dpi=110)
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    for p in policies:
        pts = [(r.summary["target_g"], r.summary["interaction_s"]) for r in done if r.policy == p]
        if pts:
            t, e = zip(*pts)
            ax.scatter(t, e, s=12, label=p, alpha=0.7)
    ax.set_xlabel("hidden target (g)")
    ax.set_ylabel("interaction time (s)")
    ax.set_title("effort vs target")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / SCATTER_PNG, dpi=110)
    plt.close(fig)
    return [CDF_PNG, SCATTER_PNG]


def write_report(folder: Path) -> tuple[Path, dict[str, Any]]:
    """(Re)write ``folder/report.md`` and its PNGs from the ledger."""
    if not (folder / "ledger.sqlite").exists():
        from scenarios.schema import ScenarioError

        raise ScenarioError(f"{folder}: no study ledger here (ledger.sqlite); run 'pour study' first")
    with Ledger(folder) as ledger:
        rows, meta = ledger.rows(), ledger.meta()
    text, figures = build(rows, meta)
    plot(rows, meta, folder)
    path = folder / "report.md"
    tmp = path.with_suffix(".md.tmp")
    tmp.write_text(text)
    tmp.replace(path)
    return path, figures
