"""clock_jump's step of the system clock (sea_sim.bench.chaos.clock_step), on clocks of
the test's own: the system clock is never moved here (other tests run beside)."""
import time

import pytest

from sea_sim.bench.chaos.clock_step import clock_stepped

REAL, MONO = time.CLOCK_REALTIME, time.CLOCK_MONOTONIC


class Clocks:
    """A realtime and a monotonic clock; ``pass_s`` lets time pass on both."""

    def __init__(self):
        self.t = {REAL: 1_800_000_000.0, MONO: 500.0}
        self.set_calls = 0

    def get(self, which):
        return self.t[which]

    def set(self, which, value):
        assert which == REAL
        self.set_calls += 1
        self.t[REAL] = value

    def pass_s(self, s):
        self.t[REAL] += s
        self.t[MONO] += s


@pytest.mark.parametrize("ending", [None, RuntimeError, KeyboardInterrupt])
def test_the_clock_is_stepped_inside_and_put_back_keeping_the_time_that_passed(ending):
    c = Clocks()
    start = c.t[REAL]
    with pytest.raises(ending) if ending else _nothing():
        with clock_stepped(10.0, c.get, c.set):
            assert c.t[REAL] == pytest.approx(start + 10.0)
            c.pass_s(1.5)
            if ending:
                raise ending()
    assert c.set_calls == 2
    assert c.t[REAL] == pytest.approx(start + 1.5)


def test_a_step_back_is_put_back_too():
    c = Clocks()
    start = c.t[REAL]
    with clock_stepped(-10.0, c.get, c.set):
        assert c.t[REAL] == pytest.approx(start - 10.0)
        c.pass_s(0.25)
    assert c.t[REAL] == pytest.approx(start + 0.25)


def test_without_the_right_to_set_the_clock_nothing_moves():
    c = Clocks()

    def refused(which, value):
        raise PermissionError(1, "Operation not permitted")
    with pytest.raises(PermissionError):
        with clock_stepped(10.0, c.get, refused):
            pytest.fail("the block ran without the step")


class _nothing:
    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False


def test_the_bench_refuses_clock_jump_without_root_in_one_line(monkeypatch, capsys, tmp_path):
    from sea_sim.bench.chaos import __main__ as bench
    monkeypatch.setattr(bench.os, "geteuid", lambda: 1000)
    assert bench.main(["--faults", "clock_jump", "--out", str(tmp_path / "c.json")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "root" in err and "clock_jump" in err
    assert not (tmp_path / "c.json").exists()


def test_the_default_fault_list_leaves_clock_jump_out():
    from sea_sim.bench.chaos.__main__ import parser
    assert "clock_jump" not in parser().get_default("faults").split(",")
    assert "can_bus_off" in parser().get_default("faults").split(",")
