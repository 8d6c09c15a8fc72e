"""A SISO discrete-time filter in transposed direct form II, cheap enough for 1 kHz.

Plain Python floats on purpose: for the third-order filters used here a loop over
a list is several times faster than numpy's per-call overhead.
"""
from __future__ import annotations

import functools

import numpy as np

from sea_control.lti_convert import bilinear, lfiltic

__all__ = ["DiscreteFilter", "tustin"]


def tustin(num, den, dt: float) -> "DiscreteFilter":
    """Discretise the proper continuous transfer function num/den (descending
    powers of s) with the bilinear (Tustin) transform at sample time ``dt`` [s]."""
    if len(np.trim_zeros(np.atleast_1d(num), "f")) > len(np.trim_zeros(np.atleast_1d(den), "f")):
        raise ValueError("transfer function is improper: cannot realise it causally")
    if not (np.isfinite(dt) and dt > 0.0):
        raise ValueError(f"sample time must be positive and finite, got {dt!r} s")
    # The polynomial substitution s = 2/dt (z - 1)/(z + 1), not a detour through
    # a state-space realisation: for the 5th-order P_n^-1 Q filters with far-apart
    # poles (light link, cut-off near Nyquist) that realisation is singular to
    # working precision and loses three digits of the response.
    b, a = _bilinear(tuple(np.atleast_1d(np.asarray(num, dtype=float)).tolist()),
                     tuple(np.atleast_1d(np.asarray(den, dtype=float)).tolist()), float(dt))
    return DiscreteFilter(b, a, dt)


@functools.lru_cache(maxsize=256)
def _bilinear(num: tuple, den: tuple, dt: float) -> tuple[tuple, tuple]:
    """scipy's bilinear, cached: it is most of the cost of building a law, and a
    run-time change of one gain leaves the other filters' designs as they were."""
    b, a = bilinear(np.array(num), np.array(den), fs=1.0 / dt)
    return tuple(np.ravel(b).tolist()), tuple(np.ravel(a).tolist())


class DiscreteFilter:
    """y = B(z)/A(z) x with A(z) normalised so that a[0] = 1.

    Parameters
    ----------
    b, a : array_like
        Numerator and denominator in descending powers of z, same length after
        padding; a[0] != 0.
    dt : float
        Sample time [s] this filter was designed for.
    """

    def __init__(self, b, a, dt: float):
        b = np.atleast_1d(np.asarray(b, dtype=float))
        a = np.atleast_1d(np.asarray(a, dtype=float))
        if a[0] == 0.0:
            raise ValueError("a[0] must be non-zero")
        n = max(len(a), len(b))
        b = np.pad(b, (n - len(b), 0)) / a[0]
        a = np.pad(a, (n - len(a), 0)) / a[0]
        # refused here rather than found as a NaN torque at 1 kHz
        if not (np.all(np.isfinite(b)) and np.all(np.isfinite(a))):
            raise ValueError("filter coefficients are not finite (sample time or "
                             "continuous design out of range)")
        self.b = [float(v) for v in b]
        self.a = [float(v) for v in a]
        self.dt = float(dt)
        self.order = n - 1
        self._z = [0.0] * self.order
        self._unit_steady_state: list[float] | None = None   # reset's, once needed

    @property
    def dc_gain(self) -> float:
        return sum(self.b) / sum(self.a)

    @property
    def feedthrough(self) -> float:
        """The direct term b0: the part of this sample's input in this sample's output."""
        return self.b[0]

    def peek(self) -> float:
        """The output the next ``step`` gives less its ``feedthrough`` times the next
        input: the part fixed by the inputs already taken."""
        return self._z[0] if self._z else 0.0

    def continue_from(self, other: "DiscreteFilter") -> bool:
        """Take ``other``'s state if it is the same filter (the same coefficients):
        a law rebuilt with other gains keeps the filters its change left as they
        were where they stand, not at a steady state. False (nothing changed) if not."""
        if not isinstance(other, DiscreteFilter) or (self.b, self.a) != (other.b, other.a):
            return False
        self._z = list(other._z)
        return True

    def reset(self, steady_input: float = 0.0) -> None:
        """Set the state to the steady state for a constant input (0: at rest)."""
        if self.order == 0:
            return
        # the steady state is linear in the input: the one of a unit input, scaled
        # (a law restarts on the first sample after a hold: at 1 kHz, not a design step)
        unit = self._unit_steady_state
        if unit is None:
            unit = self._unit_steady_state = [
                float(v) for v in lfiltic(self.b, self.a, [self.dc_gain] * self.order,
                                          [1.0] * self.order)]
        self._z = [steady_input * v for v in unit]

    def step(self, x: float) -> float:
        """Advance one sample with input ``x`` and return the output."""
        z = self._z
        y = self.b[0] * x + (z[0] if z else 0.0)
        b, a, n = self.b, self.a, self.order
        for i in range(n - 1):
            z[i] = z[i + 1] + b[i + 1] * x - a[i + 1] * y
        if n:
            z[n - 1] = b[n] * x - a[n] * y
        return y
