"""The simulated person's stop hold: a noisy person's slip changes one decision's action, not the intention.

Independent truth: the person's own parameters. A person who means to stop holds the stop for
``stop_hold_s`` after the stream they see has ended, and is then satisfied if within 5 % of the target; a
slip (Norman 1981) during the hold is one decision's wrong action and must not restart the hold.

Mutation caught (``person_slip_resets_hold`` in tests/mutation_check.py): letting the slipped action
become the person's state again (the pre-0.3.7 person) restarts the hold on every slip, and at noise
0.2 over a 1.2 s hold almost no noisy person is ever satisfied.
"""

import numpy as np
import pytest

from sim.person import Perception, Person, PersonParams

DT = 0.001


def _run_stop(noise: float, seed: int, hold_s: float = 1.2, t_end: float = 6.0) -> tuple[float | None, list[str]]:
    """A stream reaches the target; the robot obeys the first stop it feels and ends the stream 0.3 s later.
    Returns when the person became satisfied (None: never) and the actions the hand made."""
    params = PersonParams(model="noisy" if noise else "rational", target_g=150.0, noise=noise, stop_hold_s=hold_s,
                          delay_s=0.2, anticipation_s=0.35)
    person = Person(params, DT, np.random.default_rng(seed))
    stream_ends: float | None = None
    actions, satisfied_at = [], None
    for i in range(int(t_end / DT)):
        t = i * DT
        flowing = stream_ends is None or t < stream_ends
        seen = Perception(t=t, bowl_g=149.0 if flowing else 149.6, rate_g_s=4.0 if flowing else 0.0,
                          tilt=1.0 if flowing else 0.2, jammed=False, head_m=0.004 if flowing else -0.01)
        person.wrench(seen, granular=False)
        actions.append(person.mode)
        if person.mode == "stop" and stream_ends is None:
            stream_ends = t + 0.3
        if person.satisfied and satisfied_at is None:
            satisfied_at = t
    return satisfied_at, actions


def test_a_rational_person_is_satisfied_one_hold_after_the_stream_they_see_has_ended():
    at, actions = _run_stop(0.0, seed=0)
    first_stop = actions.index("stop") * DT
    # the hold runs from the first stop; it ends at the first decision after stop_hold_s with no stream seen
    # (the stream ends 0.3 s after the stop, seen 0.2 s later: both inside the 1.2 s hold)
    assert at is not None
    assert first_stop + 1.2 <= at <= first_stop + 1.2 + 0.05 + 1e-9


@pytest.mark.parametrize("noise", [0.1, 0.2])
def test_a_noisy_persons_slips_do_not_restart_their_stop_hold(noise):
    late, slipped = [], 0
    for seed in range(20):
        at, actions = _run_stop(noise, seed)
        assert at is not None, f"seed {seed}: never satisfied"
        first_stop = actions.index("stop")
        late.append(at - first_stop * DT)
        slipped += any(a != "stop" for a in actions[first_stop:int(round(at / DT))])
    # every noisy person finishes their hold as a rational one does (one decision of slack)
    assert max(late) <= 1.2 + 0.05 + 1e-9
    # slips did happen inside most holds at these noise levels (else the test would not test them)
    assert slipped >= 10
