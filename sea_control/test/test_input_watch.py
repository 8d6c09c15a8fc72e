"""The input-silence rule (sea_control.input_watch), on a hand-driven clock."""
import math

import pytest

from sea_control.input_watch import InputSilence


class FakeClock:
    def __init__(self, t=100.0):
        self.t = t

    def __call__(self):
        return self.t


def make(names=("/state", "/reference"), **kw):
    clock = FakeClock()
    return InputSilence(names, clock=clock, **kw), clock


def test_an_input_that_never_came_is_reported_from_the_start_after_one_second():
    w, clock = make()
    clock.t += 0.999
    assert w.check().warning is None
    clock.t += 0.001
    report = w.check()
    assert report.silent == ("/state", "/reference")
    assert report.warning == ("waiting for input: nothing on /state for 1.0 s (none yet); "
                              "/reference for 1.0 s (none yet)")


def test_an_input_that_stopped_is_timed_from_its_last_message():
    w, clock = make()
    clock.t += 5.0
    w.heard("/state")
    w.heard("/reference")
    clock.t += 0.5
    w.heard("/reference")
    clock.t += 0.6   # /state silent 1.1 s, /reference 0.6 s
    report = w.check()
    assert report.silent == ("/state",)
    assert report.warning == "waiting for input: nothing on /state for 1.1 s"
    assert math.isclose(w.silent_for("/reference"), 0.6)


def test_the_warning_repeats_at_most_every_repeat_s_and_at_once_for_a_new_silence():
    w, clock = make(repeat_s=5.0)
    clock.t += 0.5
    w.heard("/reference")
    clock.t += 0.5
    assert w.check().silent == ("/state",) and w.check().warning is None  # said once
    clock.t += 0.25
    assert w.check().warning is None              # throttled
    clock.t += 0.5                                # /reference now silent 1.25 s: new
    assert "/reference" in w.check().warning
    warned = [clock.t]
    for _ in range(40):                           # 10 s of 0.25 s polls
        clock.t += 0.25
        if w.check().warning:
            warned.append(clock.t)
    gaps = [b - a for a, b in zip(warned, warned[1:])]
    assert gaps and all(math.isclose(g, 5.0) for g in gaps), gaps


def test_an_input_back_after_a_warning_is_said_once():
    w, clock = make(names=("/state",))
    clock.t += 2.0
    assert w.check().warning
    w.heard("/state")
    report = w.check()
    assert report.resumed == "back: /state" and report.warning is None
    assert w.check().resumed is None


def test_an_input_not_needed_is_never_reported():
    w, clock = make(names=("/state", "/disturbance_estimate"))
    w.need("/disturbance_estimate", False)
    clock.t += 3.0
    assert w.check().silent == ("/state",)
    w.need("/disturbance_estimate", True)
    assert w.check().silent == ("/state", "/disturbance_estimate")
    with pytest.raises(KeyError, match="unknown input '/nope'"):
        w.need("/nope")


def test_not_started_reports_nothing_and_start_counts_from_then():
    w, clock = make(started=False)
    clock.t += 10.0
    assert not w.watching and w.check().warning is None and w.silent_for("/state") == 0.0
    w.start()
    clock.t += 0.9
    assert w.check().warning is None
    clock.t += 0.1
    assert w.check().silent == ("/state", "/reference")
    w.stop()
    clock.t += 10.0
    assert w.check().warning is None


@pytest.mark.parametrize("kw", [dict(after_s=0.0), dict(after_s=math.nan),
                                dict(repeat_s=-1.0), dict(after_s=math.inf)])
def test_bad_periods_are_refused_with_the_name(kw):
    with pytest.raises(ValueError, match=next(iter(kw))):
        InputSilence(["/state"], **kw)


def test_names_must_be_distinct_and_given():
    for names in ([], ["/a", "/a"]):
        with pytest.raises(ValueError, match="distinct"):
            InputSilence(names)
