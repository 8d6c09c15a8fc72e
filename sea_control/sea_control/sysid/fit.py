"""Grey-box identification of the two-mass SEA from motor torque, deflection and velocities.

Three steps, each starting from the one before (MATLAB's tfest then greyest):

1. ``estimate_frf``: the measured frequency response, H1 = S_yu / S_uu (Welch),
   with its coherence, over the band the input excites.
2. ``first_guess``: a model-free start. The coefficients of
   (b1 s + b0) / (s^3 + a2 s^2 + a1 s + a0) are fitted to the FRF by weighted
   linear least squares (Levy, re-weighted as Sanathanan-Koerner), turned into
   J_m, B_m, K, J_l, B_l in closed form (``model.coefficients_to_params``), then
   refined by a non-linear fit of the exact sampled model to the FRF.
3. ``fit_output_error``: the output-error fit in the time domain
   (scipy.optimize.least_squares): the model is simulated from rest with the
   applied torque, and the five parameters (as logarithms, so they stay positive
   and are scaled alike) plus a deflection offset minimise the squared difference
   to the measured outputs, each divided by its noise level (re-estimated from
   the residual over a few passes).

Why more than the deflection: from theta_d alone the five parameters are
nearly unidentifiable with realistic encoder noise. Scaling K, J_l and B_l
together while B_m goes to zero changes P_n by little (B_m weighs ~0.3 % of the
s^2 coefficient and ~15 % of the DC gain); for Table I and 2e-5 rad of noise
the Cramer-Rao bound on B_m from a 30-60 s multisine of 0.3-0.5 N m is
55-130 %. The motor and link velocities a module reports anyway
(sea_msgs/ActuatorState, config/sea_module.dbc) separate the motor side from the
link side: with the DBC's quantisation as their only noise the same record
bounds every parameter below ~1 % (docs/identification.md: with encoder noise).

Confidence intervals come from the Jacobian at the optimum (the Gauss-Newton
covariance s^2 (J^T J)^-1, s^2 the residual variance): right for white
measurement noise, too narrow when the residual is coloured (a model error).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import scipy.optimize as opt
import scipy.signal as signal

from sea_control.params import PlantParams
from sea_control.sysid.model import (FREE, OUTPUTS, coefficients_to_params, discrete_tf,
                                     simulate, values_of, with_values)

__all__ = ["Frf", "Identification", "estimate_frf", "first_guess", "fit_output_error",
           "fit_percent", "identify", "discrete_response", "intervals"]

# z for a two-sided 95 % interval of a normal estimate
_Z95 = 1.959963984540054
_STD_UNBOUNDED = 300.0 / _Z95   # exp(+-Z95 sd) within float range below this


def intervals(values, std) -> tuple[dict, dict, dict]:
    """(relative std, 95 % low, 95 % high) per FREE parameter from the values and the
    standard deviations of their logarithms; a spread beyond exp's range (NaN, inf,
    a parameter the record does not determine) gives (inf, 0, inf), not an
    OverflowError."""
    rel, low, high = {}, {}, {}
    for n, v, sd in zip(FREE, values, std):
        sd = float(sd)
        if not sd < _STD_UNBOUNDED:   # NaN too
            rel[n], low[n], high[n] = math.inf, 0.0, math.inf
        else:
            rel[n] = float(np.expm1(sd))
            low[n], high[n] = float(v * math.exp(-_Z95 * sd)), float(v * math.exp(_Z95 * sd))
    return rel, low, high


@dataclass
class Frf:
    """Measured frequency response over the excited band."""
    f_hz: np.ndarray
    response: np.ndarray      # complex theta_d / tau_m [rad/(N m)]
    coherence: np.ndarray     # 0..1


@dataclass
class Identification:
    """The outcome of ``identify``.

    params : the identified plant (the known fields as given).
    initial : the frequency-domain first guess.
    ci95_low, ci95_high : 95 % confidence interval of each FREE parameter.
    rel_std : standard deviation of each FREE parameter / its value.
    fit_percent : 100 (1 - |y - y_model| / |y - mean(y)|) on the deflection.
    initial_fit_percent : the same for the first guess.
    output_fit_percent : fit % of every output fitted.
    noise_std : each output's residual standard deviation [rad, rad/s].
    offset_rad : the identified deflection offset [rad].
    frf : the measured frequency response.
    samples : samples fitted; evaluations : model simulations of the output-error fit.
    converged : the last output-error fit met its tolerance.
    """
    params: PlantParams
    initial: PlantParams
    ci95_low: dict
    ci95_high: dict
    rel_std: dict
    fit_percent: float
    initial_fit_percent: float
    output_fit_percent: dict
    noise_std: dict
    offset_rad: float
    frf: Frf
    samples: int
    evaluations: int
    converged: bool
    messages: list = field(default_factory=list)


def estimate_frf(torque_nm: np.ndarray, deflection_rad: np.ndarray, dt: float,
                 segment_s: float, f_band_hz: tuple[float, float]) -> Frf:
    """H1 estimate theta_d / tau_m from Welch spectra with ``segment_s`` long Hann
    segments, kept where the input has power within ``f_band_hz``.

    ``torque_nm[k]`` is held over [k dt, (k+1) dt): the half-sample the hold
    delays is part of the sampled response, which ``discrete_response`` models.
    """
    nper = int(min(len(torque_nm), round(segment_s / dt)))
    f, s_uu = signal.welch(torque_nm, fs=1.0 / dt, nperseg=nper)
    _, s_yu = signal.csd(torque_nm, deflection_rad, fs=1.0 / dt, nperseg=nper)
    _, s_yy = signal.welch(deflection_rad, fs=1.0 / dt, nperseg=nper)
    lo, hi = f_band_hz
    band = (f >= lo) & (f <= hi)
    # the excited bins: within 20 dB of the strongest, and not below a neighbour (a
    # multisine's lines, without the window's leakage into the bins beside them,
    # which would carry a line's response one bin off; a broadband signal keeps
    # about a third of its bins)
    peak = np.ones_like(band)
    peak[1:-1] = (s_uu[1:-1] >= s_uu[:-2]) & (s_uu[1:-1] >= s_uu[2:])
    excited = band & peak & (s_uu > 1e-2 * np.percentile(s_uu[band], 99)) if band.any() \
        else band
    h = s_yu[excited] / s_uu[excited]
    coh = np.abs(s_yu[excited]) ** 2 / (s_uu[excited] * np.maximum(s_yy[excited], 1e-300))
    return Frf(f[excited], h, np.clip(coh, 0.0, 1.0))


def discrete_response(p: PlantParams, f_hz: np.ndarray, dt: float) -> np.ndarray:
    """The sampled model's response at ``f_hz``: ZOH-discretised P_n, as the data see it."""
    num, den = discrete_tf(p, dt)
    _, h = signal.freqz(num, den, worN=2.0 * math.pi * np.asarray(f_hz) * dt)
    return h


def _levy(frf: Frf, dt: float, iterations: int = 10) -> np.ndarray:
    """(b1, b0, a2, a1, a0) by Sanathanan-Koerner iterations of Levy's linear fit."""
    # undo the hold's half-sample delay and sinc so the FRF approximates P_n(jw)
    w = 2.0 * math.pi * frf.f_hz
    half = w * dt / 2.0
    h = frf.response * np.exp(1j * half) / np.sinc(half / math.pi)
    scale = float(np.median(w))                 # s / scale keeps the columns alike
    s = 1j * w / scale
    weight = np.sqrt(np.maximum(frf.coherence, 1e-6))
    den_prev = np.ones_like(s)
    x = None
    for _ in range(iterations):
        wk = weight / np.abs(den_prev)
        # h (s^3 + a2 s^2 + a1 s + a0) = b1 s + b0, linear in the scaled coefficients
        cols = np.stack([s, np.ones_like(s), -h * s**2, -h * s, -h], axis=1) * wk[:, None]
        rhs = h * s**3 * wk
        m = np.vstack([cols.real, cols.imag])
        r = np.concatenate([rhs.real, rhs.imag])
        x, *_ = np.linalg.lstsq(m, r, rcond=None)
        den_prev = s**3 + x[2] * s**2 + x[3] * s + x[4]
    b1, b0, a2, a1, a0 = x
    # back from s / scale to s: coefficient of s^k times scale^(3 - k), and b's too
    return np.array([b1 * scale**2, b0 * scale**3, a2 * scale, a1 * scale**2, a0 * scale**3])


def first_guess(frf: Frf, known: PlantParams, dt: float) -> tuple[PlantParams, list[str]]:
    """The frequency-domain start: Levy/SK coefficients -> parameters, refined by a
    non-linear fit of the sampled model to the FRF (log magnitude and phase)."""
    notes = []
    try:
        x0 = coefficients_to_params(known.gear_ratio, *_levy(frf, dt))
    except ValueError as err:
        # no physical SEA fits the linear step: start from the known plant instead
        notes.append(f"linear frequency fit: {err}; starting from the given plant")
        x0 = values_of(known)
    weight = np.sqrt(np.maximum(frf.coherence, 1e-6))
    log_h = np.log(frf.response)

    def residual(z):
        try:
            h = discrete_response(with_values(known, np.exp(z)), frf.f_hz, dt)
        except (ValueError, np.linalg.LinAlgError):   # a trial step beyond any plant
            return np.full(2 * len(log_h), 1e3)
        r = np.log(h) - log_h
        r = r.real + 1j * np.angle(np.exp(1j * r.imag))   # phase difference wrapped
        return np.concatenate([r.real, r.imag]) * np.tile(weight, 2)

    z0 = np.log(x0)
    # bounds a factor e^7 (~1e3) around the start, so no trial step overflows; B_m
    # no lower than the floor of the linear step: the FRF hardly sees B_m (see
    # model.coefficients_to_params), and a B_m collapsed to ~0 would leave the
    # output-error fit a flat start in log B_m
    lower, upper = z0 - 7.0, z0 + 7.0
    lower[1] = min(np.log(1e-3 * x0[4] / x0[3] * x0[0]), z0[1] - 1e-9)
    sol = opt.least_squares(residual, z0, method="trf", bounds=(lower, upper),
                            xtol=1e-10, ftol=1e-10)
    return with_values(known, np.exp(sol.x)), notes


def fit_percent(measured: np.ndarray, model: np.ndarray) -> float:
    """NRMSE fit [%] as MATLAB's compare: 100 (1 - |y - y_m| / |y - mean(y)|)."""
    spread = np.linalg.norm(measured - np.mean(measured))
    return float(100.0 * (1.0 - np.linalg.norm(measured - model) / spread)) if spread else math.nan


def fit_output_error(torque_nm: np.ndarray, measured: dict[str, np.ndarray], dt: float,
                     start: PlantParams, noise_std: dict[str, float],
                     tolerance: float = 1e-10, max_evaluations: int = 400):
    """One weighted output-error fit from ``start``: (params, offset_rad, result).

    Unknowns: the log of each FREE parameter and a deflection offset [rad] (the
    encoder zero of a real module). Each output's residual is divided by its
    ``noise_std`` (same unit), so the outputs weigh as their noise says. At most
    ``max_evaluations`` simulations (Jacobian columns included): a record that
    leaves a direction flat would otherwise crawl along it.
    """
    u = np.asarray(torque_nm, dtype=float)
    names = list(measured)
    ys = [np.asarray(measured[n], dtype=float) for n in names]
    scales = [float(noise_std[n]) for n in names]
    offset_scale = scales[names.index("deflection")] if "deflection" in names else 1.0

    def residual(z):
        p = with_values(start, np.exp(z[:-1]))
        try:
            sim = simulate(p, u, dt, names)
        except ValueError:           # a trial step beyond any plant (non-finite)
            return np.full(len(u) * len(names), 1e6)
        parts = []
        for n, y, sc in zip(names, ys, scales):
            model = sim[n] + (z[-1] * offset_scale if n == "deflection" else 0.0)
            parts.append((model - y) / sc)
        return np.concatenate(parts)

    z0 = np.concatenate([np.log(values_of(start)), [0.0]])
    sol = opt.least_squares(residual, z0, method="lm", xtol=tolerance, ftol=tolerance,
                            gtol=tolerance, max_nfev=max_evaluations)
    return with_values(start, np.exp(sol.x[:-1])), float(sol.x[-1] * offset_scale), sol


def _noise_std(measured: dict, model: dict, offset: float = 0.0) -> dict[str, float]:
    """Each output's residual standard deviation (floored, so a perfect channel
    cannot take all the weight)."""
    out = {}
    for n, y in measured.items():
        r = y - model[n] - (offset if n == "deflection" else 0.0)
        out[n] = max(float(np.std(r)), 1e-9 * float(np.std(y)) or 1e-300)
    return out


def identify(torque_nm: np.ndarray, measured: dict[str, np.ndarray], dt: float,
             known: PlantParams, f_band_hz: tuple[float, float], segment_s: float = 10.0,
             tolerance: float = 1e-10, passes: int = 3) -> Identification:
    """The three steps of the module docstring on one record.

    Parameters
    ----------
    torque_nm : array (n,)
        Motor torque applied over [k dt, (k+1) dt) [N m], motor side.
    measured : {output: array (n,)}
        Sample k of outputs of ``model.OUTPUTS`` [rad, rad/s]; 'deflection' is
        required. The record starts at rest.
    dt : float
        Sample time [s].
    known : PlantParams
        The gear ratio (and the fields not identified); its FREE values are only a
        fallback start when the frequency fit gives no physical SEA.
    f_band_hz : (low, high)
        Band of the FRF used for the first guess [Hz].
    segment_s : float
        Welch segment length [s]: the FRF's resolution is 1 / segment_s.
    passes : int
        Output-error fits; from the second on each output is weighed by the
        residual noise the one before left on it (so the outputs' noise levels
        need not be known).
    """
    u = np.asarray(torque_nm, dtype=float)
    if "deflection" not in measured:
        raise ValueError("the deflection is needed (the first guess is its frequency response)")
    unknown = sorted(set(measured) - set(OUTPUTS))
    if unknown:
        raise ValueError(f"unknown output(s) {', '.join(unknown)}; known: {', '.join(OUTPUTS)}")
    ys = {n: np.asarray(v, dtype=float) for n, v in measured.items()}
    if u.ndim != 1 or any(y.shape != u.shape for y in ys.values()):
        raise ValueError("torque and outputs must be 1-D and of equal length")
    if len(u) < 10 or not all(np.all(np.isfinite(a)) for a in (u, *ys.values())):
        raise ValueError("the record is too short or holds non-finite samples")
    if not np.any(u):
        raise ValueError("the motor torque is zero throughout: nothing excites the plant")
    frf = estimate_frf(u, ys["deflection"], dt, segment_s, f_band_hz)
    if len(frf.f_hz) < 5:
        raise ValueError(f"the input excites too few frequencies in {f_band_hz} Hz "
                         f"({len(frf.f_hz)}) for a frequency-domain first guess")
    initial, notes = first_guess(frf, known, dt)
    names = list(ys)
    # first pass: each output weighed by 1 % of its spread
    noise = {n: 0.01 * (float(np.std(y)) or 1.0) for n, y in ys.items()}
    params, offset, evaluations = initial, 0.0, 0
    for _ in range(max(1, passes)):
        params, offset, sol = fit_output_error(u, ys, dt, params, noise, tolerance)
        evaluations += int(sol.nfev)
        model = simulate(params, u, dt, names)
        noise = _noise_std(ys, model, offset)
    model = simulate(params, u, dt, names)
    dof = max(sum(len(y) for y in ys.values()) - sol.x.size, 1)
    s2 = float(np.sum(sol.fun**2) / dof)
    jac = sol.jac
    try:
        cov = s2 * np.linalg.inv(jac.T @ jac)
        std = np.sqrt(np.clip(np.diag(cov)[:-1], 0.0, None))
    except np.linalg.LinAlgError:
        std = np.full(len(FREE), math.inf)
        notes.append("the Jacobian is singular: the parameters are not all identifiable "
                     "from this record")
    rel_std, low, high = intervals(values_of(params), std)
    if any(math.isinf(h) for h in high.values()):
        notes.append("some parameters are not determined by this record (a 95 % interval "
                     "of (0, inf)): excite more, or fix them from the base file")
    if not sol.success:
        notes.append(f"output-error fit: {sol.message}")
    initial_model = simulate(initial, u, dt, names)
    y_d = ys["deflection"]
    return Identification(
        params=params, initial=initial, ci95_low=low, ci95_high=high, rel_std=rel_std,
        fit_percent=fit_percent(y_d, model["deflection"] + offset),
        initial_fit_percent=fit_percent(y_d, initial_model["deflection"]),
        output_fit_percent={n: fit_percent(ys[n], model[n] + (offset if n == "deflection"
                                                              else 0.0)) for n in names},
        noise_std=noise, offset_rad=offset, frf=frf, samples=len(u),
        evaluations=evaluations, converged=bool(sol.success), messages=notes)
