"""The linear loop of an MPC that solves every n control periods (a periodic loop).

``lti.PeriodicSystem`` (lifting over the frame) and ``linearize.build_loop`` with
``mpc.sample_time_s`` a multiple of the period: the model against the core's own
run sample for sample, its definitions against the time-invariant ones at n = 1,
and its margins against the gains where the loop really goes unstable.
"""
import numpy as np
import pytest

from sea_control.scenario import Scenario, Signal
from sea_sim.analysis import frequency
from sea_control.analysis.linearize import ClosedLoop, build_loop
from sea_control.analysis.lti import PeriodicSystem
from sea_sim.analysis.perturbed import Chirp, run


# relative to the response's peak: the core's MPC solves its QP with OSQP, whose
# iterations stop at mpc.osqp_eps_* or osqp_max_iter; measured ~1.3e-6 here
TIME_TOLERANCE = 1e-4


def _at(cfg, periods, **mpc):
    return cfg.with_section("mpc", sample_time_s=periods * cfg.sample_time_s, **mpc)


def _as_periodic(loop: ClosedLoop, copies: int) -> ClosedLoop:
    """The same time-invariant loop, written as a periodic one of ``copies`` phases."""
    return ClosedLoop(loop.mode, PeriodicSystem((loop.closed,) * copies),
                      PeriodicSystem((loop.opened,) * copies), loop.spring_stiffness,
                      loop.mpc, loop.preview)


@pytest.mark.parametrize("copies", [1, 3])
def test_a_time_invariant_loop_lifted_reads_as_itself(cfg, copies):
    loop = build_loop(_at(cfg, 1), "mpc_dob")
    lifted = _as_periodic(loop, copies)
    f = np.geomspace(0.5, 499.0, 40)
    np.testing.assert_allclose(lifted.tracking(f), loop.tracking(f), rtol=1e-9, atol=1e-12)
    # over a frame of n periods an input at f cannot be told from one at its aliases
    aliases = f[:, None] + np.arange(copies)[None, :] / (copies * cfg.sample_time_s)
    expected = np.abs(loop.sensitivity(aliases.ravel())).reshape(aliases.shape).max(axis=1)
    np.testing.assert_allclose(lifted.sensitivity_gain(f), expected, rtol=1e-9)
    assert lifted.closed.spectral_radius() == pytest.approx(loop.closed.spectral_radius(),
                                                            rel=1e-9)


@pytest.mark.parametrize("mode", ["mpc_dob", "mpc"])
def test_periodic_margins_at_one_period_are_the_classical_ones(cfg, mode):
    loop = build_loop(_at(cfg, 1), mode, extra_delay=1)
    classical = frequency.margins(loop, frequency.frequency_grid(cfg.sample_time_s, 1500))
    periodic = frequency.periodic_margins(_as_periodic(loop, 1))
    assert periodic["gain_margin_db"] == pytest.approx(classical["gain_margin_db"], abs=1e-6)
    assert periodic["gain_margin_hz"] == pytest.approx(classical["gain_margin_hz"], rel=1e-4)
    assert periodic["phase_margin_deg"] == pytest.approx(classical["phase_margin_deg"],
                                                         abs=1e-5)
    assert periodic["gain_crossover_hz"] == pytest.approx(classical["gain_crossover_hz"],
                                                          rel=1e-4)


def _chirp_run(cfg, mode, amplitude_nm=0.5):
    none = Signal("none")
    lead_s = 2 * cfg.mpc.prediction_horizon * cfg.mpc.sample_time_s
    scenario = Scenario(name="chirp", description="chirp", duration_s=lead_s + 1.5,
                        reference=Chirp(amplitude_nm, 0.5, 80.0, 1.0, lead_s),
                        link_disturbance=none, spring_disturbance=none, gravity=False,
                        link_inertia_scale=1.0, link_damping_scale=1.0)
    return run(cfg, scenario, mode, record=True)


@pytest.mark.parametrize("mode", ["mpc_dob", "mpc"])
def test_the_periodic_loop_is_the_cores_run_sample_for_sample(cfg, mode):
    """A chirp through SeaPlant + ForceController (gravity off, no limit reached)
    with the MPC at 3 periods against the periodic model's time response. The
    same MPC modelled as if it solved every period must not match (the test can
    fail)."""
    slow = _at(cfg, 3)
    res = _chirp_run(slow, mode)
    k_s = cfg.plant.spring_stiffness
    r = res.reference_torque / k_s
    loop = build_loop(slow, mode)
    assert loop.periods == 3
    model = k_s * loop.closed.simulate({"r": r})["y"]
    scale = np.max(np.abs(res.spring_torque))
    assert np.max(np.abs(model - res.spring_torque)) < TIME_TOLERANCE * scale
    # the lifted frame is the time response too: the same loop's phases all solving
    every_period = ClosedLoop(mode, PeriodicSystem((loop.closed.phases[0],) * 3),
                              loop.opened, k_s, loop.mpc, loop.preview)
    wrong = k_s * every_period.closed.simulate({"r": r})["y"]
    assert np.max(np.abs(wrong - res.spring_torque)) > 1e-2 * scale


def test_with_preview_the_periodic_loop_is_the_cores_run(cfg):
    slow = _at(cfg, 2, reference_preview=True)
    res = _chirp_run(slow, "mpc_dob", amplitude_nm=0.1)
    k_s = cfg.plant.spring_stiffness
    r = res.reference_torque / k_s
    loop = build_loop(slow, "mpc_dob")
    g = loop.mpc
    # r_mpc[k] = s sum_j kr_j r[k + o_j], the reference held past the record's end
    ahead = np.concatenate([r, np.full(int(g.offsets.max()), r[-1])])
    r_mpc = g.output_scale * np.array([g.kr @ ahead[k + g.offsets] for k in range(len(r))])
    model = k_s * loop.closed.simulate({"r_mpc": r_mpc})["y"]
    scale = np.max(np.abs(res.spring_torque))
    assert np.max(np.abs(model - res.spring_torque)) < TIME_TOLERANCE * scale


@pytest.mark.parametrize("mode", ["mpc_dob", "mpc"])
def test_the_periodic_gain_margin_is_where_the_loop_goes_unstable(cfg, mode):
    slow = _at(cfg, 3)
    for delay in (0, 1):
        m = frequency.margins(build_loop(slow, mode, extra_delay=delay), np.zeros(0))
        assert m["delay_margin_samples"] is None
        k = 10 ** (m["gain_margin_db"] / 20)
        assert build_loop(slow, mode, extra_delay=delay, actuator_gain=0.98 * k).is_stable()
        assert not build_loop(slow, mode, extra_delay=delay,
                              actuator_gain=1.02 * k).is_stable()
        assert 0.0 < m["phase_margin_deg"] < 180.0


@pytest.mark.parametrize("gain", [1.0, 0.3, 4.0])
def test_the_margins_walk_their_path_in_chunks_as_value_by_value(cfg, monkeypatch, gain):
    """The path's multipliers in stacked chunks give the margins a walk value by value
    gives, to the bit (the margins found early, late, in a later chunk or at the
    path's first value)."""
    from sea_control.analysis import margins
    loops = [build_loop(_at(cfg, 3), mode, extra_delay=delay, actuator_gain=gain)
             for mode in ("mpc_dob", "mpc") for delay in (0, 1)]
    chunked = [margins.periodic_margins(loop) for loop in loops]
    monkeypatch.setattr(margins, "PATH_CHUNK", 1)
    assert [margins.periodic_margins(loop) for loop in loops] == chunked
    assert any(v is not None for m in chunked for v in m.values())


def test_an_unstable_periodic_loop_has_no_margins(cfg):
    slow = _at(cfg, 3)
    loop = build_loop(slow, "mpc_dob", extra_delay=1, actuator_gain=50.0)
    assert not loop.is_stable()
    assert all(v is None for v in frequency.periodic_margins(loop).values())


def test_phases_that_differ_in_their_states_are_refused(cfg):
    a = build_loop(_at(cfg, 1), "mpc_dob").closed
    b = build_loop(_at(cfg, 1), "mpc").closed
    with pytest.raises(ValueError, match="phases differ"):
        PeriodicSystem((a, b))


@pytest.mark.parametrize("mode", ["mpc_dob", "mpc"])
def test_the_periodic_tracking_is_what_a_sine_measures(cfg, mode):
    """A sine reference through the core with the MPC at 3 periods, in steady
    state: its Fourier coefficient at the sine's frequency, over a window of
    whole sine cycles and whole frames (so every harmonic the hold makes at
    f + m / (3 T_s) falls on another bin), is T at that frequency, the 0th
    harmonic. A chirp cannot show it: its leakage at the aliases comes back
    at f through them. The same MPC read as solving every period is off."""
    slow = _at(cfg, 3)
    dt, none = cfg.sample_time_s, Signal("none")
    loop = build_loop(slow, mode)
    solving_every_period = ClosedLoop(
        mode, PeriodicSystem((loop.closed.phases[0],) * 3),
        PeriodicSystem((loop.opened.phases[0],) * 3), loop.spring_stiffness, loop.mpc,
        loop.preview)
    for f_hz in (7.0, 40.0):
        scenario = Scenario(name="sine", description="sine", duration_s=4.0,
                            reference=Signal("sine", amplitude_nm=0.5, frequency_hz=f_hz),
                            link_disturbance=none, spring_disturbance=none, gravity=False,
                            link_inertia_scale=1.0, link_damping_scale=1.0)
        res = run(slow, scenario, mode, record=True)
        window = slice(len(res.spring_torque) - 3000, None)   # the last 3 s
        k = np.arange(len(res.spring_torque))[window]
        probe = np.exp(-2j * np.pi * f_hz * k * dt)
        measured = (probe @ res.spring_torque[window]) / (probe @ res.reference_torque[window])
        assert measured == pytest.approx(loop.tracking([f_hz])[0], rel=TIME_TOLERANCE)
        wrong = solving_every_period.tracking([f_hz])[0]
        assert abs(measured - wrong) > 10 * TIME_TOLERANCE * abs(wrong)
