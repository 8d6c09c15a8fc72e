"""The interaction bench's measurements on short runs: an impedance renders its
stiffness, a transparent link leaves the person's torque to the link itself, a
setpoint stream at 1 kHz tracks about as a scenario does."""
import pytest

from sea_sim.bench.interaction import apparent_stiffness, setpoint_tracking, transparency


@pytest.mark.parametrize("mode", ["mpc_dob", "ff_pid_dob"])
def test_an_impedance_renders_its_stiffness(cfg, mode):
    r = apparent_stiffness(cfg, mode, 100.0, duration_s=2.0)
    assert r["relative_error"] < 0.05, r


def test_a_transparent_link_asks_almost_nothing_of_the_spring(cfg):
    r = transparency(cfg, "mpc_dob", 1.0, duration_s=2.0)
    # the spring's torque is a small part of what the person exerts (the rest: the
    # link's own inertia and damping)
    assert r["rms_interaction_nm"] < 0.05 * r["rms_person_torque_nm"], r


def test_setpoints_at_the_loop_rate_track_about_as_a_scenario(cfg):
    r = setpoint_tracking(cfg, "ff_pid_dob", 1000, duration_s=2.0)
    assert r["scenario_rms_nm"] > 0 and r["ratio"] < 1.5, r
