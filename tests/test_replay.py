"""The hardware boundary (scenarios.robot_io): the robot stack is a deterministic function of its sensor
stream, so a recorded run replays bit for bit through a freshly built stack, and a run repeats exactly.

Independent truth: the commands recorded while the world was in the loop. Mutations caught: a frame of the
recording changed by 1e-9 rad in one joint (the replay then reports differing commands from that tick on, so the
comparison can fail); the pour-start events dropped (the second pour's commands differ).
"""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from scenarios.robot_io import Recording, ReplayIO, command_of, replay
from scenarios.runner import build, run_episode
from scenarios.schema import default_scenario_path, load


def _short():
    # Two pours of 1.2 s: the wrench bias is learnt, the planner replans and tilts the cup, and the second
    # pour starts through new_pour.
    return load(default_scenario_path()).replace("", duration_s=1.2).replace("session", pours=2)


@pytest.fixture(scope="module")
def recorded():
    rec = Recording()
    result = run_episode(_short(), recording=rec)
    return rec, result


def test_a_recorded_run_replays_bit_for_bit(recorded):
    rec, result = recorded
    assert rec.ticks == result.trace.n == 2400 and len(rec.pour_starts) == 1
    assert result.world.tick == 2400           # one world step per tick: none after a pour's last tick
    assert np.abs(np.array(rec.dq_ref)).max() > 1e-3          # the robot moved: not a trivial stream
    _, robot, _ = build(_short())
    io = replay(robot, rec)
    assert io.reproduced, (io.mismatches, io.first_mismatch, io.compared)


def test_a_replay_cut_short_has_not_reproduced_the_run(recorded):
    """Half the recording's ticks fed and written back: nothing differs, but the run is not reproduced
    (catches ``reproduced`` read off the mismatch count alone, and ``compared`` never counted)."""
    rec, _ = recorded
    _, robot, _ = build(_short())
    io = ReplayIO(rec)
    for _ in range(rec.ticks // 2):
        f = io.read()
        io.write(command_of(robot, robot.tick(f.t, f.q, f.dq, f.ft, f.scale_g)))
    assert io.mismatches == 0 and io.compared == rec.ticks // 2 and not io.reproduced


def test_a_changed_frame_is_caught(recorded):
    rec, _ = recorded
    bad = Recording(**{k: list(getattr(rec, k)) for k in Recording.FRAME + Recording.COMMAND})
    bad.pour_starts = list(rec.pour_starts)
    k = 800
    bad.q[k] = bad.q[k] + np.array([1e-9, 0, 0, 0, 0, 0, 0])
    _, robot, _ = build(_short())
    io = replay(robot, bad)
    assert io.mismatches > 0 and io.first_mismatch >= k


def test_the_pour_starts_matter(recorded):
    rec, _ = recorded
    bad = Recording(**{k: list(getattr(rec, k)) for k in Recording.FRAME + Recording.COMMAND})
    _, robot, _ = build(_short())
    io = replay(robot, bad)                                   # no new_pour at the second pour
    assert io.mismatches > 0 and io.first_mismatch >= rec.pour_starts[0][0]


def test_a_run_repeats_exactly_and_the_recording_survives_a_file(recorded, tmp_path):
    rec, _ = recorded
    again = Recording()
    run_episode(_short(), recording=again)
    for key in Recording.FRAME + Recording.COMMAND:
        assert np.array_equal(np.asarray(getattr(rec, key), float), np.asarray(getattr(again, key), float),
                              equal_nan=True), key
    path = tmp_path / "sensors.npz"
    rec.save(path)
    loaded = Recording.load(path)
    _, robot, _ = build(_short())
    assert replay(robot, loaded).mismatches == 0


def test_pour_replay_cli(tmp_path):
    """`pour run --sensors` then `pour replay`: exit 0 and one line; re-run into the folder without
    --sensors: the stale recording is removed; a folder without sensors.npz: exit 2 with one line naming
    the file."""
    scenario = tmp_path / "s.toml"
    from scenarios.toml_out import dumps

    scenario.write_text(dumps(load(default_scenario_path()).replace("", duration_s=1.0)))
    run = tmp_path / "run"
    cmd = [sys.executable, "-m", "scenarios.cli"]
    subprocess.run(cmd + ["run", str(scenario), "--out", str(run), "--sensors", "--quiet", "--no-plots"], check=True)
    ok = subprocess.run(cmd + ["replay", str(run)], capture_output=True, text=True)
    assert ok.returncode == 0 and "1000 ticks replayed" in ok.stdout, ok.stderr
    # The same folder again without --sensors: the old recording is not left beside the new run.
    subprocess.run(cmd + ["run", str(scenario), "--out", str(run), "--quiet", "--no-plots"], check=True)
    assert not (run / "sensors.npz").exists()
    missing = subprocess.run(cmd + ["replay", str(run)], capture_output=True, text=True)
    assert missing.returncode == 2 and missing.stderr.count("\n") == 1 and "sensors.npz: not found" in missing.stderr


def test_each_pour_starts_from_rest_on_the_controllers_clock(recorded):
    """The runner through the boundary: the second pour's first frame is one tick after its start, and the
    arm, refilled at rest, is stepped with a zero command (not the first pour's last one). Mutation
    caught: SimIO not reset at a pour start (the old command moves the arm)."""
    rec, _ = recorded
    k, t_start, _, q0 = rec.pour_starts[0]
    assert abs(rec.t[k] - (t_start + 0.001)) < 1e-12
    # Refilled, the arm sags a little under the new load (0.003 rad/s after one tick); stepped with the
    # first pour's last command instead it moves at 0.22 rad/s.
    assert np.abs(np.asarray(rec.dq[k])).max() < 0.02 and np.abs(np.asarray(rec.q[k]) - q0).max() < 2e-5


def test_pour_replay_refuses_a_broken_recording(tmp_path):
    """A truncated file and one with unequal arrays: exit 2, one line naming sensors.npz."""
    from scenarios.toml_out import dumps

    (tmp_path / "scenario.toml").write_text(dumps(load(default_scenario_path())))
    cmd = [sys.executable, "-m", "scenarios.cli", "replay", str(tmp_path)]
    (tmp_path / "sensors.npz").write_bytes(b"PK\x03\x04 not really a zip")
    r = subprocess.run(cmd, capture_output=True, text=True)
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "sensors.npz: not a whole" in r.stderr, r.stderr
    rec = Recording(t=[0.001, 0.002], q=[np.zeros(7)] * 2, dq=[np.zeros(7)] * 2, ft=[np.zeros(6)] * 2,
                    scale_g=[0.0, 0.0], q_ref=[np.zeros(7)], dq_ref=[np.zeros(7)], tau_ff=[np.zeros(7)], brake=[False])
    rec.save(tmp_path / "sensors.npz")
    r = subprocess.run(cmd, capture_output=True, text=True)
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "unequal length" in r.stderr, r.stderr


def test_a_lockstep_run_with_a_latency_repeats_exactly_while_the_machine_is_loaded():
    """Lockstep plans are released at sim time t + latency, never by the wall clock: the same run with a
    busy process hogging a core gives the same commands bit for bit. Mutation caught (tried): the lockstep
    planner releasing a plan when the wall clock says the latency has passed (the commands differ)."""
    s = _short().replace("robot", plan_latency_s=0.05)
    quiet = Recording()
    run_episode(s, recording=quiet)
    hog = subprocess.Popen([sys.executable, "-c", "while True: pass"])
    try:
        loaded = Recording()
        run_episode(s, recording=loaded)
    finally:
        hog.kill()
        hog.wait()
    for key in Recording.COMMAND:
        assert np.array_equal(np.asarray(getattr(quiet, key), float), np.asarray(getattr(loaded, key), float)), key


def test_pour_replay_refuses_a_recording_made_with_the_planner_process(tmp_path):
    from scenarios.toml_out import dumps

    (tmp_path / "scenario.toml").write_text(dumps(load(default_scenario_path()).replace("robot", planner="async")))
    Recording(t=[0.001], q=[np.zeros(7)], dq=[np.zeros(7)], ft=[np.zeros(6)], scale_g=[0.0], q_ref=[np.zeros(7)],
              dq_ref=[np.zeros(7)], tau_ff=[np.zeros(7)], brake=[False]).save(tmp_path / "sensors.npz")
    r = subprocess.run([sys.executable, "-m", "scenarios.cli", "replay", str(tmp_path)], capture_output=True, text=True)
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "[robot] planner" in r.stderr, r.stderr


def test_the_world_stepped_after_the_command_gives_the_frames_it_gives_stepped_in_the_read(recorded):
    """The runner steps its world as soon as a command is written (SimIO.advance, off the paced loop's
    deadline). Independent truth: a fresh world fed the recorded commands through a SimIO that steps in
    read(), as before advance existed (and every 100th tick by advance(), called twice); its frames must be
    the recording's, bit for bit, over the first pour.
    Mutations caught: advance() stepping even when a step is already ahead (every second frame skipped);
    read() stepping again after an advance (one tick ahead from the first advance on)."""
    from scenarios.robot_io import Command, SimIO

    rec, _ = recorded
    world, _, _ = build(_short())
    io = SimIO(world)
    first_pour = rec.pour_starts[0][0]
    for k in range(first_pour):
        f = io.read()
        for name in Recording.FRAME:
            assert np.array_equal(np.asarray(getattr(f, name)), np.asarray(getattr(rec, name)[k]),
                                  equal_nan=True), (k, name)
        io.write(Command(rec.q_ref[k], rec.dq_ref[k], rec.tau_ff[k], rec.brake[k]))
        if k % 100 == 99:                        # now and then stepped ahead, twice asked: still one step
            io.advance()
            io.advance()
