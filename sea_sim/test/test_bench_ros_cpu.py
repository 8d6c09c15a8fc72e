"""bench_ros's CPU per period: /proc parsing, the window's arithmetic, the breakdown
summing to the total, the profile summary. No timing is asserted."""
import json
import os

import pytest

from sea_control.processes import cpu_snapshot, stat_cpu_ticks, thread_group_name, window_cpu
from sea_sim.bench import cpu_budget

TICK = os.sysconf("SC_CLK_TCK")


def stat_line(pid, comm, utime, stime):
    # fields 1..52 of proc(5); utime and stime are fields 14 and 15
    fields = ["S", "1", str(pid), str(pid), "0", "-1", "4194560", "100", "0", "0", "0",
              str(utime), str(stime), "0", "0", "20", "0", "3", "0", "12345"] + ["0"] * 32
    return f"{pid} ({comm}) " + " ".join(fields) + "\n"


def test_stat_line_parsed_after_the_last_parenthesis():
    assert stat_cpu_ticks(stat_line(7, "dds.rx (7400) x", 120, 30)) == 150
    assert stat_cpu_ticks(stat_line(7, "python3", 0, 0)) == 0
    with pytest.raises(ValueError):
        stat_cpu_ticks("not a stat line")


def fake_proc(root, pid, threads, total):
    """/proc/<pid>/stat with ``total`` ticks and a task/<tid>/{stat,comm} per thread
    {tid: (comm, ticks)}."""
    base = root / str(pid)
    (base / "task").mkdir(parents=True, exist_ok=True)
    (base / "stat").write_text(stat_line(pid, "python3", total, 0))
    for tid, (comm, ticks) in threads.items():
        t = base / "task" / str(tid)
        t.mkdir(exist_ok=True)
        (t / "stat").write_text(stat_line(tid, comm, ticks - ticks // 3, ticks // 3))
        (t / "comm").write_text(comm + "\n")


def test_snapshot_of_a_fake_proc_tree(tmp_path):
    fake_proc(tmp_path, 100, {100: ("python3", 300), 101: ("dds.rx.7410", 60)}, 400)
    snap = cpu_snapshot({"plant": 100, "gone": 999}, proc=str(tmp_path), clock=lambda: 5.0)
    assert snap["t"] == 5.0
    assert set(snap["processes"]) == {"plant"}          # a process gone is left out
    p = snap["processes"]["plant"]
    assert p["pid"] == 100 and p["cpu_s"] == pytest.approx(400 / TICK)
    assert p["threads"][100] == ["python3", pytest.approx(300 / TICK)]
    assert p["threads"][101] == ["dds.rx.7410", pytest.approx(60 / TICK)]


def test_window_main_other_named_and_ended_threads():
    start = {"t": 10.0, "processes": {
        "plant": {"pid": 100, "cpu_s": 1.0, "threads": {
            100: ["python3", 0.8], 101: ["dds.rx.7410", 0.1], 102: ["dds.ev.1", 0.05]}}}}
    end = {"t": 12.0, "processes": {
        "plant": {"pid": 100, "cpu_s": 2.05, "threads": {
            100: ["python3", 1.5], 101: ["dds.rx.7410", 0.3],   # 102 ended: 0.05 s
            103: ["dds.rx.7411", 0.1]}},                          # 103 new
        "late": {"pid": 200, "cpu_s": 1.0, "threads": {}}}}       # not in the start
    w = window_cpu(start, end)
    assert w["seconds"] == pytest.approx(2.0)
    assert set(w["processes"]) == {"plant"}
    p = w["processes"]["plant"]
    assert p["cpu_s"] == pytest.approx(1.05)
    assert p["main_thread_s"] == pytest.approx(0.7)
    assert p["other_threads_s"] == pytest.approx(0.35)
    assert p["threads_s"]["dds.rx.N"] == pytest.approx(0.2 + 0.1)  # both rx threads
    assert p["threads_s"]["(ended)"] == pytest.approx(0.05)
    assert sum(p["threads_s"].values()) == pytest.approx(p["other_threads_s"])
    assert p["other_threads_each_s"] == pytest.approx([0.2, 0.1])   # alive at the end


def test_thread_names_lose_their_numbers_only_after_a_separator():
    assert thread_group_name("dds.rx.7412") == "dds.rx.N"
    assert thread_group_name("dds.shm.12_3") == "dds.shm.N_N"
    assert thread_group_name("python3\n") == "python3"


def window(periods, procs):
    return {"seconds": periods * 1e-3, "periods": periods, "processes": procs}


def proc(cpu_s, main_s, threads):
    return {"pid": 1, "cpu_s": cpu_s, "main_thread_s": main_s,
            "other_threads_s": cpu_s - main_s, "threads_s": threads,
            "other_threads_each_s": sorted(threads.values(), reverse=True)}


def test_per_period_arithmetic():
    w = window(2000, {"a": proc(1.0, 0.6, {"dds.rx.N": 0.3, "dds.ev.N": 0.1}),
                      "b": proc(0.5, 0.5, {})})
    pp = cpu_budget.per_period(w)
    # (1.0 + 0.5) s over 2000 periods = 750 us per period
    assert pp["total"] == pytest.approx(750.0)
    assert pp["main_thread"] == pytest.approx(550.0)
    assert pp["middleware_threads"] == pytest.approx(200.0)
    assert pp["threads"] == pytest.approx({"dds.rx.N": 150.0, "dds.ev.N": 50.0})
    assert list(pp["threads"]) == ["dds.rx.N", "dds.ev.N"]   # largest first
    assert pp["processes"]["b"]["total"] == pytest.approx(250.0)
    assert pp["processes"]["a"]["middleware_threads_each"] == pytest.approx([150.0, 50.0])
    assert pp["processes"]["a"]["threads"] == 3 and pp["processes"]["b"]["threads"] == 1
    assert cpu_budget.per_period({}) == {}
    assert cpu_budget.per_period({"error": "the run never armed"}) == {}


@pytest.mark.parametrize("compute, ser", [(28.3, 61.7), (0.0, 0.0), (400.0, 300.0)])
def test_breakdown_sums_to_the_total_within_rounding(compute, ser):
    w = window(1999, {"plant": proc(0.91234, 0.51111, {"dds.rx.N": 0.3, "(ended)": 0.10123}),
                      "controller": proc(0.733, 0.6007, {"dds.ev.N": 0.1323})})
    b = cpu_budget.breakdown(cpu_budget.per_period(w), compute, ser)
    parts = b["compute"] + b["serialisation"] + b["main_thread_other"] + b["middleware_threads"]
    assert parts == pytest.approx(b["total"], abs=0.25)   # four parts rounded to 0.1 us
    assert b["main_thread"] + b["middleware_threads"] == pytest.approx(b["total"], abs=0.15)
    assert sum(b["middleware_threads_by_name"].values()) == \
        pytest.approx(b["middleware_threads"], abs=0.2)
    assert b["compute"] == round(compute, 1) and b["serialisation"] == round(ser, 1)


def test_serialisation_counts_publishes_and_takes():
    codec = {t: {"typed_serialize_us": 10.0, "typed_deserialize_us": 1.0,
                 "raw_encode_us": 2.0, "raw_take_us": 0.5}
             for t in ("ActuatorState", "ForceReference", "DisturbanceEstimate",
                       "MotorTorqueCommand")}
    plain = cpu_budget.messages_per_period("separate")
    # 4 publishes x 10 + (3 + 1 + 1 + 1) takes x 1
    assert cpu_budget.serialisation_us(codec, plain) == pytest.approx(46.0)
    assert cpu_budget.serialisation_us(codec, plain, wire="raw") == pytest.approx(4 * 2 + 6 * 0.5)
    fewer = cpu_budget.messages_per_period("separate_reference_from_plant")
    assert cpu_budget.serialisation_us(codec, fewer) == pytest.approx(45.0)
    # local delivery: one process serialises nothing; separate processes as before
    assert cpu_budget.serialisation_us(
        codec, cpu_budget.messages_per_period("robot", "on")) == 0.0
    assert cpu_budget.serialisation_us(
        codec, cpu_budget.messages_per_period("separate", "on")) == pytest.approx(46.0)


def test_median_run():
    assert cpu_budget.median_run([900.0, 700.0, 800.0]) == 2
    assert cpu_budget.median_run([900.0, None, 700.0, float("nan")]) == 2  # lower median
    assert cpu_budget.median_run([None]) is None


def test_profile_top_by_own_time():
    raw = ("<module> (a.py:1);spin (runner.py:10);wait (rclpy/executors.py:5) 60\n"
           "<module> (a.py:1);spin (runner.py:10);step (mpc.py:20) 30\n"
           "<module> (a.py:1);step (mpc.py:20) 10\n"
           "garbage line\n\n")
    top = cpu_budget.profile_top(raw)
    assert top == [["wait (rclpy/executors.py:5)", 0.6], ["step (mpc.py:20)", 0.4]]
    assert cpu_budget.profile_top(raw, n=1) == [["wait (rclpy/executors.py:5)", 0.6]]
    assert cpu_budget.profile_top("") == []


def test_bringup_window_opens_and_closes_on_the_plant_lines(tmp_path):
    from sea_sim.sim.bringup import CpuWindow
    win = CpuWindow(tmp_path / "w.jsonl")
    win.pids = {"me": os.getpid()}
    win.on_line("[INFO] [1.0] [controller]: armed after 3 ms")          # not the plant
    assert win.start is None
    win.on_line("[INFO] [1.0] [knee.plant]: armed after 35 ms: realtime run started")
    assert win.start is not None and win.end is None
    win.on_line("[INFO] [2.0] [plant]: run done: {}")
    s = win.summary(1e-3)
    assert s["closed_by"] == "run done" and s["periods"] >= 0
    assert set(s["processes"]) == {"me"}
    events = [json.loads(x)["event"] for x in (tmp_path / "w.jsonl").read_text().splitlines()]
    assert events == ["open", "close"]
    assert CpuWindow().summary(1e-3) == {"error": "the run never armed"}


def test_the_codec_costs_cover_each_control_message():
    """bench_ros's per-message costs (codec_us) build every control message as a run
    fills it (its strings included) and time each codec on it."""
    from sea_sim.bench.ros_graph import codec_costs
    out = codec_costs(number=20)
    assert set(out) >= {"ActuatorState", "ForceReference", "MotorTorqueCommand",
                        "DisturbanceEstimate"}
    assert all(v["typed_serialize_us"] > 0 and v["raw_encode_us"] > 0 for k, v in out.items()
               if isinstance(v, dict) and "raw_encode_us" in v)
