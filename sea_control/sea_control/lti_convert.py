"""The few scipy.signal conversions the node processes use, in numpy and scipy.linalg.

Why: ``import scipy.signal`` imports scipy.stats, scipy.interpolate and
scipy.optimize with it, most of a node process's start-up (and of every restart
after a fault), for six small functions. Each function here follows scipy.signal's
own algorithm step by step (scipy 1.17: ``_lti_conversion.py``,
``_filter_design.py``, ``_signaltools.py``), so it gives scipy's result for the
arguments this package passes, in the same realisation: the MPC's and the DOB's
states are those of scipy's controller canonical form and zero-order hold.
``sea_control/test/test_lti_convert.py`` compares each with scipy.signal.

Only SISO transfer functions (1-D numerators) and the ``zoh`` method are here, as
the call sites need; the offline tools (``sea_control.sysid``, the simulator's
analysis) keep scipy.signal itself.
"""
from __future__ import annotations

import warnings

import numpy as np
import scipy.linalg as linalg

__all__ = ["tf2ss", "ss2tf", "cont2discrete_zoh", "freqs", "bilinear", "lfiltic"]

# scipy.signal.normalize drops leading numerator coefficients this small (after
# dividing by the leading denominator coefficient)
_NUMERATOR_ZERO = 1e-14


def _normalize(num, den) -> tuple[np.ndarray, np.ndarray]:
    """scipy.signal.normalize for a 1-D numerator: both divided by den's leading
    coefficient (den's exact leading zeros dropped first), the numerator's leading
    coefficients of at most 1e-14 dropped (at least one kept), with scipy's warning."""
    den = np.atleast_1d(np.asarray(den))
    num = np.atleast_1d(np.asarray(num))
    if den.ndim != 1 or num.ndim != 1:
        raise ValueError("SISO only: numerator and denominator must be 1-D")
    if np.all(den == 0):
        raise ValueError("Denominator must have at least on nonzero element.")
    den = den[np.flatnonzero(den)[0]:]
    num, den = num / den[0], den / den[0]
    leading = 0
    for v in num:
        if not abs(v) <= _NUMERATOR_ZERO:   # a NaN is not a zero either
            break
        leading += 1
    if leading:
        warnings.warn("Badly conditioned filter coefficients (numerator): the results "
                      "may be meaningless", UserWarning, stacklevel=3)
        num = num[min(leading, len(num) - 1):]
    return num, den


def tf2ss(num, den) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """scipy.signal.tf2ss for a SISO num/den (descending powers): the controller
    canonical form A = [-den[1:]; I 0], B = e_1, C = num[1:] - num[0] den[1:],
    D = num[0], after normalising (den[0] = 1, num padded to den's length)."""
    num, den = _normalize(num, den)
    num = np.asarray([num], num.dtype)
    m, k = num.shape[1], len(den)
    if m > k:
        raise ValueError("Improper transfer function. `num` is longer than `den`.")
    num = np.hstack((np.zeros((1, k - m), dtype=num.dtype), num))
    d = np.atleast_2d(num[:, 0])
    if k == 1:   # a static gain: scipy's one zero state
        return np.zeros((1, 1)), np.zeros((1, 1)), np.zeros((1, 1)), d.reshape(num.shape)
    a = np.r_[-np.array([den[1:]]), np.eye(k - 2, k - 1)]
    b = np.eye(k - 1, 1)
    c = num[:, 1:] - np.outer(num[:, 0], den[1:])
    return a, b, c, d.reshape((c.shape[0], b.shape[1]))


def ss2tf(a, b, c, d) -> tuple[np.ndarray, np.ndarray]:
    """scipy.signal.ss2tf for a single-input (A, B, C, D) given as 2-D arrays:
    den = poly(A), num (one row per output) = poly(A - B C_k) + (D_k - 1) den."""
    a, b, c, d = (np.atleast_2d(np.asarray(m)) for m in (a, b, c, d))
    n = a.shape[0]
    if b.shape != (n, 1) or c.shape[1] != n or d.shape != (c.shape[0], 1):
        raise ValueError(f"single-input (A, B, C, D) expected, got shapes {a.shape}, "
                         f"{b.shape}, {c.shape}, {d.shape}")
    den = np.poly(a)
    dtype = (a[:, 0] + b[:, 0] + c[0, :] + d + 0.0).dtype
    num = np.empty((c.shape[0], n + 1), dtype)
    for k in range(c.shape[0]):
        num[k] = np.poly(a - np.dot(b, np.atleast_2d(c[k, :]))) + (d[k] - 1) * den
    return num, den


def cont2discrete_zoh(a, b, c, d, dt: float):
    """scipy.signal.cont2discrete((A, B, C, D), dt, method="zoh") less its dt:
    (Ad, Bd) from expm(dt [[A, B], [0, 0]]), C and D as given (the same arrays)."""
    n, m = a.shape[0], b.shape[1]
    em = np.vstack((np.hstack((a, b)), np.hstack((np.zeros((m, n)), np.zeros((m, m))))))
    ms = linalg.expm(dt * em)[:n, :]
    return ms[:, 0:a.shape[1]], ms[:, a.shape[1]:], c, d


def freqs(b, a, w_rad_s) -> np.ndarray:
    """scipy.signal.freqs(b, a, worN=w_rad_s)[1]: b(jw) / a(jw) at the angular
    frequencies ``w_rad_s`` [rad/s], both polynomials by Horner's scheme."""
    s = 1j * np.atleast_1d(np.asarray(w_rad_s))
    return _polyval(np.asarray(b), s) / _polyval(np.asarray(a), s)


def _polyval(p: np.ndarray, x: np.ndarray) -> np.ndarray:
    y = np.zeros_like(x)
    for j in range(p.shape[0]):
        y = y * x + p[j, ...]
    return y


def bilinear(b, a, fs: float) -> tuple[np.ndarray, np.ndarray]:
    """scipy.signal.bilinear(b, a, fs): s = 2 fs (z - 1) / (z + 1) substituted in
    the polynomials (descending powers), the factor 2 fs split between (z - 1) and
    (z + 1) as scipy does, then normalised (a[0] = 1)."""
    b, a = np.atleast_1d(np.asarray(b)), np.atleast_1d(np.asarray(a))
    if b.ndim != 1 or a.ndim != 1:
        raise ValueError("bilinear: b and a must be 1-D")
    b, a = np.trim_zeros(b, "f"), np.trim_zeros(a, "f")
    fac = np.sqrt(float(fs) * 2)
    zp1 = np.polynomial.Polynomial((+1, 1)) / fac   # (z + 1) / fac, ascending powers
    zm1 = np.polynomial.Polynomial((-1, 1)) * fac   # (z - 1) fac
    order = max(len(a), len(b)) - 1
    numerator = sum(b_ * zp1**(order - q) * zm1**q for q, b_ in enumerate(b[::-1]))
    denominator = sum(a_ * zp1**(order - p) * zm1**p for p, a_ in enumerate(a[::-1]))
    return _normalize(numerator.coef[::-1].copy(), denominator.coef[::-1].copy())


def lfiltic(b, a, y, x) -> np.ndarray:
    """scipy.signal.lfiltic(b, a, y, x): the transposed direct form II state that
    continues the past outputs ``y`` and inputs ``x`` (newest first; short ones
    padded with zeros)."""
    a, b = np.atleast_1d(np.asarray(a)), np.atleast_1d(np.asarray(b))
    if a.ndim > 1 or b.ndim > 1:
        raise ValueError("Filter coefficients must be 1-D.")
    n, m = a.shape[0] - 1, b.shape[0] - 1
    if n < 0:
        raise ValueError("There must be at least one `a` coefficient.")
    y, x = np.asarray(y), np.asarray(x)
    dtype = np.result_type(b, a, y, x)
    if np.issubdtype(dtype, np.integer) or dtype == np.bool_:
        dtype = np.dtype(np.float64)
    x = x.astype(dtype)
    if x.size < m:
        x = np.concatenate((x, np.zeros(m - x.size)))
    y = y.astype(dtype)
    if y.size < n:
        y = np.concatenate((y, np.zeros(n - y.size)))
    zi = np.zeros(max(m, n), dtype=dtype)
    for k in range(m):
        zi[k] = np.sum(b[k + 1:] * x[:m - k], axis=0)
    for k in range(n):
        zi[k] -= np.sum(a[k + 1:] * y[:n - k], axis=0)
    if a[0] != 1.0:
        if a[0] == 0.0:
            raise ValueError("First `a` filter coefficient must be non-zero.")
        zi /= a[0]
    return zi
