"""The host's speed as a bench records it (``sea_sim.bench.host``): one entry per
sample, in the order taken, and the report's host line shows them."""
import pytest

from sea_sim.bench import host
from sea_sim.bench.report import recorded_host


def test_add_loop_s_times_a_fresh_interpreter():
    s = host.add_loop_s()
    assert 0.0 < s < 120.0


def test_each_sample_adds_one_entry_in_order(monkeypatch):
    times = iter([0.51, 1.62])
    monkeypatch.setattr(host, "add_loop_s", lambda: next(times))
    speed = host.HostSpeed()
    speed.sample()
    doc = speed.sample()
    assert doc["add_loop_s"] == [0.51, 1.62]
    assert len(doc["load_average_1min"]) == 2
    assert all(v >= 0.0 for v in doc["load_average_1min"])
    with pytest.raises(StopIteration):   # exactly one timing per sample
        speed.sample()


def test_the_report_shows_the_recorded_speed(monkeypatch):
    monkeypatch.setattr(host, "add_loop_s", lambda: 0.73)
    doc = {"faults": {}, "host": host.HostSpeed().sample()}
    line = "; ".join(recorded_host(doc))
    assert "add_loop_s [0.73]" in line
