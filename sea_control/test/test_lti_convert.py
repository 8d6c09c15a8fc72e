"""sea_control.lti_convert against scipy.signal.

Each conversion is compared with scipy's on the arguments the package itself passes
(recorded while every mode's laws, every DOB form and the stability gate are built
from config/), on random stable systems and on the edge cases the call sites can
meet.
"""
import warnings

import numpy as np
import pytest
import scipy.signal as signal

from sea_control import discrete_filter, dob, lti_convert, mpc, nominal_model
from sea_control.analysis import linearize, lti, stability
from sea_control.dob import DOB_FORMS, DisturbanceObserver
from sea_control.force_controller import MODES, ForceController
from sea_control.nominal_model import NominalPlant
from sea_control.params import config_dir, load_layered, load_stack_config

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
            _all_close(lti_convert.bilinear(num, den, fs), signal.bilinear(num, den, fs=fs))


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
