"""CasADi MPC over pouring primitives.

For each primitive a small NLP over its parameters is built once (SX,
``expand``), with the belief as parameters: the K points and masses of a
compressed belief (``compressed(K)``: equal-mass bins of the sorted
particles, which keeps the mean exactly). The objective is the expected
squared deviation of the final amount from beta, an extra penalty on
overshoot (pouring cannot be undone), and small time and effort terms, all
in units of (100 g)^2. The default solver is ``sqpmethod`` + ``qrqp`` with
eigenvalue reflection (the pour NLPs have indefinite Hessians; reflection converged
from every start on the test beliefs where clipping stalled in a corner); ``ipopt`` is
selectable. Solves warm-start from the previous solution; a failed solve is
counted and the caller falls back to the last good plan or to stop.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from belief.pace import PaceParams
from planner import codegen
from planner.buffered import BufferedFunction
from planner.pour_model import PourModelParams, mass_rate, onset_tilt, simulate_tilt_pour, simulate_tilt_pour_euler
from planner.primitives import Shake, Tap
from sim import flow_laws as fl

# The roll-outs of a tilt-pour the NLP can use (MPCParams.rollout): "exact_tilt" (24 steps, the tilt law's exact
# step; default since 0.4.9) or "euler" (40 + 16 explicit steps, up to 0.4.8).
ROLLOUTS = {"exact_tilt": simulate_tilt_pour, "euler": simulate_tilt_pour_euler}

SCALE_G = 100.0
SLOWEST_SLOT = -2     # where tilt_parameters puts the person's slowest stream in the NLP's p (q is last)
PACE_TOLERANCE = PaceParams().tolerance   # a stream this much faster than a person wants draws a "less"
STOP_UNIT_S = 10.0     # the NLP's stop-time variable is in units of 10 s (keeps it well scaled)


@dataclass(frozen=True)
class MPCParams:
    belief_points: int = 12
    overshoot_weight: float = 1.0
    time_weight: float = 3e-4          # per second of pouring (1 s weighs like a 1.7 g error)
    tilt_weight: float = 0.01          # per rad^2 above the onset (prefers gentle streams)
    max_extra_tilt: float = 0.45       # rad above the nominal onset
    max_stop_s: float = 25.0
    max_rate_g_s: float = 25.0         # fastest stream at the target tilt
    min_rate_g_s: float = 8.0          # slower granular streams sit at the jamming threshold
    approach_s: float = 3.0            # the stream may be at most (expected remaining) / approach_s
    effort_weight: float = 0.05
    # The person's pushes priced from the observation model g (see ``_expected_cost``). A push costs like a
    # ``push_weight`` (in (100 g)^2) error: 4e-3 = a 6.3 g error ~ 1.5 s of the person's time at ten times
    # the robot's time_weight. 0 switches the term off.
    push_weight: float = 0.0
    push_slope: float = 46.0           # g's resume slope (120) widened by the planner's 2 % stop error
    push_offset: float = 0.005         # g's resume_offset: "not done yet" down to half a percent
    # The person watches the pour: if it passes their target they push "stop" and it ends a lag later, not at
    # the plan's end. ``stop_share`` is the probability that they do (0: the plan's end is the outcome, as
    # before); ``stop_lag_s`` how long the stream runs on after the bowl reaches their target: a visual
    # simple reaction, ~0.25-0.5 s (Welford 1980, "Reaction times"), the classifier's ~0.2 s to read the
    # push, and ~0.25 s of material in flight.
    stop_share: float = 0.0
    stop_lag_s: float = 0.8
    # The robot's own stop waits below the onset before going upright (planner.primitives.Stop): ``stop_pause_s``
    # (0: straight upright) at ``pause_margin_rad`` below the nominal onset of what the cup holds. The margin
    # covers the onset's error from the material's volume (+-8 % density: ~0.05 rad) three times over.
    stop_pause_s: float = 0.0
    pause_margin_rad: float = 0.15
    solver: str = "sqpmethod"          # or "ipopt"
    max_iter: int = 40
    # The roll-out of a tilt-pour in the NLP (planner.pour_model): "exact_tilt" (24 steps, the tilt law's exact
    # step) or "euler" (40 + 16 explicit steps, up to 0.4.8: about ten times the error, twice the steps).
    rollout: str = "exact_tilt"
    # The NLPs as compiled C, cached on disk (planner.codegen), where codegen.enabled(): the same plans, ~2x faster.
    compiled: bool = False

    def __post_init__(self) -> None:
        if self.rollout not in ROLLOUTS:
            raise ValueError(f"MPCParams.rollout = {self.rollout!r}: must be one of {', '.join(ROLLOUTS)}")
        for key in ("max_extra_tilt", "max_stop_s"):        # the NLP's box and its start grids span them
            value = getattr(self, key)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"MPCParams.{key} = {value!r}: must be a finite number > 0")


@dataclass
class MPCStats:
    solves: int = 0
    failures: int = 0
    not_converged: int = 0
    solve_ms: list[float] = field(default_factory=list)


@dataclass(frozen=True)
class Candidate:
    name: str
    params: dict[str, float]
    cost: float
    predicted_final_g: float


def expected_left(betas: np.ndarray, weights: np.ndarray, poured_g: np.ndarray | float) -> np.ndarray | float:
    """E_b[max(beta - x, 0)] (g) for each amount x: what the belief leaves to pour once the bowl holds x."""
    x = np.asarray(poured_g, float)
    left = np.maximum(betas - x[..., None], 0.0) @ weights
    return float(left) if left.ndim == 0 else left


def wanted_stream(sample: np.ndarray, poured_g: np.ndarray | float) -> np.ndarray:
    """The median stream the person wants once the bowl holds x, over the hypotheses of an equal-weight sample of
    the joint posterior (rows beta, tau, slowest) whose target is still ahead (beta > x): max((beta - x) / tau,
    slowest) (g/s; belief.pace.JointPaceParams' law), for each amount x. A hypothesis the bowl has passed wants
    no stream at all but a stop, whatever the stream is (whether to go on is the planner's choice between
    pouring and stopping), so it has no say in how fast to go on. With none ahead: the sample's median slowest
    stream. Read jointly: a "less" at a fast stream leaves the hypotheses under which that stream was too fast
    (a near target, or a slow person), and their wanted streams, not the ratio of the marginals' summaries
    (the mean gap over the median tau), which a wide belief's far targets keep high."""
    beta, tau, slowest = np.asarray(sample, float)
    x = np.atleast_1d(np.asarray(poured_g, float))[:, None]
    wanted = np.ma.masked_where(beta <= x, np.maximum((beta - x) / tau, slowest))     # tau >= its prior's 0.75 s
    out = np.ma.median(wanted, axis=1).filled(np.median(slowest))
    return out if np.ndim(poured_g) else float(out[0])


def _solver(name: str, nlp: dict, opts_iter: int, kind: str, compiled: bool = False) -> ca.Function:
    if kind == "ipopt":
        opts = {"print_time": False, "ipopt.print_level": 0, "ipopt.sb": "yes", "ipopt.max_iter": 100,
                "ipopt.tol": 1e-8}
    else:
        opts = {"print_time": False, "print_header": False, "print_iteration": False,
                "print_status": False, "qpsol": "qrqp", "convexify_strategy": "eigen-reflect", "max_iter": opts_iter,
                "qpsol_options": {"print_iter": False, "print_header": False, "print_info": False,
                                  "error_on_fail": False},
                "error_on_fail": False, "tol_du": 1e-7, "tol_pr": 1e-8, "max_iter_ls": 10}
    solver = ca.nlpsol(name, kind, nlp, {"expand": True, **opts})
    return _or_interpreted(lambda: codegen.compiled_nlpsol(solver, kind, opts), solver) if compiled else solver


def _compiled(fn: ca.Function, compiled: bool) -> ca.Function:
    return _or_interpreted(lambda: codegen.compiled_function(fn), fn) if compiled else fn


def _or_interpreted(build, interpreted: ca.Function) -> ca.Function:
    """The compiled twin where codegen is enabled and the build succeeds, else the interpreted function (the
    same plans either way; a failed build is said once on stderr)."""
    if not codegen.enabled():
        return interpreted
    try:
        return build()
    except (RuntimeError, OSError) as e:         # the compiler failed, or the cache cannot be written or read
        codegen.say_once("build failed", f"the MPC runs interpreted (compiling it failed: {str(e).splitlines()[0]})")
        return interpreted


class PourMPC:
    """Builds the per-primitive NLPs once and solves them against a belief."""

    def __init__(self, model: PourModelParams, params: MPCParams | None = None) -> None:
        self.model = model
        self.p = params or MPCParams()
        self.stats = MPCStats()
        self.K = self.p.belief_points
        self._build_tilt_pour()
        if model.granular:
            self._build_unjam()
        self._warm: dict[str, np.ndarray] = {}

    @property
    def compiled(self) -> bool:
        """Every NLP and function runs as compiled C (asked for, a compiler ran, no build fell back to the
        interpreter): a compiled one is CasADi's External, a solver's NLP (its oracle) too."""
        fns = [self.tilt_cost, self.tilt_rate, self._grid_rate, self._line_rate, self.tilt_solver.oracle()]
        if self.model.granular:
            fns += [self.shake_cost, self.tap_cost, self.shake_solver.oracle(), self.tap_solver.oracle()]
        return all(f.class_name() == "External" for f in fns)

    # ---------------------------------------------------------------- builders
    def _expected_cost(self, final_g, betas, weights, rate_g_s, x0_g, watch):
        """E_b[f(x_T - beta)] + w_push E_b[P(resume | beta, x_T)], f(e) = e^2 + w_o max(e, 0)^2, in (100 g)^2.

        With ``stop_share`` q > 0 the person watches (probability q) and stops a pour that passes their target:
        the error is then min(x_T - beta, rate * stop_lag_s) (the stream runs on for the lag after the bowl
        reaches beta); else (1 - q) it is x_T - beta. A long pour is then not an overshoot of every hypothesis
        below its end, only of the grams that fall during the person's lag at the stream the robot has there.
        A watching person whose target the bowl has already passed would have pushed "stop": in the watching
        branch the belief's hypotheses below the bowl's x_0 are out (weights times a step
        s(k (beta - x_0) / beta), g's resume slope), so the plan pays no lag for targets the silence of a
        watching person rules out, and the branch's probability is q's posterior given that silence,
        q m / (q m + 1 - q) with m the belief's mass ahead of x_0 (q = 1 stays 1 while m > ~1e-9). The
        belief itself is untouched (no push has likelihood 1); only the planner's prediction of the outcome
        conditions on the person it assumes. q is a parameter of the NLP (``watch``: the robot's current
        probability that this person watches), and the stream at arrival ``rate_g_s`` is the caller's (the
        tilt-pour's: what a watching person slows it to, see ``_build_tilt_pour``). Known gap: the watched
        error of a passed hypothesis is min(x_T - beta, lag), not at least x_0 - beta, so with q = 1 and a
        belief almost wholly below x_0 the step's tail prices its overshoot as a lag only (a stop's cost then
        reads ~0 where the q = 0.9 cost is 0.05; plans chose stop in every case probed).

        The last term prices the person's effort: a robot that stops at x_T short of beta draws a "resume"
        push with g's probability P = s(k (Delta - c)), Delta = (beta - x_T) / beta (belief.observation's
        resume law, its slope widened by the robot's own stop error so that the planner does not bet on
        grams it cannot hit). Overshoot needs no push price: it is irreversible and already penalised,
        and the stop push that ends it is cheap."""
        err = (final_g - betas) / SCALE_G

        def f(e):
            return e ** 2 + self.p.overshoot_weight * fl.hinge(e, 1e-3) ** 2

        push_w = weights
        if self.p.stop_share > 0.0:
            q = watch
            lag = fl.hinge(rate_g_s, 1e-3) * self.p.stop_lag_s / SCALE_G
            stopped = 0.5 * (err + lag - ca.sqrt((err - lag) ** 2 + 1e-6))      # smooth min(err, lag)
            ahead = 0.5 * (1.0 + ca.tanh(0.5 * self.p.push_slope * (betas - x0_g) / betas))
            kept = weights * (ahead + 1e-6)            # + 1e-6: a belief wholly below x_0 keeps its own shape
            watched = kept / ca.sum1(kept)
            # The silence so far says something about q itself: a watcher stays silent up to x_0 only if their
            # target is ahead (belief mass m), one who does not watch always does. P(watch | silent) =
            # q m / (q m + 1 - q): a person who lets the pour pass most of the belief is likely not watching
            # (a passive person), and the plan falls back on its own stop.
            ahead_mass = ca.sum1(weights * ahead)
            q = q * ahead_mass / (q * ahead_mass + (1.0 - q) + 1e-9)
            cost = (1.0 - q) * ca.sum1(weights * f(err)) + q * ca.sum1(watched * f(stopped))
            push_w = (1.0 - q) * weights + q * watched
        else:
            cost = ca.sum1(weights * f(err))
        if self.p.push_weight > 0.0:
            gap = (betas - final_g) / betas
            resume = 0.5 * (1.0 + ca.tanh(0.5 * self.p.push_slope * (gap - self.p.push_offset)))
            cost = cost + self.p.push_weight * ca.sum1(push_w * resume)
        return cost

    def _build_tilt_pour(self) -> None:
        z = ca.SX.sym("z", 2)                      # [extra tilt above onset (rad), pour time after onset / 10 s]
        x0, cup_g, tilt0, onset, rate_cap, reach = (ca.SX.sym(n) for n in ("x0", "cup", "tilt0", "onset", "cap",
                                                                            "reach"))
        betas, weights = ca.SX.sym("b", self.K), ca.SX.sym("w", self.K)
        gain = ca.SX.sym("gain")                   # flow gain: the robot's online estimate (planner.flow_gain)
        arrive = ca.SX.sym("arrive", self.K)      # the stream cap the robot will have when the bowl reaches beta_i
        vscale = ca.SX.sym("vscale")               # volume per gram against nominal (planner.volume_scale)
        slowest = ca.SX.sym("slowest")             # the slowest stream this person accepts (g/s; the floor)
        watch = ca.SX.sym("watch")                 # P(this person watches and stops an overshooting pour)
        p = ca.vertcat(x0, cup_g, tilt0, onset, rate_cap, reach, betas, weights, gain, arrive, vscale, slowest,
                       watch)
        # The stop time counts from when the cup reaches its onset tilt: no flat plateau while it gets there.
        stop_s = reach + STOP_UNIT_S * z[1]
        # The model runs on effective contents vscale x grams (the real volume); its masses are then / vscale.
        roll_out = ROLLOUTS[self.p.rollout]
        poured = roll_out(self.model, vscale * cup_g / 1000.0, tilt0, z[0], stop_s, gain=gain) / vscale
        final = x0 + 1000.0 * poured
        rate_g_s = 1000.0 * mass_rate(self.model, vscale * cup_g / 1000.0, onset + z[0], gain=gain) / vscale
        # When the bowl reaches beta_i the robot streams at most its cap there (it replans at 10 Hz and the cap
        # shrinks with what it believes is left): the person's lag overshoots by that stream, not this plan's.
        arrive_rate = 0.5 * (rate_g_s + arrive - ca.sqrt((rate_g_s - arrive) ** 2 + 1e-4))   # smooth min
        # A watching person slows a stream clearly faster than they want near their target ("less") before
        # they stop it: it arrives at most PACE_TOLERANCE x the slowest stream they accept (belief.pace's
        # tolerance), whatever the plan's own stream.
        watched_rate = PACE_TOLERANCE * slowest
        arrive_rate = 0.5 * (arrive_rate + watched_rate - ca.sqrt((arrive_rate - watched_rate) ** 2 + 1e-4))
        cost = (self._expected_cost(final, betas, weights, arrive_rate, x0, watch) + self.p.time_weight * stop_s
                + self.p.tilt_weight * z[0] ** 2)
        c = self.p.compiled
        tilt_cost = ca.Function("tilt_cost", [z, p], [cost, final])
        tilt_rate = ca.Function("tilt_rate", [z, p], [rate_g_s])
        self.tilt_cost, self.tilt_rate = _compiled(tilt_cost, c), _compiled(tilt_rate, c)
        nlp = {"x": z, "p": p, "f": cost, "g": rate_g_s - rate_cap}
        self.tilt_solver = _solver("tilt_pour", nlp, self.p.max_iter, self.p.solver, c)
        # The replan's calls go through buffers (planner.buffered: the same numbers without CasADi's ~40 us of
        # argument conversion a call); the Functions above stay for everyone else.
        self._tilt_cost_buf = BufferedFunction(self.tilt_cost)
        self._tilt_solver_buf = BufferedFunction(self.tilt_solver)
        self._grid_cost_bufs: dict[int, BufferedFunction] = {}       # the cost mapped over n start points, by n
        self.tilt_lbx = [0.0, 0.0]
        self.tilt_ubx = [self.p.max_extra_tilt, self.p.max_stop_s / STOP_UNIT_S]
        d, t = np.meshgrid(np.geomspace(0.03, self.p.max_extra_tilt, 6), np.geomspace(0.02, self.tilt_ubx[1], 10))
        self._grid = np.vstack([d.ravel(), t.ravel()])
        # The maps take p once (reduce_in: broadcast to every column) instead of a copy per column.
        self._grid_rate = _compiled(tilt_rate.map("grid_rate", "serial", self._grid.shape[1], [1], []), c)
        self._grid_rate_buf = BufferedFunction(self._grid_rate)
        # The stream depends on the tilt alone: a fine line of tilts finds those whose stream is a share of the
        # cap when the cap cuts the grid (``_cap_points``).
        self._line = np.vstack([np.linspace(0.0, self.p.max_extra_tilt, 91), np.zeros(91)])
        self._line_rate = _compiled(tilt_rate.map("line_rate", "serial", self._line.shape[1], [1], []), c)
        self._line_rate_buf = BufferedFunction(self._line_rate)
        self._grid_cols = self._grid.ravel(order="F")           # as the maps take them: column by column
        self._line_cols = self._line.ravel(order="F")
        self._cap_times = np.geomspace(0.02, self.tilt_ubx[1], 5).tolist()
        self._line_tilts = self._line[0].tolist()

    def _build_unjam(self) -> None:
        m = self.model
        c_stall, c_go = ca.SX.sym("c_stall"), ca.SX.sym("c_go")
        p = ca.vertcat(c_stall, c_go)
        # Shake: z = [frequency, amplitude, duration].
        z = ca.SX.sym("z", 3)
        omega = 2 * math.pi * z[0]
        p_un = fl.unjam_probability_shake(z[1] * omega ** 2, z[2], m.shake_threshold_mps2, m.shake_rate_per_s,
                                          smooth=0.05)
        cost = ((1 - p_un) * c_stall + p_un * c_go + self.p.effort_weight * (z[1] * omega) ** 2 * z[2]
                + self.p.time_weight * z[2])
        g = z[1] * omega                           # peak lateral speed
        c = self.p.compiled
        self.shake_cost = _compiled(ca.Function("shake_cost", [z, p], [cost, p_un]), c)
        self.shake_solver = _solver("shake", {"x": z, "p": p, "f": cost, "g": g}, self.p.max_iter, self.p.solver, c)
        self._shake_cost_buf, self._shake_solver_buf = BufferedFunction(self.shake_cost), BufferedFunction(
            self.shake_solver)
        b = Shake.BOUNDS
        self.shake_lbx = [b["frequency_hz"][0], b["amplitude_m"][0], b["duration_s"][0]]
        self.shake_ubx = [b["frequency_hz"][1], b["amplitude_m"][1], b["duration_s"][1]]
        # Tap: z = [count (relaxed), strength].
        zt = ca.SX.sym("zt", 2)
        peak = zt[1] * 2 * math.pi / Tap.pulse_s
        p_tap = fl.unjam_probability_taps(peak, zt[0], m.tap_threshold_mps2, m.tap_probability)
        period = Tap.BOUNDS["period_s"][0]
        cost_t = ((1 - p_tap) * c_stall + p_tap * c_go + self.p.effort_weight * zt[0] * zt[1] ** 2
                  + self.p.time_weight * zt[0] * period)
        self.tap_cost = _compiled(ca.Function("tap_cost", [zt, p], [cost_t, p_tap]), c)
        self.tap_solver = _solver("tap", {"x": zt, "p": p, "f": cost_t}, self.p.max_iter, self.p.solver, c)
        self._tap_cost_buf, self._tap_solver_buf = BufferedFunction(self.tap_cost), BufferedFunction(self.tap_solver)
        bt = Tap.BOUNDS
        self.tap_lbx = [bt["count"][0], bt["strength_mps"][0]]
        self.tap_ubx = [bt["count"][1], bt["strength_mps"][1]]

    # ------------------------------------------------------------------ solves
    def _solve(self, key: str, solver: BufferedFunction, x0: list[float], lbx, ubx, p, warm: bool = True,
               lbg: float = -np.inf, ubg: float = np.inf) -> np.ndarray | None:
        """One NLP solve (``solver``: an nlpsol's buffer). A non-converged but finite, feasible iterate is kept
        (counted in ``not_converged``); a NaN, an exception or an infeasible point is a failure (counted) and
        returns None. The bounds default as nlpsol's do; the multipliers start at zero, as nlpsol's call does."""
        t0 = time.perf_counter()
        self.stats.solves += 1
        guess = self._warm.get(key, np.asarray(x0, float)) if warm else np.asarray(x0, float)
        try:                  # nlpsol's inputs: x0, p, lbx, ubx, lbg, ubg, lam_x0, lam_g0
            z, _, g, *_ = solver(guess, p, lbx, ubx, lbg, ubg, 0.0, 0.0)
            ok = bool(solver.stats()["success"])
        except RuntimeError:
            ok, z, g = False, None, np.zeros(0)
        self.stats.solve_ms.append((time.perf_counter() - t0) * 1e3)
        # Constraints are comfort limits in their own units (g/s, m/s): 0.05 of a unit is well inside them.
        if z is None or not np.all(np.isfinite(z)) or (g.size and np.any(g > ubg + 0.05)):
            self.stats.failures += 1
            self._warm.pop(key, None)
            return None
        if not ok:
            self.stats.not_converged += 1
        self._warm[key] = z
        return np.clip(z, lbx, ubx)

    def tilt_parameters(self, x0_g: float, cup_g: float, tilt: float, betas: np.ndarray,
                        weights: np.ndarray, flow_gain: float = 1.0, approach_s: float | None = None,
                        slowest_g_s: float | None = None, volume_scale: float = 1.0,
                        watch: float | None = None, pace_sample: np.ndarray | None = None,
                        ceiling_g_s: float | None = None) -> np.ndarray:
        """NLP parameters. The stream-rate cap shrinks with the expected remaining amount, so the pour
        slows as it nears the believed target (a person can still correct it, the scale lag matters less):
        remaining / ``approach_s`` (the person's learnt pace, belief.pace; else MPCParams.approach_s), down to
        the slowest stream the person accepts (``slowest_g_s``, learnt with the joint pace) but never below
        MPCParams.min_rate_g_s nor above max_rate_g_s. ``volume_scale``: the material's volume per gram against
        the nominal model's (planner.volume_scale; 1 = nominal); ``watch``: the probability that the person
        watches and stops an overshooting pour (None: MPCParams.stop_share; used only when that is > 0).
        ``pace_sample`` (a joint (beta, tau, slowest) posterior sample, belief.particles pace_sample): the cap
        is instead the stream this person wants under it, ``wanted_stream`` at the bowl's amount now (and, for
        the arrival caps, at each beta_i), within the same bounds; ``approach_s`` is then unused.
        ``ceiling_g_s``: the fastest stream the person can still want in this pour (a "less" said so,
        scenarios.learn): the cap and the arrival caps are at most that, but never under min_rate_g_s."""
        onset = onset_tilt(self.model, volume_scale * cup_g / 1000.0)
        floor = self.p.min_rate_g_s if slowest_g_s is None else float(np.clip(slowest_g_s, self.p.min_rate_g_s,
                                                                             self.p.max_rate_g_s))
        reach = max(onset - tilt, 0.0) / self.model.tilt_rate_max
        if pace_sample is None:
            approach = self.p.approach_s if approach_s is None else approach_s
            cap = float(np.clip(expected_left(betas, weights, x0_g) / approach, floor, self.p.max_rate_g_s))
            # The cap when the bowl holds beta_i: what the belief leaves above beta_i, over the approach time.
            arrive = np.clip(expected_left(betas, weights, betas) / approach, floor, self.p.max_rate_g_s)
        else:
            cap = float(np.clip(wanted_stream(pace_sample, x0_g), floor, self.p.max_rate_g_s))
            arrive = np.clip(wanted_stream(pace_sample, betas), floor, self.p.max_rate_g_s)
        if ceiling_g_s is not None and math.isfinite(ceiling_g_s):
            cap = max(min(cap, ceiling_g_s), self.p.min_rate_g_s)
            arrive = np.maximum(np.minimum(arrive, ceiling_g_s), self.p.min_rate_g_s)
        q = self.p.stop_share if watch is None else float(watch)
        return np.concatenate([[x0_g, cup_g, tilt, onset, cap, reach], betas, weights, [flow_gain], arrive,
                               [volume_scale, floor, q]])           # floor at SLOWEST_SLOT

    CAP_SHARES = (0.3, 0.6, 0.9)

    def _line_rates(self, p: np.ndarray) -> np.ndarray:
        """The stream (g/s, running max) along the fine line of tilts, for these parameters."""
        return np.maximum.accumulate(self._line_rate_buf(self._line_cols, p)[0])

    def _cap_points(self, p: np.ndarray, streams: np.ndarray | None = None,
                    rates: np.ndarray | None = None) -> np.ndarray:
        """Start points at the tilts whose stream is CAP_SHARES of the cap (or the given ``streams``, g/s), at a
        few stop times: where the cap cuts the grid the streams within it can lie between two of its tilts (a
        granular stream grows from nothing to several g/s within 0.1 rad of its onset), and a start on the
        flat part below them never reaches them. Each tilt is the largest on a 0.005 rad line whose stream
        (running max) is within its share, so every point is within the cap. ``rates``: ``_line_rates(p)``, if
        the caller has it already."""
        rates = self._line_rates(p) if rates is None else rates
        if streams is None:
            streams = np.asarray(self.CAP_SHARES) * float(p[4])
        idx = np.searchsorted(rates, np.minimum(streams, float(p[4])), side="right") - 1
        # The line's tilts increase strictly: distinct indices in order are np.unique's tilts, without its sort.
        tilts = [self._line_tilts[i] for i in sorted(set(idx.tolist())) if i > 0]
        times = self._cap_times
        return np.array([[t for t in tilts for _ in times], times * len(tilts)])

    def _grid_start(self, p: np.ndarray) -> tuple[list[float], float, float]:
        """Best feasible start point, its cost and predicted final amount (the NLP is non-convex in its two
        variables): the coarse grid's points within the rate cap and, when the cap cuts the grid,
        ``_cap_points``. The cost is evaluated only where the rate (~1 us) is within the cap: the same answer
        as costing the whole grid, cheaper the nearer the target (a third to most of the grid is over the cap)."""
        within = ~(self._grid_rate_buf(self._grid_cols, p)[0] > float(p[4]))
        points = self._grid[:, within]
        watched = self.p.stop_share > 0.0
        # The line's streams, computed once for both uses below (and only if either is made).
        rates = self._line_rates(p) if watched or not within.all() else None
        if not within.all():
            points = np.hstack([points, self._cap_points(p, rates=rates)])
        if watched:
            # The expected-stop cost has a kink where the stream reaches what a watching person slows it to
            # (PACE_TOLERANCE x their slowest stream): a basin of slow, long pours the coarse grid's tilts
            # can straddle.
            watched_rate = PACE_TOLERANCE * float(p[SLOWEST_SLOT])
            points = np.hstack([points, self._cap_points(p, np.array([0.5, 1.0]) * watched_rate, rates)])
        if points.shape[1] == 0:
            return self._grid[:, 0].tolist(), float("inf"), float("nan")
        cost, final = self._grid_cost(points.shape[1])(points.ravel(order="F"), p)
        i = int(np.argmin(cost))
        return points[:, i].tolist(), float(cost[i]), float(final[i])

    def _grid_cost(self, n: int) -> BufferedFunction:
        """The tilt-pour's cost and final amount mapped over n start points (one map per n, made once)."""
        buf = self._grid_cost_bufs.get(n)
        if buf is None:
            buf = self._grid_cost_bufs[n] = BufferedFunction(self.tilt_cost.map(f"grid_cost_{n}", "serial", n, [1],
                                                                                [], {}))
        return buf

    def plan_tilt_pour(self, p: np.ndarray) -> Candidate | None:
        """Best tilt-pour: solve warm-started from the last solution; if that ends worse than the best point
        of a coarse grid (a different basin), solve again cold from that grid point. The grid point itself
        is a candidate too, so the answer is never worse than the grid. None only if nothing is feasible."""
        start, grid_cost, grid_final = self._grid_start(p)

        def costed(z: np.ndarray) -> tuple[np.ndarray, float, float]:        # (z, cost, predicted final), once each
            c, final = self._tilt_cost_buf(z, p)
            return z, float(c[0]), float(final[0])

        solver = self._tilt_solver_buf
        found = [costed(z) for z in [self._solve("tilt", solver, start, self.tilt_lbx, self.tilt_ubx, p,
                                                 lbg=-np.inf, ubg=0.0)] if z is not None]
        if not found or found[0][1] > grid_cost + 1e-9:
            z = self._solve("tilt", solver, start, self.tilt_lbx, self.tilt_ubx, p, lbg=-np.inf, ubg=0.0, warm=False)
            found += [] if z is None else [costed(z)]
        if np.isfinite(grid_cost):
            found.append((np.asarray(start), grid_cost, grid_final))
        if not found:
            return None
        z, cost, final = min(found, key=lambda f: f[1])
        self._warm["tilt"] = z
        reach = float(p[5])
        return Candidate("tilt_pour", {"extra_tilt": float(z[0]), "stop_s": reach + STOP_UNIT_S * float(z[1])},
                         cost, final)

    def stop_candidate(self, p: np.ndarray) -> Candidate:
        """Return upright now: the tilt-pour model with zero stop time."""
        q = np.array(p, float)
        q[5] = 0.0
        cost, final = (float(v[0]) for v in self._tilt_cost_buf((0.0, 0.0), q))    # no extra tilt, no pour time
        return Candidate("stop", {}, cost, final)

    def plan_unjam(self, c_stall: float, c_go: float) -> list[Candidate]:
        p = (c_stall, c_go)
        out = []
        z = self._solve("shake", self._shake_solver_buf, [4.0, 0.006, 1.5], self.shake_lbx, self.shake_ubx, p,
                        lbg=0.0, ubg=0.2)
        if z is not None:
            cost, _ = (float(v[0]) for v in self._shake_cost_buf(z, p))
            out.append(Candidate("shake", {"frequency_hz": float(z[0]), "amplitude_m": float(z[1]),
                                           "duration_s": float(z[2])}, cost, float("nan")))
        z = self._solve("tap", self._tap_solver_buf, [3.0, 0.1], self.tap_lbx, self.tap_ubx, p)
        if z is not None:
            count = int(round(float(z[0])))
            cost, _ = (float(v[0]) for v in self._tap_cost_buf((count, z[1]), p))
            out.append(Candidate("tap", {"count": count, "strength_mps": float(z[1]),
                                         "period_s": Tap.BOUNDS["period_s"][0]}, cost, float("nan")))
        return out
