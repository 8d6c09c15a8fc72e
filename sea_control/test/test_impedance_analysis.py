"""The impedance loop's linear analysis (sea_control.analysis.impedance) against
cases computed by hand: a damper's port, a sampled inertia-damper's at Nyquist,
the link's mean velocity, the damping an impedance loop renders, and the limit
search's boundary."""
import math

import numpy as np
import pytest

from sea_control.analysis import impedance as imp
from sea_control.analysis.linearize import law_blocks, link_plant_block
from sea_control.analysis.lti import Block, interconnect, static

DT = 1e-3


def _damper(b: float):
    """A port whose velocity is tau / b: the impedance Z = b at every frequency."""
    return interconnect([static([[1.0 / b]], ("d_l",), ("v_l",))], ("d_l",), ("v_l",), DT)


def test_pure_damping_is_passive_and_negative_damping_is_not():
    good = imp.passivity(_damper(2.0))
    assert good.ok and good.min_real_part_nm_s_per_rad == pytest.approx(2.0)
    bad = imp.passivity(_damper(-2.0))
    assert bad.stable and not bad.passive
    assert bad.min_real_part_nm_s_per_rad == pytest.approx(-2.0)


def test_a_sampled_inertia_damper_at_nyquist_by_hand():
    # J dw = tau - B w, tau held over the sample; v the mean velocity over it:
    # w+ = a w + (1 - a) tau / B, v = ((J/B)(1 - a) w + (T - (J/B)(1 - a)) tau / B) / T,
    # so at z = -1: Z = B T / (T - (2 J / B) tanh(B T / (2 J))) > 0
    j, b = 0.03, 5.0
    a = math.exp(-b * DT / j)
    blk = Block(np.array([[a]]), np.array([[(1 - a) / b]]),
                np.array([[(j / b) * (1 - a) / DT]]),
                np.array([[(DT - (j / b) * (1 - a)) / (b * DT)]]), ("d_l",), ("v_l",))
    sys_ = interconnect([blk], ("d_l",), ("v_l",), DT)
    by_hand = b * DT / (DT - (2 * j / b) * math.tanh(b * DT / (2 * j)))
    assert imp.port_real_part(sys_, [0.5 / DT])[0] == pytest.approx(by_hand, rel=1e-9)
    assert imp.passivity(sys_).ok
    # the same link with negative damping is unstable: no passivity verdict
    blk_neg = Block(np.array([[1.0 / a]]), blk.b, blk.c, blk.d, ("d_l",), ("v_l",))
    assert not imp.passivity(interconnect([blk_neg], ("d_l",), ("v_l",), DT)).ok


def test_v_l_is_the_links_mean_velocity_over_the_sample(cfg):
    dt = cfg.sample_time_s
    blk = link_plant_block(cfg.plant, dt)
    sys_ = interconnect([blk], blk.inputs, blk.outputs, dt)
    rng = np.random.default_rng(3)
    out = sys_.simulate({"tau_phys": rng.normal(0, 1, 200), "d_l": rng.normal(0, 5, 200)})
    theta = out["theta_l"]
    assert np.allclose(out["v_l"][:-1], np.diff(theta) / dt, rtol=1e-9, atol=1e-12)
    assert np.any(np.abs(theta) > 1e-6)


@pytest.mark.parametrize("mode", ["ff_pid_dob", "mpc_dob"])
def test_the_loop_renders_its_damping_at_low_frequency(cfg, mode):
    # K_v = 0: the port is the link's own damping plus the virtual one, where the
    # force loop tracks (the link's inertia adds nothing to Re Z)
    law = law_blocks(cfg, mode)
    for dv in (0.0, 3.0):
        loop = imp.impedance_loop(cfg, mode, 0.0, dv, law=law)
        re = loop.impedance([0.5]).real[0]
        assert re == pytest.approx(cfg.plant.link_damping + dv, rel=0.02), (dv, re)


def test_the_stiffness_limit_is_where_the_verdict_flips(cfg):
    mode, dv = "ff_pid_dob", 1.0
    law = law_blocks(cfg, mode)
    k = imp.stiffness_limit(cfg, mode, dv, law=law, passive=False)
    assert 0.0 < k < 2.0 * cfg.plant.spring_stiffness
    assert imp.judge(cfg, mode, 0.99 * k, dv, law=law, check_port=False).stable
    assert not imp.judge(cfg, mode, 1.01 * k, dv, law=law, check_port=False).stable
