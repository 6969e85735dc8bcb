"""The four PNG plots of a run (matplotlib, Agg backend: no display needed)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from planner.primitives import PRIMITIVE_CODES  # noqa: E402
from scenarios.runner import EpisodeResult  # noqa: E402


def _save(fig, path: Path, dpi: int = 110) -> None:
    fig.tight_layout()
    fig.savefig(path, dpi=dpi)
    plt.close(fig)


def _shade_pushing(ax, t: np.ndarray, pushing: np.ndarray, alpha: float, label: str | None = None) -> None:
    """Shade the spans where the person's wrench is above the contact threshold."""
    ax.fill_between(t, 0, 1, where=pushing, transform=ax.get_xaxis_transform(), color="C1", alpha=alpha,
                    label=label)


def _pour_spans(ax, res: EpisodeResult) -> None:
    for p in res.pours[1:]:
        ax.axvline(p.start_s, color="0.5", lw=0.8, ls=":")


def plot_amount(res: EpisodeResult, path: Path) -> None:
    tr = res.trace
    t = tr.column("t")
    fig, ax = plt.subplots(figsize=(9, 4.5))
    ax.fill_between(t, tr.column("belief_p05_g"), tr.column("belief_p95_g"), color="C0", alpha=0.15,
                    label="belief 5-95 %")
    ax.plot(t, tr.column("belief_mean_g"), color="C0", lw=1, label="belief mean")
    ax.plot(t, tr.column("scale_g"), color="k", lw=1.2, label="scale (robot sees)")
    ax.plot(t, tr.column("bowl_g"), color="C2", lw=0.8, ls="--", label="bowl (truth)")
    for p in res.pours:
        ax.hlines(p.target_g, p.start_s, p.end_s, color="C3", lw=1.5, label="target β*" if p.index == 0 else None)
    _shade_pushing(ax, t, tr.column("person_pushing") > 0, 0.15, "person pushing")
    _pour_spans(ax, res)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("grams")
    ax.set_title(f"{res.scenario.name}: poured amount vs target")
    ax.legend(loc="upper left", fontsize=8)
    _save(fig, path)


def plot_belief(res: EpisodeResult, path: Path) -> None:
    fig, ax = plt.subplots(figsize=(9, 4.5))
    if len(res.belief_hist):
        e = res.belief_edges
        img = res.belief_hist.T / np.maximum(res.belief_hist.max(axis=1), 1e-12)
        ax.imshow(img, origin="lower", aspect="auto", cmap="viridis",
                  extent=[res.belief_times[0], res.belief_times[-1], e[0], e[-1]])
    for p in res.pours:
        ax.hlines(p.target_g, p.start_s, p.end_s, color="C3", lw=1.5)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("beta (g)")
    ax.set_title("belief over the target (column-normalised posterior)")
    _save(fig, path)


def plot_wrench(res: EpisodeResult, path: Path) -> None:
    tr = res.trace
    t = tr.column("t")
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(9, 5), sharex=True)
    for c in ("fx", "fy", "fz"):
        a1.plot(t, tr.column(f"person_{c}"), lw=0.8, label=f"person {c}")
    a1.set_ylabel("force (N)")
    a1b = a1.twinx()
    a1b.plot(t, tr.column("person_tx"), color="C4", lw=0.8, label="person tx")
    a1b.set_ylabel("torque (N m)")
    for ax in (a1, a2):
        _shade_pushing(ax, t, tr.column("person_pushing") > 0, 0.12)
    a1.legend(loc="upper left", fontsize=8)
    a2.plot(t, tr.column("uh_wx"), lw=0.8, label="u_h wx (rad/s)")
    a2.plot(t, tr.column("uh_vz"), lw=0.8, label="u_h vz (m/s)")
    a2.plot(t, tr.column("ur_wx"), lw=0.8, ls="--", label="u_r wx (rad/s)")
    a2.set_xlabel("time (s)")
    a2.legend(loc="upper left", fontsize=8)
    a1.set_title("person's wrench (shaded: interaction) and the twists")
    _save(fig, path)


def plot_primitives(res: EpisodeResult, path: Path) -> None:
    tr = res.trace
    t = tr.column("t")
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(9, 4.5), sharex=True, gridspec_kw={"height_ratios": [1, 2]})
    codes = tr.column("primitive").astype(int)
    names = sorted(PRIMITIVE_CODES, key=PRIMITIVE_CODES.get)
    a1.step(t, codes, where="post", color="k", lw=1)
    a1.set_yticks(range(len(names)), names)
    a1.set_title("primitive timeline and cup tilt")
    a2.plot(t, np.degrees(tr.column("tilt_rad")), color="C0", lw=1)
    _shade_pushing(a2, t, tr.column("person_pushing") > 0.5, 0.25, "person pushing")
    for i, ep in enumerate(res.extra.get("stalls", [])):
        end = ep.end_s if ep.end_s is not None else float(t[-1])
        a2.axvspan(ep.start_s, end, color="C3", alpha=0.2, lw=0, label="stream jammed" if i == 0 else None)
        if ep.robot_first is not None and ep.robot_first_s > 0.05:
            a2.annotate(f"robot: {ep.robot_first}", (ep.start_s + ep.robot_first_s, 0.92), fontsize=7,
                        xycoords=("data", "axes fraction"), color="C3")
    a2.set_ylabel("tilt (deg)")
    a2.set_xlabel("time (s)")
    a2.legend(loc="lower right", fontsize=7)
    _pour_spans(a2, res)
    _save(fig, path)


PLOTS = {"amount.png": plot_amount, "belief.png": plot_belief, "wrench.png": plot_wrench,
         "primitives.png": plot_primitives}


def write_plots(res: EpisodeResult, out: Path) -> list[str]:
    names = []
    for name, fn in PLOTS.items():
        fn(res, out / name)
        names.append(name)
    return names


def plot_flow_curves(path: Path, fills: tuple[float, ...] = (0.75, 0.5, 0.25)) -> None:
    """Outflow vs tilt for every built-in material at several fill levels (share of the cup volume):
    solid with the exact tilted-cylinder head, dashed with the side-wall closed form (the robot's model)."""
    from sim.cup import CupGeometry, flow_rate
    from sim.materials import BUILTIN

    cup = CupGeometry(head_model="exact")
    side_wall = CupGeometry(head_model="side_wall")
    names = sorted(BUILTIN)
    cols = 4
    rows = (len(names) + cols - 1) // cols
    fig, axes = plt.subplots(rows, cols, figsize=(4 * cols, 3.2 * rows), squeeze=False)
    tilts = np.linspace(0.0, 2.4, 481)
    for ax, name in zip(axes.flat, names):
        m = BUILTIN[name]
        for share in fills:
            kg = share * cup.volume_m3 * m.density_kg_m3
            rate = [1000.0 * flow_rate(m, cup, kg, t)[0] for t in tilts]
            line, = ax.plot(np.degrees(tilts), rate, label=f"{1000 * kg:.0f} g ({share:.0%} full)")
            approx = [1000.0 * flow_rate(m, side_wall, kg, t)[0] for t in tilts]
            ax.plot(np.degrees(tilts), approx, ls="--", lw=0.8, color=line.get_color())
        ax.set_title(f"{name} ({m.kind})")
        ax.set_xlabel("tilt (deg)")
        ax.set_ylabel("outflow (g/s)")
        ax.set_ylim(0, 80)
        ax.legend(fontsize=7)
    for ax in list(axes.flat)[len(names):]:
        ax.axis("off")
    fig.suptitle(f"unjammed outflow vs tilt, cup r={cup.radius_m * 100:.1f} cm h={cup.height_m * 100:.0f} cm "
                 "(solid: exact tilted cylinder, dashed: side-wall closed form)")
    _save(fig, path, dpi=100)
