"""The MPC's NLPs compiled to C (planner.codegen, MPCParams.compiled) plan exactly as the interpreted ones.

The compiled functions are CasADi's own generated C of the same expression graphs, built without
fast-math, so every plan must agree bit for bit with the SX virtual machine's, warm starts included.
Mutations caught (each tried once): the compiled solver built without the interpreted one's options
(convexification off: other iterates), and ``-ffast-math`` in the flags (reassociated arithmetic differs
in the last bits).
"""

from __future__ import annotations

import numpy as np
import pytest

from belief.particles import GridBelief
from planner.api import Observation, Planner
from planner.mpc import MPCParams
from scenarios.runner import robot_pour_model
from scenarios.schema import default_scenario_path, load
from sim.cup import CupGeometry


def _belief(mean: float, sd: float) -> GridBelief:
    b = GridBelief(50.0, 350.0, 1501)
    b.logw = -0.5 * ((b.beta - mean) / sd) ** 2
    b.logw -= np.log(np.exp(b.logw).sum())
    return b


def _key(plan) -> str:
    """Everything a plan says, as text (so that NaN equals NaN and every float is compared exactly)."""
    return repr((plan.name, plan.cost, plan.predicted_final_g,
                 [(k.name, sorted(k.params.items()), k.cost, k.predicted_final_g) for k in plan.candidates]))


@pytest.mark.parametrize("config", ["library defaults", "the robot's"])
def test_compiled_plans_are_the_interpreted_plans_bit_for_bit(tmp_path, monkeypatch, config):
    """Rice (granular: the tilt-pour, shake and tap NLPs), beliefs wide, narrow and low, a stall among the
    observations, each planner warm-starting from its own previous solutions; with MPCParams' defaults and
    with the robot's (push price, expected stop, pause: other graphs), which compile by default."""
    import dataclasses

    from scenarios.robot import RobotConfig, mpc_params

    monkeypatch.setenv("PHRI_POUR_CASADI_CACHE", str(tmp_path))
    monkeypatch.setenv("PHRI_POUR_MPC_COMPILE", "1")
    model = robot_pour_model(load(default_scenario_path()), CupGeometry())
    params = MPCParams() if config == "library defaults" else mpc_params(RobotConfig())
    assert params.compiled == (config != "library defaults")          # the robot compiles by default
    vm = Planner(model, dataclasses.replace(params, compiled=False))
    cc = Planner(model, dataclasses.replace(params, compiled=True))
    assert any(tmp_path.glob("tilt_pour-*.so"))          # the compiled path was really taken
    assert cc.mpc.compiled and not vm.mpc.compiled
    for mean, sd in ((200.0, 60.0), (160.0, 5.0), (60.0, 10.0)):
        b = _belief(mean, sd)
        for t, (x0, tilt, stalled) in enumerate(((0.0, 0.0, False), (40.0, 1.2, False), (45.0, 1.25, True),
                                                 (58.0, 1.1, False))):
            obs = Observation(float(t), x0, 400.0 - x0, tilt, stalled=stalled)
            a, c = vm.plan(b, obs), cc.plan(b, obs)
            assert _key(a) == _key(c)
    assert vm.mpc.stats.failures == cc.mpc.stats.failures == 0


def test_without_a_compiler_or_with_the_switch_off_the_mpc_runs_interpreted(tmp_path, monkeypatch, capsys):
    """compiled=True where nothing can be compiled is the interpreter, never an error: the switch off
    (PHRI_POUR_MPC_COMPILE=0), no C compiler, a build that fails (said once on stderr). Mutations caught:
    the switch ignored (a library appears in the cache); a failed build raised instead of falling back; the
    compiler probed at every build; a missing compiler not said."""
    from planner import codegen

    monkeypatch.setenv("PHRI_POUR_CASADI_CACHE", str(tmp_path))
    model = robot_pour_model(load(default_scenario_path()), CupGeometry())
    monkeypatch.setenv("PHRI_POUR_MPC_COMPILE", "0")
    assert not codegen.enabled()
    Planner(model, MPCParams(compiled=True))
    assert not any(tmp_path.iterdir())
    monkeypatch.setenv("PHRI_POUR_MPC_COMPILE", "1")
    monkeypatch.setattr(codegen, "CC", str(tmp_path / "no-such-cc"))
    monkeypatch.setattr(codegen, "_SAID", set())
    probes = []
    run = codegen.subprocess.run
    monkeypatch.setattr(codegen.subprocess, "run", lambda *a, **k: (probes.append(a), run(*a, **k))[1])
    codegen._probe.cache_clear()
    try:
        assert not any(codegen.enabled() for _ in range(3))
        planner = Planner(model, MPCParams(compiled=True))
        assert not planner.mpc.compiled
        assert len(probes) == 1                      # asked once per process, not at every build
        assert capsys.readouterr().err.count("no C compiler") == 1
    finally:
        codegen._probe.cache_clear()
    monkeypatch.undo()
    monkeypatch.setenv("PHRI_POUR_CASADI_CACHE", str(tmp_path))
    monkeypatch.setenv("PHRI_POUR_MPC_COMPILE", "1")

    def broken(source, stem):
        raise RuntimeError(f"compiling {stem} failed: scripted")

    monkeypatch.setattr(codegen, "_library", broken)
    monkeypatch.setattr(codegen, "_SAID", set())
    planner = Planner(model, MPCParams(compiled=True))
    obs = Observation(0.0, 0.0, 400.0, 0.0)
    assert _key(planner.plan(_belief(150.0, 20.0), obs)) == _key(Planner(model, MPCParams()).plan(_belief(150.0, 20.0), obs))
    err = capsys.readouterr().err
    assert err.count("the MPC runs interpreted") == 1 and "scripted" in err and not planner.mpc.compiled
    # a cache that cannot be written (a read-only home): the interpreter too, not a crash
    monkeypatch.undo()
    monkeypatch.setenv("PHRI_POUR_MPC_COMPILE", "1")
    monkeypatch.setenv("PHRI_POUR_CASADI_CACHE", str(tmp_path / "file" / "cache"))
    (tmp_path / "file").write_text("not a directory")
    monkeypatch.setattr(codegen, "_SAID", set())
    Planner(model, MPCParams(compiled=True))
    assert "the MPC runs interpreted" in capsys.readouterr().err


def test_a_cached_library_cut_short_is_built_again_not_loaded(tmp_path, monkeypatch):
    """Loading a truncated shared library crashes the process (SIGBUS), so a cached library is used only if the
    SHA-256 stamp written after it matches; cut short, emptied, or without its stamp it is compiled again.
    A compiler given with its arguments (CC="gcc -O0") is a command, not a file name. Mutations caught:
    the stamp not checked (the truncated file is handed back); no stamp written (every use rebuilds: the
    library's inode changes)."""
    import casadi as ca

    from planner import codegen

    monkeypatch.setenv("PHRI_POUR_CASADI_CACHE", str(tmp_path))
    x = ca.SX.sym("x")
    f = ca.Function("cut_short_probe", [x], [ca.sin(x) * x])
    source = codegen._generated(lambda name: (lambda gen: (gen.add(f), gen.generate()))(ca.CodeGenerator(name)))
    first = codegen._library(source, "cut_short_probe")
    whole = first.read_bytes()
    assert (first.with_name(first.name + ".sha256")).read_text() == codegen._digest(first)
    inode = first.stat().st_ino
    assert codegen._library(source, "cut_short_probe").stat().st_ino == inode      # whole: taken from the cache
    for damage in (whole[: len(whole) // 2], b""):
        first.write_bytes(damage)
        again = codegen._library(source, "cut_short_probe")
        assert again == first and again.read_bytes() == whole
    first.with_name(first.name + ".sha256").unlink()
    assert codegen._library(source, "cut_short_probe").read_bytes() == whole
    assert float(ca.external("cut_short_probe", str(first))(0.5)) == float(f(0.5))
    assert not list(tmp_path.glob(".*.tmp"))                                       # no temporary left behind
    monkeypatch.setattr(codegen, "CC", "gcc -O0")
    codegen._probe.cache_clear()
    try:
        assert codegen._cc() == ["gcc", "-O0"] and codegen._probe()[0] is not None
    finally:
        codegen._probe.cache_clear()
