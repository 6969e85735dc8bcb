"""Scenario files (TOML): schema, defaults and validation.

Every key a scenario may hold is listed in ``SCHEMA`` with its type, its
allowed range or choices, its default and a one-line meaning; ``pour
validate`` and ``pour run`` reject unknown keys, wrong types and
out-of-range values with one line naming the file, the key and what is
allowed. The loaded scenario is a frozen dataclass tree.
"""

from __future__ import annotations

import importlib.util
import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sim.hand import HANDS, HandParams
from sim.materials import BUILTIN, FIELDS as MATERIAL_FIELDS
from sim.person import PersonParams


class ScenarioError(ValueError):
    """A scenario file is wrong; the message is one line naming file, key and what is allowed."""


@dataclass(frozen=True)
class Key:
    type: type | tuple[type, ...]
    default: Any
    lo: float | None = None
    hi: float | None = None
    choices: tuple[str, ...] | None = None
    doc: str = ""


_NUM = (int, float)
_P, _H = PersonParams(), HandParams()
# Physically meaningful ranges of the world's material parameters, each with its reason.
MATERIAL_RANGES: dict[str, tuple[float, float, str]] = {
    "density_kg_m3": (50.0, 3000.0, "bulk density: flakes ~100, water 1000, no food above ~1500"),
    "discharge_coeff": (0.1, 1.0, "a weir's discharge coefficient is at most 1"),
    "lip_width_m": (0.002, 0.1, "a spout narrower than 2 mm or wider than the cup is no cup"),
    "repose_deg": (5.0, 60.0, "granular angles of repose lie between ~5 (beads) and ~60 deg (cohesive powders)"),
    "beverloo_c": (0.3, 1.0, "Beverloo C is 0.55-0.65 for most grains"),
    "beverloo_k": (0.5, 5.0, "Beverloo k is 1.3-3"),
    "grain_diameter_m": (1e-4, 0.03, "from 0.1 mm powder to 3 cm pieces"),
    "jam_rate_per_s": (0.0, 20.0, "a jam hazard; 0 never jams"),
    "jam_scale": (0.1, 10.0, "decay of the jam hazard per grain of opening"),
    "shake_threshold_mps2": (0.1, 50.0, "cup acceleration below which shaking does nothing"),
    "shake_rate_per_s": (0.0, 50.0, "un-jam hazard per unit of excess shaking"),
    "tap_threshold_mps2": (0.1, 100.0, "peak acceleration a knock must exceed"),
    "tap_probability": (0.0, 1.0, "a probability"),
}
assert set(MATERIAL_RANGES) == {f for f in MATERIAL_FIELDS if f not in ("name", "kind")}
QP_BACKEND_PACKAGES = {"osqp": "osqp", "daqp": "daqp", "proxqp": "proxsuite"}
SCHEMA: dict[str, dict[str, Key]] = {
    "": {
        "name": Key(str, None, doc="scenario name (required)"),
        "seed": Key(int, 0, 0, 2**32 - 1, doc="seed of every random draw"),
        "duration_s": Key(_NUM, 60.0, 1.0, 600.0, doc="longest simulated time of one pour"),
        "description": Key(str, "", doc="free text"),
    },
    "material": {
        "name": Key(str, "rice", choices=tuple(sorted(BUILTIN)), doc="built-in material; any parameter below "
                                                                    "overrides the world's truth only"),
        **{f: Key(_NUM, None, lo, hi, doc=f"override of the world's material parameter ({why})")
           for f, (lo, hi, why) in MATERIAL_RANGES.items()},
        "kind": Key(str, None, choices=("liquid", "granular"), doc="for an inline material"),
    },
    "cup": {
        "fill_g": Key(_NUM, 400.0, 10.0, 2000.0, doc="initial contents (g)"),
        "radius_m": Key(_NUM, 0.045, 0.02, 0.08),
        "height_m": Key(_NUM, 0.11, 0.05, 0.2),
        "empty_mass_kg": Key(_NUM, 0.15, 0.01, 1.0),
        "head_model": Key(str, "exact", choices=("exact", "side_wall"),
                          doc="head over the lip, world and robot: exact tilted cylinder, or the side-wall "
                              "closed form (wrong once the surface reaches the bottom)"),
    },
    "person": {
        "model": Key(str, "rational", choices=("rational", "noisy", "delayed", "passive"),
                     doc="how the simulated person behaves"),
        "target_g": Key(_NUM, None, 1.0, 2000.0, doc="hidden target beta* (g), required"),
        "noise": Key(_NUM, None, 0.0, 0.5, doc="random-action probability per decision (noisy: 0.1)"),
        "delay_s": Key(_NUM, None, 0.0, 2.0, doc="reaction delay (delayed: 0.6, others 0.2)"),
        "change_target_g": Key(_NUM, None, 1.0, 2000.0, doc="target after a change of mind"),
        "change_at_s": Key(_NUM, None, 0.0, 600.0, doc="time of the change of mind"),
        "patience_s": Key(_NUM, 1.2, 0.0, 10.0, doc="how long a too-slow pour is tolerated"),
        "push_torque_nm": Key(_NUM, 1.6, 0.3, 10.0, doc="torque of a more/less push"),
        "finish_s": Key(_NUM, _P.finish_s, 0.5, 20.0, doc="pace: wants the remaining gap poured in about this "
                                                         "long (wanted stream = gap / finish_s)"),
        "min_rate_g_s": Key(_NUM, _P.min_rate_g_s, 0.5, 50.0, doc="slowest stream this person accepts (g/s)"),
        "max_rate_g_s": Key(_NUM, _P.max_rate_g_s, 2.0, 200.0, doc="fastest stream this person wants (g/s)"),
        "anticipation_s": Key(_NUM, _P.anticipation_s, 0.0, 3.0, doc="pushes stop this long before the target "
                                                                   "is reached at the current stream"),
        "stop_force_n": Key(_NUM, _P.stop_force_n, 2.0, 40.0, doc="upward pull of a stop push"),
        "stop_torque_nm": Key(_NUM, _P.stop_torque_nm, 0.3, 10.0, doc="tilt-back torque of a stop push"),
        "stop_hold_s": Key(_NUM, _P.stop_hold_s, 0.2, 5.0, doc="a stop is held at least this long"),
        "shake_force_n": Key(_NUM, _P.shake_force_n, 2.0, 40.0, doc="lateral force amplitude of a shake"),
        "shake_hz": Key(_NUM, _P.shake_hz, 1.0, 8.0, doc="shake frequency"),
        "shake_s": Key(_NUM, _P.shake_s, 0.3, 5.0, doc="length of one shake"),
        "stall_s": Key(_NUM, _P.stall_s, 0.2, 10.0, doc="a stalled stream is tolerated this long before "
                                                       "the person shakes"),
        "scale_bias_g": Key(_NUM, _P.scale_bias_g, -30.0, 30.0, doc="the person reads the bowl this many grams "
                                                                  "heavier than it is (stops early if > 0)"),
        "hand": Key(str, _H.kind, choices=HANDS, doc="ideal: textbook wrenches; realistic: ramps, direction "
                                                    "jitter, off-axis parts, grip load, tremor (sim/hand.py)"),
        "hand_rise_s": Key(_NUM, _H.rise_s, 0.01, 0.5, doc="realistic hand: time constant of a push's rise/fall"),
        "hand_jitter_deg": Key(_NUM, _H.jitter_deg, 0.0, 30.0, doc="realistic hand: direction error per push"),
        "hand_off_axis": Key(_NUM, _H.off_axis, 0.0, 0.5, doc="realistic hand: off-axis share of a push"),
        "hand_grip_load_n": Key(_NUM, _H.grip_load_n, 0.0, 5.0, doc="realistic hand: resting load while pushing"),
        "hand_tremor_hz": Key(_NUM, _H.tremor_hz, 4.0, 15.0, doc="realistic hand: tremor frequency"),
        "hand_tremor_share": Key(_NUM, _H.tremor_share, 0.0, 0.2, doc="realistic hand: tremor share of the force"),
    },
    "robot": {
        "policy": Key(str, "belief_mpc", choices=("belief_mpc", "admittance_only", "fixed", "point_estimate",
                                                   "oracle"),
                      doc="belief_mpc (ours) or a baseline: admittance_only, fixed (prior mean), point_estimate "
                          "(Bajcsy/Losey online estimate), oracle (ours told the person's target: a floor)"),
        "prior_min_g": Key(_NUM, 50.0, 1.0, 2000.0),
        "prior_max_g": Key(_NUM, 350.0, 1.0, 2000.0),
        "particles": Key(int, 5000, 10, 1_000_000),
        "belief": Key(str, "particles", choices=("particles", "grid"), doc="particle filter or exact grid"),
        "observation": Key(str, "sigmoid", choices=("sigmoid", "boltzmann"), doc="observation model g"),
        "lapse": Key(str, "off", choices=("off", "joint"), doc="joint: a lapse rate eps (random pushes) inferred "
                                                            "with beta, so unexplained pushes widen the belief"),
        "mpc_hz": Key(_NUM, 10.0, 1.0, 50.0),
        "planner": Key(str, "lockstep", choices=("lockstep", "async"),
                       doc="lockstep: the plan is solved in the tick and released plan_latency_s later (bit-"
                           "reproducible); async: the planner runs in its own process (paced real-time runs)"),
        "plan_latency_s": Key(_NUM, 0.0, 0.0, 0.5, doc="lockstep planner: a plan computed from the tick at t "
                                                       "takes over at t + this (a planner beside the tick), "
                                                       "evaluated at its own clock; 0: the same tick"),
        "resample_move": Key(bool, False, doc="particles: a Metropolis-Hastings move after resampling and on a push "
                                             "no particle explains (follows a late change of mind like the grid)"),
        "adapt_flow": Key(bool, True, doc="learn the real/nominal outflow ratio from the scale (planner/flow_gain.py) "
                                          "and plan with it"),
        "min_stream_g_s": Key(_NUM, None, 1.0, 25.0, doc="the slowest stream the planner asks for near the target "
                                                       "(g/s); a slower cap is raised to it (default: 2 for "
                                                       "belief_mpc, 8 for the baselines; scenarios/robot.py)"),
        "expect_stop": Key(_NUM, None, 0.0, 1.0, doc="the planner's prior probability that the person watches and "
                                                   "stops a pour that passes their target (then only the grams of "
                                                   "their lag overshoot); 1 once they have pushed at all; 0: off, "
                                                   "the plan's end is the outcome (default: 0.9 for belief_mpc "
                                                   "since 0.4.5, 0 for the baselines)"),
        "stop_pause_s": Key(_NUM, None, 0.0, 10.0, doc="the robot's own stop first returns to just below the onset "
                                                    "and waits this long there before going upright, so a resume "
                                                    "starts near the onset (0: straight upright; default 2.5 for "
                                                    "belief_mpc, 0 for the baselines)"),
        "onset_evidence": Key(bool, False, doc="read a push as evidence at the poured amount when it began (not when "
                                               "the classifier read it, while the stream ran on)"),
        "push_pivot": Key(str, "grip", choices=("grip", "lip"), doc="a push is read about the grip; its rotation "
                                                                 "turns the cup about the grip (rigid body) or about "
                                                                 "the lip (the pour point stays put)"),
        "learn_pace": Key(bool, False, doc="learn how fast this person wants the stream (their approach time, "
                                           "belief/pace.py) from more/less pushes and slow the pour to it"),
        "adapt_volume": Key(bool, None, doc="learn the material's volume per gram (so its onset tilt and head) with "
                                            "the flow gain from the scale (planner/volume_scale.py; its gain replaces "
                                            "adapt_flow's; default: on for belief_mpc, off for the baselines)"),
        "pace_model": Key(str, "auto", choices=("auto", "gap", "joint"),
                          doc="joint: a more/less pushed while the stream flows is read through the person's pace "
                              "(approach time, slowest stream) learnt with beta (belief/pace.py; needs belief = "
                              "'particles'); gap: through the gap model alone; auto (default): joint for "
                              "belief_mpc with particles and no resample_move, else gap"),
        "stop_latch": Key(bool, None, doc="a person's stop ends the pour (the planner is not asked again) until "
                                          "they push resume or more; the stop is still evidence (default: on for "
                                          "belief_mpc, off for the baselines)"),
        "hold_pour_tilt": Key(bool, None, doc="while a tilt-pour pours, a push to tilt further moves the cup only "
                                              "within 0.05 rad past the plan's pour tilt (the push is read and the "
                                              "plan moves; less and stop are always yielded to; default: off)"),
        "hold_lip": Key(bool, None, doc="a push moves the lip freely within 3 cm of its pour point; the part that "
                                        "carries it further away is cancelled in full at 5 cm (default: on for "
                                        "belief_mpc since 0.4.4, off for the baselines)"),
        "less_ceiling": Key(bool, False, doc="with the joint pace, a \"less\" read at stream r bounds this pour's "
                                             "stream cap at r / 1.5 (the person wanted less than that, and the "
                                             "stream a person wants only shrinks as the bowl fills); a \"more\" "
                                             "at a flowing stream lifts the bound"),
        "joint_stream_cap": Key(bool, False, doc="with the joint pace, the planner's stream cap is the median, over "
                                                 "the joint (beta, pace) posterior's targets still ahead, of the "
                                                 "stream the person wants at the bowl's amount; off (default): the "
                                                 "belief's mean gap over the median approach time (0.4.6: 8.3 % "
                                                 "more pushing on 35 people, README)"),
        "push_weight": Key(_NUM, None, 0.0, 0.1, doc="the planner's price of one predicted push of the person, in "
                                                   "(100 g)^2 (4e-3: like a 6.3 g error); 0: pushes unpriced "
                                                   "(default: 4e-3 for belief_mpc, 0 for the baselines)"),
        "solver": Key(str, "sqpmethod", choices=("sqpmethod", "ipopt")),
        "mpc_compiled": Key(bool, True, doc="the MPC's NLPs as compiled C (planner/codegen.py; where a C compiler "
                                            "runs, ~8 s per material and config the first time, then cached on "
                                            "disk; PHRI_POUR_MPC_COMPILE=0 turns it off): the same plans, about "
                                            "twice as fast"),
        "mpc_rollout": Key(str, "exact_tilt", choices=("exact_tilt", "euler"),
                           doc="the MPC's roll-out of a tilt-pour: exact_tilt (24 steps, the tilt law's exact "
                               "step; default since 0.4.9) or euler (40 + 16 explicit steps, up to 0.4.8)"),
        "qp_backend": Key(str, "osqp", choices=("osqp", "daqp", "proxqp")),
        "skill_prior_shake": Key(_NUM, 0.5, 0.01, 20.0, doc="prior pseudo-count of the shake skill"),
        "skill_prior_tap": Key(_NUM, 0.5, 0.01, 20.0, doc="prior pseudo-count of the tap skill"),
        "skill_weight": Key(_NUM, 0.3, 0.0, 5.0, doc="exponent w: an un-jamming skill's cost is scaled by "
                                                   "(p_max / p(skill))^w"),
    },
    "session": {
        "pours": Key(int, 1, 1, 20, doc="pours by the same person, belief carried over, cup refilled"),
        "quiet_s": Key(_NUM, 2.5, 0.5, 20.0, doc="a pour ends after this long upright with no push"),
    },
    "record": {
        "trace": Key(bool, True),
        "plots": Key(bool, True),
        "sensors": Key(bool, False, doc="write sensors.npz: the robot's sensor stream and commands, tick by "
                                        "tick, for `pour replay`"),
    },
    "faults": {
        "ft_nan_at_s": Key(list, [], doc="times of a NaN F/T sample"),
        "ft_spike_at_s": Key(list, [], doc="times of a 1 kN F/T spike"),
        "scale_dropout": Key(_NUM, 0.0, 0.0, 0.5, doc="probability per reading that the scale returns NaN"),
    },
}
REQUIRED = {("", "name"), ("person", "target_g")}


@dataclass(frozen=True)
class Scenario:
    """A validated scenario: ``sections[section][key]`` with defaults filled in."""

    path: str
    values: dict[str, dict[str, Any]]
    warnings: tuple[str, ...] = ()

    def __getitem__(self, section: str) -> dict[str, Any]:
        return self.values[section]

    @property
    def name(self) -> str:
        return self.values[""]["name"]

    @property
    def material_overrides(self) -> dict[str, Any]:
        return {k: v for k, v in self.values["material"].items() if k != "name" and v is not None}

    def replace(self, section: str, **changes: Any) -> "Scenario":
        """A copy with keys of one section ('' for top level) replaced, validated again."""
        raw: dict[str, Any] = {k: v for k, v in self.values[""].items() if v is not None}
        for sec, kv in self.values.items():
            if sec:
                raw[sec] = {k: v for k, v in kv.items() if v is not None}
        (raw if section == "" else raw[section]).update(changes)
        return validate(raw, self.path)


def _type_name(t: type | tuple[type, ...]) -> str:
    if t is _NUM:
        return "number"
    return getattr(t, "__name__", str(t))


def _check(path: str, section: str, key: str, value: Any, spec: Key) -> Any:
    where = f"{path}: {'[' + section + '] ' if section else ''}{key}"
    if spec.type is _NUM:
        ok = isinstance(value, _NUM) and not isinstance(value, bool)
    else:
        ok = isinstance(value, spec.type) and not (spec.type is int and isinstance(value, bool))
    if not ok:
        raise ScenarioError(f"{where}: expected {_type_name(spec.type)}, got {type(value).__name__} {value!r}")
    if spec.type is _NUM:
        value = float(value)
        if not math.isfinite(value):
            raise ScenarioError(f"{where}: must be finite, got {value!r}")
    if spec.choices is not None and value not in spec.choices:
        raise ScenarioError(f"{where}: {value!r} is not one of {', '.join(spec.choices)}")
    if spec.lo is not None and not (spec.lo <= value <= spec.hi):
        raise ScenarioError(f"{where}: {value!r} is out of range [{spec.lo:g}, {spec.hi:g}]")
    if spec.type is list:
        for item in value:
            if not isinstance(item, _NUM) or isinstance(item, bool) or not math.isfinite(item) or item < 0:
                raise ScenarioError(f"{where}: expected a list of finite times >= 0 s, got {value!r}")
    return value


def validate(raw: dict[str, Any], path: str = "<scenario>") -> Scenario:
    """Check a parsed TOML table against ``SCHEMA`` and fill in defaults."""
    values: dict[str, dict[str, Any]] = {s: {} for s in SCHEMA}
    for key, value in raw.items():
        if isinstance(value, dict):
            if key not in SCHEMA or key == "":
                raise ScenarioError(f"{path}: unknown section [{key}] (allowed: "
                                    f"{', '.join(s for s in SCHEMA if s)})")
            for sub, v in value.items():
                if sub not in SCHEMA[key]:
                    raise ScenarioError(f"{path}: [{key}] {sub}: unknown key (allowed: {', '.join(SCHEMA[key])})")
                values[key][sub] = _check(path, key, sub, v, SCHEMA[key][sub])
        else:
            if key not in SCHEMA[""]:
                raise ScenarioError(f"{path}: {key}: unknown key (allowed: {', '.join(SCHEMA[''])}, "
                                    f"or a section)")
            values[""][key] = _check(path, "", key, value, SCHEMA[""][key])
    for section, keys in SCHEMA.items():
        for key, spec in keys.items():
            if key not in values[section]:
                if (section, key) in REQUIRED:
                    where = f"[{section}] {key}" if section else key
                    raise ScenarioError(f"{path}: {where}: required key is missing")
                values[section][key] = spec.default
    _cross_checks(path, values)
    return Scenario(path=path, values=values, warnings=_warnings(path, values))


def _warnings(path: str, v: dict[str, dict[str, Any]]) -> tuple[str, ...]:
    """Runnable but probably not meant: one line each, printed by ``pour run`` and kept in summary.json."""
    out = []
    r, p = v["robot"], v["person"]
    for key in ("target_g", "change_target_g"):
        t = p[key]
        if t is not None and r["policy"] not in ("admittance_only", "oracle") and not r["prior_min_g"] <= t <= r["prior_max_g"]:
            out.append(f"{path}: [person] {key}: {t:g} g is outside the robot's prior [{r['prior_min_g']:g}, "
                       f"{r['prior_max_g']:g}] g: the belief can never reach it")
    if r["planner"] == "async" and r["plan_latency_s"] > 0.0:
        out.append(f"{path}: [robot] plan_latency_s: ignored with planner = \"async\" (the planner process's "
                   f"own solve time is the latency)")
    return tuple(out)


def _cross_checks(path: str, v: dict[str, dict[str, Any]]) -> None:
    r, p, c = v["robot"], v["person"], v["cup"]
    if r["prior_min_g"] >= r["prior_max_g"]:
        raise ScenarioError(f"{path}: [robot] prior_min_g: must be below prior_max_g "
                            f"({r['prior_min_g']:g} >= {r['prior_max_g']:g})")
    if r["pace_model"] == "joint" and (r["belief"] != "particles" or r["resample_move"]):
        raise ScenarioError(f"{path}: [robot] pace_model: 'joint' needs belief = 'particles' and resample_move = "
                            f"false (got belief = {r['belief']!r}, resample_move = {str(r['resample_move']).lower()})")
    if p["target_g"] >= c["fill_g"]:
        raise ScenarioError(f"{path}: [person] target_g: must be below [cup] fill_g ({p['target_g']:g} >= "
                            f"{c['fill_g']:g})")
    if p["min_rate_g_s"] >= p["max_rate_g_s"]:
        raise ScenarioError(f"{path}: [person] min_rate_g_s: must be below max_rate_g_s "
                            f"({p['min_rate_g_s']:g} >= {p['max_rate_g_s']:g})")
    if (p["change_target_g"] is None) != (p["change_at_s"] is None):
        raise ScenarioError(f"{path}: [person] change_target_g and change_at_s go together")
    if v["material"]["name"] not in BUILTIN:
        raise ScenarioError(f"{path}: [material] name: unknown (allowed: {', '.join(sorted(BUILTIN))})")
    builtin_kind = BUILTIN[v["material"]["name"]].kind
    if v["material"]["kind"] is not None and v["material"]["kind"] != builtin_kind:
        raise ScenarioError(f"{path}: [material] kind: {v['material']['kind']!r} contradicts "
                            f"{v['material']['name']!r}, which is {builtin_kind}")
    backend = r["qp_backend"]
    if importlib.util.find_spec(QP_BACKEND_PACKAGES[backend]) is None:
        raise ScenarioError(f"{path}: [robot] qp_backend: {backend!r} needs the package "
                            f"{QP_BACKEND_PACKAGES[backend]!r}, not installed (pip install {QP_BACKEND_PACKAGES[backend]})")
    density = v["material"].get("density_kg_m3") or BUILTIN[v["material"]["name"]].density_kg_m3
    capacity_g = 1000.0 * density * math.pi * c["radius_m"] ** 2 * c["height_m"]
    if c["fill_g"] > 0.95 * capacity_g:
        raise ScenarioError(f"{path}: [cup] fill_g: {c['fill_g']:g} g of {v['material']['name']} does not fit "
                            f"(at most {0.95 * capacity_g:.0f} g, 95 % of the cup)")


def read_toml(path: str | Path) -> tuple[str, dict[str, Any]]:
    """A TOML file's text and table; one-line ``ScenarioError`` if it cannot be read or parsed."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise ScenarioError(f"{path}: cannot read ({exc.strerror})") from None
    try:
        return text, tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{path}: not valid TOML ({exc})") from None


def load(path: str | Path) -> Scenario:
    """Read and validate a scenario file."""
    return validate(read_toml(path)[1], str(path))


def default_scenario_path() -> Path:
    return Path(__file__).with_name("rice_150g.toml")


def shipped_scenarios() -> list[Path]:
    return sorted(Path(__file__).parent.glob("*.toml"))

