"""``DiscreteFilter.step`` over lanes: one filter per lane along the last axis.

The coefficients are each lane's own ``DiscreteFilter`` (never designed again
here); a lower-order filter is padded with trailing zeros in b and a, which is
the same filter (its extra state stays zero). The state update adds in the
scalar filter's order, so a lane gives its filter's output to the bit.
"""
from __future__ import annotations

import numpy as np

__all__ = ["FilterBank"]


class FilterBank:
    """Parameters
    ----------
    filters : list of DiscreteFilter
        One per lane of the last axis of ``shape``.
    shape : tuple
        The lanes' shape (..., len(filters)).
    """

    def __init__(self, filters, shape):
        order = max(f.order for f in filters)
        pad = lambda c: np.pad(np.asarray(c, dtype=float), (0, order + 1 - len(c)))  # noqa: E731
        self.b = np.stack([pad(f.b) for f in filters])   # (V, order + 1)
        self.a = np.stack([pad(f.a) for f in filters])
        self.order = order
        self.z = np.zeros(tuple(shape) + (order,))
        # the columns a step reads, contiguous once (a step is a few small products)
        self._b0 = self.b[:, 0].copy()
        self._b_rest = self.b[:, 1:].copy()
        self._a_rest = self.a[:, 1:].copy()

    def step(self, x: np.ndarray) -> np.ndarray:
        """Advance every lane with input ``x`` (shape of the lanes); the outputs."""
        if not self.order:
            return self._b0 * x
        y = self._b0 * x + self.z[..., 0]
        # z_i = z_{i+1} + b_{i+1} x - a_{i+1} y, summed as DiscreteFilter.step sums it
        z = self._b_rest * x[..., None]
        z[..., :-1] += self.z[..., 1:]
        z -= self._a_rest * y[..., None]
        self.z = z
        return y

    def peek(self) -> np.ndarray:
        """``DiscreteFilter.peek`` per lane: the next output less its feedthrough."""
        return self.z[..., 0].copy() if self.order else np.zeros(self.z.shape[:-1])

    def clear(self, lanes) -> None:
        """Zero the state of the lanes selected by the boolean mask ``lanes``."""
        self.z[lanes] = 0.0
