"""Identification from recordings of the simulator's plant (sea_sim.sim.plant, an
implementation of eq. (1)-(5) independent of the fit's model): a wrong fit fails
these tests. The full experiment with noise and the CAN path is ``make sysid``."""
from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from sea_control.params import config_dir, load_layered
from sea_control.sysid import cli
from sea_control.sysid.data import load_record
from sea_control.sysid.excitation import excitation_path, load_excitation
from sea_control.sysid.model import FREE
from sea_sim.bench.sysid import record_excitation, true_plant

pytestmark = pytest.mark.ros   # the recording holds sea_msgs messages


@pytest.fixture(scope="module")
def short_excitation():
    """4 s of multisine from 0.5 Hz: enough for a noise-free fit, cheap to simulate."""
    ex = load_excitation(excitation_path("multisine"))
    return dataclasses.replace(ex, f_min_hz=0.5, duration_s=4.0, lines=40, ramp_s=0.2,
                               source="")


@pytest.fixture(scope="module")
def fast(cfg):
    """One plant substep per period: exact here (no gravity, no disturbances: the
    plant's ZOH is exact for a held torque) and ten times cheaper."""
    return cfg.with_section("simulator", integration_substeps=1)


def identify_file(path, out, *extra):
    status = cli.main([str(path), "--out", str(out), "--band", "0.5", "200",
                       "--segment-s", "2", *extra])
    report = json.loads((out / "sysid.json").read_text()) if (out / "sysid.json").exists() \
        else None
    return status, report


def test_noise_free_recording_gives_the_true_plant(cfg, fast, short_excitation, tmp_path):
    path = tmp_path / "id.mcap"
    record_excitation(fast, short_excitation, path, noise_std_rad=0.0, over_can=False)
    status, report = identify_file(path, tmp_path)
    assert status == 0
    truth = true_plant(cfg)
    identified = load_layered([config_dir() / "sea.yaml", tmp_path / "identified.yaml"])
    for n in FREE:
        assert getattr(identified.plant, n) == pytest.approx(getattr(truth, n), rel=1e-5), n
        low, high = report["parameters"][n]["ci95"]
        assert low <= report["parameters"][n]["identified"] <= high
        assert high / low - 1.0 < 1e-4   # noise-free: the interval is tight
    assert report["fit_percent"] > 99.99
    assert identified.plant.gear_ratio == cfg.plant.gear_ratio
    assert (tmp_path / "bode.png").stat().st_size > 0


def test_a_deflection_only_fit_on_noisy_data_says_it_cannot_tell(fast, short_excitation,
                                                                   tmp_path, capsys):
    """With encoder noise the deflection alone hardly separates B_m from K, J_l, B_l
    (sea_control.sysid.fit): the intervals say so and the exit status is 1."""
    path = tmp_path / "id.mcap"
    record_excitation(fast, short_excitation, path, noise_std_rad=2e-5, over_can=False, seed=3)
    status, report = identify_file(path, tmp_path, "--outputs", "deflection", "--no-plot")
    assert status == 1
    assert "motor_damping" in capsys.readouterr().err
    ci = report["parameters"]["motor_damping"]["ci95"]
    assert ci[1] / ci[0] > 1.2
    # the velocities the module also reports narrow it
    status, report = identify_file(path, tmp_path, "--no-plot")
    ci_all = report["parameters"]["motor_damping"]["ci95"]
    assert ci_all[1] / ci_all[0] < ci[1] / ci[0]


def test_the_can_path_records_the_quantised_applied_torque(cfg, short_excitation, tmp_path):
    """Through driver + bus + module: what is recorded is the DBC's quantisation of
    what was commanded (0.3 s: the lockstep bus costs milliseconds a sample)."""
    short = dataclasses.replace(short_excitation, duration_s=0.3, ramp_s=0.05)
    torque = short.samples(cfg.sample_time_s)
    path = tmp_path / "can.mcap"
    info = record_excitation(cfg, short, path, 0.0)
    rec = load_record(path)
    assert info["invalid_states"] == 0 and rec.skipped == 0
    assert len(rec.torque_nm) == len(torque) == 300
    # the DBC carries 1e-5 N m and 1e-8 rad per bit
    assert np.max(np.abs(rec.torque_nm - torque)) <= 0.5e-5 + 1e-12
    assert np.max(np.abs(rec.torque_nm - torque)) > 0.0
    d = rec.outputs["deflection"]
    assert np.max(np.abs(d - np.round(d / 1e-8) * 1e-8)) < 1e-12


def test_sysid_excite_runs_in_real_time_against_a_module(cfg, tmp_path):
    """The robot-side excitation (console script sysid_excite) on a virtual bus, a
    simulated module answering from a thread: it records a run sysid can read
    (the stored parameters are complete). Real time on a loaded host: late
    periods are held or zeroed torques, so only the structure is checked."""
    import threading
    import time

    import can
    import yaml

    from sea_control.can.codec import SeaCodec
    from sea_control.recording.run_info import config_from_metadata
    from sea_control.sysid import excite
    from sea_sim.sim.can_module import SimulatedModule
    from sea_sim.sim.plant import SeaPlant

    channel = f"sysid-rt-{time.monotonic_ns()}"
    can_raw = yaml.safe_load((config_dir() / "can.yaml").read_text())
    can_raw["/**"]["ros__parameters"]["can"].update(interface="virtual", channel=channel)
    can_file = tmp_path / "can.yaml"
    can_file.write_text(yaml.safe_dump(can_raw))
    ex_raw = yaml.safe_load(excitation_path("multisine").read_text())
    ex_raw["excitation"].update(duration_s=1.0, f_min_hz=1.0, amplitude_nm=0.2, ramp_s=0.1)
    ex_file = tmp_path / "excitation_rt.yaml"
    ex_file.write_text(yaml.safe_dump(ex_raw))
    layer = tmp_path / "mine.yaml"
    layer.write_text("/**:\n  ros__parameters:\n    plant:\n      link_inertia: 0.031\n")

    node_id = can_raw["/**"]["ros__parameters"]["can"]["node_id"]
    module = SimulatedModule(can.Bus(interface="virtual", channel=channel, ignore_config=True),
                             SeaCodec(node_id), SeaPlant(cfg.plant, cfg.sample_time_s, False,
                                                         simulator=cfg.simulator))
    stop = threading.Event()

    def serve():
        # announce sample 0 until the host's first command (its bus opens late on a
        # loaded host), then answer every command
        while module.commands == 0 and not stop.is_set():
            module.boot()
            for _ in range(50):
                module.process_pending()
                time.sleep(1e-3)
        while not stop.is_set():
            module.process_pending()
            time.sleep(1e-4)

    thread = threading.Thread(target=serve, daemon=True)
    thread.start()
    out = tmp_path / "rt.mcap"
    try:
        status = excite.main(["--excitation", str(ex_file), "--params-file",
                              str(config_dir() / "sea.yaml"), "--params-file", str(layer),
                              "--can-file", str(can_file), "--out", str(out)])
    finally:
        stop.set()
        thread.join(2.0)
        module.bus.shutdown()
    assert status == 0
    rec = load_record(out)
    assert rec.states > 100
    assert rec.metadata["mode"] == "excitation"
    stored = config_from_metadata(rec.metadata, str(out))
    assert stored.plant.link_inertia == 0.031   # the layers, merged into one file
    assert stored.plant.gear_ratio == cfg.plant.gear_ratio


def test_a_fit_of_part_of_the_record_says_which_part(fast, short_excitation, tmp_path, capsys,
                                                     monkeypatch):
    """Two invalid states: the fit takes the longest valid run after them and says so,
    with the state it starts from rest at (it used to start there silently)."""
    from sea_sim.bench import sysid as bench_sysid
    plain = bench_sysid._run_inprocess

    def with_invalid(plant, torque):
        rows = plain(plant, torque)
        for k in (40, 41):
            rows[k].valid = False
        return rows
    monkeypatch.setattr(bench_sysid, "_run_inprocess", with_invalid)
    path = tmp_path / "id.mcap"
    record_excitation(fast, short_excitation, path, noise_std_rad=0.0, over_can=False)
    status, report = identify_file(path, tmp_path, "--no-plot")
    err = capsys.readouterr().err
    assert "fitting states 42.." in err and "from rest at state 42" in err, err
    assert report["first_fitted_state"] == 42 and report["skipped_states"] == 42   # 0..41
