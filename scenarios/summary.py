"""summary.json: the figures of one run, per pour and overall (DESIGN.md section 6)."""

from __future__ import annotations

import dataclasses
from collections import Counter
from importlib import metadata
from typing import Any

import numpy as np

from scenarios.runner import EpisodeResult, PourResult


def _pct(values: list[float], q: float) -> float | None:
    return round(float(np.percentile(values, q)), 3) if values else None


TIMING_KEYS = ("realtime_factor", "wall_s", "realtime")
SOLVER_TIMING_KEYS = ("qp_median_us", "qp_p99_us", "mpc_median_ms", "mpc_p99_ms", "plan_wait_median_ms",
                      "plan_wait_p99_ms", "mpc_compiled")        # the machine's (mpc_compiled: a C compiler ran)


def without_timing(summary: dict[str, Any]) -> dict[str, Any]:
    """The summary less its wall-clock figures: what must be identical for the same scenario and seed on
    any machine, process or executor."""
    out = {k: v for k, v in summary.items() if k not in TIMING_KEYS}
    if "solver" in out:
        out["solver"] = {k: v for k, v in out["solver"].items() if k not in SOLVER_TIMING_KEYS}
    return out


def _pace(robot) -> dict | None:
    """The person's pace as the robot learnt it: the grid posterior over tau (learn_pace), or the joint
    posterior's tau and slowest stream (pace_model = "joint"); None if neither is learnt."""
    if robot.pace is not None:
        return {"median_s": round(robot.pace.median_s(), 3), "p10_s": round(robot.pace.quantile(0.1), 3),
                "p90_s": round(robot.pace.quantile(0.9), 3), "updates": robot.pace.updates}
    if not robot._joint_pace:
        return None
    (t10, s10), (t50, s50), (t90, s90) = (robot.belief.pace_quantiles(q) for q in (0.1, 0.5, 0.9))
    return {"median_s": round(t50, 3), "p10_s": round(t10, 3), "p90_s": round(t90, 3),
            "slowest_median_g_s": round(s50, 3), "slowest_p10_g_s": round(s10, 3), "slowest_p90_g_s": round(s90, 3)}


def _lapse(belief) -> float | None:
    fn = getattr(belief, "lapse_mean", None)
    value = fn() if fn is not None else None
    return None if value is None else round(value, 4)


def version() -> str:
    try:
        return metadata.version("phri-pour")
    except metadata.PackageNotFoundError:
        return "0+unknown"


def pour_row(p: PourResult) -> dict[str, Any]:
    err = p.poured_g - p.target_g
    return {
        "pour": p.index, "target_g": round(p.target_g, 3), "poured_g": round(p.poured_g, 3),
        "abs_error_g": round(abs(err), 3), "rel_error": round(abs(err) / p.target_g, 5),
        "spill_g": round(p.spill_g, 3), "interaction_s": round(p.interaction_s, 3),
        "human_work_j": round(p.human_work_j, 4),
        "convergence_s": None if p.convergence_s is None else round(p.convergence_s, 3),
        "task_s": round(p.end_s - p.start_s, 3), "finished": p.finished,
    }


def summarise(res: EpisodeResult) -> dict[str, Any]:
    s = res.scenario
    rows = [pour_row(p) for p in res.pours]
    first = rows[0]
    robot, trace = res.robot, res.trace
    qp = robot.qp.stats
    mpc = robot.planner.mpc.stats if robot.planner is not None else None
    times = robot.plans.times if robot.plans is not None else None
    waits = [1e3 * w for w in times.waits_s] if times is not None else []
    q = trace.rows[:, 2:9]
    speed_share = np.abs(trace.rows[:, 9:16]) / robot.model.dq_max       # measured joint speed / URDF limit
    qmin, qmax = robot.model.q_min, robot.model.q_max
    sim_s = float(trace.rows[-1, 0]) if trace.n else 0.0
    return {
        "name": s.name, "seed": s[""]["seed"], "policy": robot.cfg.policy, "person_model": s["person"]["model"],
        "material": s["material"]["name"],
        **{k: first[k] for k in ("target_g", "poured_g", "abs_error_g", "rel_error", "spill_g", "convergence_s")},
        "interaction_s": round(sum(r["interaction_s"] for r in rows), 3),
        "human_work_j": round(sum(r["human_work_j"] for r in rows), 4),
        "task_s": round(sum(r["task_s"] for r in rows), 3),
        "pours": rows,
        "robot": dataclasses.asdict(robot.cfg),      # the settings that ran, the policy's defaults resolved
        "solver": {
            "qp_backend": robot.cfg.qp_backend,
            "qp_median_us": _pct(qp.solve_us, 50), "qp_p99_us": _pct(qp.solve_us, 99),
            "mpc_solver": robot.cfg.solver if mpc else None,
            "mpc_compiled": robot.planner.mpc.compiled if mpc else None,
            "mpc_median_ms": _pct(mpc.solve_ms, 50) if mpc else None,
            "mpc_p99_ms": _pct(mpc.solve_ms, 99) if mpc else None,
            "qp_failures": qp.failures, "mpc_failures": mpc.failures if mpc else 0,
            "fallbacks": qp.fallbacks + (robot.planner.stats.fallbacks if robot.planner else 0),
            "qp_fallbacks": qp.fallbacks, "planner_fallbacks": robot.planner.stats.fallbacks if robot.planner else 0,
            "planner_errors": robot.planner.stats.errors if robot.planner else 0,
            "planner_mode": robot.cfg.planner if robot.planner else None,
            # tick time from a plan's observation to its swap into the tick (lockstep: the modelled latency)
            "plan_wait_median_ms": _pct(waits, 50), "plan_wait_p99_ms": _pct(waits, 99),
            "plans_dropped": times.dropped if times is not None else 0,
            "planner_lost": times.lost if times is not None else 0,
        },
        "safety": {
            "max_ee_speed_mps": round(float(trace.column("ee_speed_mps").max()), 4) if trace.n else 0.0,
            "speed_clamps": qp.speed_clamps,
            "speed_guard_ticks": robot.speed_guard.stats.scaled_ticks,
            "overload_reflexes": robot.reflex.triggers,
            "reflex_steady_releases": robot.reflex.steady_releases,
            "braked_s": round(robot.reflex.braked_ticks * robot.dt, 3),
            "peak_torque_share": round(robot.reflex.peak_share, 3),
            "joint_limit_hits": int(np.sum(np.any((q < qmin) | (q > qmax), axis=1))),
            "joint_speed_hits": int(np.sum(np.any(speed_share > 1.0, axis=1))),
            "max_joint_speed_share": round(float(speed_share.max()), 4) if trace.n else 0.0,
            "ft_samples_rejected": robot.wrench_estimator.rejected,
            "scale_dropouts": robot.observer.dropouts,
            "blind_ticks": robot.counters.blind_ticks,      # NaN / infinite / implausible joint readings: braked
        },
        "skills": {k: round(v, 4) for k, v in robot.skills.posterior().items()},   # at the end of the run
        "belief": {"updates": len(robot.evidence), "actions": dict(Counter(a for _, a, _ in robot.evidence)),
                   "evidence": [{"t": round(t, 3), "action": a, "poured_g": round(x, 2)} for t, a, x in robot.evidence],
                   "disturbances_flagged_ticks": robot.counters.disturbances,
                   "stop_latches": robot.counters.stop_latches,
                   "final_mean_g": round(robot.belief.mean(), 3), "final_p05_g": round(robot.belief.quantile(0.05), 3),
                   "final_p95_g": round(robot.belief.quantile(0.95), 3),
                   "lapse_mean": _lapse(robot.belief)},
        "planner": dict(robot.planner.stats.chosen) if robot.planner else {},
        "flow_gain": ({"gain": round(robot.flow_gain.gain, 4), "samples": robot.flow_gain.samples,
                       "adapted": robot.cfg.adapt_flow} if robot.volume is None else
                      {"gain": round(robot.volume.gain, 4), "samples": robot.volume.samples, "adapted": True,
                       "by": "volume_scale"}),
        "pace": _pace(robot),
        "volume_scale": (None if robot.volume is None else
                         {"scale": round(robot.volume.scale, 4), "gain": round(robot.volume.gain, 4),
                          "samples": robot.volume.samples}),
        "world": {"jams": res.world.pour.jams, "unjams": res.world.pour.unjams},
        "stalls": [e.as_dict() for e in res.extra.get("stalls", [])],
        "tracking_free_motion": robot.tracking.summary(),
        "realtime_factor": round(sim_s / res.wall_s, 3) if res.wall_s > 0 else None,
        "wall_s": round(res.wall_s, 3),
        "realtime": res.extra.get("realtime"),     # paced runs: deadline misses of the 1 kHz loop
        "warnings": list(s.warnings),
        # the larger of: QP fallback ticks / ticks, planner fallbacks / replans
        "fallback_share": round(max(qp.fallbacks / max(trace.n, 1),
                                    (robot.planner.stats.fallbacks / max(robot.planner.stats.plans, 1))
                                    if robot.planner else 0.0), 5),
        "version": version(),
    }
