"""Gain and phase margins of a mode's loop broken at the plant input.

The loop is ``linearize.build_loop``'s (L = -tau_a / tau_phys, see there). In
Hz, z = exp(j 2 pi f T_s):

- gain margin: smallest factor > 1 on the actuator gain that reaches -1
  (phase crossovers, Nyquist included); gain-reduction margin: the same below 1;
- phase margin: smallest extra phase lag that reaches -1, over all gain
  crossovers; delay margin = that lag / (2 pi f_c T_s) [samples].

An MPC that solves every n > 1 control periods (``mpc.sample_time_s``) makes
the loop periodic (``linearize.ClosedLoop.periods``): its margins are found from
stability itself, the smallest actuator gain factor g (real for the gain
margins, exp(-j phi) for the phase margin) at which the frame's monodromy has a
multiplier on the unit circle. At n = 1 that is exactly where L(z) reaches -1, so
the two definitions agree (sea_sim/test/test_periodic_loop.py checks it); the
frequency reported is the critical multiplier's, within [0, 1 / (2 n T_s)]
(aliases of it are indistinguishable), and no delay margin is given.

Used by the simulator's frequency analysis (``sea_sim.analysis.frequency``) and
by the controller's stability gate (``sea_control.analysis.stability``).
"""
from __future__ import annotations

import cmath
import math

import numpy as np

from sea_control.analysis.linearize import ClosedLoop
from sea_control.analysis.lti import monodromy

__all__ = ["frequency_grid", "db", "margins", "periodic_margins", "NO_MARGINS"]

# the sweep of a periodic loop's margins: its steps, and how far it looks by default
GAIN_STEP_DB = 0.25
PHASE_STEP_DEG = 1.0
GAIN_RANGE_DB = 60.0
PHASE_RANGE_DEG = 360.0
# matrices per eigenvalue call of a sweep: numpy's eigvals holds the interpreter lock
# for the whole call, so a stacked call of a whole path would keep the node's loop
# thread from running for its duration when the gate runs on another thread
# (nodes/parameter_service.py); two per call hold it for a fraction of a period
EIG_CHUNK = 2

NO_MARGINS = {"gain_margin_db": None, "gain_margin_hz": None,
              "gain_reduction_margin_db": None, "gain_reduction_margin_hz": None,
              "phase_margin_deg": None, "gain_crossover_hz": None,
              "delay_margin_samples": None}


# scipy.optimize.brentq's defaults
BRENT_RTOL = 4.0 * np.finfo(float).eps
BRENT_MAXITER = 100


def brentq(fun, xa: float, xb: float, xtol: float, rtol: float = BRENT_RTOL,
           maxiter: int = BRENT_MAXITER) -> float:
    """A zero of ``fun`` in [xa, xb] (signs differ at the ends): scipy.optimize.brentq
    step for step (scipy's Zeros/brentq.c), so its iterates, its result and its
    tolerance (|error| < xtol + rtol |x|) are scipy's. Here because scipy.optimize's
    import is several times the gate's own cost at a node's start (the DOB node
    judges its loops there); sea_control/test/test_lti_convert.py compares it."""
    if xtol <= 0:
        raise ValueError(f"xtol too small ({xtol:g} <= 0)")
    if rtol < BRENT_RTOL:
        raise ValueError(f"rtol too small ({rtol:g} < {BRENT_RTOL:g})")

    def f(x: float) -> float:
        v = float(fun(x))
        if math.isnan(v):
            raise ValueError(f"The function value at x={x} is NaN; solver cannot continue.")
        return v
    xpre, xcur = float(xa), float(xb)
    xblk = fblk = spre = scur = 0.0
    fpre, fcur = f(xpre), f(xcur)
    if fpre * fcur > 0:
        raise ValueError("f(a) and f(b) must have different signs")
    if fpre == 0:
        return xpre
    if fcur == 0:
        return xcur
    for _ in range(maxiter):
        if fpre != 0 and fcur != 0 and \
                (math.copysign(1.0, fpre) < 0) != (math.copysign(1.0, fcur) < 0):
            xblk, fblk = xpre, fpre
            spre = scur = xcur - xpre
        if abs(fblk) < abs(fcur):
            xpre, xcur, xblk = xcur, xblk, xcur
            fpre, fcur, fblk = fcur, fblk, fcur
        delta = (xtol + rtol * abs(xcur)) / 2
        sbis = (xblk - xcur) / 2
        if fcur == 0 or abs(sbis) < delta:
            return xcur
        if abs(spre) > delta and abs(fcur) < abs(fpre):
            if xpre == xblk:   # interpolate
                stry = -fcur * (xcur - xpre) / (fcur - fpre)
            else:              # extrapolate
                dpre = (fpre - fcur) / (xpre - xcur)
                dblk = (fblk - fcur) / (xblk - xcur)
                stry = -fcur * (fblk * dblk - fpre * dpre) / (dblk * dpre * (fblk - fpre))
            if 2 * abs(stry) < min(abs(spre), 3 * abs(sbis) - delta):
                spre, scur = scur, stry   # a good short step
            else:
                spre = scur = sbis        # bisect
        else:
            spre = scur = sbis            # bisect
        xpre, fpre = xcur, fcur
        xcur += scur if abs(scur) > delta else (delta if sbis > 0 else -delta)
        fcur = f(xcur)
    raise RuntimeError(f"Failed to converge after {maxiter} iterations, value is {xcur:f}.")


def frequency_grid(dt: float, points: int = 1500, f_min_hz: float = 0.05) -> np.ndarray:
    """Log-spaced frequencies [Hz] from ``f_min_hz`` up to and including Nyquist."""
    nyquist = 0.5 / dt
    return np.concatenate([np.geomspace(f_min_hz, nyquist, points, endpoint=False), [nyquist]])


def db(x) -> np.ndarray:
    return 20.0 * np.log10(np.maximum(np.abs(x), 1e-300))


def _roots(fun, grid: np.ndarray, values: np.ndarray, seed=None) -> list[float]:
    """Refined zero crossings of ``fun`` between grid points where ``values`` changes
    sign; ``seed(i)``, if given, is called first for each bracket [grid[i], grid[i+1]]."""
    out = []
    for i in np.nonzero(np.sign(values[:-1]) * np.sign(values[1:]) < 0)[0]:
        if seed is not None:
            seed(i)
        out.append(brentq(fun, float(grid[i]), float(grid[i + 1]), xtol=1e-9, rtol=1e-12))
    return out


def margins(loop: ClosedLoop, grid: np.ndarray, gain_range_db: float = GAIN_RANGE_DB,
            phase_range_deg: float = PHASE_RANGE_DEG, response=None) -> dict:
    """Classical margins of L(z) over ``grid`` (see the module docstring).

    Returns gain_margin_db / gain_margin_hz (None if no upper limit),
    gain_reduction_margin_db / _hz (None if none), phase_margin_deg,
    gain_crossover_hz and delay_margin_samples (None without a gain crossover).
    A periodic loop's are ``periodic_margins`` (the ranges are its search's).

    ``response``: f_hz (array) -> L, by default ``loop.loop_transfer()`` (its
    Schur form, evaluated point by point in the root search); ``loop.loop_gain``
    (one LU solve per frequency) gives the same margins, slower.
    """
    if loop.periods > 1:
        return periodic_margins(loop, gain_range_db, phase_range_deg)
    dt = loop.dt
    lt = loop.loop_transfer() if response is None else response
    one = lt.at if response is None else (lambda f: lt([f])[0])
    lg = lt(grid)
    # every value found is kept: brentq starts at a bracket's grid points (known from
    # the grid), and each crossing it refines is evaluated again for its margin
    known: dict[float, complex] = {}

    def at(f: float) -> complex:
        v = known.get(f)
        if v is None:
            v = known[f] = one(f)
        return v

    def seed(i: int) -> None:
        known[float(grid[i])], known[float(grid[i + 1])] = complex(lg[i]), complex(lg[i + 1])
    # gain margins: L real and negative
    phase_x = _roots(lambda f: at(f).imag, grid, lg.imag, seed)
    nyquist = grid[-1]
    if abs(lg[-1].imag) < 1e-12 * max(abs(lg[-1]), 1e-300):
        phase_x.append(float(nyquist))
    upper, lower = [], []
    for f in phase_x:
        val = at(f)
        if val.real < 0:
            gm_db = -float(db(val))
            (upper if gm_db > 0 else lower).append((gm_db, f))
    gm = min(upper) if upper else (None, None)
    gr = max(lower) if lower else (None, None)
    # phase margins: |L| = 1; lag margin in [0, 360) deg
    crossings = _roots(lambda f: abs(at(f)) - 1.0, grid, np.abs(lg) - 1.0, seed)
    pms = []
    for f in crossings:
        lag = (math.degrees(cmath.phase(at(f))) + 180.0) % 360.0
        pms.append((lag, f, math.radians(lag) / (2.0 * math.pi * f * dt)))
    pm = min(pms) if pms else (None, None, None)
    delay = min(p[2] for p in pms) if pms else None
    return {"gain_margin_db": gm[0], "gain_margin_hz": gm[1],
            "gain_reduction_margin_db": gr[0], "gain_reduction_margin_hz": gr[1],
            "phase_margin_deg": pm[0], "gain_crossover_hz": pm[1],
            "delay_margin_samples": delay}


def _closed_under_gain(loop: ClosedLoop):
    """g -> the phases' closed-loop A with tau_phys = g tau_a (g complex allowed);
    g an array (G,) of gains -> each phase's A stacked, (G, n, n)."""
    phases = loop.opened.phases
    i, o = phases[0].inputs.index("tau_phys"), phases[0].outputs.index("tau_a")

    def a_of(g) -> list[np.ndarray]:
        g = g[:, None, None] if np.ndim(g) else g
        return [ph.a + (g / (1.0 - g * ph.d[o, i])) * np.outer(ph.b[:, i], ph.c[o])
                for ph in phases]
    return a_of


def _radii_under_gains(loop: ClosedLoop, gains: np.ndarray) -> np.ndarray:
    """The frame's largest multiplier for each gain of ``gains`` (as ``_closed_under_gain``
    and ``_multipliers``, all gains at once: one stacked product and eigenvalue call
    instead of one per gain, the same matrices)."""
    phases = loop.opened.phases
    i, o = phases[0].inputs.index("tau_phys"), phases[0].outputs.index("tau_a")
    gains = np.asarray(gains)
    phi = None
    for ph in phases:
        k = gains / (1.0 - gains * ph.d[o, i])
        a = ph.a[None] + k[:, None, None] * np.outer(ph.b[:, i], ph.c[o])[None]
        phi = a if phi is None else a @ phi
    return np.concatenate([np.max(np.abs(np.linalg.eigvals(phi[j:j + EIG_CHUNK])), axis=1)
                           for j in range(0, len(phi), EIG_CHUNK)])


def _multipliers(a_phases) -> np.ndarray:
    return np.linalg.eigvals(monodromy(a_phases))


def _first_unstable(radius, values: np.ndarray, radii: np.ndarray):
    """The first of ``values`` (a path of gains, from the nominal on) where the
    frame's largest multiplier (``radii``, one per value) reaches the unit circle,
    refined with ``radius``; None if never."""
    for j, v in enumerate(values):
        if radii[j] >= 1.0:
            if j == 0:
                return values[0]
            return brentq(lambda x: radius(x) - 1.0, values[j - 1], values[j], xtol=1e-10)
    return None


def _path(end: float, step: float) -> np.ndarray:
    """0 to ``end`` in steps of at most ``step`` (both ends included)."""
    return np.linspace(0.0, end, max(1, math.ceil(abs(end) / step - 1e-9)) + 1)


def periodic_margins(loop: ClosedLoop, gain_range_db: float = GAIN_RANGE_DB,
                     phase_range_deg: float = PHASE_RANGE_DEG) -> dict:
    """The margins of a periodic loop (module docstring), the keys of ``margins``.

    All are None when the loop is unstable at nominal gain. The gains are searched
    up to ``gain_range_db`` either way and the lags up to ``phase_range_deg`` (in
    steps of ``GAIN_STEP_DB`` and ``PHASE_STEP_DEG``): a margin beyond its range
    is None, as one that does not exist (the stability gate looks only as far as
    the minimum it asks for)."""
    if not loop.is_stable():
        return dict(NO_MARGINS)
    a_of = _closed_under_gain(loop)
    frame_s = loop.dt * loop.periods

    def radius(gain):   # the largest multiplier's modulus, per gain if an array
        r = np.max(np.abs(_multipliers(a_of(gain))), axis=-1)
        return r if np.ndim(gain) else float(r)

    def radius_db(gain_db):
        return radius(10.0 ** (gain_db / 20.0))

    def radius_deg(deg):
        return radius(np.exp(-1j * (np.radians(deg) if np.ndim(deg) else math.radians(deg))))

    def critical_hz(g) -> float:
        mult = _multipliers(a_of(g))
        lam = mult[np.argmax(np.abs(mult))]
        return abs(float(np.angle(lam))) / (2.0 * math.pi * frame_s)

    out = dict(NO_MARGINS)
    ups, downs = _path(gain_range_db, GAIN_STEP_DB), _path(-gain_range_db, GAIN_STEP_DB)
    lags = _path(phase_range_deg, PHASE_STEP_DEG)
    gains = np.concatenate([10.0 ** (ups / 20.0), 10.0 ** (downs / 20.0)])
    radii = _radii_under_gains(loop, gains)
    lag_radii = _radii_under_gains(loop, np.exp(-1j * np.radians(lags)))
    up = _first_unstable(radius_db, ups, radii[:len(ups)])
    if up is not None:
        out["gain_margin_db"], out["gain_margin_hz"] = up, critical_hz(10.0 ** (up / 20.0))
    down = _first_unstable(radius_db, downs, radii[len(ups):])
    if down is not None:
        out["gain_reduction_margin_db"] = down
        out["gain_reduction_margin_hz"] = critical_hz(10.0 ** (down / 20.0))
    lag = _first_unstable(radius_deg, lags, lag_radii)
    if lag is not None:
        out["phase_margin_deg"] = lag
        out["gain_crossover_hz"] = critical_hz(np.exp(-1j * math.radians(lag)))
    return out
