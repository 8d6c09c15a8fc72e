"""The first command at arming is no step (issue 21): an application's first setpoint
of 2 N m, sent before the plant arms, run in-process (sea_sim.bench.interaction.run:
the controller's own ControlLoop with reference_source 'setpoint', the SeaPlant,
the DOB) for a force setpoint and for an impedance whose first output is 2 N m.

Two bounds, both from the plant, not from a run: the spring torque never passes the
first setpoint by more than 1 % (a step into the force loop overshoots), and no
period's motor torque changes by more than the motor torque that holds the target
through the gear (target / plant.gear_ratio): a step to the target is many times
that (the motor's kick)."""
import numpy as np
import pytest

from sea_control.impedance import Impedance
from sea_sim.bench.interaction import run

TARGET_NM = 2.0
RATE_HZ = 100.0     # the application's


def _setpoints(duration_s, impedance):
    return [(i / RATE_HZ, 0.0 if impedance else TARGET_NM, impedance)
            for i in range(int(duration_s * RATE_HZ) + 1)]


@pytest.mark.parametrize("mode", ["ff_pid_dob", "mpc_dob", "mpc"])
@pytest.mark.parametrize("kind", ["force", "impedance"])
def test_the_first_setpoint_at_arming_is_no_step(cfg, mode, kind):
    # an impedance about 0.04 rad at K_v 50 N m/rad: 2 N m with the link at rest at 0
    law = Impedance(link_angle_rad=TARGET_NM / 50.0, stiffness_nm_per_rad=50.0,
                    damping_nm_s_per_rad=1.0) if kind == "impedance" else None
    duration_s = cfg.safety.setpoint_start_ramp_s + 0.3
    out = run(cfg, mode, duration_s, setpoints=_setpoints(duration_s, law))
    spring, motor = out["spring_torque"], out["motor_torque"]
    assert spring.max() <= 1.01 * TARGET_NM, f"peak spring torque {spring.max():.4f} N m"
    kick = float(np.abs(np.diff(np.concatenate([[0.0], motor]))).max())
    hold_nm = TARGET_NM / cfg.plant.gear_ratio
    assert kick <= hold_nm, f"motor torque step {kick:.4f} N m (holding: {hold_nm:.4f} N m)"
    if kind == "force":   # and the target is reached
        assert spring[-1] == pytest.approx(TARGET_NM, abs=0.01 * TARGET_NM)
