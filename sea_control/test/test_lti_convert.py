"""sea_control.lti_convert and margins.brentq against scipy.signal and scipy.optimize,
and the node processes' start-up without either.

Each conversion is compared with scipy's on the arguments the package itself passes
(recorded while every mode's laws, every DOB form and the stability gate are built
from config/), on random stable systems and on the edge cases the call sites can
meet. The last tests start a fresh interpreter: importing the node modules and
building every mode's laws must not import scipy.signal, scipy.optimize,
scipy.stats or scipy.interpolate (the bulk of a node's start-up).
"""
import json
import os
import subprocess
import sys
import warnings

import numpy as np
import pytest
import scipy.optimize
import scipy.signal as signal

from sea_control import discrete_filter, dob, lti_convert, mpc, nominal_model
from sea_control.analysis import linearize, lti, margins, stability
from sea_control.dob import DOB_FORMS, DisturbanceObserver
from sea_control.force_controller import MODES, ForceController
from sea_control.nominal_model import NominalPlant
from sea_control.params import config_dir, load_layered, load_stack_config
from shared_fixtures import next_domain_id

RTOL = 1e-12


def _close(mine, ref):
    """Same shape and dtype kind, equal to RTOL relative to the array's largest entry."""
    mine, ref = np.asarray(mine), np.asarray(ref)
    assert mine.shape == ref.shape
    assert mine.dtype.kind == ref.dtype.kind
    scale = float(np.max(np.abs(ref))) if ref.size else 0.0
    np.testing.assert_allclose(mine, ref, rtol=RTOL, atol=RTOL * scale)


def _all_close(mine: tuple, ref: tuple):
    assert len(mine) == len(ref)
    for m, r in zip(mine, ref):
        _close(m, r)


# what each conversion gives scipy's counterpart (the call sites' arguments)
def _scipy_tf2ss(num, den):
    return signal.tf2ss(num, den)


def _scipy_zoh(a, b, c, d, dt):
    return signal.cont2discrete((a, b, c, d), dt, method="zoh")[:4]


def _scipy_freqs(b, a, w):
    return signal.freqs(b, a, worN=w)[1]


def _scipy_bilinear(b, a, fs):
    return signal.bilinear(b, a, fs=fs)


def _scipy_lfiltic(b, a, y, x):
    return signal.lfiltic(b, a, y, x)


REFERENCE = {"tf2ss": _scipy_tf2ss, "cont2discrete_zoh": _scipy_zoh, "freqs": _scipy_freqs,
             "bilinear": _scipy_bilinear, "lfiltic": _scipy_lfiltic, "ss2tf": signal.ss2tf}

# where each module took its conversions from (patched there to record the calls)
CALL_SITES = [(nominal_model, "tf2ss"), (nominal_model, "cont2discrete_zoh"),
              (nominal_model, "freqs"), (discrete_filter, "bilinear"),
              (discrete_filter, "lfiltic"), (dob, "ss2tf"), (linearize, "cont2discrete_zoh"),
              (lti, "tf2ss")]


def _clear_caches():
    discrete_filter._bilinear.cache_clear()
    lti._tf_block.cache_clear()
    linearize.plant_block.cache_clear()
    linearize.link_plant_block.cache_clear()
    mpc._design.cache_clear()
    stability.clear_cache()


def _configs():
    base = config_dir() / "sea.yaml"
    cfg = load_stack_config()
    yield "sea.yaml", cfg
    for path in sorted((config_dir() / "variants").glob("*.yaml")):
        yield path.name, load_layered([base, path])
    # a plant fast against the period: the ZOH model's zeros a complex pair (dob.py)
    yield "light link", cfg.with_section("plant", link_inertia=cfg.plant.link_inertia / 50)


@pytest.fixture(scope="module")
def project_calls():
    """{function name: [args, ...]} as the package calls them building every mode's
    laws, every DOB form, the stability gate on every mode and the link's plant
    block, for sea.yaml, each variant and a light link."""
    calls: dict[str, list] = {}
    mp = pytest.MonkeyPatch()

    def recording(name, fun):
        def wrapper(*args, **kwargs):
            assert not kwargs or set(kwargs) == {"fs"}, kwargs
            calls.setdefault(name, []).append(args + tuple(kwargs.values()))
            return fun(*args, **kwargs)
        return wrapper
    for module, name in CALL_SITES:
        mp.setattr(module, name, recording(name, getattr(module, name)))
    _clear_caches()
    try:
        for _, cfg in _configs():
            nominal = NominalPlant.from_params(cfg.plant)
            nominal.frequency_response(np.geomspace(0.1, 3000.0, 50))
            for mode in MODES:
                ctl = ForceController(cfg, mode)
                ctl.step(2e-3, 1e-3, 0.1)
                ctl.law("ff_pid").ff.reset(1e-3)      # the feedforward at a steady state
            for form in DOB_FORMS:
                try:
                    obs = DisturbanceObserver(nominal, cfg.dob.q1_cutoff_hz,
                                              cfg.sample_time_s, form)
                except ValueError:   # a form this plant cannot have (dob.py says why)
                    continue
                obs.restart(1e-3, 0.5)                # its filters at a steady state
            stability.check(cfg, tuple(MODES))
            linearize.link_plant_block(cfg.plant, cfg.sample_time_s)
    finally:
        mp.undo()
        _clear_caches()
    return calls


@pytest.mark.parametrize("name", sorted(REFERENCE))
def test_each_conversion_is_scipys_on_the_packages_own_systems(project_calls, name):
    assert project_calls.get(name), f"{name}: not called while building the laws"
    mine, ref = getattr(lti_convert, name), REFERENCE[name]
    for args in project_calls[name]:
        out, expected = mine(*args), ref(*args)
        if isinstance(expected, tuple):
            _all_close(out, expected)
        else:
            _close(out, expected)


def _random_stable(rng, order: int, continuous: bool = True):
    """Poles in the left half plane (or inside the unit circle), conjugates paired."""
    poles = []
    while len(poles) < order:
        if order - len(poles) >= 2 and rng.random() < 0.5:
            p = complex(-rng.uniform(1.0, 3e3), rng.uniform(1.0, 3e3)) if continuous else \
                0.95 * rng.random() * np.exp(1j * rng.uniform(0.1, 3.0))
            poles += [p, p.conjugate()]
        else:
            poles.append(-rng.uniform(1.0, 3e3) if continuous else rng.uniform(-0.95, 0.95))
    return np.real(np.poly(poles)) * rng.uniform(0.1, 10.0)


def _random_systems(continuous: bool = True):
    rng = np.random.default_rng(20261223)
    for order in (1, 2, 3, 5):
        for num_len in range(1, order + 2):
            den = _random_stable(rng, order, continuous)
            num = rng.normal(size=num_len) * 10.0 ** rng.uniform(-3, 3)
            yield num, den


def test_tf2ss_random_and_edge_cases():
    cases = list(_random_systems())
    cases += [
        (np.array([2.0]), np.array([1.0, 5.0])),                    # order 1
        (np.array([3.0, 1.0]), np.array([2.0, 5.0])),               # order 1, proper
        (np.array([1.0, 3.0, 3.0]), np.array([1.0, 2.0, 1.0])),     # scipy's example
        (np.array([0.0, 0.0, 4.0, 1.0]), np.array([1.0, 2.0, 3.0, 4.0])),  # leading zeros
        (np.array([0.0, 2.0]), np.array([0.0, 1.0, 3.0])),          # both padded
        (np.array([5.0]), np.array([2.0])),                         # a static gain
    ]
    for num, den in cases:
        ref, ref_warned = _warned(signal.tf2ss, num, den)
        mine, warned = _warned(lti_convert.tf2ss, num, den)
        _all_close(mine, ref)
        assert warned == ref_warned   # scipy's warning on a dropped leading zero


def _warned(fun, *args):
    """fun(*args) and whether it said scipy's warning on a dropped leading zero."""
    with warnings.catch_warnings(record=True) as got:
        warnings.simplefilter("always")
        out = fun(*args)
    return out, any("Badly conditioned" in str(w.message) for w in got)


def test_tf2ss_drops_a_rounding_leading_coefficient_as_scipy_does():
    num, den = np.array([1e-16, 2.0, 1.0]), np.array([1.0, 3.0, 2.0])
    with pytest.warns(UserWarning, match="Badly conditioned"):
        mine = lti_convert.tf2ss(num, den)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ref = signal.tf2ss(num, den)
    _all_close(mine, ref)
    assert mine[3][0, 0] == 0.0


def test_tf2ss_refuses_an_improper_transfer_function():
    with pytest.raises(ValueError, match="Improper"):
        lti_convert.tf2ss([1.0, 0.0, 0.0], [1.0, 1.0])


def test_ss2tf_and_zoh_random_systems():
    for num, den in _random_systems():
        a, b, c, d = signal.tf2ss(num, den)
        for dt in (1e-3, 3e-3):
            _all_close(lti_convert.cont2discrete_zoh(a, b, c, d, dt),
                       signal.cont2discrete((a, b, c, d), dt, method="zoh")[:4])
            ad, bd, cd, dd, _ = signal.cont2discrete((a, b, c, d), dt, method="zoh")
            _all_close(lti_convert.ss2tf(ad, bd, cd, dd), signal.ss2tf(ad, bd, cd, dd))


def test_zoh_of_several_inputs_and_outputs():
    rng = np.random.default_rng(5)
    a = rng.normal(size=(4, 4)) * 100.0 - 300.0 * np.eye(4)
    b, c, d = rng.normal(size=(4, 3)), np.eye(4), np.zeros((4, 3))
    _all_close(lti_convert.cont2discrete_zoh(a, b, c, d, 1e-3),
               signal.cont2discrete((a, b, c, d), 1e-3, method="zoh")[:4])


def test_freqs_random_systems():
    w = np.geomspace(0.01, 1e5, 200)
    for num, den in _random_systems():
        _close(lti_convert.freqs(num, den, w), signal.freqs(num, den, worN=w)[1])


def test_bilinear_random_and_edge_cases():
    cases = list(_random_systems()) + [
        (np.array([0.0, 0.0, 1.0]), np.array([1.0, 1.0, 1.0])),    # leading zeros
        (np.array([4.0]), np.array([2.0])),                        # a static gain
        (np.array([1.0, 0.0]), np.array([1.0, 10.0])),             # a derivative
    ]
    for num, den in cases:
        for fs in (1e3, 333.3):
            ref, ref_warned = _warned(signal.bilinear, num, den, fs)
            mine, warned = _warned(lti_convert.bilinear, num, den, fs)
            _all_close(mine, ref)
            assert warned == ref_warned


def test_lfiltic_random_filters():
    rng = np.random.default_rng(7)
    for num, den in _random_systems(continuous=False):
        b = np.pad(num, (len(den) - len(num), 0)) / den[0]
        a = den / den[0]
        order = len(a) - 1
        y, x = rng.normal(size=order), rng.normal(size=order)
        _close(lti_convert.lfiltic(list(b), list(a), list(y), list(x)),
               signal.lfiltic(list(b), list(a), list(y), list(x)))
        # a[0] != 1 and short histories (scipy pads them with zeros)
        _close(lti_convert.lfiltic(b, 2.0 * a, y[:1], x[:1]),
               signal.lfiltic(b, 2.0 * a, y[:1], x[:1]))


# -- brentq ----------------------------------------------------------------------------
BRACKETED = [
    (lambda x: x * x - 2.0, 0.0, 2.0),
    (lambda x: np.cos(x) - x, 0.0, 1.0),
    (lambda x: (x - 1e-3) ** 3, -1.0, 1.0),
    (lambda x: np.tanh(50.0 * (x - 0.3)), -2.0, 5.0),
    (lambda x: np.exp(x) - 1e4, 0.0, 20.0),
    (lambda x: 0.1 - 1.0 / (x - 0.5), 0.51, 30.0),
    (lambda x: x - 7.0, 7.0, 9.0),                 # a root at an end
]


@pytest.mark.parametrize("xtol, rtol", [(1e-9, 1e-12), (1e-10, margins.BRENT_RTOL),
                                        (2e-12, margins.BRENT_RTOL)])
def test_brentq_is_scipys_step_for_step(xtol, rtol):
    for fun, lo, hi in BRACKETED:
        for a, b in ((lo, hi), (hi, lo)):
            assert _outcome(margins.brentq, fun, a, b, xtol, rtol) == \
                _outcome(scipy.optimize.brentq, fun, a, b, xtol, rtol)


def _outcome(brentq, fun, a, b, xtol, rtol):
    """The root found, or the kind of error (a cubic's flat root at 2e-12 takes more
    than the 100 iterations)."""
    try:
        return brentq(fun, a, b, xtol=xtol, rtol=rtol)
    except (ValueError, RuntimeError) as err:
        return type(err)


def test_brentq_refuses_what_scipy_refuses():
    with pytest.raises(ValueError, match="different signs"):
        margins.brentq(lambda x: x * x + 1.0, -1.0, 1.0, xtol=1e-9)
    with pytest.raises(ValueError, match="NaN"):
        margins.brentq(lambda x: np.nan if x > 0 else -1.0, -1.0, 1.0, xtol=1e-9)
    with pytest.raises(ValueError, match="rtol"):
        margins.brentq(lambda x: x, -1.0, 1.0, xtol=1e-9, rtol=1e-17)
    with pytest.raises(RuntimeError, match="converge"):
        margins.brentq(lambda x: (x - 1e-3) ** 3, -1.0, 1.0, xtol=1e-9, maxiter=3)


def test_the_gates_margins_are_scipys(monkeypatch):
    """Every mode's margins, classical (a controller solving every period) and periodic
    (sea.yaml's MPC solving every third), with this brentq and with scipy's."""
    cfg = load_stack_config()
    every_period = cfg.with_section("mpc", sample_time_s=cfg.sample_time_s)
    grid = margins.frequency_grid(cfg.sample_time_s, points=400)
    loops = [linearize.build_loop(c, mode) for c in (cfg, every_period) for mode in MODES]
    assert {loop.periods for loop in loops} == {1, 3}
    mine = [margins.margins(loop, grid) for loop in loops]
    monkeypatch.setattr(margins, "brentq", scipy.optimize.brentq)
    ref = [margins.margins(loop, grid) for loop in loops]
    for m, r in zip(mine, ref):
        assert m.keys() == r.keys()
        for key in m:
            assert (m[key] is None) == (r[key] is None), key
            if m[key] is not None:
                assert m[key] == pytest.approx(r[key], rel=RTOL, abs=1e-300), key


# -- start-up without scipy.signal ----------------------------------------------------
HEAVY = ("scipy.signal", "scipy.optimize", "scipy.stats", "scipy.interpolate")

NODE_MODULES = ("sea_control.nodes.controller_node", "sea_control.nodes.dob_node",
                "sea_control.nodes.reference_node", "sea_control.nodes.can_driver_node",
                "sea_control.nodes.recorder_node", "sea_sim.sim.nodes.plant_node")

# the laws of every mode as a controller's loop configures them, every DOB form, the
# gate on every mode (the DOB node judges its modes at start)
BUILD = """
from sea_control.analysis import stability
from sea_control.control_loop import ControlLoop
from sea_control.dob import DOB_FORMS
from sea_control.dob_stream import StateObserver
from sea_control.force_controller import MODES
from sea_control.params import load_stack_config
cfg = load_stack_config()
for mode in MODES:
    ControlLoop(cfg, mode).configure(cfg)
for form in DOB_FORMS:
    StateObserver(cfg.with_section("dob", form=form))
stability.check(cfg, stability.observer_modes(cfg))
for mode in MODES:
    stability.check(cfg, stability.modes_to_check(cfg, mode))
"""

# the nodes themselves, configured and active (autostart), in every controller mode
NODES = """
import rclpy
from rclpy.parameter import Parameter
from sea_control.nodes.controller_node import ControllerNode
from sea_control.nodes.dob_node import DobNode
rclpy.init(domain_id=DOMAIN)
for mode in MODES:
    ControllerNode(namespace="/startup_" + mode,
                   parameter_overrides=[Parameter("mode", value=mode)]).destroy_node()
DobNode(namespace="/startup_dob").destroy_node()
rclpy.shutdown()
"""


def _heavy_after(code: str) -> list[str]:
    probe = (f"DOMAIN = {next_domain_id()}\n" + code + "\nimport json, sys\n"
             f"print(json.dumps(sorted(m for m in {HEAVY!r} if m in sys.modules)))\n")
    # its nodes discover no one, and its environment names no domain: a bench that
    # clears a domain's leftover processes by their ROS_DOMAIN_ID does not take it
    env = {k: v for k, v in os.environ.items() if k != "ROS_DOMAIN_ID"}
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "OFF"
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True,
                         env=env, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_building_every_law_imports_no_scipy_signal():
    assert _heavy_after(BUILD) == []


@pytest.mark.ros
@pytest.mark.skipif(not os.environ.get("SEA_ENV"),
                    reason="ROS env not sourced (use scripts/run.sh or make test)")
def test_the_node_modules_start_without_scipy_signal():
    imports = "".join(f"import {m}\n" for m in NODE_MODULES)
    assert _heavy_after(imports + BUILD + NODES) == []
