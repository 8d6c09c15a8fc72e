"""The stability gate as it runs (sea_control.analysis.stability.check: the loop
gain's margins on its Schur form, verdicts cached per mode on what that mode's
loop is built from, blocks and designs reused) against the analysis it must
agree with: each loop built afresh (every cache emptied) and its margins found
from one LU solve per frequency (``System.freqresp``, ``response=loop.loop_gain``),
over a grid of run-time changes: the paper's parameters, the chaos bench's
in-range extremes of ``ff_pid.*``, ``mpc.*`` and ``dob.*`` (the ``param_extremes``
fault, ``extreme_parameters``) and gains on both sides of the gate's boundaries.

Tolerance on the margins, 1e-6 dB / deg: the two paths evaluate the same L(z) to
about 1e-11 relative (balanced Schur form against LU, both backward stable) and
refine each crossing with the same brentq to 1e-9 Hz, so they differ by the
slope of a margin times that (seen: below 1e-8). The verdicts, the stability and
which margin falls short, must be equal. A periodic loop's (the MPC solving every
n periods) margins come from a sweep of its multipliers over gains, all at once,
checked against each gain's own closed loop; and the closed loop, a rank-one
feedback of the opened one, against the loop wired through an actuator block."""
import numpy as np
import pytest

from sea_control import discrete_filter, mpc
from sea_control.analysis import linearize, lti, margins, stability
from sea_control.analysis.linearize import build_loop
from sea_control.analysis.margins import frequency_grid
from sea_control.force_controller import MODES
from sea_control.params import ConfigError
from sea_sim.bench.chaos.runner import extreme_parameters

MARGIN_TOL = 1e-6    # dB, deg (module docstring)
MARGINS = ("gain_margin_db", "gain_reduction_margin_db", "phase_margin_deg")
# each side of the FF+PID+DOB boundaries (docs/safety.md, "The stability gate") and
# of the DOB's Q1 cut-off
GAINS = [("ff_pid", "kp", v) for v in (30.0, 300.0, 1000.0, 3000.0, 3e4)] + \
        [("ff_pid", "kd", v) for v in (5.0, 50.0)] + \
        [("dob", "q1_cutoff_hz", v) for v in (20.0, 400.0)]


def _changes(cfg):
    out = [("the paper's parameters", cfg)]
    wanted = [tuple(p.name.split(".")) + (p.value,)
              for p in extreme_parameters(("ff_pid", "mpc", "dob"))] + GAINS
    for section, key, value in wanted:
        try:
            out.append((f"{section}.{key} = {value!r}", cfg.with_section(section, **{key: value})))
        except ConfigError:   # a rule across fields (M > P): the node refuses it too
            continue
    return out


def _reference(cfg, mode):
    for cached in (linearize.dob_law_blocks, lti._tf_block, lti._wiring, discrete_filter._bilinear,
                   mpc._design):
        cached.cache_clear()
    grid = frequency_grid(cfg.sample_time_s, points=stability.GRID_POINTS)
    out = []
    for d in stability.GATE_DELAYS:
        loop = build_loop(cfg, mode, extra_delay=d)
        out.append(stability.judge(cfg, loop, d, grid, response=loop.loop_gain))
    return out


def _kind(v) -> str:
    return v.shortfall.split(" of ")[0].split(" (")[0]   # "unstable", "a phase margin", ...


def test_the_gate_gives_the_verdicts_and_margins_of_the_reference_analysis(cfg):
    stability.clear_cache()
    refused, passed = set(), set()
    for name, new in _changes(cfg):
        # the gate as a run sees it: the caches hold the verdicts of the changes before
        fast = stability.check(new, tuple(MODES))
        for mode in MODES:
            got = [v for v in fast.loops if v.mode == mode]
            for v, ref in zip(got, _reference(new, mode), strict=True):
                where = (name, mode, v.extra_delay)
                assert (v.extra_delay, v.stable, v.ok, _kind(v)) == \
                    (ref.extra_delay, ref.stable, ref.ok, _kind(ref)), where
                assert v.spectral_radius == pytest.approx(ref.spectral_radius, rel=1e-12), where
                for key in MARGINS:
                    a, b = getattr(v, key), getattr(ref, key)
                    assert (a is None) == (b is None), (where, key, a, b)
                    if a is not None:
                        assert abs(a - b) <= MARGIN_TOL, (where, key, a, b)
                (passed if v.ok else refused).add(_kind(v) or mode)
    # both sides of the gate were met, and each way of falling short
    assert {"unstable", "a phase margin", "a gain margin", "a gain-reduction margin"} <= refused, \
        refused
    assert passed >= set(MODES)


@pytest.mark.parametrize("change", [None, ("mpc", "output_weight", 1e6),
                                    ("mpc", "estimator_disturbance_variance", 1e3)])
def test_a_periodic_loops_sweep_judges_each_gain_as_one_at_a_time(cfg, change):
    """The MPC's periodic loops: the sweep's multipliers, all gains of a path in one
    stacked call, are those of each gain's own closed loop."""
    if change is not None:
        cfg = cfg.with_section(change[0], **{change[1]: change[2]})
    gains = np.concatenate([10.0 ** (np.linspace(-3.0, 3.0, 25) / 20.0),
                            np.exp(-1j * np.radians(np.linspace(0.0, 30.0, 31)))])
    for mode in ("mpc", "mpc_dob"):
        for d in stability.GATE_DELAYS:
            loop = build_loop(cfg, mode, extra_delay=d)
            assert loop.periods > 1
            a_of = margins._closed_under_gain(loop)
            one_at_a_time = [np.max(np.abs(margins._multipliers(a_of(g)))) for g in gains]
            assert margins._radii_under_gains(loop, gains) == \
                pytest.approx(one_at_a_time, rel=1e-12), (mode, d)


@pytest.mark.parametrize("mode", ["ff_pid_dob", "mpc_dob"])
def test_the_closed_loop_is_the_one_wired_through_an_actuator_block(cfg, mode):
    """``build_loop`` closes the opened loop by a rank-one feedback (``lti.feedback``):
    the same system as wiring a static actuator gain from tau_a to tau_phys."""
    law = linearize.law_blocks(cfg, mode)
    for d in stability.GATE_DELAYS:
        for gain in (1.0, 1.7):
            loop = build_loop(cfg, mode, extra_delay=d, actuator_gain=gain, law=law)
            around = [linearize.plant_block(cfg.plant, cfg.sample_time_s),
                      lti.delay("c", "tau_a", d),
                      lti.static([[gain]], ("tau_a",), ("tau_phys",))]
            wired = linearize.close_loop(law, around, loop.closed.inputs, loop.closed.outputs,
                                         cfg.sample_time_s)
            for got, want in zip(getattr(loop.closed, "phases", [loop.closed]),
                                 getattr(wired, "phases", [wired]), strict=True):
                assert got.inputs == want.inputs and got.outputs == want.outputs
                for m in "abcd":
                    assert np.allclose(getattr(got, m), getattr(want, m), rtol=1e-12,
                                       atol=1e-12 * np.abs(getattr(want, m)).max()), (mode, d, m)
