"""sea_control.dob_stream.StateObserver: the DOB over a stream of states, as the DOB
node and the controller's standby observer feed it."""
import math

from sea_control.dob import DisturbanceObserver
from sea_control.dob_stream import StateObserver
from sea_control.nominal_model import NominalPlant


def states(n):
    """(deflection [rad], torque [N m]) of a made-up but smooth run, from rest."""
    return [(1e-4 * math.sin(0.02 * k), 0.05 * math.sin(0.013 * k)) for k in range(n)]


def test_an_unbroken_stream_is_the_observer_stepped(cfg):
    stream = StateObserver(cfg)
    plain = DisturbanceObserver.from_params(NominalPlant.from_params(cfg.plant), cfg.dob,
                                            cfg.sample_time_s)
    for k, (y, u) in enumerate(states(200)):
        est = stream.feed(k, y, u)
        assert (est.how, est.valid) == ("step", True)
        assert est.d_hat == plain.step(y, u)


def test_resent_short_gap_long_gap_and_invalid_states(cfg):
    stream = StateObserver(cfg)
    x = states(400)
    for k in range(100):
        last = stream.feed(k, *x[k])
    again = stream.feed(99, *x[99])               # resent: the same answer, filters untouched
    assert (again.how, again.d_hat, again.valid) == ("resent", last.d_hat, True)
    assert not stream.feed(98, *x[98]).valid      # an older one is not this sample's
    gap = stream.feed(103, *x[103])               # 3 missed: interpolated, still valid
    assert (gap.how, gap.missed, gap.valid) == ("gap", 3, True)
    bad = stream.feed(104, *x[104], valid=False)
    assert bad.how == "invalid" and math.isnan(bad.d_hat) and not bad.valid
    k = 104 + stream.restart_gap + 1              # a long gap: restarted, warming up
    est = stream.feed(k, *x[k])
    assert (est.how, est.valid) == ("restart", False) and stream.warming_up
    for j in range(k + 1, k + stream.warmup):
        assert not stream.feed(j, *x[j]).valid
    assert stream.feed(k + stream.warmup, *x[k + stream.warmup]).valid
    assert not stream.warming_up
    stream.reset()                                # a new run: from rest, sample 0 next
    assert stream.feed(0, *x[0]) == StateObserver(cfg).feed(0, *x[0])


def test_a_run_joined_after_its_start_is_a_gap_not_a_step_from_rest(cfg):
    """The first state of a run that is not state 0 of a plant at rest (the node's
    link matched late, the node started mid-run, a driver restarted on a deflected
    spring): restarted from that measurement and warming up, never a step from rest
    offered as valid."""
    x = states(400)
    for first in (1, 3, 300):
        stream = StateObserver(cfg)
        est = stream.feed(first, *x[first])
        assert (est.how, est.valid, est.missed) == ("restart", False, first), first
        assert stream.warming_up
    stream = StateObserver(cfg)                   # state 0 at rest: from rest, as in-process
    assert (stream.feed(0, 0.0, 0.0).how, stream.warming_up) == ("step", False)
    stream = StateObserver(cfg)                   # state 0 of a deflected spring (a driver
    est = stream.feed(0, 2e-3, 0.1)               # restarted, its module's state kept)
    assert (est.how, est.valid) == ("restart", False) and stream.warming_up
