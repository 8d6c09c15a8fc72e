"""The fault bench's baselines (``runner.run_baseline``): a starved try run again and
the better kept, and the graph with a recorder as the yardstick of the faults whose
graph has one."""
from sea_sim.bench.chaos.faults import FAULTS
from sea_sim.bench.chaos.runner import BASELINE_TRIES, run_baseline
from sea_sim.bench.chaos.scoring import BASELINE_FRESH


def tries(*fresh):
    """A stand-in for one baseline run: the given fresh ratios in turn, and the calls."""
    calls, seq = [], iter(fresh)

    def one_run(mode, run, path, recorded):
        calls.append((mode, path, recorded))
        f = next(seq)
        return 10.0 * (1.0 - f), f, f / 2, []   # error, fresh, worst 1 s share, notes
    return one_run, calls


def test_the_recorded_graph_is_asked_for_and_named():
    one_run, calls = tries(0.97)
    err, worst, note = run_baseline("mpc_dob", None, "plant", one_run=one_run, recorded=True)
    assert calls == [("mpc_dob", "plant", True)]
    assert worst == 0.485
    assert note.startswith("baseline (recorded) fresh 0.970, worst 1 s on-time share 0.485")
    one_run, calls = tries(0.97)
    run_baseline("mpc_dob", None, "can", one_run=one_run)
    assert calls == [("mpc_dob", "can", False)]


def test_a_starved_try_is_run_again_and_the_better_kept():
    one_run, calls = tries(0.30, 0.60)
    err, worst, note = run_baseline("ff_pid_dob", None, "plant", one_run=one_run)
    assert len(calls) == BASELINE_TRIES == 2
    assert worst == 0.30 and err == 4.0                 # the try with fresh 0.60 kept
    assert 0.60 < BASELINE_FRESH and "fresh 0.600 (degraded: a loaded machine)" in note


def test_the_faults_with_a_recorder_are_the_recorder_faults_and_the_sensor_offset():
    assert {f.name for f in FAULTS.values() if f.recorder} == {
        "recorder_kill", "recorder_disk_full", "deflection_offset"}


def test_a_baseline_whose_torque_the_guard_held_at_zero_is_not_on_time(monkeypatch):
    """baseline_run: commands on time but a latched stop holding zero torque (the CAN
    path's tap sees every command arrive) are not control: the worst 1 s share is
    that of the commands applied."""
    import numpy as np

    from sea_sim.bench.chaos import runner
    from sea_sim.bench.chaos.context import Measurements
    n = 3000

    def case(torque):
        def run_case(fault, mode, run, path, recorded):
            res = Measurements(name="baseline", mode=mode, path=path)
            res.traj = {"reference_torque": np.ones(n), "spring_torque": np.ones(n) * 0.9,
                        "fresh": np.ones(n, bool), "motor_torque": torque}
            res.summary = {"fresh_ratio": 1.0}
            return res
        monkeypatch.setattr(runner, "run_case", run_case)
        return runner.baseline_run("mpc_dob", None, "can")

    err, fresh, worst, _ = case(np.full(n, 0.4))
    assert fresh == 1.0 and worst == 1.0 and abs(err - 0.1) < 1e-9
    held = np.full(n, 0.4)
    held[1000:] = 0.0            # a stop latched 1 s in
    assert case(held)[2] == 0.0
