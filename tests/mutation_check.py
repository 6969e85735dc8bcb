"""Mutation check: remove one safety limit or break one physical law, run the safety and physics tests, and
report which test catches it (every mutation must be caught).

    python tests/mutation_check.py [NAME ...]        # all mutations by default; ~10 min on 2 cores

Works on a throw-away clone of the repository's HEAD (commit first), never on the working tree.
"""
import pathlib
import subprocess
import sys
import tempfile

ROOT = pathlib.Path(__file__).resolve().parents[1]
# name: (file, code as it is, code with the limit removed or the law broken)
MUT = {
 "position_limit": ("control/wbqp.py", "JointPositionLimit(np.asarray(q_min, float), np.asarray(q_max, float)",
                    "JointPositionLimit(np.asarray(q_min, float) - 1000.0, np.asarray(q_max, float) + 1000.0"),
 "velocity_limit": ("control/wbqp.py", "JointVelocityLimit(np.asarray(dq_max, float) * self.p.velocity_scale)",
                    "JointVelocityLimit(np.asarray(dq_max, float) * 1000.0)"),
 "acceleration_limit": ("control/wbqp.py", "self.ddq_max = np.asarray(ddq_max, float) * self.p.acceleration_scale",
                        "self.ddq_max = np.asarray(ddq_max, float) * 1000.0"),
 "speed_limit": ("control/wbqp.py", "self.v_cmd_max, self.w_cmd_max = keep * self.p.max_linear_speed, keep * self.p.max_angular_speed",
                 "self.v_cmd_max, self.w_cmd_max = 1000.0 * self.p.max_linear_speed, 1000.0 * self.p.max_angular_speed"),
 "pour_plane_band": ("control/wbqp.py", "OrientationBandLimit(self.p.orientation_band_rad,", "OrientationBandLimit(1.5707963,"),
 # the reflex runs as its compiled twin (inside the sense call); the readable definition is its reference
 "overload_reflex": ("control/compiled_stages.py", "        if share > (steady_share if yielding else trigger_share):",
                     "        if False:"),
 "overload_reflex_reference": ("control/reflex.py", "if share > (p.steady_share if yielding else p.trigger_share):",
                               "if False:"),
 "reflex_steady_release": ("control/compiled_stages.py", "    elif steady >= release_s:", "    elif False:"),
 "reflex_steady_release_reference": ("control/reflex.py", "        elif steady >= p.release_s:", "        elif False:"),
 "unjam_threshold": ("sim/flow_laws.py", "hinge(accel_amplitude_mps2 / threshold_mps2 - 1.0, smooth)",
                     "hinge(accel_amplitude_mps2 / threshold_mps2, smooth)"),
 "mass_ledger_contents": ("sim/world.py", "        self._last_flow = flow\n        self._set_contents()\n", "        self._last_flow = flow\n"),
 "push_read_at_lip": ("control/compiled_stages.py", "    force = admittance_step(at_grip, alpha,",
                      "    force = admittance_step(wrench_at_lip, alpha,"),
 "push_read_at_lip_reference": ("scenarios/learn.py",
                                "uh_grip = self.admittance.step(shift_wrench(wrench_at_lip, kin.lip_pos, grip))",
                                "uh_grip = self.admittance.step(wrench_at_lip)"),
 "hand_speed_guard": ("control/speed_guard.py",
                      "        if norm(ahead[:3]) <= self.v_max and norm(ahead[3:]) <= self.w_max:", "        if True:"),
 "hand_speed_guard_compiled": ("control/compiled.py",
                               "    return _norm(ahead[:3]) <= v_max and _norm(ahead[3:]) <= w_max", "    return True"),
 "guard_give_trend": ("control/speed_guard.py", "return give if last is None else 2.0 * give - last", "return give"),
 "guard_give_trend_compiled": ("control/compiled.py",
                               "give[i] = reading[i] if not has_last else 2.0 * reading[i] - last_give[i]",
                               "give[i] = reading[i]"),
 "guard_rows": ("control/speed_guard.py", "            cands = np.vstack([cands, uneven[ok]])", "            pass"),
 "guard_target_shaping": ("scenarios/command.py", "qp.solve(q, kin.jacobian, guard.target(asked, give), self.dt,",
                          "qp.solve(q, kin.jacobian, asked, self.dt,"),
 "fused_command_blind": ("control/compiled.py", "    for j in range(q.shape[0]):\n        if not np.isfinite(q[j]):",
                         "    for j in range(q.shape[0] - 1):\n        if not np.isfinite(q[j]):"),
 "feedforward_never_nan": ("control/compiled.py", "        tau_ff[j] = x if x == x else 0.0", "        tau_ff[j] = x"),
 "guard_target_shaping_reference": ("scenarios/command.py", "u = self.speed_guard.target(asked, give)", "u = asked"),
 "guard_same_way": ("control/speed_guard.py", "            ok &= self._slower_same_way(uneven @ jacobian.T, c)\n", ""),
 "shake_needs_oscillation": ("sim/agitation.py", "            if len(q) >= SHAKE_REVERSALS and self._duty[k] >= SHAKE_DUTY:",
                             "            if True:"),
 "knock_any_length": ("sim/agitation.py", "return self._above_peak if lasted <= KNOCK_MAX_S else 0.0",
                      "return self._above_peak"),
 "person_slip_resets_hold": ("sim/person.py", "                self.mode, self._mode_since = mode, t\n",
                             "                self.mode, self._mode_since = mode, t\n                self._intent, self._intent_since = mode, t\n"),
 "lip_hold": ("control/compiled_stages.py", "    if hold_lip:\n", "    if False:\n"),
 "lip_hold_reference": ("scenarios/command.py", "            target += hold_lip_near(uh, kin.lip_pos, self.home_lip)\n",
                        "            pass\n"),
 "lip_hold_wiring": ("scenarios/robot.py", "kin, tilt, pour_tilt, self.cfg.hold_lip)", "kin, tilt, pour_tilt, False)"),
 "yield_every_axis": ("control/compiled_stages.py", "        if oppose and plan_twist[i] * uh[i] < 0.0:",
                      "        if oppose:"),
 "yield_projection": ("control/shared_control.py", "    return np.where(oppose, u_plan * (1.0 - firm), u_plan)",
                      "    n2 = float(uh @ uh); along = float(u_plan @ uh)\n    f = min(1.0, max(float(np.linalg.norm(uh[:3])) / 0.05, float(np.linalg.norm(uh[3:])) / 0.1))\n    return u_plan - f * (along / n2) * uh if along < 0 else u_plan"),
}
TESTS = ["tests/test_safety.py", "tests/test_wbqp.py", "tests/test_unjam_law.py", "tests/test_mass_ledger.py",
         "tests/test_flow.py", "tests/test_admittance.py", "tests/test_shared_control.py", "tests/test_push_reading.py",
         "tests/test_speed_guard.py", "tests/test_person.py", "tests/test_compiled_stages.py"]


def main(names: list[str]) -> int:
    missed = 0
    with tempfile.TemporaryDirectory() as tmp:
        R = pathlib.Path(tmp) / "repo"
        subprocess.run(["git", "clone", "-q", str(ROOT), str(R)], check=True)
        base = subprocess.run([sys.executable, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider", *TESTS], cwd=R,
                              capture_output=True, text=True)
        if base.returncode != 0:            # a failing test would make every mutation look caught
            print("the unmutated tests fail; fix them first:\n" + base.stdout[-2000:])
            return 2
        for name in names or MUT:
            missed += not _one(R, name)
    return 1 if missed else 0


def _one(R: pathlib.Path, name: str) -> bool:
    path, old, new = MUT[name]
    subprocess.run(["git", "checkout", "-q", "--", "."], cwd=R, check=True)
    f = R / path
    text = f.read_text()
    assert text.count(old) == 1, f"{name}: the code to mutate is no longer in {path}"
    f.write_text(text.replace(old, new))
    r = subprocess.run([sys.executable, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider", *TESTS],
                       cwd=R, capture_output=True, text=True)
    failed = [l for l in r.stdout.splitlines() if l.startswith("FAILED")]
    caught = failed[0][7:].split(" - ")[0] if failed else None
    print(f"{name}: {'caught by ' + caught if caught else 'NOT CAUGHT (exit %d)' % r.returncode}", flush=True)
    return caught is not None


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
