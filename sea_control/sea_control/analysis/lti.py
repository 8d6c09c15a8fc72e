"""Discrete-time LTI blocks with named signals, and their interconnection.

Just enough linear-systems algebra for the frequency analysis, in numpy: a block
is ``x+ = A x + B u, y = C x + D u`` whose inputs and outputs are named signals;
``interconnect`` wires blocks by those names (each signal has exactly one source:
a block output or an external input) and returns one state-space ``System``.
A loop whose blocks change from sample to sample with period n (an MPC that
solves every n control periods) is a ``PeriodicSystem`` of n such systems.
Summing junctions and sign changes are static blocks (``static``), a transport
delay is ``delay``.

Why not python-control: its ``interconnect`` does the same, but pulls in another
dependency for ~100 lines; scipy.signal has no interconnection at all.
"""
from __future__ import annotations

import cmath
import functools
from dataclasses import dataclass

import numpy as np
import scipy.linalg as linalg

from sea_control.lti_convert import tf2ss

# how far inside the unit circle every pole must be for a loop to count as stable
STABLE_WITHIN = 1e-9

__all__ = ["STABLE_WITHIN", "Block", "System", "Transfer", "PeriodicSystem", "monodromy",
           "static", "delay", "from_tf", "from_filter", "interconnect", "feedback"]


@dataclass(frozen=True)
class Block:
    """One LTI block ``x+ = A x + B u, y = C x + D u``.

    ``inputs`` / ``outputs`` name the signals of u and y, in order.
    """
    a: np.ndarray
    b: np.ndarray
    c: np.ndarray
    d: np.ndarray
    inputs: tuple[str, ...]
    outputs: tuple[str, ...]

    def __post_init__(self):
        n, m, p = self.a.shape[0], len(self.inputs), len(self.outputs)
        shapes = {"a": (n, n), "b": (n, m), "c": (p, n), "d": (p, m)}
        for name, shape in shapes.items():
            if getattr(self, name).shape != shape:
                raise ValueError(f"block {self.outputs}: {name} has shape "
                                 f"{getattr(self, name).shape}, expected {shape}")


def _arr(x, shape) -> np.ndarray:
    return np.asarray(x, dtype=float).reshape(shape)


def static(gains, inputs, outputs) -> Block:
    """y = G u, no state (a summing junction or a gain). ``gains`` has shape
    (len(outputs), len(inputs))."""
    inputs, outputs = tuple(inputs), tuple(outputs)
    g = _arr(gains, (len(outputs), len(inputs)))
    return Block(np.zeros((0, 0)), np.zeros((0, len(inputs))), np.zeros((len(outputs), 0)), g,
                 inputs, outputs)


def delay(source: str, target: str, samples: int = 1) -> Block:
    """target[k] = source[k - samples]; ``samples = 0`` is a plain wire."""
    if samples < 0:
        raise ValueError("a delay cannot be negative")
    if samples == 0:
        return static([[1.0]], (source,), (target,))
    a = np.eye(samples, k=-1)                       # shift register
    b = np.zeros((samples, 1))
    b[0, 0] = 1.0
    c = np.zeros((1, samples))
    c[0, -1] = 1.0
    return Block(a, b, c, np.zeros((1, 1)), (source,), (target,))


def from_tf(num, den, source: str, target: str) -> Block:
    """SISO block from a proper transfer function in z (descending powers).
    Cached per (coefficients, signals): a block is never changed, and the loops of
    one parameter change share most of their filters with the running ones."""
    return _tf_block(tuple(np.atleast_1d(np.asarray(num, dtype=float)).tolist()),
                     tuple(np.atleast_1d(np.asarray(den, dtype=float)).tolist()), source, target)


@functools.lru_cache(maxsize=256)
def _tf_block(num: tuple, den: tuple, source: str, target: str) -> Block:
    num = np.trim_zeros(np.asarray(num, dtype=float), "f")
    den = np.trim_zeros(np.asarray(den, dtype=float), "f")
    if len(num) > len(den):
        raise ValueError("improper transfer function")
    if not len(num):   # a zero gain (a PID with K_i = 0): no state, not a hidden pole
        blk = static([[0.0]], (source,), (target,))
    elif len(den) == 1:
        blk = static([[num[0] / den[0]]], (source,), (target,))
    else:
        blk = Block(*tf2ss(num, den), (source,), (target,))
    for m in (blk.a, blk.b, blk.c, blk.d):
        m.flags.writeable = False   # shared through the cache
    return blk


def from_filter(filt, source: str, target: str) -> Block:
    """Block of a ``sea_control.discrete_filter.DiscreteFilter`` (its b, a)."""
    return from_tf(filt.b, filt.a, source, target)


@dataclass(frozen=True)
class System:
    """The interconnection: ``x+ = A x + B w, z = C x + D w`` at sample time ``dt`` [s]."""
    a: np.ndarray
    b: np.ndarray
    c: np.ndarray
    d: np.ndarray
    dt: float
    inputs: tuple[str, ...]
    outputs: tuple[str, ...]

    periods = 1   # a time-invariant system is its own frame (see ``PeriodicSystem``)

    def poles(self) -> np.ndarray:
        """Eigenvalues of A (closed-loop poles in z, including hidden modes)."""
        return np.linalg.eigvals(self.a) if self.a.size else np.zeros(0, dtype=complex)

    def spectral_radius(self) -> float:
        p = self.poles()
        return float(np.max(np.abs(p))) if p.size else 0.0

    def is_stable(self, margin: float = STABLE_WITHIN) -> bool:
        """All poles strictly inside the unit circle (by ``margin``)."""
        return self.spectral_radius() < 1.0 - margin

    def freqresp(self, f_hz, output: str, input: str) -> np.ndarray:
        """Complex response from ``input`` to ``output`` at frequencies ``f_hz`` [Hz]
        (z = exp(j 2 pi f dt))."""
        i, o = self.inputs.index(input), self.outputs.index(output)
        f = np.atleast_1d(np.asarray(f_hz, dtype=float))
        z = np.exp(2j * np.pi * f * self.dt)
        n = self.a.shape[0]
        d = self.d[o, i]
        if n == 0:
            return np.full(f.shape, d, dtype=complex)
        # (zI - A) X = B[:, i] for all z at once
        lhs = z[:, None, None] * np.eye(n)[None] - self.a[None]
        x = np.linalg.solve(lhs, np.broadcast_to(self.b[:, i], (len(f), n))[..., None])[..., 0]
        return x @ self.c[o] + d

    def simulate(self, inputs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """Time response from rest; ``inputs`` maps input names to equal-length series
        (missing inputs are zero). Returns every output series."""
        n_steps = len(next(iter(inputs.values())))
        w = np.zeros((n_steps, len(self.inputs)))
        for name, series in inputs.items():
            w[:, self.inputs.index(name)] = series
        x = np.zeros(self.a.shape[0])
        z = np.zeros((n_steps, len(self.outputs)))
        for k in range(n_steps):
            z[k] = self.c @ x + self.d @ w[k]
            x = self.a @ x + self.b @ w[k]
        return {name: z[:, j] for j, name in enumerate(self.outputs)}


def _coupled(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """The states both reachable from the input (``b``) and seen at the output
    (``c``) through the nonzero pattern of ``a``; the others do not enter the
    response at all (exact zeros, not small numbers). A search over the pattern in
    plain Python: for a loop's dozen states, cheaper than numpy's per-call cost."""
    drives: dict[int, list[int]] = {}   # state k -> the states whose update reads it
    reads: dict[int, list[int]] = {}    # state r -> the states its update reads
    for r, k in zip(*(idx.tolist() for idx in np.nonzero(a))):
        drives.setdefault(k, []).append(r)
        reads.setdefault(r, []).append(k)

    def closure(start: list[int], edges: dict) -> set[int]:
        found, todo = set(start), list(start)
        while todo:
            for m in edges.get(todo.pop(), ()):
                if m not in found:
                    found.add(m)
                    todo.append(m)
        return found
    keep = closure(np.nonzero(b)[0].tolist(), drives) & closure(np.nonzero(c)[0].tolist(), reads)
    return np.array(sorted(keep), dtype=int)


class Transfer:
    """A SISO response ``c (zI - A)^-1 b + d``, z = exp(j 2 pi f dt), for evaluation
    at many frequencies.

    The states the input does not reach or the output does not see (by the pattern
    of A, b, c: exactly) are dropped, and A is brought to complex Schur form
    ``A = Q T Q^H`` once (unitary Q: backward stable, as ``System.freqresp``'s LU
    solve per frequency); each frequency is then a triangular back-substitution,
    vectorised over a grid (``__call__``) or in plain Python for one frequency
    (``at``: a root search calls it one point at a time, where numpy's per-call
    cost would dominate). At z = -1 (Nyquist) the response is real and computed
    in real arithmetic, as it is exactly.
    """

    def __init__(self, a: np.ndarray, b: np.ndarray, c: np.ndarray, d: float, dt: float):
        keep = _coupled(a, b, c)
        self.dt, self.d = dt, d
        self._real = (a[np.ix_(keep, keep)], b[keep], c[keep])
        self.states = len(keep)
        if self.states:
            # balanced first (a diagonal similarity by powers of 2, exact): the loop's
            # states differ in scale by many orders, which a unitary Q would mix
            a_bal, scale = linalg.matrix_balance(self._real[0], permute=False, separate=True)
            scale = scale[0]
            t, q = linalg.schur(a_bal.astype(complex), output="complex")
            self._t = t
            self._qb = q.conj().T @ (self._real[1] / scale)
            self._cq = (self._real[2] * scale) @ q
            self._rows = [row[i:].tolist() for i, row in enumerate(t)]
            self._qb_list, self._cq_list = self._qb.tolist(), self._cq.tolist()

    @functools.cached_property
    def _nyquist(self) -> complex:
        a, b, c = self._real
        return complex(c @ np.linalg.solve(-np.eye(self.states) - a, b) + self.d) \
            if self.states else complex(self.d)

    def __call__(self, f_hz) -> np.ndarray:
        """The response at each frequency of ``f_hz`` [Hz] (complex array)."""
        f = np.atleast_1d(np.asarray(f_hz, dtype=float))
        out = np.full(f.shape, self.d, dtype=complex)
        n = self.states
        if n:
            z = np.exp(2j * np.pi * f * self.dt)
            # column by column, each solved x_i entering the rows above it at once;
            # elementwise, not matmul: a BLAS call per row would wake its threads
            t, cq = self._t, self._cq
            rhs = np.repeat(self._qb[:, None], len(f), axis=1)
            for i in range(n - 1, -1, -1):
                x_i = rhs[i] / (z - t[i, i])
                rhs[:i] += t[:i, i, None] * x_i
                out += cq[i] * x_i
        nyq = f * self.dt == 0.5
        if nyq.any():
            out[nyq] = self._nyquist
        return out

    def at(self, f_hz: float) -> complex:
        """The response at one frequency [Hz] (as ``__call__``, without numpy)."""
        n = self.states
        if not n:
            return complex(self.d)
        if f_hz * self.dt == 0.5:
            return self._nyquist
        z = cmath.exp(2j * cmath.pi * f_hz * self.dt)
        rows, qb, x = self._rows, self._qb_list, [0j] * n
        for i in range(n - 1, -1, -1):
            row = rows[i]
            acc = qb[i]
            for j in range(1, n - i):
                acc += row[j] * x[i + j]
            x[i] = acc / (z - row[0])
        return sum(ci * xi for ci, xi in zip(self._cq_list, x)) + self.d


def _block_diag(mats, rows, cols) -> np.ndarray:
    out = np.zeros((sum(rows), sum(cols)))
    r = c = 0
    for m, nr, nc in zip(mats, rows, cols):
        out[r:r + nr, c:c + nc] = m
        r, c = r + nr, c + nc
    return out


def interconnect(blocks: list[Block], inputs, outputs, dt: float) -> System:
    """Wire ``blocks`` by signal name.

    Parameters
    ----------
    blocks : list of Block
        Every block input must be a block output or one of ``inputs``.
    inputs : sequence of str
        External input signals.
    outputs : sequence of str
        Signals to expose (block outputs or external inputs).
    dt : float
        Sample time [s].

    Raises ValueError on a signal with two sources or none, or an algebraic loop
    (I - D M singular).
    """
    inputs, outputs = tuple(inputs), tuple(outputs)
    m, nmat, py, pw = _wiring(tuple((blk.inputs, blk.outputs) for blk in blocks), inputs, outputs)
    ns = [blk.a.shape[0] for blk in blocks]
    nu = [len(blk.inputs) for blk in blocks]
    ny = [len(blk.outputs) for blk in blocks]
    a = _block_diag([blk.a for blk in blocks], ns, ns)
    b = _block_diag([blk.b for blk in blocks], ns, nu)
    c = _block_diag([blk.c for blk in blocks], ny, ns)
    d = _block_diag([blk.d for blk in blocks], ny, nu)
    loop = np.eye(m.shape[1]) - d @ m
    if abs(np.linalg.det(loop)) < 1e-12:
        raise ValueError("algebraic loop: I - D M is singular")
    e = np.linalg.inv(loop)
    # y_all = E C x + E D N w
    a_cl = a + b @ m @ e @ c
    b_cl = b @ (m @ e @ d @ nmat + nmat)
    c_cl = py @ e @ c
    d_cl = py @ e @ d @ nmat + pw
    return System(a_cl, b_cl, c_cl, d_cl, dt, inputs, outputs)


@functools.lru_cache(maxsize=128)
def _wiring(signals: tuple, inputs: tuple, outputs: tuple):
    """(M, N, P_y, P_w) of ``interconnect`` for blocks with these (inputs, outputs):
    u_all = M y_all + N w, z = P_y y_all + P_w w. Cached per wiring: the loops of
    one mode are wired alike whatever their gains."""
    sources: dict[str, tuple[str, int]] = {name: ("ext", j) for j, name in enumerate(inputs)}
    y_names = [s for _ins, outs in signals for s in outs]
    for j, name in enumerate(y_names):
        if name in sources:
            raise ValueError(f"signal {name!r} has two sources")
        sources[name] = ("blk", j)
    u_names = [s for ins, _outs in signals for s in ins]
    m = np.zeros((len(u_names), len(y_names)))
    nmat = np.zeros((len(u_names), len(inputs)))
    for i, name in enumerate(u_names):
        if name not in sources:
            raise ValueError(f"signal {name!r} has no source")
        kind, j = sources[name]
        (m if kind == "blk" else nmat)[i, j] = 1.0
    py = np.zeros((len(outputs), len(y_names)))
    pw = np.zeros((len(outputs), len(inputs)))
    for i, name in enumerate(outputs):
        if name not in sources:
            raise ValueError(f"output {name!r} is not a signal")
        kind, j = sources[name]
        (py if kind == "blk" else pw)[i, j] = 1.0
    for mat in (m, nmat, py, pw):
        mat.flags.writeable = False   # shared through the cache
    return m, nmat, py, pw


def feedback(system, output: str, input: str, gain: float = 1.0):
    """``system`` (a ``System`` or ``PeriodicSystem``) with its ``input`` driven by
    ``gain`` times its ``output``: the loop closed, that input no longer an input.
    What ``interconnect`` gives with a static ``gain`` block from output to input,
    as one rank-one update (no second interconnection)."""
    if isinstance(system, PeriodicSystem):
        return PeriodicSystem(tuple(feedback(ph, output, input, gain) for ph in system.phases))
    i, o = system.inputs.index(input), system.outputs.index(output)
    den = 1.0 - gain * system.d[o, i]
    if abs(den) < 1e-12:
        raise ValueError("algebraic loop: the feedback's loop gain through D is 1")
    k = gain / den
    rest = [j for j in range(len(system.inputs)) if j != i]
    b_i, d_i = system.b[:, i], system.d[:, i]
    c_o, d_o = system.c[o], system.d[o, rest]
    return System(system.a + k * np.outer(b_i, c_o), system.b[:, rest] + k * np.outer(b_i, d_o),
                  system.c + k * np.outer(d_i, c_o), system.d[:, rest] + k * np.outer(d_i, d_o),
                  system.dt, tuple(system.inputs[j] for j in rest), system.outputs)


def monodromy(a_phases) -> np.ndarray:
    """A_{n-1} ... A_1 A_0 of the phases' state matrices (complex ones too; stacked
    ones, (..., n, n), product by product)."""
    phi = np.eye(a_phases[0].shape[-1], dtype=np.result_type(*a_phases))
    for a in a_phases:
        phi = a @ phi
    return phi


@dataclass(frozen=True)
class PeriodicSystem:
    """A linear periodic system: at sample k, ``phases[k % n]`` acts (phase 0 at
    k = 0). Every phase has the same states, inputs and outputs.

    It is analysed through its *lifting* over one frame of n samples, the LTI
    system at n dt from the n inputs of a frame to its n outputs (Bittanti and
    Colaneri, *Periodic Systems: Filtering and Control*, 2009): the frame's state-transition
    matrix (the monodromy) gives stability, and the lifted frequency response the
    rest. With n = 1 every result equals the one ``System``'s.
    """
    phases: tuple[System, ...]

    def __post_init__(self):
        first = self.phases[0]
        for ph in self.phases[1:]:
            if (ph.a.shape, ph.inputs, ph.outputs, ph.dt) != \
                    (first.a.shape, first.inputs, first.outputs, first.dt):
                raise ValueError("periodic system: the phases differ in states or signals")

    @property
    def dt(self) -> float:
        return self.phases[0].dt

    @property
    def inputs(self) -> tuple[str, ...]:
        return self.phases[0].inputs

    @property
    def outputs(self) -> tuple[str, ...]:
        return self.phases[0].outputs

    @property
    def periods(self) -> int:
        return len(self.phases)

    def monodromy(self) -> np.ndarray:
        """A_{n-1} ... A_1 A_0: the state one frame on."""
        return monodromy([ph.a for ph in self.phases])

    def poles(self) -> np.ndarray:
        """The characteristic multipliers (eigenvalues of the monodromy), per frame."""
        phi = self.monodromy()
        return np.linalg.eigvals(phi) if phi.size else np.zeros(0, dtype=complex)

    def spectral_radius(self) -> float:
        """Per sample (the n-th root of the multipliers' radius), so that it reads
        like an LTI system's."""
        p = self.poles()
        return float(np.max(np.abs(p))) ** (1.0 / self.periods) if p.size else 0.0

    def is_stable(self, margin: float = STABLE_WITHIN) -> bool:
        return self.spectral_radius() < 1.0 - margin

    def lifted(self, output: str, input: str):
        """(Phi, B_l, C_l, D_l) of the lifted system from ``input`` over a frame
        (n values) to ``output`` over the same frame."""
        i, o = self.inputs.index(input), self.outputs.index(output)
        n, nx = self.periods, self.phases[0].a.shape[0]
        # transition from the start of phase j to the start of phase m: A_{m-1}..A_j
        trans = [[None] * (n + 1) for _ in range(n + 1)]
        for j in range(n + 1):
            trans[j][j] = np.eye(nx)
            for m in range(j + 1, n + 1):
                trans[j][m] = self.phases[m - 1].a @ trans[j][m - 1]
        b_l = np.column_stack([trans[j + 1][n] @ self.phases[j].b[:, i] for j in range(n)]) \
            if nx else np.zeros((0, n))
        c_l = np.vstack([self.phases[m].c[o] @ trans[0][m] for m in range(n)]) \
            if nx else np.zeros((n, 0))
        d_l = np.zeros((n, n))
        for m in range(n):
            d_l[m, m] = self.phases[m].d[o, i]
            for j in range(m):
                if nx:
                    d_l[m, j] = self.phases[m].c[o] @ trans[j + 1][m] @ self.phases[j].b[:, i]
        return trans[0][n], b_l, c_l, d_l

    def lifted_freqresp(self, f_hz, output: str, input: str) -> np.ndarray:
        """The lifted response G(Z), Z = exp(j 2 pi f n dt), shape (len(f), n, n):
        entry [m, j] from the input at phase j to the output at phase m."""
        phi, b_l, c_l, d_l = self.lifted(output, input)
        f = np.atleast_1d(np.asarray(f_hz, dtype=float))
        z = np.exp(2j * np.pi * f * self.dt * self.periods)
        nx = phi.shape[0]
        if nx == 0:
            return np.broadcast_to(d_l, (len(f),) + d_l.shape).astype(complex)
        lhs = z[:, None, None] * np.eye(nx)[None] - phi[None]
        x = np.linalg.solve(lhs, np.broadcast_to(b_l, (len(f),) + b_l.shape))
        return c_l[None] @ x + d_l[None]

    def freqresp(self, f_hz, output: str, input: str) -> np.ndarray:
        """The response at the input's own frequency (the 0th harmonic: what a sine
        at f gives at f, averaged over the frame); a periodic system also answers
        at f + m / (n dt), which this leaves out. Equals ``System.freqresp`` for
        a system that is in fact time-invariant."""
        f = np.atleast_1d(np.asarray(f_hz, dtype=float))
        g = self.lifted_freqresp(f, output, input)
        w = np.exp(2j * np.pi * f[:, None] * self.dt * np.arange(self.periods)[None, :])
        return np.einsum("fm,fmj,fj->f", w.conj(), g, w) / self.periods

    def simulate(self, inputs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """Time response from rest, phase 0 at the first sample (as ``System.simulate``)."""
        n_steps = len(next(iter(inputs.values())))
        w = np.zeros((n_steps, len(self.inputs)))
        for name, series in inputs.items():
            w[:, self.inputs.index(name)] = series
        x = np.zeros(self.phases[0].a.shape[0])
        z = np.zeros((n_steps, len(self.outputs)))
        for k in range(n_steps):
            ph = self.phases[k % self.periods]
            z[k] = ph.c @ x + ph.d @ w[k]
            x = ph.a @ x + ph.b @ w[k]
        return {name: z[:, j] for j, name in enumerate(self.outputs)}
